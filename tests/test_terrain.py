"""Tests for rover_mj.terrain: file validation and the painter's-rule lookup against brute force."""

from __future__ import annotations

import copy
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rover_mj.errors import InputError
from rover_mj.terrain import (
    KINDS,
    TerrainMap,
    load_terrain_map,
    terrain_from_dict,
    uniform_terrain,
)

EXAMPLE_TOML = """\
# Terrain of the paper's Mars example
name = "mars example"

[default]
name = "easy"
kind = "easy"
mu = 0.1
beta_s_per_m = 0.07

[[zones]]
name = "saturating patch"
kind = "saturating"
mu = 0.3
beta_s_per_m = 0.28
shape = "polygon"
vertices_m = [[0, 0], [10, 0], [10, 5], [0, 5], [0, 0]]

[[zones]]
name = "difficult patch"
kind = "difficult"
mu = 0.2
beta_s_per_m = 0.14
shape = "rectangle"
center_m = [5, 5]
size_m = [4, 2]
angle_deg = 30

[[zones]]
name = "southern crater"
kind = "obstacle"
shape = "circle"
center_m = [20, 3]
radius_m = 3
height_m = 0.5
"""

DEFAULT = {"name": "ground", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07}
SETTINGS = settings(max_examples=200, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
FAST_SETTINGS = settings(max_examples=60, deadline=None,
                         suppress_health_check=[HealthCheck.too_slow])


def square(x0: float, y0: float, side: float) -> list[list[float]]:
    return [[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side], [x0, y0]]


def zone(name: str, kind: str = "difficult", **kw: object) -> dict:
    d: dict = {"name": name, "kind": kind}
    if kind != "obstacle":
        d.update(mu=0.2, beta_s_per_m=0.14)
    d.update(kw)
    return d


# --------------------------------------------------------------------------------------
# Pure-Python reference (independent of the implementation's internal arrays)
# --------------------------------------------------------------------------------------


def _seg_dist(px: float, py: float, a: tuple, b: tuple) -> float:
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    ll = dx * dx + dy * dy
    t = 0.0 if ll == 0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / ll))
    return math.hypot(px - (ax + t * dx), py - (ay + t * dy))


def _rect_corners(spec: dict) -> list[tuple[float, float]]:
    cx, cy = spec["center_m"]
    w, h = spec["size_m"]
    a = math.radians(spec.get("angle_deg", 0.0))
    c, s = math.cos(a), math.sin(a)
    return [(cx + c * lx - s * ly, cy + s * lx + c * ly)
            for lx, ly in ((-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2))]


def ref_contains(spec: dict, px: float, py: float) -> tuple[bool, float]:
    """(inside, distance to the boundary) of one zone spec, by brute force."""
    if spec["shape"] == "circle":
        cx, cy = spec["center_m"]
        d = math.hypot(px - cx, py - cy)
        return d <= spec["radius_m"], abs(d - spec["radius_m"])
    if spec["shape"] == "rectangle":
        cx, cy = spec["center_m"]
        w, h = spec["size_m"]
        a = math.radians(spec.get("angle_deg", 0.0))
        c, s = math.cos(a), math.sin(a)
        lx = c * (px - cx) + s * (py - cy)
        ly = -s * (px - cx) + c * (py - cy)
        inside = abs(lx) < w / 2 and abs(ly) < h / 2
        ring = _rect_corners(spec)
    else:
        ring = [tuple(v) for v in spec["vertices_m"][:-1]]
        inside = False
        j = len(ring) - 1
        for i in range(len(ring)):
            (xi, yi), (xj, yj) = ring[i], ring[j]
            if (yi > py) != (yj > py) and px < (xj - xi) * (py - yi) / (yj - yi) + xi:
                inside = not inside
            j = i
    dist = min(_seg_dist(px, py, ring[i], ring[(i + 1) % len(ring)]) for i in range(len(ring)))
    return inside, dist


def ref_lookup(data: dict, px: float, py: float) -> tuple[float, float, int, float]:
    """mu, beta, zone index and distance to the nearest boundary (last zone wins)."""
    d = data["default"]
    mu, beta, idx = d["mu"], d["beta_s_per_m"], 0
    near = math.inf
    for i, z in enumerate(data.get("zones", [])):
        inside, dist = ref_contains(z, px, py)
        near = min(near, dist)
        if inside:
            idx = i + 1
            mu = z.get("mu", d["mu"])
            beta = z.get("beta_s_per_m", d["beta_s_per_m"])
    return mu, beta, idx, near


# --------------------------------------------------------------------------------------
# Strategies
# --------------------------------------------------------------------------------------

coord = st.floats(-40, 40, allow_nan=False, allow_infinity=False)
unit = st.floats(0, 1, allow_nan=False, allow_infinity=False)


def star_polygon(rng: np.random.Generator, convex: bool, clockwise: bool) -> list[list[float]]:
    """Simple polygon with vertices at sorted angles around a centre (convex if equal radii).

    Angular gaps stay below pi, so non-adjacent edges never meet.
    """
    n = int(rng.integers(3, 12))
    cx, cy = rng.uniform(-40, 40, 2)
    step = 2 * math.pi / n
    angles = rng.uniform(0, 2 * math.pi) + (np.arange(n) + rng.uniform(-0.4, 0.4, n)) * step
    radii = np.full(n, rng.uniform(1, 20)) if convex else rng.uniform(1, 20, n)
    pts = np.c_[cx + radii * np.cos(angles), cy + radii * np.sin(angles)].tolist()
    if clockwise:
        pts.reverse()  # clockwise input must be accepted too
    return pts + [list(pts[0])]


@st.composite
def zone_spec(draw: st.DrawFn, name: str) -> dict:
    """A random valid zone. Structure is drawn by hypothesis, the numbers from a drawn seed
    (drawing every float through hypothesis makes these tests several times slower)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    obstacle = draw(st.integers(0, 4)) == 0
    shape = draw(st.sampled_from(["polygon", "rectangle", "circle"]))
    d: dict = {"name": name, "shape": shape}
    if obstacle:
        d["kind"] = "obstacle"
        if draw(st.booleans()):
            d["mu"] = float(rng.uniform(0, 1))
        if draw(st.booleans()):
            d["height_m"] = float(rng.uniform(0.1, 2))
    else:
        d["kind"] = draw(st.sampled_from([k for k in KINDS if k != "obstacle"]))
        d["mu"] = draw(st.sampled_from([0.0, 0.1, 0.25, 0.5, 1.0]))
        d["beta_s_per_m"] = float(rng.uniform(0, 1))
    if shape == "circle":
        d["center_m"] = rng.uniform(-40, 40, 2).tolist()
        d["radius_m"] = float(rng.uniform(0.5, 20))
    elif shape == "rectangle":
        d["center_m"] = rng.uniform(-40, 40, 2).tolist()
        d["size_m"] = rng.uniform(0.5, 30, 2).tolist()
        if draw(st.booleans()):
            d["angle_deg"] = draw(st.sampled_from([0.0, 90.0, -45.0, float(rng.uniform(-180,
                                                                                     180))]))
    else:
        d["vertices_m"] = star_polygon(rng, convex=obstacle, clockwise=draw(st.booleans()))
    return d


@st.composite
def map_spec(draw: st.DrawFn, max_zones: int = 8) -> dict:
    n = draw(st.integers(0, max_zones))
    default = {"name": "ground", "kind": draw(st.sampled_from(["easy", "difficult"])),
               "mu": draw(st.sampled_from([0.0, 0.1, 0.7])), "beta_s_per_m": 0.07}
    return {"default": default, "zones": [draw(zone_spec(f"z{i}")) for i in range(n)]}


def sample_points(data: dict, seed: int, n_random: int) -> np.ndarray:
    """Random points plus points on and around every zone boundary."""
    rng = np.random.default_rng(seed)
    pts = [rng.uniform(-70, 70, (n_random, 2))]
    for z in data["zones"]:
        if z["shape"] == "circle":
            a = rng.uniform(0, 2 * math.pi, 8)
            r = z["radius_m"] * rng.choice([1.0, 1 - 1e-12, 1 + 1e-12, 0.5, 1.5], 8)
            pts.append(np.c_[z["center_m"][0] + r * np.cos(a), z["center_m"][1] + r * np.sin(a)])
        else:
            ring = np.array(_rect_corners(z) if z["shape"] == "rectangle"
                            else z["vertices_m"][:-1])
            nxt = np.roll(ring, -1, axis=0)
            t = rng.uniform(0, 1, (len(ring), 1))
            pts += [ring, ring + t * (nxt - ring), ring + rng.normal(0, 1e-9, ring.shape)]
    return np.concatenate(pts)


# --------------------------------------------------------------------------------------
# Lookup against the brute-force reference
# --------------------------------------------------------------------------------------


@pytest.mark.no_loop
@settings(SETTINGS, max_examples=150)
@given(data=map_spec(), seed=st.integers(0, 2**32 - 1),
       extra=st.lists(st.tuples(coord, coord), max_size=10))
def test_lookup_matches_bruteforce(data: dict, seed: int, extra: list) -> None:
    tmap = terrain_from_dict(data)
    rng = np.random.default_rng(seed)
    xy = np.concatenate([rng.uniform(-70, 70, (25, 2)), np.array(extra).reshape(-1, 2)])
    mu, beta, idx = tmap.lookup(xy)
    assert mu.dtype == np.float64 and beta.dtype == np.float64 and idx.dtype == np.int32
    for k, (px, py) in enumerate(xy.tolist()):
        rmu, rbeta, ridx, near = ref_lookup(data, px, py)
        if near < 1e-9:
            continue  # boundaries are measure-zero: either answer is right
        assert (idx[k], mu[k], beta[k]) == (ridx, rmu, rbeta), (px, py)


@pytest.mark.no_loop
@pytest.mark.slow
@SETTINGS
@given(data=map_spec(), seed=st.integers(0, 2**32 - 1))
def test_lookup_on_and_near_borders_matches_bruteforce(data: dict, seed: int) -> None:
    """Points on and within 1e-9 m of every border: off the measure-zero border itself,
    the answer is the brute-force one."""
    tmap = terrain_from_dict(data)
    xy = sample_points(data, seed, 50)
    mu, beta, idx = tmap.lookup(xy)
    for k, (px, py) in enumerate(xy.tolist()):
        rmu, rbeta, ridx, near = ref_lookup(data, px, py)
        if near < 1e-12:
            continue
        assert (idx[k], mu[k], beta[k]) == (ridx, rmu, rbeta), (px, py)


@pytest.mark.no_loop
@FAST_SETTINGS
@given(data=map_spec(), seed=st.integers(0, 2**32 - 1))
def test_lookup_into_equals_lookup_and_round_trip(data: dict, seed: int) -> None:
    tmap = terrain_from_dict(data)
    xy = sample_points(data, seed, 50)
    mu, beta, idx = tmap.lookup(xy)
    mu2 = np.full(len(xy), -1.0)
    beta2 = np.full(len(xy), -1.0)
    idx2 = np.full(len(xy), -1, dtype=np.int32)
    tmap.lookup_into(xy, mu2, beta2, idx2)
    assert np.array_equal(mu, mu2) and np.array_equal(beta, beta2) and np.array_equal(idx, idx2)
    again = terrain_from_dict(json.loads(json.dumps(tmap.to_dict())))
    assert again == tmap
    for a, b in zip(again.lookup(xy), (mu, beta, idx), strict=True):
        assert np.array_equal(a, b)


# --------------------------------------------------------------------------------------
# Semantics
# --------------------------------------------------------------------------------------


def write(tmp_path: Path, text: str, name: str = "map.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_example_file(tmp_path: Path) -> None:
    tmap = load_terrain_map(write(tmp_path, EXAMPLE_TOML))
    assert tmap.name == "mars example"
    assert tmap.source == str(tmp_path / "map.toml")
    assert tmap.zone_names() == ("easy", "saturating patch", "difficult patch", "southern crater")
    mu, beta, idx = tmap.lookup(np.array([[1.0, 1.0], [5.0, 5.5], [20.0, 3.0], [50.0, 50.0]]))
    assert idx.tolist() == [1, 2, 3, 0]
    assert mu.tolist() == [0.3, 0.2, 0.1, 0.1]
    assert beta.tolist() == [0.28, 0.14, 0.07, 0.07]
    (crater,) = tmap.obstacles()
    assert crater.name == "southern crater" and crater.height_m == 0.5
    assert crater.center_m == (20.0, 3.0) and crater.radius_m == 3.0
    rect = tmap.zones[1]
    assert rect.vertices_m.shape == (4, 2) and rect.size_m == (4.0, 2.0) and rect.angle_deg == 30
    assert tmap.zones[0].vertices_m.shape == (4, 2)  # closing vertex dropped
    assert tmap.zones[0].height_m == 0.0
    xmin, ymin, xmax, ymax = tmap.bounds_m()
    assert (xmin, ymin, xmax) == (0.0, 0.0, 23.0)
    assert ymax == pytest.approx(5 + math.sin(math.radians(30)) * 2 + math.cos(math.radians(30)))


def test_painters_rule_last_zone_wins() -> None:
    a = zone("a", "difficult", mu=0.2, shape="polygon", vertices_m=square(0, 0, 10))
    b = zone("b", "saturating", mu=0.3, shape="polygon", vertices_m=square(5, 5, 10))
    xy = np.array([[7.0, 7.0], [2.0, 2.0], [12.0, 12.0], [-1.0, 7.0]])
    _, _, idx = terrain_from_dict({"default": DEFAULT, "zones": [a, b]}).lookup(xy)
    assert idx.tolist() == [2, 1, 2, 0]
    mu, _, idx = terrain_from_dict({"default": DEFAULT, "zones": [b, a]}).lookup(xy)
    assert idx.tolist() == [2, 2, 1, 0]
    assert mu.tolist() == [0.2, 0.2, 0.3, 0.1]


def test_obstacle_defaults_and_heights() -> None:
    zones = [
        zone("rock", "obstacle", shape="circle", center_m=[0, 0], radius_m=1),
        zone("wall", "obstacle", shape="rectangle", center_m=[5, 0], size_m=[1, 4], mu=0.9,
             height_m=2.0),
        zone("pit", "impassable", shape="circle", center_m=[10, 0], radius_m=1),
    ]
    tmap = terrain_from_dict({"default": DEFAULT, "zones": zones})
    rock, wall = tmap.obstacles()
    assert (rock.mu, rock.beta_s_per_m, rock.height_m) == (0.1, 0.07, 0.5)
    assert (wall.mu, wall.beta_s_per_m, wall.height_m) == (0.9, 0.07, 2.0)
    mu, beta, idx = tmap.lookup(np.array([[0.0, 0.0], [5.0, 1.0], [10.0, 0.5]]))
    assert idx.tolist() == [1, 2, 3] and mu.tolist() == [0.1, 0.9, 0.2]
    assert beta.tolist() == [0.07, 0.07, 0.14]


def test_default_everywhere_and_uniform() -> None:
    tmap = uniform_terrain(0.4, 0.05)
    assert tmap.zones == () and tmap.bounds_m() == (0.0, 0.0, 0.0, 0.0)
    mu, beta, idx = tmap.lookup(np.array([[1e6, -3.0], [0.0, 0.0]]))
    assert mu.tolist() == [0.4, 0.4] and beta.tolist() == [0.05, 0.05] and idx.tolist() == [0, 0]
    assert tmap.zone_names() == ("uniform",)
    with pytest.raises(InputError, match="mu must be >= 0"):
        uniform_terrain(-0.1, 0.0)


def test_polygons_stored_counter_clockwise() -> None:
    cw = square(0, 0, 2)[::-1]
    tmap = terrain_from_dict({"default": DEFAULT, "zones": [zone("p", shape="polygon",
                                                                    vertices_m=cw)]})
    v = tmap.zones[0].vertices_m
    area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
    assert area == pytest.approx(4.0)
    with pytest.raises(ValueError):
        v[0, 0] = 1.0  # read-only


def test_lookup_edge_cases() -> None:
    tmap = terrain_from_dict(tomllib.loads(EXAMPLE_TOML))
    xy = np.array([[np.nan, 1.0], [1.0, np.nan], [np.inf, 1.0], [-np.inf, 1.0], [1.0, np.inf],
                   [1e300, 1e300]])
    assert tmap.lookup(xy)[2].tolist() == [0] * 6
    assert tmap.lookup(xy)[0].tolist() == [tmap.default.mu] * 6
    empty = tmap.lookup(np.zeros((0, 2)))
    assert [a.shape for a in empty] == [(0,), (0,), (0,)]
    with pytest.raises(ValueError, match="N, 2"):
        tmap.lookup(np.zeros(3))


def test_circle_boundary_convention() -> None:
    """Documented: circles contain their boundary (d**2 <= r**2)."""
    tmap = terrain_from_dict({"default": DEFAULT, "zones": [
        zone("c", shape="circle", center_m=[0, 0], radius_m=5)]})
    _, _, idx = tmap.lookup(np.array([[3.0, 4.0], [-4.0, -3.0], [3.0, 4.000001]]))
    assert idx.tolist() == [1, 1, 0]


def test_docs_examples_load(tmp_path: Path) -> None:
    """The TOML and JSON examples in docs/terrain-maps.md are valid and describe one map."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "terrain-maps.md").read_text()
    blocks = {}
    for lang in ("toml", "json"):
        start = text.index(f"```{lang}\n") + len(lang) + 4
        blocks[lang] = text[start:text.index("```", start)]
    a = load_terrain_map(write(tmp_path, blocks["toml"], "doc.toml"))
    b = load_terrain_map(write(tmp_path, blocks["json"], "doc.json"))
    assert a.zones == b.zones and a.default == b.default and a.name == b.name
    assert a.zones == load_terrain_map(write(tmp_path, EXAMPLE_TOML)).zones


def test_zone_value_semantics() -> None:
    a = terrain_from_dict(tomllib.loads(EXAMPLE_TOML))
    b = terrain_from_dict(tomllib.loads(EXAMPLE_TOML))
    assert a == b and hash(a) == hash(b) and a.zones[0] == b.zones[0]
    assert len({a.zones[0], b.zones[0], a.zones[1]}) == 2
    assert a.zones[0] != a.zones[1]


def test_json_file_and_round_trip(tmp_path: Path) -> None:
    tmap = load_terrain_map(write(tmp_path, EXAMPLE_TOML))
    path = write(tmp_path, json.dumps(tmap.to_dict()), "map.json")
    again = load_terrain_map(path)
    assert again.zones == tmap.zones and again.default == tmap.default
    assert again.source == str(path)
    assert again.obstacles()[0].height_m == 0.5


# --------------------------------------------------------------------------------------
# Bad input: every error is an InputError naming the file and the key
# --------------------------------------------------------------------------------------

HEAD = '[default]\nname = "ground"\nkind = "easy"\nmu = 0.1\nbeta_s_per_m = 0.07\n'


class Raw(str):
    """A TOML value written verbatim (e.g. ``nan``, ``[0, inf]``)."""


def zone_toml(**kw: object) -> str:
    """One [[zones]] table: a valid circle zone with ``kw`` changed (None drops a key)."""
    fields = {"name": "patch", "kind": "difficult", "mu": 0.2, "beta_s_per_m": 0.1,
              "shape": "circle", "center_m": [0, 0], "radius_m": 1}
    fields.update(kw)
    lines = ["[[zones]]"] + [f"{k} = {v if isinstance(v, Raw) else json.dumps(v)}"
                             for k, v in fields.items() if v is not None]
    return "\n".join(lines) + "\n"


BOWTIE = [[0, 0], [2, 2], [2, 0], [0, 2], [0, 0]]
L_SHAPE = [[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2], [0, 0]]
BAD_CASES = [
    # (id, file text, key, message fragments)
    ("negative mu", HEAD + zone_toml(mu=-0.5), "zones[0].mu", ["'patch'", ">= 0", "-0.5"]),
    ("nan beta toml", HEAD + zone_toml(beta_s_per_m=Raw("nan")), "zones[0].beta_s_per_m",
     ["'patch'", "finite"]),
    ("inf center", HEAD + zone_toml(center_m=Raw("[0, inf]")), "zones[0].center_m[1]",
     ["finite"]),
    ("unclosed polygon", HEAD + zone_toml(shape="polygon", center_m=None, radius_m=None,
                                          vertices_m=[[0, 0], [1, 0], [1, 1]]),
     "zones[0].vertices_m", ["'patch'", "unclosed polygon"]),
    ("bow-tie", HEAD + zone_toml(shape="polygon", center_m=None, radius_m=None,
                                 vertices_m=BOWTIE),
     "zones[0].vertices_m", ["'patch'", "self-intersecting", "edge 0", "edge 2"]),
    ("touching", HEAD + zone_toml(shape="polygon", center_m=None, radius_m=None,
                                  vertices_m=[[0, 0], [4, 0], [4, 4], [2, 0], [0, 4], [0, 0]]),
     "zones[0].vertices_m", ["self-intersecting", "edge 0", "edge 2"]),
    ("too few vertices", HEAD + zone_toml(shape="polygon", center_m=None, radius_m=None,
                                          vertices_m=[[0, 0], [1, 0], [0, 0]]),
     "zones[0].vertices_m", ["'patch'", "at least 3"]),
    ("zero area", HEAD + zone_toml(shape="polygon", center_m=None, radius_m=None,
                                   vertices_m=[[0, 0], [1, 1], [2, 2], [0, 0]]),
     "zones[0].vertices_m", ["'patch'", "zero area"]),
    ("repeated vertex", HEAD + zone_toml(shape="polygon", center_m=None, radius_m=None,
                                         vertices_m=[[0, 0], [1, 0], [1, 0], [0, 1], [0, 0]]),
     "zones[0].vertices_m", ["identical"]),
    ("unknown kind", HEAD + zone_toml(kind="muddy"), "zones[0].kind",
     ["'patch'", "'muddy'", "easy, difficult, saturating, impassable, obstacle"]),
    ("unknown shape", HEAD + zone_toml(shape="hexagon"), "zones[0].shape",
     ["'patch'", "'hexagon'", "polygon, rectangle, circle"]),
    ("misspelt beta", HEAD + zone_toml(beta_s_per_m=None, beta=0.1), "zones[0].beta",
     ["'patch'", "unknown key 'beta'", "did you mean 'beta_s_per_m'"]),
    ("misspelt radius", HEAD + zone_toml(radius_m=None, radius=1), "zones[0].radius",
     ["did you mean 'radius_m'"]),
    ("misspelt top-level", HEAD + '[[zone]]\nname = "x"\n', "zone",
     ["unknown key 'zone'", "did you mean 'zones'"]),
    ("misspelt default key", HEAD.replace("mu = 0.1", "mu_coulomb = 0.1"),
     "default.mu_coulomb", ["'ground'", "did you mean 'mu'"]),
    ("missing mu", HEAD + zone_toml(mu=None), "zones[0].mu",
     ["'patch'", "missing required key 'mu'"]),
    ("missing radius", HEAD + zone_toml(radius_m=None), "zones[0].radius_m",
     ["'patch'", "missing required key 'radius_m'"]),
    ("missing shape", HEAD + zone_toml(shape=None), "zones[0].shape", ["missing required"]),
    ("missing name", HEAD + zone_toml(name=None), "zones[0].name", ["missing required"]),
    ("misspelt name", HEAD + zone_toml(name=None, nmae="patch"), "zones[0].nmae",
     ["did you mean 'name'"]),
    ("empty name", HEAD + zone_toml(name=" "), "zones[0].name", ["must not be empty"]),
    ("missing default", zone_toml(), "default", ["missing required table [default]"]),
    ("duplicate name", HEAD + zone_toml() + zone_toml(center_m=[5, 5]), "zones[1].name",
     ["duplicate zone name 'patch'", "zones[0]"]),
    ("duplicate default name", HEAD + zone_toml(name="ground"), "zones[0].name",
     ["duplicate zone name 'ground'", "default"]),
    ("non-convex obstacle", HEAD + zone_toml(kind="obstacle", mu=None, beta_s_per_m=None,
                                             shape="polygon", center_m=None, radius_m=None,
                                             vertices_m=L_SHAPE),
     "zones[0].vertices_m", ["'patch'", "convex"]),
    ("zero radius", HEAD + zone_toml(radius_m=0), "zones[0].radius_m", ["'patch'", "> 0"]),
    ("negative radius", HEAD + zone_toml(radius_m=-2.5), "zones[0].radius_m", ["> 0"]),
    ("zero size", HEAD + zone_toml(shape="rectangle", radius_m=None, size_m=[1, 0]),
     "zones[0].size_m[1]", ["'patch'", "> 0"]),
    ("non-numeric mu", HEAD + zone_toml(mu="high"), "zones[0].mu",
     ["'patch'", "must be a number", "'high'"]),
    ("boolean mu", HEAD + zone_toml(mu=True), "zones[0].mu", ["must be a number"]),
    ("non-numeric vertex", HEAD + zone_toml(shape="polygon", center_m=None, radius_m=None,
                                            vertices_m=[[0, 0], [1, "a"], [0, 1], [0, 0]]),
     "zones[0].vertices_m[1][1]", ["must be a number"]),
    ("key for another shape", HEAD + zone_toml(vertices_m=[[0, 0]]), "zones[0].vertices_m",
     ["does not apply to shape 'circle'"]),
    ("height on non-obstacle", HEAD + zone_toml(height_m=1.0), "zones[0].height_m",
     ["only to kind 'obstacle'"]),
    ("default obstacle", HEAD.replace('kind = "easy"', 'kind = "obstacle"'), "default.kind",
     ["cannot be an obstacle"]),
    ("default with shape", HEAD + 'shape = "circle"\n', "default.shape", ["has no shape"]),
    ("zones as a table", HEAD + "[zones]\nname = 'x'\n", "zones", ["array of tables"]),
    ("bad map name", "name = 3\n" + HEAD, "name", ["must be a string"]),
    ("huge integer", HEAD + zone_toml(radius_m=Raw("9" * 30)), "zones[0].radius_m",
     ["within"]),
    ("vertex not a pair", HEAD + zone_toml(shape="polygon", center_m=None, radius_m=None,
                                           vertices_m=[[0, 0], [1, 0, 5], [0, 1], [0, 0]]),
     "zones[0].vertices_m[1]", ["pair"]),
]


@pytest.mark.parametrize(("text", "key", "fragments"), [c[1:] for c in BAD_CASES],
                         ids=[c[0] for c in BAD_CASES])
def test_bad_input(tmp_path: Path, text: str, key: str, fragments: list[str]) -> None:
    path = write(tmp_path, text)
    with pytest.raises(InputError) as info:
        load_terrain_map(path)
    err = info.value
    assert err.file == str(path)
    assert err.key == key
    assert str(err).startswith(f"{path}: {key}: ")
    for frag in fragments:
        assert frag in err.message, (frag, err.message)


def test_nan_in_json_file(tmp_path: Path) -> None:
    data = {"default": DEFAULT, "zones": [zone("wet", shape="circle", center_m=[0, 0],
                                               radius_m=1, beta_s_per_m=math.nan)]}
    path = write(tmp_path, json.dumps(data), "map.json")
    assert "NaN" in path.read_text()
    with pytest.raises(InputError) as info:
        load_terrain_map(path)
    assert info.value.file == str(path)
    assert info.value.key == "zones[0].beta_s_per_m"
    assert "'wet'" in info.value.message and "finite" in info.value.message


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(InputError) as info:
        load_terrain_map(path)
    assert info.value.file == str(path) and "cannot read" in info.value.message


@pytest.mark.parametrize(("name", "text", "fragment"), [
    ("map.toml", "[default]\nname = = 'x'\n", "TOML syntax error"),
    ("map.toml", "[default\n", "TOML syntax error"),
    ("map.json", '{"default": ', "JSON syntax error"),
    ("map.json", "[1, 2]", "must be a table"),
])
def test_syntax_errors(tmp_path: Path, name: str, text: str, fragment: str) -> None:
    path = write(tmp_path, text, name)
    with pytest.raises(InputError) as info:
        load_terrain_map(path)
    assert info.value.file == str(path)
    assert str(info.value).startswith(str(path))
    assert fragment in info.value.message


junk = st.recursive(
    st.none() | st.booleans() | st.integers(-10**400, 10**400) | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner,
                                                                 max_size=3),
    max_leaves=8)


@FAST_SETTINGS
@given(data=map_spec(max_zones=3), where=st.integers(0, 10**6), value=junk,
       drop=st.booleans())
def test_fuzzed_input_only_raises_input_error(data: dict, where: int, value: object,
                                              drop: bool) -> None:
    """Replacing or deleting any one entry yields a valid map or an InputError, nothing else."""
    data = copy.deepcopy(data)
    tables = [data, data["default"]] + data["zones"]
    table = tables[where % len(tables)]
    keys = list(table)
    key = keys[(where // len(tables)) % len(keys)]
    if drop:
        del table[key]
    else:
        table[key] = value
    try:
        result = terrain_from_dict(data, source="fuzz.toml")
    except InputError as err:
        assert err.file == "fuzz.toml"
        assert str(err).startswith("fuzz.toml")
    else:
        assert isinstance(result, TerrainMap)


def _first_intersection_every_pair(v: np.ndarray):
    """The oracle: every pair of non-adjacent edges, in order (the O(k^2) test of before)."""
    k = len(v)

    def orient(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    def on(p, q, r):
        return (min(p[0], q[0]) <= r[0] <= max(p[0], q[0])
                and min(p[1], q[1]) <= r[1] <= max(p[1], q[1]))

    for i in range(k):
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue
            a, b, c, d = v[i], v[(i + 1) % k], v[j], v[(j + 1) % k]
            d1, d2, d3, d4 = orient(c, d, a), orient(c, d, b), orient(a, b, c), orient(a, b, d)
            proper = ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4))
            touch = ((d1 == 0 and on(c, d, a)) or (d2 == 0 and on(c, d, b))
                     or (d3 == 0 and on(a, b, c)) or (d4 == 0 and on(a, b, d)))
            if proper or touch:
                return (i, j)
    return None


@pytest.mark.no_loop
@pytest.mark.slow
def test_the_self_intersection_test_finds_what_every_pair_finds():
    """The grid broad phase (issue 18: a 20 000-vertex polygon took 224 s over every pair)
    gives the very pair the every-pair test gives, first by i then j, on 400 random rings:
    real coordinates, and small integers full of collinear overlaps and touching vertices;
    a 20 000-vertex simple ring is accepted."""
    from rover_mj.terrain import _first_intersection

    rng = np.random.default_rng(18)
    for trial in range(400):
        k = int(rng.integers(3, 14))
        v = (rng.integers(0, 6, size=(k, 2)).astype(float) if trial % 2
             else rng.random((k, 2)))
        assert _first_intersection(v) == _first_intersection_every_pair(v), v
    ang = np.sort(rng.random(20_000)) * 2.0 * np.pi
    rad = 1.0 + 0.3 * rng.random(20_000)
    assert _first_intersection(np.c_[rad * np.cos(ang), rad * np.sin(ang)]) is None


def test_the_views_label_at_most_50_zones_the_largest():
    """2000 labels took ~8 s to draw (issue 18): beyond 50 zones only the 50 largest are
    labelled, in the figures, the recording and the archive's scene."""
    zones = [{"name": f"z{i}", "kind": "difficult", "mu": 0.2, "beta_s_per_m": 0.1,
              "shape": "rectangle", "center_m": [3.0 * i, 0.0], "size_m": [1.0 + i % 7, 1.0]}
             for i in range(120)]
    tm = terrain_from_dict({"default": {"name": "e", "kind": "easy", "mu": 0.1,
                                        "beta_s_per_m": 0.07}, "zones": zones})
    got = tm.labelled_zones()
    assert len(got) == 50 and all(i % 7 >= 4 for i in got)  # the widest kinds of rectangle
    few = terrain_from_dict({"default": {"name": "e", "kind": "easy", "mu": 0.1,
                                         "beta_s_per_m": 0.07}, "zones": zones[:10]})
    assert few.labelled_zones() == frozenset(range(10))
    from rover_mj.sinks.mcap_sink import terrain_scene

    assert sum(len(e.texts) for e in terrain_scene(tm).entities) == 50


def test_a_polygon_of_more_vertices_than_a_polygon_may_have_is_refused_in_one_line():
    """400 000 vertices took 15 s to validate: past MAX_POLYGON_VERTICES (100 000, ~2 s)
    the zone is refused before its checks run, naming the key."""
    from rover_mj.terrain import MAX_POLYGON_VERTICES

    k = MAX_POLYGON_VERTICES + 1
    ang = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    ring = np.c_[np.cos(ang), np.sin(ang)].tolist()
    zone = {"name": "p", "kind": "difficult", "mu": 0.2, "beta_s_per_m": 0.1,
            "shape": "polygon", "vertices_m": ring + ring[:1]}
    with pytest.raises(InputError, match=r"zones\[0\]\.vertices_m: .*100002 vertices, more "
                                         r"than the 100000 a polygon may have"):
        terrain_from_dict({"default": {"name": "e", "kind": "easy", "mu": 0.1,
                                       "beta_s_per_m": 0.07}, "zones": [zone]})
