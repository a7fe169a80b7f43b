"""Compile every numba kernel once, before any process needs it.

The plant, the controllers and the small-matrix helpers are numba kernels cached on disk
(``cache=True``). A fresh install has no cache: the first process to call them compiles for about
30-60 s, and a stack whose three processes all compile at once misses its start-up deadlines. So
``.ci/run``, ``uam-sitl up`` and ``uam-gcs paper --spawn`` run this first. It is a no-op (a stamp
check, no numba import) once the cache matches the sources.

``python -m uam_sitl.orchestration.warmup`` (or ``uam-sitl warmup``) compiles now; ``ensure_compiled()`` does it in
a subprocess only when the stamp is missing, so the caller does not load numba itself.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[2]  # the repository (or site-packages) root
# every module that holds numba kernels: a change to one of them makes the stamp stale
KERNEL_MODULES = (
    "uam_sitl/model/_generated.py", "uam_sitl/model/dynamics.py", "uam_sitl/plant/plant.py",
    "uam_sitl/contracts/linalg.py", "uam_sitl/control/laws.py", "uam_sitl/control/allocation.py",
    "uam_sitl/control/shaping.py", "uam_sitl/control/cascade.py", "uam_sitl/control/joint.py",
    "uam_sitl/control/kernels.py", "uam_sitl/control/estimator.py", "uam_sitl/plant/sensors.py",
    "uam_sitl/plant/disturbance.py", "uam_sitl/paper/compiled_loop.py",
)


def _stamp_path() -> Path:
    digest = hashlib.sha256()
    for rel in KERNEL_MODULES:
        p = _ROOT / rel
        digest.update(rel.encode())
        digest.update(p.read_bytes() if p.exists() else b"")
    digest.update(sys.version.encode())
    try:
        from importlib.metadata import version

        digest.update(version("numba").encode())
    except Exception:  # noqa: BLE001 - no metadata: the stamp still covers the sources
        pass
    base = Path(os.environ.get("NUMBA_CACHE_DIR") or (_ROOT / "uam_sitl" / "__pycache__"))
    if not os.access(base.parent if not base.exists() else base, os.W_OK):
        base = Path.home() / ".cache" / "uam-sitl"
    return base / f"warmup-{digest.hexdigest()[:16]}.stamp"


def clear_kernel_caches() -> int:
    """Delete the numba cache files of :data:`KERNEL_MODULES`; returns how many. numba checks a cached
    kernel against its own source file only: a kernel that calls a kernel of another module (the
    cascade calls the allocation) keeps the callee's old code compiled in after the callee changes.
    So a new stamp starts from an empty cache."""
    dirs = {(_ROOT / rel).parent / "__pycache__" for rel in KERNEL_MODULES}
    cache_dir = os.environ.get("NUMBA_CACHE_DIR")
    stems = {Path(rel).stem for rel in KERNEL_MODULES}
    removed = 0
    candidates = [p for d in dirs if d.is_dir() for p in d.iterdir()]
    if cache_dir and Path(cache_dir).is_dir():
        candidates += [p for p in Path(cache_dir).rglob("*") if "uam_sitl" in p.parts]
    for p in candidates:
        if p.suffix in (".nbi", ".nbc") and p.name.split(".", 1)[0] in stems:
            try:
                p.unlink()
                removed += 1
            except OSError:  # another process's file in use or gone: compiling overwrites it anyway
                pass
    return removed


def compile_all() -> float:
    """Call every kernel once (both models, every controller, both plants). Returns wall seconds."""
    t0 = time.monotonic()
    import dataclasses

    from uam_sitl.paper import inprocess
    from uam_sitl.contracts import linalg
    from uam_sitl.plant import sensors
    from uam_sitl.plant.plant import Plant, PlantConfig

    linalg.warm_up()
    for model in ("full", "paper"):
        plant = Plant(PlantConfig(model=model))
        for _ in range(3):
            state = plant.step([0.1, 0.1, 0.1, 0.1], [0.0, 0.0])
        sensors.odometry_from_state(state)
    for controller in ("ismc", "smc", "pid"):
        for case in (1, 2):
            spec = dataclasses.replace(inprocess.quad_spec(controller, case), duration_us=300_000)
            inprocess.run(spec)
        spec = dataclasses.replace(inprocess.ideal_spec(controller), duration_us=20_000)
        inprocess.run(spec)
    # case 3's persistent bias (the campaigns' disturbance kernel) and the noisy-odometry path
    inprocess.run(dataclasses.replace(inprocess.quad_spec("ismc", 3), duration_us=300_000))
    inprocess.run(dataclasses.replace(inprocess.quad_spec("ismc", 1), duration_us=300_000, noise_seed=0))
    return time.monotonic() - t0


def ensure_compiled(echo=print) -> bool:
    """Compile in a subprocess if the cache is cold; True if it had to. Never raises: a failure only
    means the processes compile for themselves (slower first start), which is reported."""
    stamp = _stamp_path()
    if stamp.exists():
        return False
    echo("compiling the numba kernels once for this install (about a minute; cached afterwards)...")
    proc = subprocess.run([sys.executable, "-m", "uam_sitl.orchestration.warmup"], capture_output=True, text=True)
    if proc.returncode != 0:
        echo(f"warning: kernel warm-up failed (exit {proc.returncode}); processes will compile on start:\n"
             f"{proc.stderr[-2000:]}")
    return True


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--force", action="store_true", help="compile even if the stamp says it is done")


def run(args) -> int:
    stamp = _stamp_path()
    if stamp.exists() and not getattr(args, "force", False):
        print(f"kernels already compiled ({stamp.name})")
        return 0
    clear_kernel_caches()
    seconds = compile_all()
    stamp.parent.mkdir(parents=True, exist_ok=True)
    stamp.write_text(f"compiled in {seconds:.1f} s\n")
    print(f"numba kernels compiled and cached in {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m uam_sitl.orchestration.warmup", description=__doc__.splitlines()[0])
    add_arguments(p)
    sys.exit(run(p.parse_args()))
