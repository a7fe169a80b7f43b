"""The warm-up's cache reset: a new stamp deletes the kernel modules' numba cache files, and only those
(numba would keep a changed callee's old code inside a caller's cached kernel)."""

from uam_sitl.orchestration import warmup


def test_clear_kernel_caches_removes_the_kernel_modules_numba_files_only(tmp_path, monkeypatch):
    cache = tmp_path / "pkg" / "__pycache__"
    cache.mkdir(parents=True)
    (tmp_path / "pkg" / "alloc.py").write_text("")
    kernel_files = ["alloc._allocate_kernel-46.py311.nbi", "alloc._allocate_kernel-46.py311.1.nbc"]
    others = ["alloc.cpython-311.pyc", "other.f-3.py311.nbi", "alloc.notes.txt"]
    for name in kernel_files + others:
        (cache / name).write_bytes(b"x")
    monkeypatch.setattr(warmup, "_ROOT", tmp_path)
    monkeypatch.setattr(warmup, "KERNEL_MODULES", ("pkg/alloc.py",))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert warmup.clear_kernel_caches() == 2
    assert sorted(p.name for p in cache.iterdir()) == sorted(others)
    assert warmup.clear_kernel_caches() == 0
