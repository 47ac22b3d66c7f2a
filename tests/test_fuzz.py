"""Fuzzing the inputs (issue 18): random scenario and terrain TOML from a grammar.

The grammar is the file formats themselves: the keys come from the scenario's dataclasses
(rover_mj.scenario_types) and the terrain format's key tables (rover_mj.terrain). Each key
is given, most of the time, a value of its own type drawn wide (zero, negative, huge, NaN,
infinite, empty, control characters). Now and then a value has the wrong type, or a key is
misspelt. Each file must either load or be refused with one InputError line naming the
file. A scenario that loads must also run (a short run: 20 ms, or up to its end) without
an exception. A refusal is never a traceback, and no case hangs: each is bounded by its
own short run.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import types
import typing
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rover_mj import scenario_types as types_
from rover_mj import terrain as terrain_format
from rover_mj.errors import InputError, InputWarning
from rover_mj.rovers import REGISTRY
from rover_mj.scenario import load_scenario, scenario_from_dict
from rover_mj.sim import Simulation
from rover_mj.terrain import load_terrain_map

# -- a small TOML writer: every value inline, so any nesting is one line -----------------
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k, ensure_ascii=False)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # JSON's escapes are TOML's (\uXXXX, \n)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    return "[" + ", ".join(_value(x) for x in v) + "]"


def toml_text(doc: dict) -> str:
    """``doc`` as TOML, each top-level key on its own line."""
    return "".join(f"{_key(k)} = {_value(v)}\n" for k, v in doc.items())


# -- values ---------------------------------------------------------------------------------
FLOATS = st.one_of(
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 0.5, 2.5, 1e-300, 1e300, -1e300, 1e-9, 1e9,
                     math.nan, math.inf, -math.inf, 0.001, 0.3, 45.0]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10 ** 20), 10 ** 20))
TEXT = st.one_of(st.sampled_from(["", " ", "a", "leader", "f1", "x/y", "\x00", "\t", "é"]),
                 st.text(max_size=12))
ANY_SCALAR = st.one_of(FLOATS, TEXT, st.booleans(), st.integers(-(2 ** 70), 2 ** 70))
WRONG = st.one_of(ANY_SCALAR, st.lists(ANY_SCALAR, max_size=3),
                  st.dictionaries(TEXT, ANY_SCALAR, max_size=2))
PAIR = st.lists(FLOATS, min_size=0, max_size=3)


def _typed(tp):
    """A strategy for a value of annotation ``tp``, drawn wide."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Literal:
        return st.sampled_from(args)  # (a wrong one comes from WRONG)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return st.one_of(*[_typed(a) for a in inner])
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return st.lists(_typed(args[0]), max_size=4)
        exact = st.tuples(*[_typed(a) for a in args]).map(list)
        return st.one_of(exact, exact, exact, st.lists(_typed(args[0]), max_size=len(args) + 1))
    if dataclasses.is_dataclass(tp):
        return table(tp)
    if tp is bool:
        return st.booleans()
    if tp is int:
        return st.one_of(st.integers(-(2 ** 70), 2 ** 70), st.sampled_from([0, 1, -1, 7]))
    if tp is float:
        return FLOATS
    if tp is str:
        return TEXT
    return WRONG


#: each composite takes its coin flips from one Random that hypothesis seeds once: its own
#: draws lean to their edges (0 most of all), which would take every rare branch each time
RANDOM = st.randoms(use_true_random=True)


def _near(default):
    """Values near a field's default (most runs then load, and their runs are fuzzed too):
    a number scaled by 0 to 3, a flag either way; None for other defaults."""
    if isinstance(default, bool):
        return st.booleans()
    if isinstance(default, int | float) and not isinstance(default, bool):
        scaled = st.floats(0.0, 3.0).map(lambda f: type(default)(default * f))
        return st.one_of(st.just(default), scaled)
    return None


def _fields(cls) -> dict:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


@st.composite
def _table(draw, cls, keep: float, required: tuple = ()):
    """A table of ``cls``'s keys: each kept with probability ``keep`` (``required`` always),
    its value typed (mostly) or wrong; sometimes a misspelt key."""
    rnd = draw(RANDOM)
    out = {}
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    for name, tp in _fields(cls).items():
        if name in ("rovers", "phases", "faults", "source"):
            continue  # (arrays of tables, drawn below; the loader's own record of the file)
        if name in required or rnd.random() < keep:
            u = rnd.random()
            if u < 0.03:
                out[name] = draw(WRONG)
            elif u < 0.85 and _near(defaults[name]) is not None:
                out[name] = draw(_near(defaults[name]))
            else:
                out[name] = draw(_typed(tp))
    if rnd.random() < 0.015 and out:
        k = draw(st.sampled_from(sorted(out)))
        out[k[:-1] + draw(st.sampled_from("x\n\t\x00 é"))] = out.pop(k)  # a misspelt key
    return out


def table(cls, keep: float = 0.1, required: tuple = ()):
    return _table(cls, keep, required)


@st.composite
def rover_table(draw, i: int):
    rnd = draw(RANDOM)
    r = draw(table(types_.Rover, keep=0.04))
    if rnd.random() < 0.97:
        r["name"] = f"rover{i}"  # unique most of the time
    if rnd.random() < 0.3:
        r["model"] = draw(st.sampled_from([*sorted(REGISTRY), "tank"]))
    return r


@st.composite
def scenario_doc(draw):
    rnd = draw(RANDOM)
    doc = draw(table(types_.Scenario, keep=0.06))
    doc.pop("terrain_map", None)  # (the terrain is fuzzed on its own)
    doc.pop("path", None) if rnd.random() < 0.7 else None
    n = 0 if rnd.random() < 0.03 else 1 + int(4 * rnd.random())
    doc["rovers"] = [draw(rover_table(i)) for i in range(n)]
    doc["phases"] = [draw(table(types_.Phase, keep=0.2, required=("kind",)))
                     for _ in range(int(4 * rnd.random()))]
    if rnd.random() < 0.2:
        doc["faults"] = [draw(table(types_.Fault, keep=0.5, required=("t_s", "rover")))]
    if rnd.random() < 0.03:
        doc["rovers"] = draw(WRONG)
    return doc


# -- terrain ---------------------------------------------------------------------------------
def _span(lo: float, hi: float):
    return st.floats(lo, hi, allow_nan=False)


def _ring(center, radius: float, k: int) -> list:
    """A closed convex ring of ``k`` vertices around ``center`` (a valid polygon)."""
    ang = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    ring = np.round(np.c_[center[0] + radius * np.cos(ang), center[1] + radius * np.sin(ang)], 6)
    return [*ring.tolist(), ring[0].tolist()]


#: the terrain format's values, as a careful user writes them (drawn most of the time) ...
_TERRAIN_GOOD = {
    "name": st.sampled_from(["ground", "patch", "sand"]), "description": TEXT,
    "kind": st.sampled_from(["easy", "difficult", "saturating", "impassable", "obstacle"]),
    "mu": _span(0.0, 1.0), "beta_s_per_m": _span(0.0, 2.0), "height_m": _span(0.01, 2.0),
    "shape": st.sampled_from(["polygon", "rectangle", "circle"]),
    "vertices_m": st.builds(_ring, st.tuples(_span(-20, 20), _span(-20, 20)),
                            _span(0.5, 10.0), st.integers(3, 12)),
    "center_m": st.lists(_span(-20, 20), min_size=2, max_size=2),
    "size_m": st.lists(_span(0.1, 10.0), min_size=2, max_size=2), "radius_m": _span(0.1, 10.0),
    "angle_deg": _span(-180.0, 180.0), "start_m": st.lists(_span(-20, 20), min_size=2,
                                                             max_size=2),
    "origin_m": st.lists(_span(-20, 20), min_size=2, max_size=2), "cell_m": _span(0.1, 5.0),
    "grid_m": st.integers(2, 4).flatmap(lambda k: st.lists(
        st.lists(_span(-1.0, 1.0), min_size=k, max_size=k), min_size=2, max_size=4)),
    "uphill_deg": _span(0.0, 360.0), "length_m": _span(0.5, 20.0),
    "grade_deg": _span(-30.0, 30.0), "grade_pct": _span(-50.0, 50.0),
}
#: ... and as anyone may (the rest of the time)
_TERRAIN_WILD = {"name": TEXT, "kind": st.sampled_from(["lava", "", "easy"]),
                 "shape": st.sampled_from(["blob", "circle", ""]),
                 "vertices_m": st.lists(PAIR, max_size=6), "grid_m": st.lists(
                     st.lists(FLOATS, max_size=3), max_size=3), "grid_file": TEXT}


def _keyed(keys, keep: float = 0.7, name: str | None = None):
    """A table with each of ``keys`` kept with probability ``keep``; ``name``: its name,
    most of the time (names must be unique)."""
    @st.composite
    def build(draw):
        rnd = draw(RANDOM)
        out = {}
        for k in keys:
            if rnd.random() < keep:
                u = rnd.random()
                if u < 0.02:
                    out[k] = draw(WRONG)
                elif u < 0.93 and k in _TERRAIN_GOOD:
                    out[k] = draw(_TERRAIN_GOOD[k])
                else:
                    out[k] = draw(_TERRAIN_WILD.get(k, FLOATS))
        if name is not None and rnd.random() < 0.9:
            out["name"] = name
        return out
    return build()


@st.composite
def zone_table(draw, i: int):
    """A zone: the common keys, then one shape's own (now and then another shape's too)."""
    rnd = draw(RANDOM)
    zone = draw(_keyed(terrain_format._COMMON_ZONE_KEYS, 0.9, name=f"zone{i}"))
    if zone.get("kind") != "obstacle" and rnd.random() < 0.9:
        zone.pop("height_m", None)  # (an obstacle's own key)
    shape = zone.get("shape")
    own = terrain_format._SHAPE_KEYS.get(shape, ()) if isinstance(shape, str) else ()
    zone.update(draw(_keyed(own, 0.95)))
    if rnd.random() < 0.1:
        zone.update(draw(_keyed(terrain_format._ALL_ZONE_KEYS, 0.15)))
    return zone


@st.composite
def terrain_doc(draw):
    rnd = draw(RANDOM)
    doc = draw(_keyed(("name", "description"), 0.3))
    if rnd.random() < 0.97:
        doc["default"] = draw(_keyed(terrain_format._DEFAULT_KEYS, 0.97, name="ground"))
        if doc["default"].get("kind") == "obstacle" and rnd.random() < 0.9:
            doc["default"]["kind"] = "easy"
    doc["zones"] = [draw(zone_table(i)) for i in range(int(4 * rnd.random()))]
    if rnd.random() < 0.3:
        el = draw(_keyed(("grid_m", "cell_m", "origin_m"), 0.5))
        el["ramps"] = [draw(_keyed(terrain_format._RAMP_KEYS, 0.6, name=f"ramp{i}"))
                       for i in range(int(3 * rnd.random()))]
        doc["elevation"] = el
    return doc


# -- the properties ------------------------------------------------------------------------
LEADER_AND_FOLLOWER = {"rovers": [{"name": "leader"}, {"name": "f1", "start_xy_m": [0.0, -2.5]}],
                       "phases": [{"kind": "straight", "duration_s": 1.0, "speed_m_s": 0.3}]}


def _refused_in_one_line(exc: InputError, path) -> None:
    text = str(exc)
    assert "\n" not in text, text
    assert text.startswith(str(path)), text


FUZZ = settings(max_examples=120, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.filter_too_much, HealthCheck.data_too_large])


@pytest.mark.slow
@FUZZ
@given(doc=scenario_doc())
def test_random_scenarios_load_and_run_or_are_refused_in_one_line(tmp_path, doc):
    path = tmp_path / "fuzz.toml"
    sc = _loaded(toml_text(doc), path, load_scenario)
    if sc is not None:
        _runs(sc, path)


def _loaded(text: str, path, load):
    """``text`` written to ``path`` and loaded by ``load``; None if refused in one line."""
    path.write_text(text, encoding="utf-8")
    try:
        return load(path)
    except InputError as exc:
        _refused_in_one_line(exc, path)
        return None


def _runs(sc, path, terrain=None) -> None:
    """``sc`` builds (or is refused in one line) and runs 20 ms with time moving forward."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputWarning)
        try:
            sim = Simulation(sc, terrain)
        except InputError as exc:  # (a world MuJoCo refuses: still one line)
            _refused_in_one_line(exc, path)
            return
        res = sim.run(0.02)
    assert res.t_s.size == 0 or bool((res.t_s[1:] > res.t_s[:-1]).all())


@FUZZ
@given(doc=terrain_doc())
def test_random_terrain_maps_load_or_are_refused_in_one_line(tmp_path, doc):
    path = tmp_path / "terrain.toml"
    tm = _loaded(toml_text(doc), path, load_terrain_map)
    if tm is None:
        return
    mu, beta, _ = tm.lookup(np.array([[0.0, 0.0], [1.0, 2.0], [-3.0, 5.0]]))
    assert np.isfinite(mu).all() and np.isfinite(beta).all()
    _runs(scenario_from_dict(LEADER_AND_FOLLOWER, str(path)), path, tm)


@FUZZ
@given(text=st.text(max_size=200), cut=st.integers(0, 400))
def test_mangled_scenario_text_loads_or_is_refused_in_one_line(tmp_path, text, cut):
    """A valid scenario with random text spliced in at a random place."""
    base = 'name = "m"\n[[rovers]]\nname = "leader"\n[[rovers]]\nname = "f1"\n' \
           '[[phases]]\nkind = "straight"\nduration_s = 1.0\nspeed_m_s = 0.3\n'
    cut = min(cut, len(base))
    _loaded(base[:cut] + text + base[cut:], tmp_path / "mangled.toml", load_scenario)
