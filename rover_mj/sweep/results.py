"""Sweep results: Parquet parts streamed into one folder, and reading them back.

Layout of ``--out DIR``:

* ``part-00000.parquet``, ``part-00001.parquet``, ...: one part per finished batch, each
  written to ``part-XXXXX.parquet.tmp`` beside its final name, flushed, then renamed
  (``os.replace``): a part is either whole or absent, whatever kills the driver;
* ``sweep.json``: what the sweep was (name, spec, columns, counts);
* ``summary.md`` and ``*.png`` once every mission has a row (``summary.py``).

Every part has the explicit schema of :func:`schema_for`. Failed rows are kept in the
parts (the record of what went wrong); a resumed sweep skips the ids that have an ``ok``
row and runs the others again, so an id may have failed rows followed by one ok row, but
never two ok rows. :func:`read_results` returns exactly one row per id: its ok row if it
has one, else its last failed row.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import InputError
from .spec import SweepSpec, Target

PART_RE = re.compile(r"^part-(\d+)\.parquet$")
SCHEMA_KEY = b"rover_mj.sweep"
#: columns of every row before the parameters, and after the metrics
HEAD = (("id", pa.string()), ("index", pa.int64()), ("draw", pa.int64()), ("grid_point", pa.int64()),
        ("seed", pa.int64()))
TAIL = (("ok", pa.bool_()), ("error", pa.string()), ("aborted", pa.string()),
        ("wall_s", pa.float64()), ("sim_s", pa.float64()))


def _arrow_type(t: Target) -> pa.DataType:
    return {"float": pa.float64(), "int": pa.int64(), "bool": pa.bool_(), "str": pa.string()}.get(
        t.kind) or pa.list_(pa.float64(), t.size)


def schema_for(spec: SweepSpec) -> pa.Schema:
    """The sweep's table: id string, index/draw/grid_point/seed int64, each parameter typed
    (float64, int64, bool, string, fixed-size list of float64 for vectors), each metric
    float64, ok bool, error string, aborted string, wall_s float64 (s), sim_s float64 (s)."""
    fields = [pa.field(n, t, nullable=False) for n, t in HEAD]
    fields += [pa.field(col, _arrow_type(t), nullable=False) for col, t in spec.columns.items()]
    fields += [pa.field(m, pa.float64(), nullable=False) for m in spec.metrics]
    fields += [pa.field(n, t, nullable=False) for n, t in TAIL]
    meta = {"name": spec.name, "version": 1}
    return pa.schema(fields, metadata={SCHEMA_KEY: json.dumps(meta).encode()})


def part_files(out_dir: str | Path) -> list[Path]:
    """The finished parts of a results folder, in write order."""
    out = Path(out_dir)
    if not out.is_dir():
        return []
    parts = [(int(m.group(1)), p) for p in out.iterdir() if (m := PART_RE.match(p.name))]
    return [p for _, p in sorted(parts)]


class PartWriter:
    """Writes rows as numbered Parquet parts into ``out_dir`` (created by the first part).

    Opening removes ``.tmp`` leftovers of a killed driver and refuses a folder whose
    parts have other columns (another sweep): an InputError naming the folder.
    """

    def __init__(self, out_dir: str | Path, schema: pa.Schema) -> None:
        self.out = Path(out_dir)
        self.schema = schema
        parts = part_files(self.out)
        for p in parts:
            other = _read_schema(p)
            if not other.equals(schema, check_metadata=False):
                raise InputError(str(self.out), "", f"holds results of another sweep ({p.name} has "
                                 f"other columns: {_diff(other, schema)}); use another --out")
        if self.out.is_dir():
            for tmp in self.out.glob("part-*.parquet.tmp"):
                tmp.unlink()
        # part_files() keeps only names PART_RE matches
        self.next = int(cast("re.Match[str]", PART_RE.match(parts[-1].name)).group(1)) + 1 if parts else 0
        self.written: list[Path] = []

    def finished_ids(self) -> set[str]:
        """Ids that already have an ``ok`` row (a resumed sweep skips them)."""
        done: set[str] = set()
        for p in part_files(self.out):
            t = pq.read_table(p, columns=["id", "ok"])
            ids, ok = t.column("id").to_pylist(), t.column("ok").to_pylist()
            done.update(i for i, o in zip(ids, ok, strict=True) if o)
        return done

    def write(self, rows: Sequence[dict[str, Any]]) -> Path | None:
        """One part with ``rows`` (nothing for no rows); returns its path."""
        if not rows:
            return None
        table = pa.Table.from_pylist(list(rows), schema=self.schema)
        self.out.mkdir(parents=True, exist_ok=True)
        final = self.out / f"part-{self.next:05d}.parquet"
        tmp = final.with_name(final.name + ".tmp")
        with open(tmp, "wb") as fh:
            pq.write_table(table, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)
        _fsync_dir(self.out)
        self.next += 1
        self.written.append(final)
        return final


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _read_schema(p: Path) -> pa.Schema:
    try:
        return pq.read_schema(p)
    except (OSError, pa.ArrowException) as exc:
        raise InputError(str(p), "", f"not a readable Parquet part: {exc}") from None


def _diff(a: pa.Schema, b: pa.Schema) -> str:
    ours, theirs = set(b.names), set(a.names)
    extra, missing = sorted(theirs - ours), sorted(ours - theirs)
    bits = [f"not in this spec: {', '.join(extra)}"] if extra else []
    bits += [f"missing: {', '.join(missing)}"] if missing else []
    return "; ".join(bits) or "same names, other types or order"


def read_results(out_dir: str | Path, ids: Iterable[str] | None = None) -> pa.Table:
    """One row per id from the parts of ``out_dir`` (its ok row, else its last failed row),
    sorted by ``index``; only the ``ids`` given, if any. No parts: an InputError."""
    parts = part_files(out_dir)
    if not parts:
        raise InputError(str(out_dir), "", "no results (no part-*.parquet files)")
    tables = [pq.read_table(p) for p in parts]
    schema = tables[0].schema
    for p, t in zip(parts, tables, strict=True):
        if not t.schema.equals(schema, check_metadata=False):
            raise InputError(str(p), "", f"other columns than {parts[0].name}: {_diff(t.schema, schema)}")
    table = pa.concat_tables([t.cast(schema) for t in tables])
    keys = table.column("id").to_pylist()
    ok = table.column("ok").to_pylist()
    best: dict[str, int] = {}
    for i, (k, o) in enumerate(zip(keys, ok, strict=True)):
        if k not in best or o or not ok[best[k]]:
            best[k] = i
    if ids is not None:
        wanted = set(ids)
        best = {k: i for k, i in best.items() if k in wanted}
    index = table.column("index").to_numpy()
    rows = sorted(best.values(), key=lambda i: (index[i], i))
    return table.take(pa.array(rows, type=pa.int64()))


def to_numpy(table: pa.Table) -> dict[str, np.ndarray]:
    """Columns as numpy arrays (vector parameters as (rows, size) arrays)."""
    out: dict[str, np.ndarray] = {}
    for name, col in zip(table.column_names, table.columns, strict=True):
        arr = col.combine_chunks()
        if pa.types.is_fixed_size_list(arr.type):
            out[name] = arr.flatten().to_numpy(zero_copy_only=False).reshape(len(arr), arr.type.list_size)
        else:
            out[name] = arr.to_numpy(zero_copy_only=False)
    return out


def write_manifest(out_dir: str | Path, spec: SweepSpec, schema: pa.Schema) -> None:
    """``sweep.json``: the sweep's name, spec file, counts and columns (written atomically)."""
    out = Path(out_dir)
    doc = {"name": spec.name, "spec": spec.file, "scenario": spec.base.scenario_file,
           "terrain": spec.base.terrain_file, "missions_per_grid_point": spec.missions,
           "grid_points": len(spec.grid_points), "seed": spec.seed,
           "columns": {f.name: str(f.type) for f in schema}}
    tmp = out / "sweep.json.tmp"
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, out / "sweep.json")


__all__ = ["PartWriter", "part_files", "read_results", "schema_for", "to_numpy", "write_manifest"]
