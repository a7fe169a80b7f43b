"""Durable storage of a campaign's rows in its ``--out`` folder.

    DIR/campaign.json      what the campaign is (seed, scenario, uncertainty, controllers, sweep, ...)
    DIR/parts/KEY.parquet  one finished flight (one row), written to a temporary name, fsync'ed and
                           renamed: a part is there whole or not at all
    DIR/results.parquet    every row, merged from the parts (and an earlier results.parquet) at the
                           end of a run, sorted by (sample, controller index, sweep index), written
                           the same way

A rerun with the same folder skips every key already stored; a key is stored once (its part's name),
so a campaign killed with SIGKILL and rerun ends with every row exactly once. A ``results.parquet``
that cannot be read is never overwritten: :class:`CorruptResults`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from uam_sitl.paper.campaign import sampling
from uam_sitl.scenario import indices

RESULTS = "results.parquet"
MANIFEST = "campaign.json"
PARTS = "parts"

_TYPES = {"int": pa.int64(), "float": pa.float64(), "str": pa.string()}
COLUMNS = (("key", "str"), ("controller", "str"), ("controller_index", "int"), ("sweep_index", "int"),
           ("sweep_param", "str"), ("sweep_value", "float"), *sampling.COLUMNS,
           *((name, "float") for name in indices.ALL_INDEX_NAMES),
           ("status", "str"), ("reason", "str"), ("sim_s", "float"))
SCHEMA = pa.schema([(name, _TYPES[kind]) for name, kind in COLUMNS])


class CorruptResults(RuntimeError):
    """``results.parquet`` exists in the folder and is not a readable table of this schema."""


class CampaignMismatch(RuntimeError):
    """The folder holds another campaign (``campaign.json`` differs)."""


def atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def read_results(path: Path) -> pa.Table:
    """The table at ``path``; CorruptResults if it is not one of this schema."""
    try:
        table = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001 - any reading error means we must not touch it
        raise CorruptResults(f"{path} is not a readable parquet file ({type(exc).__name__}: {exc}); "
                             "move it away or choose another --out") from None
    missing = [n for n in SCHEMA.names if n not in table.column_names]
    if missing:
        raise CorruptResults(f"{path} is not a campaign's results table (no column {missing[0]}); "
                             "move it away or choose another --out")
    return table.select(SCHEMA.names).cast(SCHEMA)


class ResultStore:
    """The rows of one campaign folder (module docstring). ``open`` checks the folder; no I/O in
    the constructor."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.parts = self.out / PARTS
        self.results = self.out / RESULTS
        self._earlier: pa.Table | None = None

    def check(self, manifest: dict) -> None:
        """Refuse a folder that holds a corrupt results.parquet or another campaign (nothing is
        written); the campaign's samples may grow, nothing else may change."""
        if self.results.exists():
            self._earlier = read_results(self.results)
        path = self.out / MANIFEST
        if path.exists():
            try:
                old = json.loads(path.read_text())
            except (OSError, ValueError) as exc:
                raise CampaignMismatch(f"{path} is unreadable ({exc})") from None
            diff = [k for k in set(old) | set(manifest) if k != "samples" and old.get(k) != manifest.get(k)]
            if diff:
                raise CampaignMismatch(f"{self.out} holds another campaign ({', '.join(sorted(diff))} differ); "
                                       "choose another --out")

    def open(self, manifest: dict) -> None:
        """``check``, then create the folder and (re)write ``campaign.json``; temporary files of a
        killed run are removed."""
        self.check(manifest)
        self.parts.mkdir(parents=True, exist_ok=True)
        for tmp in self.parts.glob(".*.tmp"):
            tmp.unlink()
        atomic_write(self.out / MANIFEST, lambda p: p.write_text(json.dumps(manifest, indent=2) + "\n"))

    def done_keys(self) -> set[str]:
        keys = {p.stem for p in self.parts.glob("*.parquet")}
        if self._earlier is not None:
            keys.update(self._earlier.column("key").to_pylist())
        return keys

    def write(self, row: dict) -> None:
        """Store one row durably as its own part (module docstring)."""
        table = pa.Table.from_pylist([{name: row.get(name) for name in SCHEMA.names}], schema=SCHEMA)
        atomic_write(self.parts / f"{row['key']}.parquet", lambda p: pq.write_table(table, p))

    def merged(self) -> pa.Table:
        """Every stored row once, sorted (module docstring)."""
        tables = [pq.read_table(p).cast(SCHEMA) for p in sorted(self.parts.glob("*.parquet"))]
        if self._earlier is not None:
            have = {k for t in tables for k in t.column("key").to_pylist()}
            keep = [k not in have for k in self._earlier.column("key").to_pylist()]
            tables.append(self._earlier.filter(pa.array(keep, type=pa.bool_())))
        table = pa.concat_tables(tables) if tables else SCHEMA.empty_table()
        return table.sort_by([("sample", "ascending"), ("controller_index", "ascending"),
                              ("sweep_index", "ascending")])

    def write_results(self) -> pa.Table:
        """Merge the parts into ``results.parquet`` (atomically) and return the table."""
        table = self.merged()
        atomic_write(self.results, lambda p: pq.write_table(table, p))
        self._earlier = table
        return table
