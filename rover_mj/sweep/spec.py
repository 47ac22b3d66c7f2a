"""Sweep specifications: a TOML file that turns one scenario into many missions.

``load_sweep(path)`` reads and checks the file (strict, like the scenario loader: an
unknown key is an :class:`~rover_mj.errors.InputError` naming the file, the key and a
suggestion); ``expand(spec)`` gives the deterministic list of :class:`Mission` s, each
one's scenario and terrain already validated, before anything runs. The format is in
``docs/sweeps.md``.

Field paths (the keys of ``[grid]`` and ``[random]``):

* scenario fields, dotted: ``duration_s``, ``coordination.speed_adaptation``,
  ``comms.followers_to_leader.delay_s``, ``rovers[1].k_s2``, ``rovers[*].mass_kg``,
  ``phases[2].speed_m_s``, ``phases[4].formation.spacing_m``;
* terrain zones by kind, ``terrain.kind.<kind>.mu`` / ``.beta_s_per_m`` (``*`` = every
  non-obstacle kind of the map), or by name, ``terrain.zone.<name>.mu``.

A wildcard (``rovers[*]``, ``terrain.kind.*``) stands for each concrete path: in
``[grid]`` they form one axis (all get the same value), in ``[random]`` each is drawn
independently and is its own column.

Random draws: field ``path`` of draw ``i`` comes from a numpy Generator seeded with
``(sweep seed, i, sha256(path))``, so it depends neither on how many missions run, nor in
which order, nor on the other fields of the spec. Draw ``i`` is shared by every grid
point (common random numbers: the grid's variants are compared on the same draws), and
so is its scenario ``seed`` (the channels' message loss).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import re
import types
import typing
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Union, get_args, get_origin, get_type_hints

import numpy as np

from ..config import from_dict, read_toml
from ..errors import InputError
from ..scenario import Scenario, merge_overrides, read_scenario_tables, scenario_from_dict

if TYPE_CHECKING:
    from ..terrain import TerrainMap

#: the distributions of ``[random]`` entries
DISTRIBUTIONS: tuple[str, ...] = ("perturb_pct", "jitter_m", "uniform", "normal", "choice")
_DIST_KEYS: tuple[str, ...] = DISTRIBUTIONS + ("min", "max")
#: summarize() scalars every mission reports
SUMMARY_METRICS: tuple[str, ...] = ("max_formation_error", "max_formation_error_after_rendezvous",
                                    "max_formation_error_outside_step_switches",
                                    "final_formation_error")
#: distribution metrics every mission reports (see runner.mission_metrics)
DISTRIBUTION_METRICS: tuple[str, ...] = ("peak_error_saturated", "peak_error_unsaturated",
                                         "saturation_time_s", "mission_time_s", "clearance_m",
                                         "estimate_growth_per_s", "estimate_min", "estimate_max")
#: event counts every mission reports (see runner.mission_metrics)
COUNT_METRICS: tuple[str, ...] = ("collisions",)
#: the most missions one sweep may have (missions x grid points): each is expanded, validated
#: and kept as a row in memory
MAX_MISSIONS = 1_000_000
#: scenario fields a sweep may not set
_FORBIDDEN = {
    "seed": "set by the sweep from each mission's seed (the spec's top-level `seed`)",
    "source": "set by the loader",
    "terrain_map": "one sweep has one terrain map; vary its zones with terrain.kind.* / terrain.zone.*",
}
_TERRAIN_FIELDS: tuple[str, ...] = ("mu", "beta_s_per_m")
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+|\*)\])?$")


# --------------------------------------------------------------------------------------------
# Data classes
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Target:
    """One concrete field a parameter sets.

    Attributes:
        path: the concrete path (``rovers[1].k_s2``, ``terrain.kind.saturating.mu``).
        where: ``"scenario"``, ``"kind"`` (every zone of a kind) or ``"zone"`` (one zone).
        tokens: scenario: the path as field names and list indices; kind/zone:
            ``(kind or zone name, "mu" | "beta_s_per_m")``.
        kind: value type: ``"float"``, ``"int"``, ``"bool"``, ``"str"`` or ``"vector"``.
        size: number of entries of a vector (0 otherwise).
        base: the value in the base scenario/terrain (defaults included).
    """

    path: str
    where: Literal["scenario", "kind", "zone"]
    tokens: tuple
    kind: Literal["float", "int", "bool", "str", "vector"]
    size: int
    base: Any


@dataclass(frozen=True)
class Distribution:
    """A ``[random]`` distribution.

    Attributes:
        kind: one of :data:`DISTRIBUTIONS`.
        args: perturb_pct: ``(pct,)``; jitter_m: ``(half_width,)``; uniform: ``(low, high)``;
            normal: ``(mean, std)``; choice: the options.
        min: optional lower clip of a numeric draw (None = none).
        max: optional upper clip (None = none).
    """

    kind: str
    args: tuple
    min: float | None = None
    max: float | None = None


@dataclass(frozen=True)
class GridAxis:
    """One ``[grid]`` entry: the listed values, each set on every target at once."""

    path: str  # as written in the spec
    targets: tuple[Target, ...]
    values: tuple  # normalised values (floats for float fields, lists for vectors)


@dataclass(frozen=True)
class RandomField:
    """One concrete ``[random]`` column (a wildcard entry gives one per target)."""

    path: str  # the concrete path (the column name)
    entry: str  # the spec key it came from
    target: Target
    dist: Distribution


@dataclass(frozen=True)
class Base:
    """What every mission of a sweep shares (shipped to the workers with each batch).

    Attributes:
        scenario_file: the base scenario file (for messages).
        scenario_data: its parsed TOML with ``terrain_map = ""`` (the terrain travels below).
        terrain_file: the terrain map file, or None (uniform terrain from the scenario).
        terrain_data: the base map as ``TerrainMap.to_dict()``, or None.
        digest: sha256 (hex) of the canonical JSON of the scenario's tables (``extends``
            resolved) and of the terrain map's ``to_dict()``.
        targets: concrete path -> :class:`Target` of every parameter.
        columns: parameter column -> the concrete path its value is read from (a grid
            axis over a wildcard is one column, named as in the spec).
        metrics: the metric columns of a row, in order.
    """

    scenario_file: str
    scenario_data: dict
    terrain_file: str | None
    terrain_data: dict | None
    digest: str
    targets: dict[str, Target]
    columns: dict[str, str]
    metrics: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class Mission:
    """One run of a sweep (plain, picklable data).

    Attributes:
        id: 16 hex digits, sha256 of the canonical JSON of (base contents digest,
            params, seed): the same mission always has the same id.
        index: position in the sweep's mission list (draw-major: ``draw * grid_points + g``).
        draw: random draw index ``i`` (0 .. missions - 1).
        grid_point: index of the grid point (0 .. grid_points - 1).
        seed: the scenario's seed for this mission (channel loss), derived from (seed, draw).
        params: concrete field path -> value (JSON types; vectors as lists).
        base: the shared base scenario, terrain and metric list.
    """

    id: str
    index: int
    draw: int
    grid_point: int
    seed: int
    params: dict[str, Any]
    base: Base


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep specification (``load_sweep``).

    Attributes:
        name: the sweep's name.
        file: the spec file.
        missions: random draws per grid point (>= 1).
        seed: the sweep seed (>= 0).
        grid: the grid axes, in file order (the last varies fastest).
        random: the random columns, in file order.
        base: shared base data (scenario, terrain, metric list).
        base_scenario: the validated base Scenario.
        description: free text.
    """

    name: str
    file: str
    missions: int
    seed: int
    grid: tuple[GridAxis, ...]
    random: tuple[RandomField, ...]
    base: Base
    base_scenario: Scenario = field(repr=False)
    description: str = ""

    @property
    def metrics(self) -> tuple[str, ...]:
        """The metric columns, in order."""
        return self.base.metrics

    @property
    def grid_points(self) -> list[dict[str, Any]]:
        """Every grid point as {axis path: value}, in order (one empty point without a grid)."""
        return [dict(zip([a.path for a in self.grid], combo, strict=True))
                for combo in itertools.product(*(a.values for a in self.grid))]

    @property
    def columns(self) -> dict[str, Target]:
        """Parameter column -> its target (grid axes by their spec path, then random columns)."""
        out = {a.path: a.targets[0] for a in self.grid}
        out.update({r.path: r.target for r in self.random})
        return out

    def total_missions(self) -> int:
        """Number of missions of the whole sweep (missions x grid points)."""
        return self.missions * len(self.grid_points)


@dataclass(frozen=True)
class _SpecFile:
    scenario: str  # base scenario file, relative to the spec file
    name: str = ""  # the sweep's name (default: the spec file's stem)
    description: str = ""
    missions: int = 1  # random draws per grid point
    seed: int = 0  # sweep seed
    metrics: tuple[str, ...] | None = None  # metric columns (default: all)
    grid: Any = None
    random: Any = None


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


def spec_with_duration(spec_path: str | Path, out_dir: str | Path, duration_s: float) -> Path:
    """A copy of the sweep spec ``spec_path`` with every mission cut to ``duration_s`` (a
    ``duration_s`` grid axis of one value), written into ``out_dir``: a quick look at a
    long study, e.g. in the tests. Its scenario path is made absolute."""
    import tomllib

    spec_path = Path(spec_path)
    data = tomllib.loads(spec_path.read_text())
    data["scenario"] = str((spec_path.parent / data["scenario"]).resolve())
    data.setdefault("grid", {})["duration_s"] = [float(duration_s)]

    def toml(v: Any) -> str:
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {toml(x)}" for k, x in v.items()) + " }"
        return json.dumps(v)

    lines = [f"{k} = {json.dumps(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for table in ("grid", "random"):
        lines.append(f"[{table}]")
        lines += [f"{json.dumps(k)} = {toml(v)}" for k, v in data.get(table, {}).items()]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "spec-quick.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and check a sweep spec file (paths, distributions, base scenario, metrics).

    Raises:
        InputError: naming the spec file (or the scenario / terrain file it points to),
            the key and what is wrong.
    """
    file = str(path)
    raw = read_toml(path)
    sf = from_dict(_SpecFile, raw, file)
    if sf.missions < 1:
        raise InputError(file, "missions", f"must be >= 1, got {sf.missions}")
    if sf.seed < 0:
        raise InputError(file, "seed", f"must be >= 0, got {sf.seed}")
    scen_path = Path(sf.scenario)
    if not scen_path.is_absolute():
        scen_path = Path(path).parent / scen_path
    if not scen_path.is_file():
        raise InputError(file, "scenario", f"scenario file not found: {scen_path}")
    base_sc, base = _base(scen_path)
    metrics = _metrics(sf.metrics, base_sc, file)
    base = dataclasses.replace(base, metrics=metrics)
    grid = tuple(_grid_axis(p, v, base_sc, base, file) for p, v in _flatten(sf.grid, file, "grid", False))
    random: list[RandomField] = []
    for p, v in _flatten(sf.random, file, "random", True):
        random.extend(_random_fields(p, v, base_sc, base, file))
    seen: dict[str, str] = {}
    for entry, entry_targets in [(f"grid.{a.path}", a.targets) for a in grid] + \
                                [(f"random.{r.entry}", (r.target,)) for r in random]:
        for t in entry_targets:
            if t.path in seen:  # (also the same entry twice: a quoted and a table key)
                why = ("is set twice (as a quoted key and in a table?)" if seen[t.path] == entry
                       else f"is already set by {seen[t.path]}")
                raise InputError(file, entry, f"{t.path} {why}")
            seen[t.path] = entry
    targets = {t.path: t for a in grid for t in a.targets} | {r.path: r.target for r in random}
    columns = {a.path: a.targets[0].path for a in grid} | {r.path: r.path for r in random}
    base = dataclasses.replace(base, targets=targets, columns=columns)
    spec = SweepSpec(name=sf.name or Path(path).stem, file=file, missions=sf.missions, seed=sf.seed,
                     grid=grid, random=tuple(random), base=base, base_scenario=base_sc,
                     description=sf.description)
    if spec.total_missions() > MAX_MISSIONS:
        raise InputError(file, "missions", f"{sf.missions} draws x {len(spec.grid_points)} grid "
                         f"points = {spec.total_missions()} missions, more than the "
                         f"{MAX_MISSIONS} one sweep holds (its rows and ids are kept in memory): "
                         "split it into sweeps")
    return spec


def _base(scen_path: Path) -> tuple[Scenario, Base]:
    from ..scenario import load_scenario
    from ..terrain import load_terrain_map

    sc = load_scenario(scen_path)  # the base must be valid on its own
    data = read_scenario_tables(scen_path)  # ``extends`` resolved
    tpath = sc.terrain_path()
    tdata = None if tpath is None else load_terrain_map(tpath).to_dict()
    # the contents, not the bytes: comments and layout do not change the missions' ids
    digest = hashlib.sha256(canonical_json({"scenario": dict(data, terrain_map=""),
                                            "terrain": tdata}).encode()).hexdigest()
    data = dict(data, terrain_map="")
    return sc, Base(scenario_file=str(scen_path), scenario_data=data,
                    terrain_file=None if tpath is None else str(tpath), terrain_data=tdata,
                    digest=digest, targets={}, columns={}, metrics=())


def _flatten(table: Any, file: str, key: str, random: bool) -> list[tuple[str, Any]]:
    """Spec table -> [(field path, value)]; unquoted dotted keys (nested tables) are joined."""
    if table is None:
        return []
    if not isinstance(table, dict):
        raise InputError(file, key, f"must be a table ([{key}]), got {type(table).__name__}")
    out: list[tuple[str, Any]] = []

    def walk(prefix: str, t: dict) -> None:
        for k, v in t.items():
            p = f"{prefix}.{k}" if prefix else str(k)
            # a nesting level holds only tables; a distribution holds values (or its keys)
            is_dist = random and isinstance(v, dict) and (
                any(d in v for d in _DIST_KEYS) or any(not isinstance(x, dict) for x in v.values()))
            if isinstance(v, dict) and v and not is_dist:
                walk(p, v)
            else:
                out.append((p, v))

    walk("", table)
    return out


# --------------------------------------------------------------------------------------------
# Field paths
# --------------------------------------------------------------------------------------------


def _suggest(name: str, options: typing.Iterable[str]) -> str:
    options = list(options)
    close = difflib.get_close_matches(name, options, n=1, cutoff=0.6)
    if not close:
        close = [o for o in options if o.startswith(name) or name.startswith(o)][:1]
    return f" (did you mean {close[0]!r}?)" if close else ""


def resolve(path: str, sc: Scenario, base: Base, file: str, key: str) -> tuple[Target, ...]:
    """The concrete targets of a field path (wildcards expanded), or an InputError at ``key``."""
    if path.startswith("terrain.") or path == "terrain":
        return _resolve_terrain(path, base, file, key)
    return _resolve_scenario(path, sc, file, key)


def _leaf_kind(tp: Any) -> tuple[str, Any] | None:
    """(kind, extra) of a leaf type, None for a table/list type."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        members = [a for a in get_args(tp) if a is not type(None)]
        return _leaf_kind(members[0]) if len(members) == 1 else ("float", None)
    if origin is Literal:
        return "str", get_args(tp)
    if origin is tuple:
        args = get_args(tp)
        if all(a is float for a in args if a is not Ellipsis):
            return "vector", None
        return None
    if dataclasses.is_dataclass(tp):
        return None
    return {float: ("float", None), int: ("int", None), bool: ("bool", None),
            str: ("str", None)}.get(tp)


def _dataclass_of(tp: Any) -> Any:
    """The dataclass inside ``X``, ``X | None`` or ``tuple[X, ...]``, else None."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        members = [a for a in get_args(tp) if a is not type(None)]
        return _dataclass_of(members[0]) if len(members) == 1 else None
    if origin is tuple:
        args = get_args(tp)
        return args[0] if len(args) == 2 and args[1] is Ellipsis and dataclasses.is_dataclass(args[0]) \
            else None
    return tp if dataclasses.is_dataclass(tp) else None


def _resolve_scenario(path: str, sc: Scenario, file: str, key: str) -> tuple[Target, ...]:
    segments = path.split(".")
    # partial paths: list of (tokens, object, type)
    states: list[tuple[tuple, Any]] = [((), sc)]
    cls: Any = Scenario
    done = ""
    for depth, seg in enumerate(segments):
        m = _SEGMENT.match(seg)
        if not m:
            raise InputError(file, key, f"bad field path segment {seg!r} (a name, or name[N] / name[*])")
        name, index = m.group(1), m.group(2)
        hints = get_type_hints(cls)
        fields = [f.name for f in dataclasses.fields(cls) if f.init and f.name != "source"]
        where = f"{done}." if done else ""
        if name not in fields:
            raise InputError(file, key, f"unknown field {name!r}{' of ' + done if done else ''}"
                             f"{_suggest(name, fields)}; fields: {', '.join(fields)}"
                             + ("; terrain zones: terrain.kind.<kind>.mu, terrain.zone.<name>.mu"
                                if not done else ""))
        if depth == 0 and name in _FORBIDDEN:
            raise InputError(file, key, f"{name!r} cannot be swept: {_FORBIDDEN[name]}")
        tp = hints[name]
        inner = _dataclass_of(tp)
        last = depth == len(segments) - 1
        is_list = get_origin(tp) is tuple and inner is not None
        if is_list:
            if index is None:
                raise InputError(file, key, f"{where}{name} is a list: give an index, {name}[N] or {name}[*]")
            new = []
            for tokens, obj in states:
                items = getattr(obj, name)
                if index == "*":
                    idx: range | list[int] = range(len(items))
                else:
                    i = int(index)
                    if i >= len(items):
                        raise InputError(file, key, f"no {name}[{i}]: the base scenario has "
                                         f"{len(items)} {name}")
                    idx = [i]
                new += [(tokens + (name, i), items[i]) for i in idx]
            states = new
        else:
            if index is not None:
                raise InputError(file, key, f"{where}{name} is not a list; remove [{index}]")
            new = []
            for tokens, obj in states:
                value = getattr(obj, name)
                if inner is not None and value is None:
                    raise InputError(file, key, f"{'.'.join(map(str, tokens))}.{name} is not set in the "
                                     "base scenario, so it has no fields to vary")
                new.append((tokens + (name,), value))
            states = new
        if inner is not None:
            if last:
                sub = [f.name for f in dataclasses.fields(inner) if f.init]
                raise InputError(file, key, f"{path} is a table; give one of its fields: "
                                 f"{', '.join(f'{path}.{s}' for s in sub)}")
            cls = inner
        else:
            leaf = _leaf_kind(tp)
            if leaf is None:
                raise InputError(file, key, f"{path}: this field cannot be swept")
            if not last:
                raise InputError(file, key, f"{done + '.' if done else ''}{name} is a value, not a table")
            kind, options = leaf
            return tuple(Target(path=_path_str(tokens), where="scenario", tokens=tokens,
                                kind=typing.cast('Literal["float", "int", "bool", "str", "vector"]', kind),
                                size=len(obj) if kind == "vector" else 0,
                                base=list(obj) if kind == "vector" else obj)
                         for tokens, obj in states)
        done = f"{done}.{seg}" if done else seg
    raise AssertionError("unreachable")


def _path_str(tokens: tuple) -> str:
    out = ""
    for t in tokens:
        out += f"[{t}]" if isinstance(t, int) else (f".{t}" if out else t)
    return out


def _resolve_terrain(path: str, base: Base, file: str, key: str) -> tuple[Target, ...]:
    from ..terrain import KINDS

    parts = path.split(".", 2)
    if len(parts) < 3 or parts[1] not in ("kind", "zone"):
        raise InputError(file, key, "terrain fields: terrain.kind.<kind>.mu|beta_s_per_m or "
                         "terrain.zone.<name>.mu|beta_s_per_m")
    by = parts[1]
    if "." not in parts[2]:
        raise InputError(file, key, f"give the zone field: {path}.mu or {path}.beta_s_per_m")
    sel, fld = parts[2].rsplit(".", 1)
    if fld not in _TERRAIN_FIELDS:
        raise InputError(file, key, f"unknown zone field {fld!r}{_suggest(fld, _TERRAIN_FIELDS)}; "
                         f"fields: {', '.join(_TERRAIN_FIELDS)}")
    if base.terrain_data is None:
        raise InputError(file, key, f"the base scenario {base.scenario_file} has no terrain map; "
                         "vary uniform_mu / uniform_beta_s_per_m instead")
    zones = [base.terrain_data["default"]] + list(base.terrain_data.get("zones", []))
    tfile = base.terrain_file
    if by == "kind":
        present = list(dict.fromkeys(z["kind"] for z in zones if z["kind"] != "obstacle"))
        if sel == "*":
            kinds = present
        elif sel == "obstacle":
            raise InputError(file, key, "obstacles are collision bodies: their friction is not used")
        elif sel not in KINDS:
            raise InputError(file, key, f"unknown zone kind {sel!r}{_suggest(sel, KINDS)}; "
                             f"kinds: {', '.join(k for k in KINDS if k != 'obstacle')}")
        elif sel not in present:
            raise InputError(file, key, f"the terrain map {tfile} has no zone of kind {sel!r}; "
                             f"its kinds: {', '.join(present)}")
        else:
            kinds = [sel]
        out = []
        for k in kinds:
            values = sorted({float(z[fld]) for z in zones if z["kind"] == k})
            # one value per kind: relative draws need a single base value (checked in _random_fields)
            out.append(Target(path=f"terrain.kind.{k}.{fld}", where="kind", tokens=(k, fld),
                              kind="float", size=0, base=values[0] if len(values) == 1 else values))
        return tuple(out)
    names = [z["name"] for z in zones]
    if sel not in names:
        raise InputError(file, key, f"the terrain map {tfile} has no zone named {sel!r}"
                         f"{_suggest(sel, names)}; zones: {', '.join(names)}")
    zone = zones[names.index(sel)]
    if zone["kind"] == "obstacle":
        raise InputError(file, key, f"zone {sel!r} is an obstacle: its friction is not used")
    return (Target(path=f"terrain.zone.{sel}.{fld}", where="zone", tokens=(sel, fld), kind="float",
                   size=0, base=float(zone[fld])),)


# --------------------------------------------------------------------------------------------
# Values and distributions
# --------------------------------------------------------------------------------------------


def _number(value: Any, file: str, key: str, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(file, key, f"{what} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise InputError(file, key, f"{what} must be finite, got {x}")
    return x


def _typed(value: Any, t: Target, file: str, key: str) -> Any:
    """A value for target ``t``, normalised (ints -> floats for float fields), or an InputError."""
    what = f"a value for {t.path}"
    if t.kind == "float":
        return _number(value, file, key, what)
    if t.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(file, key, f"{what} must be an integer, got {value!r}")
        return int(value)
    if t.kind == "bool":
        if not isinstance(value, bool):
            raise InputError(file, key, f"{what} must be true or false, got {value!r}")
        return value
    if t.kind == "str":
        if not isinstance(value, str):
            raise InputError(file, key, f"{what} must be a string, got {value!r}")
        return value
    if not isinstance(value, (list, tuple)) or len(value) != t.size:
        raise InputError(file, key, f"{what} must be a list of {t.size} numbers, got {value!r}")
    return [_number(v, file, key, what) for v in value]


def _grid_axis(path: str, values: Any, sc: Scenario, base: Base, file: str) -> GridAxis:
    key = f"grid.{path}"
    targets = resolve(path, sc, base, file, key)
    if not isinstance(values, list) or not values:
        raise InputError(file, key, f"a grid entry is a non-empty list of values, got {values!r}")
    norm = tuple(_typed(v, targets[0], file, key) for v in values)
    if len(set(json.dumps(v) for v in norm)) != len(norm):
        raise InputError(file, key, f"repeated value in {values!r}")
    return GridAxis(path=path, targets=targets, values=norm)


def _random_fields(entry: str, table: Any, sc: Scenario, base: Base, file: str) -> list[RandomField]:
    key = f"random.{entry}"
    targets = resolve(entry, sc, base, file, key)
    if not isinstance(table, dict):
        raise InputError(file, key, "a random entry is a table: { perturb_pct = P }, { jitter_m = J }, "
                         "{ uniform = [LOW, HIGH] }, { normal = [MEAN, STD] } or { choice = [...] }")
    dist = _distribution(table, targets[0], file, key)
    out = []
    for t in targets:
        if dist.kind in ("perturb_pct", "jitter_m") and isinstance(t.base, list) and t.kind != "vector":
            raise InputError(file, key, f"the zones of kind {t.tokens[0]!r} have different "
                             f"{t.tokens[1]} ({', '.join(map(str, t.base))}): a relative draw needs one "
                             "base value; address them by name (terrain.zone.<name>.<field>)")
        if dist.kind in ("perturb_pct", "jitter_m") and t.base is None:
            raise InputError(file, key, f"{t.path} is not set in the base scenario: use uniform, "
                             "normal or choice")
        out.append(RandomField(path=t.path, entry=entry, target=t, dist=dist))
    return out


def _distribution(table: dict, t: Target, file: str, key: str) -> Distribution:
    for k in table:
        if k not in _DIST_KEYS:
            raise InputError(file, f"{key}.{k}", f"unknown key{_suggest(k, _DIST_KEYS)}; "
                             f"valid keys: {', '.join(_DIST_KEYS)}")
    kinds = [k for k in DISTRIBUTIONS if k in table]
    if len(kinds) != 1:
        raise InputError(file, key, f"give exactly one distribution ({', '.join(DISTRIBUTIONS)}), "
                         f"got {', '.join(kinds) or 'none'}")
    kind = kinds[0]
    v = table[kind]
    numeric = t.kind in ("float", "vector")
    if kind != "choice" and not numeric:
        raise InputError(file, f"{key}.{kind}", f"{t.path} is a {t.kind} field: use choice = [...]")
    if kind in ("uniform", "normal") and t.kind != "float":
        raise InputError(file, f"{key}.{kind}", f"{t.path} is a list of {t.size} numbers: use "
                         "jitter_m, perturb_pct or choice")
    lo = _number(table["min"], file, f"{key}.min", "min") if "min" in table else None
    hi = _number(table["max"], file, f"{key}.max", "max") if "max" in table else None
    if (lo is not None or hi is not None) and kind == "choice":
        raise InputError(file, key, "min / max clip numeric draws; a choice takes neither")
    if lo is not None and hi is not None and lo > hi:
        raise InputError(file, key, f"min ({lo}) > max ({hi})")
    k = f"{key}.{kind}"
    if kind == "perturb_pct":
        p = _number(v, file, k, "perturb_pct")
        if not 0.0 <= p <= 100.0:
            raise InputError(file, k, f"must be a percentage in [0, 100], got {p}")
        args: tuple = (p,)
    elif kind == "jitter_m":
        j = _number(v, file, k, "jitter_m")
        if j < 0:
            raise InputError(file, k, f"must be >= 0 (a half-width in metres), got {j}")
        args = (j,)
    elif kind in ("uniform", "normal"):
        names = ("LOW, HIGH") if kind == "uniform" else ("MEAN, STD")
        if not isinstance(v, list) or len(v) != 2:
            raise InputError(file, k, f"must be a pair [{names}], got {v!r}")
        a, b = (_number(x, file, k, kind) for x in v)
        if kind == "uniform" and a > b:
            raise InputError(file, k, f"low ({a}) > high ({b})")
        if kind == "normal" and b < 0:
            raise InputError(file, k, f"the standard deviation must be >= 0, got {b}")
        args = (a, b)
    else:
        if not isinstance(v, list) or not v:
            raise InputError(file, k, f"must be a non-empty list of values, got {v!r}")
        args = tuple(_typed(x, t, file, k) for x in v)
    return Distribution(kind=kind, args=args, min=lo, max=hi)


def _path_words(path: str) -> list[int]:
    d = hashlib.sha256(path.encode()).digest()
    return [int.from_bytes(d[i:i + 4], "little") for i in range(0, 16, 4)]


def draw(rf: RandomField, seed: int, index: int) -> Any:
    """The value of random column ``rf`` in draw ``index`` of a sweep seeded ``seed``."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, *_path_words(rf.path)]))
    d, t = rf.dist, rf.target
    if d.kind == "choice":
        return copy.deepcopy(d.args[int(rng.integers(len(d.args)))])
    shape = (t.size,) if t.kind == "vector" else ()
    base = np.asarray(t.base, dtype=np.float64) if d.kind in ("perturb_pct", "jitter_m") else None
    x: Any  # an array or a numpy scalar
    if d.kind == "perturb_pct":
        x = typing.cast(np.ndarray, base) * (1.0 + rng.uniform(-d.args[0] / 100.0, d.args[0] / 100.0, shape))
    elif d.kind == "jitter_m":
        x = typing.cast(np.ndarray, base) + rng.uniform(-d.args[0], d.args[0], shape)
    elif d.kind == "uniform":
        x = rng.uniform(d.args[0], d.args[1]) if d.args[0] < d.args[1] else np.float64(d.args[0])
    else:
        x = rng.normal(d.args[0], d.args[1])
    if d.min is not None or d.max is not None:
        x = np.clip(x, -np.inf if d.min is None else d.min, np.inf if d.max is None else d.max)
    return [float(v) for v in np.atleast_1d(x)] if t.kind == "vector" else float(x)


def mission_seed(seed: int, index: int) -> int:
    """The scenario seed of draw ``index`` (0 <= value < 2**32)."""
    return int(np.random.SeedSequence([seed, index, 0x5EED]).generate_state(1, np.uint32)[0])


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def paper_metric_keys() -> tuple[str, ...]:
    """The keys of ``metrics.paper_metrics`` rows (read off a tiny empty run)."""
    import warnings

    from ..metrics import paper_metrics
    from ..record import Result

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows = paper_metrics(Result.empty(("leader", "follower1", "follower2"), 2))
    return tuple(r.key for r in rows)


def available_metrics(sc: Scenario) -> tuple[str, ...]:
    """Every metric a mission of scenario ``sc`` reports."""
    from ..metrics import is_paper_timeline

    paper = paper_metric_keys() if is_paper_timeline(sc) else ()
    return DISTRIBUTION_METRICS + SUMMARY_METRICS + COUNT_METRICS + paper


def _metrics(names: tuple[str, ...] | None, sc: Scenario, file: str) -> tuple[str, ...]:
    avail = available_metrics(sc)
    if names is None:
        return avail
    if not names:
        raise InputError(file, "metrics", "give at least one metric, or leave the key out for all")
    for i, n in enumerate(names):
        if n not in avail:
            extra = (" (a paper-table metric: only for the paper mission's timeline)"
                     if n in paper_metric_keys() else "")
            raise InputError(file, f"metrics[{i}]", f"unknown metric {n!r}{_suggest(n, avail)}{extra}; "
                             f"metrics: {', '.join(avail)}")
    if len(set(names)) != len(names):
        raise InputError(file, "metrics", "a metric is listed twice")
    return tuple(names)


# --------------------------------------------------------------------------------------------
# Expansion
# --------------------------------------------------------------------------------------------


def canonical_json(obj: Any) -> str:
    """Sorted keys, no spaces, no NaN: the same value always gives the same text."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False, default=str)


def mission_id(digest: str, params: dict[str, Any], seed: int) -> str:
    """16 hex digits of sha256 over (base contents digest, params, seed)."""
    text = canonical_json({"base": digest, "params": params, "seed": seed})
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def expand(spec: SweepSpec, limit: int | None = None, validate: bool = True,
           progress: Any = None, progress_every_s: float = 2.0) -> list[Mission]:
    """The sweep's missions, in order (draw-major); the first ``limit`` only if given.

    With ``validate`` (the default) every mission's scenario and terrain are built and
    checked now; the first failure is an InputError naming the spec file and the field.
    ``progress(done, total)``, if given, is called every ``progress_every_s`` of wall time
    and once at the end (a long validation says how far it is).
    """
    import time

    points = spec.grid_points
    total = spec.total_missions() if limit is None else min(limit, spec.total_missions())
    out: list[Mission] = []
    last = time.monotonic()
    for index in range(total):
        if progress is not None and time.monotonic() - last >= progress_every_s:
            progress(index, total)
            last = time.monotonic()
        i, g = divmod(index, len(points))
        params: dict[str, Any] = {}
        for axis in spec.grid:
            value = points[g][axis.path]
            for t in axis.targets:
                params[t.path] = copy.deepcopy(value)
        for rf in spec.random:
            params[rf.path] = draw(rf, spec.seed, i)
        seed = mission_seed(spec.seed, i)
        m = Mission(id=mission_id(spec.base.digest, params, seed), index=index, draw=i, grid_point=g,
                    seed=seed, params=params, base=spec.base)
        if validate:
            try:
                build(m)
            except InputError as exc:
                raise InputError(spec.file, _blame(spec, exc), f"mission {index} (draw {i}, grid point "
                                 f"{g}) is invalid: {exc}") from None
        out.append(m)
    if progress is not None:
        progress(total, total)
    return out


def _blame(spec: SweepSpec, exc: InputError) -> str:
    """The spec key whose value made a mission's scenario or terrain invalid."""
    entries = [(f"grid.{a.path}", t) for a in spec.grid for t in a.targets] + \
              [(f"random.{r.entry}", r.target) for r in spec.random]
    terrain = exc.file == spec.base.terrain_file or exc.file == "<sweep terrain>"
    for entry, t in entries:
        if terrain and t.where != "scenario":
            return entry
        if not terrain and t.where == "scenario" and exc.key and (
                exc.key == t.path or exc.key.startswith(t.path + ".") or exc.key.startswith(t.path + "[")):
            return entry
    for entry, t in entries:  # a cross-field check (gains, formation): the first scenario field
        if (t.where == "scenario") != terrain:
            return entry
    return entries[0][0] if entries else "scenario"


def scenario_data(m: Mission) -> dict:
    """The mission's scenario mapping: the base file's tables with the params merged in."""
    data = m.base.scenario_data
    overrides: dict[str, Any] = {}
    phases = None
    for path, value in m.params.items():
        t = m.base.targets[path]
        if t.where != "scenario":
            continue
        tokens = t.tokens
        if tokens[0] == "phases":
            if phases is None:
                phases = copy.deepcopy(data.get("phases", []))
            node = phases[tokens[1]]
            rest = tokens[2:]
        elif tokens[0] == "rovers":
            node = overrides.setdefault(f"rovers[{tokens[1]}]", {})
            rest = tokens[2:]
        else:
            node, rest = overrides, tokens
        for name in rest[:-1]:
            node = node.setdefault(name, {})
        node[rest[-1]] = copy.deepcopy(value)
    if phases is not None:
        overrides["phases"] = phases
    overrides["seed"] = m.seed
    return merge_overrides(data, overrides, m.base.scenario_file)


def terrain_data(m: Mission) -> dict | None:
    """The mission's terrain map as a file-format dict (None: the scenario's uniform terrain)."""
    if m.base.terrain_data is None:
        return None
    td = None
    for path, value in m.params.items():
        t = m.base.targets[path]
        if t.where == "scenario":
            continue
        if td is None:
            td = copy.deepcopy(m.base.terrain_data)
        sel, fld = t.tokens
        for z in [td["default"]] + td.get("zones", []):
            if (z["kind"] if t.where == "kind" else z["name"]) == sel:
                z[fld] = value
    return td if td is not None else m.base.terrain_data


def build(m: Mission) -> tuple[Scenario, TerrainMap | None]:
    """The mission's validated (Scenario, TerrainMap | None); an InputError if it is invalid."""
    from ..terrain import terrain_from_dict

    sc = scenario_from_dict(scenario_data(m), m.base.scenario_file)
    td = terrain_data(m)
    terrain = None if td is None else terrain_from_dict(td, m.base.terrain_file or "<sweep terrain>")
    return sc, terrain


__all__ = [
    "Base", "Distribution", "GridAxis", "Mission", "RandomField", "SweepSpec", "Target",
    "available_metrics", "build", "canonical_json", "draw", "expand", "load_sweep", "mission_id",
    "mission_seed", "resolve",
]
