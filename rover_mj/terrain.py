"""Terrain zone maps: where the ground is easy, difficult, saturating, impassable or blocked.

A terrain map is a TOML (or JSON) file with a ``default`` zone that covers the
whole plane and a list of ``zones`` (polygons, rotated rectangles, circles)
painted on top of it. The file format is documented in
``docs/terrain-maps.md``; :func:`load_terrain_map` reads it and
:meth:`TerrainMap.lookup_into` answers "which zone is under each rover?" in
the simulator's 1 ms loop.

Conventions:

* Painter's rule: a point takes the properties of the LAST zone in the file
  that contains it; if none contains it, the default zone.
* Zone index: 0 is the default zone, ``i + 1`` is ``zones[i]``.
* Boundaries have measure zero and a point exactly on one may go either way.
  The exact test is half-open ray casting (a ray towards +x) for polygons and
  rectangles and ``d**2 <= r**2`` for circles. Non-finite positions get the
  default zone.

Speed: the lookup is one compiled loop over the rovers (numba): zones are tried
from the last to the first behind a bounding-box test, so a rover on the default
ground costs a few comparisons per zone.

This module does not import MuJoCo.
"""

from __future__ import annotations

import difflib
import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from rover_mj.config import read_input_bytes
from rover_mj.elevation import MAX_GRADE_DEG, MAX_GRID_NODES, Elevation, Ramp
from rover_mj.errors import InputError
from rover_mj.laws._jit import njit_hot

KINDS: tuple[str, ...] = ("easy", "difficult", "saturating", "impassable", "obstacle")
SHAPES: tuple[str, ...] = ("polygon", "rectangle", "circle")
DEFAULT_OBSTACLE_HEIGHT_M = 0.5

_TOP_KEYS = ("name", "description", "default", "zones", "elevation")
_ELEVATION_KEYS = ("ramps", "grid_m", "grid_file", "cell_m", "origin_m")
_RAMP_KEYS = ("name", "start_m", "uphill_deg", "length_m", "grade_deg", "grade_pct")
_DEFAULT_KEYS = ("name", "kind", "mu", "beta_s_per_m")
_COMMON_ZONE_KEYS = ("name", "kind", "mu", "beta_s_per_m", "shape", "height_m")
_SHAPE_KEYS = {
    "polygon": ("vertices_m",),
    "rectangle": ("center_m", "size_m", "angle_deg"),
    "circle": ("center_m", "radius_m"),
}
_REQUIRED_SHAPE_KEYS = {
    "polygon": ("vertices_m",),
    "rectangle": ("center_m", "size_m"),
    "circle": ("center_m", "radius_m"),
}
_ALL_ZONE_KEYS = _COMMON_ZONE_KEYS + ("vertices_m", "center_m", "size_m", "angle_deg", "radius_m")

# Largest accepted coordinate or length (m); keeps every geometric product finite.
_MAX_COORD_M = 1e9
#: the most entries a polygon's vertices_m may have (the closing repeat of the first one
#: included): 100 000 validate in ~2 s, 400 000 took 15 s
MAX_POLYGON_VERTICES = 100_000


# --------------------------------------------------------------------------------------------
# Data classes
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Zone:
    """One terrain zone (validated; build it with :func:`terrain_from_dict`).

    Attributes:
        name: unique name within the map.
        kind: one of :data:`KINDS`.
        mu: Coulomb friction coefficient (-), finite and >= 0.
        beta_s_per_m: viscous coefficient (s/m), finite and >= 0.
        shape: ``"default"`` (the default zone), ``"polygon"``, ``"rectangle"``
            or ``"circle"``.
        vertices_m: (K, 2) vertices (m), counter-clockwise, last vertex NOT
            repeated; polygons and rectangles, else None. Read-only.
        center_m: (x, y) centre (m); circles and rectangles, else None.
        radius_m: radius (m); circles, else None.
        size_m: (width, height) (m), full sizes along the rectangle's rotated
            x and y axes; rectangles, else None.
        angle_deg: rectangle rotation, counter-clockwise (deg); 0 otherwise.
        height_m: obstacle height (m); 0 for non-obstacles.
    """

    name: str
    kind: str
    mu: float
    beta_s_per_m: float
    shape: str
    vertices_m: np.ndarray | None = None
    center_m: tuple[float, float] | None = None
    radius_m: float | None = None
    size_m: tuple[float, float] | None = None
    angle_deg: float = 0.0
    height_m: float = 0.0

    def _key(self) -> tuple:
        verts = None if self.vertices_m is None else tuple(map(tuple, self.vertices_m.tolist()))
        return (self.name, self.kind, self.mu, self.beta_s_per_m, self.shape, verts,
                self.center_m, self.radius_m, self.size_m, self.angle_deg, self.height_m)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Zone):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def outline_m(self, segments: int = 48) -> np.ndarray:
        """(K, 2) boundary vertices of the zone's shape (m), a circle as a ``segments``-gon."""
        if self.shape == "circle":
            a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
            cx, cy = cast("tuple[float, float]", self.center_m)
            r = cast(float, self.radius_m)
            return np.c_[cx + r * np.cos(a), cy + r * np.sin(a)]
        return np.asarray(self.vertices_m, dtype=float)

    def bounds_m(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the zone's shape (m); infinite for the default."""
        if self.vertices_m is not None:
            lo = self.vertices_m.min(axis=0)
            hi = self.vertices_m.max(axis=0)
            return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
        if self.shape == "circle":
            cx, cy = cast("tuple[float, float]", self.center_m)
            r = cast(float, self.radius_m)
            return cx - r, cy - r, cx + r, cy + r
        inf = math.inf
        return -inf, -inf, inf, inf

    def to_dict(self) -> dict:
        """The zone as a file-format table (obstacle mu/beta written out)."""
        d: dict[str, Any] = {"name": self.name, "kind": self.kind,
                             "mu": float(self.mu), "beta_s_per_m": float(self.beta_s_per_m)}
        if self.shape == "default":
            return d
        d["shape"] = self.shape
        if self.shape == "polygon":
            ring = [[float(x), float(y)] for x, y in cast(np.ndarray, self.vertices_m).tolist()]
            d["vertices_m"] = ring + [list(ring[0])]
        elif self.shape == "rectangle":
            center = cast("tuple[float, float]", self.center_m)
            size = cast("tuple[float, float]", self.size_m)
            d["center_m"] = [float(center[0]), float(center[1])]
            d["size_m"] = [float(size[0]), float(size[1])]
            d["angle_deg"] = float(self.angle_deg)
        else:
            center = cast("tuple[float, float]", self.center_m)
            d["center_m"] = [float(center[0]), float(center[1])]
            d["radius_m"] = float(cast(float, self.radius_m))
        if self.kind == "obstacle":
            d["height_m"] = float(self.height_m)
        return d


@dataclass(frozen=True)
class TerrainMap:
    """A default zone plus zones painted over it (last zone wins).

    Attributes:
        default: the zone covering every point no other zone covers (index 0).
        zones: the painted zones in file order (zone ``i`` has index ``i + 1``).
        source: the file the map came from, or ``"<dict>"``.
        name: the map's title (may be empty).
        description: free text (may be empty).
    """

    default: Zone
    zones: tuple[Zone, ...]
    source: str
    name: str = ""
    description: str = ""
    elevation: Elevation | None = None  # the ground's height (rover_mj.elevation); None: flat
    _packed: _Packed = field(init=False, repr=False, compare=False,
                             default=cast("_Packed", None))  # set by __post_init__

    def __post_init__(self) -> None:
        object.__setattr__(self, "zones", tuple(self.zones))
        object.__setattr__(self, "_packed", _Packed(self.default, self.zones))

    def zone_names(self) -> tuple[str, ...]:
        """Zone names by zone index (index 0 is the default zone)."""
        return (self.default.name,) + tuple(z.name for z in self.zones)

    def lookup(self, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Terrain under each position.

        Args:
            xy_m: (N, 2) positions (m).

        Returns:
            mu (N,) float64 Coulomb coefficients (-), beta_s_per_m (N,) float64
            viscous coefficients (s/m) and zone index (N,) int32 (0 = default,
            ``i + 1`` = ``zones[i]``).
        """
        xy = np.ascontiguousarray(xy_m, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"lookup: expected an (N, 2) array of positions, got shape {xy.shape}")
        n = xy.shape[0]
        mu = np.empty(n)
        beta = np.empty(n)
        zone = np.empty(n, dtype=np.int32)
        self.lookup_into(xy, mu, beta, zone)
        return mu, beta, zone

    def lookup_into(self, xy_m: np.ndarray, mu_out: np.ndarray, beta_out: np.ndarray,
                    zone_out: np.ndarray) -> None:
        """Like :meth:`lookup`, writing into preallocated arrays (for the hot loop).

        Args:
            xy_m: (N, 2) float64 positions (m).
            mu_out: (N,) float64, receives mu (-).
            beta_out: (N,) float64, receives beta (s/m).
            zone_out: (N,) int32, receives the zone index.

        Inputs are not validated (see :meth:`lookup` for a checked version).
        """
        p = self._packed
        _lookup_kernel(xy_m, p.shape, p.bbox, p.circle, p.edge_start, p.edges, p.mu, p.beta,
                       mu_out, beta_out, zone_out)

    def lookup_arrays(self) -> tuple[np.ndarray, ...]:
        """The packed zones the compiled lookup takes after the points (the compiled mission
        loop calls it directly): shape, bbox, circle, edge_start, edges, mu, beta."""
        p = self._packed
        return (p.shape, p.bbox, p.circle, p.edge_start, p.edges, p.mu, p.beta)

    def labelled_zones(self, most: int = 50) -> frozenset[int]:
        """Indices into ``zones`` of the zones the views label: all of them up to ``most``,
        else the ``most`` largest by bounding-box area (2000 labels took ~8 s to draw)."""
        if len(self.zones) <= most:
            return frozenset(range(len(self.zones)))
        area = [(b[2] - b[0]) * (b[3] - b[1]) for b in (z.bounds_m() for z in self.zones)]
        return frozenset(int(i) for i in np.argsort(area)[::-1][:most])

    def obstacles(self) -> tuple[Zone, ...]:
        """The zones of kind ``"obstacle"``, in file order."""
        return tuple(z for z in self.zones if z.kind == "obstacle")

    def clearance_m(self, xy_m: np.ndarray, radius_m: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Each rover's clearance to the obstacles: the distance from its body (a disc of
        ``radius_m``, its hull) to the nearest obstacle's outline (m; < 0: overlapping).

        Args:
            xy_m: (T, N, 2) positions (m); radius_m: (N,) hull radii (m).

        Returns:
            (clearance, nearest): (T, N) clearance (m; inf without obstacles) and the index
            into :meth:`obstacles` of the nearest obstacle (-1 without obstacles).
        """
        xy = np.asarray(xy_m, dtype=np.float64)
        best = np.full(xy.shape[:-1], np.inf)
        nearest = np.full(xy.shape[:-1], -1, dtype=np.int64)
        for i, z in enumerate(self.obstacles()):
            d = _distance_to_zone(z, xy)
            closer = d < best
            best[closer], nearest[closer] = d[closer], i
        return best - np.asarray(radius_m, dtype=np.float64), nearest

    def smallest_clearance(self, xy_m: np.ndarray, radius_m: np.ndarray
                           ) -> list[tuple[float, str, int]]:
        """Per rover, its smallest :meth:`clearance_m` over the rows of ``xy_m`` (T, N, 2):
        (clearance (m), the obstacle's name, the row); [] without obstacles or rows."""
        if not self.obstacles() or len(xy_m) == 0:
            return []
        c, near = self.clearance_m(xy_m, radius_m)
        rows = np.argmin(c, axis=0)
        names = [z.name for z in self.obstacles()]
        return [(float(c[j, i]), names[near[j, i]], int(j)) for i, j in enumerate(rows)]

    def bounds_m(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) over all zones (m); (0, 0, 0, 0) if there are none."""
        if not self.zones:
            return 0.0, 0.0, 0.0, 0.0
        b = np.array([z.bounds_m() for z in self.zones])
        return (float(b[:, 0].min()), float(b[:, 1].min()),
                float(b[:, 2].max()), float(b[:, 3].max()))

    def to_dict(self) -> dict:
        """The resolved map in the file format; ``terrain_from_dict`` reads it back.

        Rectangles stay rectangles, polygons are written counter-clockwise as
        closed rings and obstacles get explicit mu, beta_s_per_m and height_m.
        The dict is JSON- and TOML-serialisable.
        """
        d: dict[str, Any] = {}
        if self.name:
            d["name"] = self.name
        if self.description:
            d["description"] = self.description
        d["default"] = self.default.to_dict()
        d["zones"] = [z.to_dict() for z in self.zones]
        if self.elevation is not None:
            d["elevation"] = self.elevation.to_dict()
        return d


# --------------------------------------------------------------------------------------------
# The lookup: one compiled loop over the points (numba)
# --------------------------------------------------------------------------------------------


def _distance_to_zone(z: Zone, xy: np.ndarray) -> np.ndarray:
    """Signed distance (m) from points (..., 2) to a circle's or convex polygon's outline
    (< 0 inside)."""
    if z.shape == "circle":
        c = np.asarray(z.center_m)
        return np.hypot(xy[..., 0] - c[0], xy[..., 1] - c[1]) - cast(float, z.radius_m)
    v = cast(np.ndarray, z.vertices_m)
    a, b = v, np.roll(v, -1, axis=0)  # the edges, counter-clockwise
    ab = b - a
    p = xy[..., None, :] - a  # (..., K, 2)
    t = np.clip((p * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    gap = p - t[..., None] * ab
    dist = np.hypot(gap[..., 0], gap[..., 1]).min(axis=-1)
    inside = ((ab[:, 0] * p[..., 1] - ab[:, 1] * p[..., 0]) >= 0.0).all(axis=-1)  # convex
    return np.where(inside, -dist, dist)


@njit_hot
def _lookup_kernel(xy: np.ndarray, shape: np.ndarray, bbox: np.ndarray, circle: np.ndarray,
                   edge_start: np.ndarray, edges: np.ndarray, mu_z: np.ndarray,
                   beta_z: np.ndarray, mu_out: np.ndarray, beta_out: np.ndarray,
                   zone_out: np.ndarray) -> None:
    nz = shape.shape[0]
    for i in range(xy.shape[0]):
        px, py = xy[i, 0], xy[i, 1]
        hit = 0
        for z in range(nz - 1, -1, -1):  # painter's rule: the last zone wins
            if not (bbox[z, 0] <= px <= bbox[z, 2] and bbox[z, 1] <= py <= bbox[z, 3]):
                continue  # also every non-finite position
            if shape[z] == 1:  # circle: d^2 <= r^2
                dx, dy = px - circle[z, 0], py - circle[z, 1]
                inside = dx * dx + dy * dy <= circle[z, 2] * circle[z, 2]
            else:  # polygon: half-open ray casting towards +x
                inside = False
                for k in range(edge_start[z], edge_start[z + 1]):
                    x1, y1, x2, y2 = edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3]
                    if (y1 > py) != (y2 > py):
                        if px < x1 + (py - y1) * (x2 - x1) / (y2 - y1):
                            inside = not inside
            if inside:
                hit = z + 1
                break
        zone_out[i] = hit
        mu_out[i] = mu_z[hit]
        beta_out[i] = beta_z[hit]


class _Packed:
    """A map's zones as flat arrays for the kernel (built once per map)."""

    def __init__(self, default: Zone, zones: tuple[Zone, ...]) -> None:
        nz = len(zones)
        self.shape = np.zeros(nz, dtype=np.int64)
        self.bbox = np.zeros((nz, 4))
        self.circle = np.zeros((nz, 3))
        starts, edges = [0], []
        for z, zone in enumerate(zones):
            self.bbox[z] = zone.bounds_m()
            if zone.shape == "circle":
                self.shape[z] = 1
                self.circle[z] = (*cast("tuple[float, float]", zone.center_m), zone.radius_m)
                starts.append(starts[-1])
            else:
                v = np.asarray(zone.vertices_m, dtype=np.float64)
                edges.append(np.c_[v, np.roll(v, -1, axis=0)])
                starts.append(starts[-1] + len(v))
        self.edge_start = np.asarray(starts, dtype=np.int64)
        self.edges = np.concatenate(edges) if edges else np.zeros((0, 4))
        self.mu = np.array([default.mu] + [z.mu for z in zones], dtype=np.float64)
        self.beta = np.array([default.beta_s_per_m] + [z.beta_s_per_m for z in zones],
                             dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Parsing and validation
# --------------------------------------------------------------------------------------------


def _show(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def _suggest(key: str, valid: tuple[str, ...]) -> str:
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
    if not close:
        close = [v for v in valid if v.startswith(key) or key.startswith(v)][:1]
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_unknown(table: dict, valid: tuple[str, ...], file: str, path: str, label: str) -> None:
    for key in table:
        if key not in valid:
            sub = f"{path}.{key}" if path else str(key)
            raise InputError(file, sub, f"{label}unknown key {key!r}{_suggest(str(key), valid)}; "
                                        f"allowed keys: {', '.join(valid)}")


def _number(value: Any, file: str, key: str, label: str, what: str,
            limit: float = math.inf) -> float:
    """A finite real number with ``abs(x) <= limit`` (bool and strings rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(file, key, f"{label}{what} must be a number, got {_show(value)}")
    try:
        x = float(value)
    except OverflowError:
        raise InputError(file, key, f"{label}{what} is too large: {value}") from None
    if not math.isfinite(x):
        raise InputError(file, key, f"{label}{what} must be finite, got {x}")
    if abs(x) > limit:
        raise InputError(file, key, f"{label}{what} must be within +-{limit:g}, got {x}")
    return x


def _nonneg(value: Any, file: str, key: str, label: str, what: str) -> float:
    x = _number(value, file, key, label, what)
    if x < 0.0:
        raise InputError(file, key, f"{label}{what} must be >= 0, got {x}")
    return x


def _positive(value: Any, file: str, key: str, label: str, what: str,
              limit: float = math.inf) -> float:
    x = _number(value, file, key, label, what, limit)
    if not x > 0.0:
        raise InputError(file, key, f"{label}{what} must be > 0, got {x}")
    return x


def _pair(value: Any, file: str, key: str, label: str, what: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise InputError(file, key, f"{label}{what} must be a pair [x, y] of numbers, "
                                    f"got {_show(value)}")
    return (_number(value[0], file, f"{key}[0]", label, what, _MAX_COORD_M),
            _number(value[1], file, f"{key}[1]", label, what, _MAX_COORD_M))


def _string(value: Any, file: str, key: str, label: str, what: str) -> str:
    if not isinstance(value, str):
        raise InputError(file, key, f"{label}{what} must be a string, got {_show(value)}")
    return value


def _choice(table: dict, key: str, options: tuple[str, ...], file: str, path: str,
            label: str) -> str:
    """A required key whose value is one of ``options`` (``kind``, ``shape``)."""
    if key not in table:
        raise InputError(file, f"{path}.{key}", f"{label}missing required key '{key}' "
                                                f"(one of: {', '.join(options)})")
    value = table[key]
    if not isinstance(value, str) or value not in options:
        raise InputError(file, f"{path}.{key}", f"{label}unknown {key} {value!r}; "
                                                f"allowed {key}s: {', '.join(options)}")
    return value


def _kind(table: dict, file: str, path: str, label: str) -> str:
    return _choice(table, "kind", KINDS, file, path, label)


def _label(table: dict, what: str) -> str:
    """Message prefix naming the zone, if it has a usable name."""
    name = table.get("name")
    return f"{what} {name!r}: " if isinstance(name, str) and name.strip() else ""


def _name(table: dict, file: str, path: str) -> str:
    if "name" not in table:
        raise InputError(file, f"{path}.name", "missing required key 'name'")
    name = _string(table["name"], file, f"{path}.name", "", "name")
    if not name.strip():
        raise InputError(file, f"{path}.name", "name must not be empty")
    return name


def _parse_default(raw: Any, file: str) -> Zone:
    if not isinstance(raw, dict):
        raise InputError(file, "default", f"must be a table ([default]), got {_show(raw)}")
    label = _label(raw, "default zone")
    for key in raw:
        if key in _ALL_ZONE_KEYS and key not in _DEFAULT_KEYS:
            raise InputError(file, f"default.{key}",
                             f"{label}the default zone covers the whole plane and has no shape; "
                             f"remove {key!r} (allowed keys: {', '.join(_DEFAULT_KEYS)})")
    _check_unknown(raw, _DEFAULT_KEYS, file, "default", label)
    name = _name(raw, file, "default")
    kind = _kind(raw, file, "default", label)
    if kind == "obstacle":
        raise InputError(file, "default.kind", f"{label}the default zone cannot be an obstacle")
    vals = {}
    for key in ("mu", "beta_s_per_m"):
        if key not in raw:
            raise InputError(file, f"default.{key}", f"{label}missing required key {key!r}")
        vals[key] = _nonneg(raw[key], file, f"default.{key}", label, key)
    return Zone(name=name, kind=kind, mu=vals["mu"], beta_s_per_m=vals["beta_s_per_m"],
                shape="default")


def _parse_vertices(value: Any, file: str, key: str, label: str) -> np.ndarray:
    """Closed ring -> (K, 2) vertices without the repeated last one, input order."""
    if not isinstance(value, (list, tuple)):
        raise InputError(file, key, f"{label}vertices_m must be a list of [x, y] pairs, "
                                    f"got {_show(value)}")
    if len(value) > MAX_POLYGON_VERTICES:
        raise InputError(file, key, f"{label}{len(value)} vertices, more than the "
                         f"{MAX_POLYGON_VERTICES} a polygon may have (its checks take ~2 s "
                         "there): simplify the outline or split the zone")
    pts = [_pair(p, file, f"{key}[{i}]", label, "vertex") for i, p in enumerate(value)]
    if len(pts) >= 2 and pts[0] != pts[-1]:
        raise InputError(file, key, f"{label}unclosed polygon: the last vertex {list(pts[-1])} "
                                    f"must repeat the first {list(pts[0])} (closed ring)")
    ring = pts[:-1] if len(pts) >= 2 else pts
    if len(set(ring)) < 3:
        raise InputError(file, key, f"{label}too few vertices: a polygon needs at least 3 "
                                    f"distinct vertices, got {len(set(ring))}")
    for i in range(len(ring)):
        if ring[i] == ring[(i + 1) % len(ring)]:
            raise InputError(file, key, f"{label}vertices {i} and {(i + 1) % len(ring)} are "
                                        f"identical (zero-length edge)")
    return np.array(ring, dtype=np.float64)


def _signed_area(v: np.ndarray) -> float:
    w = np.roll(v, -1, axis=0)
    return 0.5 * float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))


def _first_intersection(v: np.ndarray) -> tuple[int, int] | None:
    """First pair (i, j) of non-adjacent edges that touch or cross, or None.

    Edge i runs from vertex i to vertex i+1 (mod K). Closed-segment test
    including collinear overlaps and touching endpoints.
    """
    k = v.shape[0]
    a = v
    b = np.roll(v, -1, axis=0)

    def orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - \
            (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

    def on_seg(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return ((np.minimum(p[..., 0], q[..., 0]) <= r[..., 0])
                & (r[..., 0] <= np.maximum(p[..., 0], q[..., 0]))
                & (np.minimum(p[..., 1], q[..., 1]) <= r[..., 1])
                & (r[..., 1] <= np.maximum(p[..., 1], q[..., 1])))

    def hits(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Which of the edge pairs (i, j) touch or cross (bool)."""
        ai, bi, cj, dj = a[i], b[i], a[j], b[j]
        d1 = orient(cj, dj, ai)
        d2 = orient(cj, dj, bi)
        d3 = orient(ai, bi, cj)
        d4 = orient(ai, bi, dj)
        proper = (((d1 > 0) & (d2 < 0)) | ((d1 < 0) & (d2 > 0))) & \
            (((d3 > 0) & (d4 < 0)) | ((d3 < 0) & (d4 > 0)))
        touch = ((d1 == 0) & on_seg(cj, dj, ai)) | ((d2 == 0) & on_seg(cj, dj, bi)) | \
            ((d3 == 0) & on_seg(ai, bi, cj)) | ((d4 == 0) & on_seg(ai, bi, dj))
        return proper | touch

    # Candidates: the pairs of edges whose bounding boxes share a cell of a uniform grid of
    # about one edge per cell (two edges that touch share the cell of a common point), so a
    # simple polygon of k edges costs ~O(k), not the O(k^2) of every pair (issue 18: 224 s
    # for 20 000 vertices). Pairs i < j with j >= i + 2, except (0, k - 1) which share
    # vertex 0; the first hit is the lowest i, then the lowest j, as over every pair.
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    x0, y0 = float(lo[:, 0].min()), float(lo[:, 1].min())
    span = max(float(hi[:, 0].max()) - x0, float(hi[:, 1].max()) - y0, 1e-300)
    n = max(1, int(math.sqrt(k)))
    cell = span / n
    c_lo = np.clip(((lo - (x0, y0)) / cell).astype(np.int64), 0, n - 1)
    c_hi = np.clip(((hi - (x0, y0)) / cell).astype(np.int64), 0, n - 1)
    counts = (c_hi[:, 0] - c_lo[:, 0] + 1) * (c_hi[:, 1] - c_lo[:, 1] + 1)
    edge = np.repeat(np.arange(k), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    local = np.arange(edge.size) - first  # the cell's index inside its edge's box
    w = (c_hi[:, 0] - c_lo[:, 0] + 1)[edge]
    cx, cy = c_lo[edge, 0] + local % w, c_lo[edge, 1] + local // w
    cell_id = cy * n + cx
    order = np.lexsort((edge, cell_id))
    cell_id, edge = cell_id[order], edge[order]
    starts = np.flatnonzero(np.r_[True, cell_id[1:] != cell_id[:-1]])
    sizes = np.diff(np.r_[starts, cell_id.size])
    pi, pj = [], []
    for sz in sorted(set(sizes[sizes > 1].tolist())):  # the cells of each size at once
        groups = edge[starts[sizes == sz][:, None] + np.arange(sz)]  # (cells, sz)
        u, v_ = np.triu_indices(sz, 1)
        pi.append(groups[:, u].ravel())
        pj.append(groups[:, v_].ravel())
    if not pi:
        return None
    key_ij = np.sort(np.concatenate(pi) * k + np.concatenate(pj))  # (sorted: i, then j)
    key_ij = key_ij[np.r_[True, key_ij[1:] != key_ij[:-1]]]
    ii, jj = key_ij // k, key_ij % k
    keep = (jj >= ii + 2) & ~((ii == 0) & (jj == k - 1))
    ii, jj = ii[keep], jj[keep]
    bad = np.flatnonzero(hits(ii, jj))
    return (int(ii[bad[0]]), int(jj[bad[0]])) if bad.size else None  # (sorted by i, then j)


def _check_polygon(v: np.ndarray, file: str, key: str, label: str, convex: bool) -> np.ndarray:
    """Validate a ring (input order); return it counter-clockwise."""
    k = v.shape[0]
    extent = float(np.max(np.ptp(v, axis=0)))
    far = v[int(np.argmax(np.sum((v - v[0]) ** 2, axis=1)))] - v[0]
    rel = v - v[0]
    cross = rel[:, 0] * far[1] - rel[:, 1] * far[0]
    if float(np.max(np.abs(cross))) <= 1e-12 * float(far @ far):
        raise InputError(file, key, f"{label}zero area: all vertices are collinear")
    hit = _first_intersection(v)
    if hit is not None:
        i, j = hit
        raise InputError(file, key, f"{label}self-intersecting polygon: edge {i} (vertices {i}-"
                                    f"{(i + 1) % k}) and edge {j} (vertices {j}-{(j + 1) % k}) "
                                    f"intersect or touch")
    area = _signed_area(v)
    if abs(area) <= 1e-12 * extent * extent:
        raise InputError(file, key, f"{label}zero area")
    if area < 0.0:
        v = v[::-1].copy()
    if convex:
        e = np.roll(v, -1, axis=0) - v
        en = np.roll(e, -1, axis=0)
        turn = e[:, 0] * en[:, 1] - e[:, 1] * en[:, 0]
        if float(turn.min()) < -1e-12 * extent * extent:
            raise InputError(file, key, f"{label}obstacle polygons must be convex (they become "
                                        f"convex collision meshes); split it into convex parts")
    return v


def _rectangle_vertices(center: tuple[float, float], size: tuple[float, float],
                        angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    hw, hh = 0.5 * size[0], 0.5 * size[1]
    corners = ((-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh))
    return np.array([(center[0] + c * lx - s * ly, center[1] + s * lx + c * ly)
                     for lx, ly in corners], dtype=np.float64)


def _parse_zone(raw: Any, file: str, path: str, default: Zone) -> Zone:
    if not isinstance(raw, dict):
        raise InputError(file, path, f"each zone must be a table ([[zones]]), got {_show(raw)}")
    label = _label(raw, "zone")
    _check_unknown(raw, _ALL_ZONE_KEYS, file, path, label)
    name = _name(raw, file, path)
    kind = _kind(raw, file, path, label)
    shape = _choice(raw, "shape", SHAPES, file, path, label)
    allowed = _COMMON_ZONE_KEYS + _SHAPE_KEYS[shape]
    for key in raw:
        if key not in allowed:
            raise InputError(file, f"{path}.{key}",
                             f"{label}key {key!r} does not apply to shape {shape!r} "
                             f"(shape keys: {', '.join(_SHAPE_KEYS[shape])})")
    if "height_m" in raw and kind != "obstacle":
        raise InputError(file, f"{path}.height_m",
                         f"{label}height_m applies only to kind 'obstacle', not {kind!r}")
    for key in _REQUIRED_SHAPE_KEYS[shape]:
        if key not in raw:
            raise InputError(file, f"{path}.{key}",
                             f"{label}missing required key {key!r} for shape {shape!r}")
    vals = {}
    for key, fallback in (("mu", default.mu), ("beta_s_per_m", default.beta_s_per_m)):
        if key in raw:
            vals[key] = _nonneg(raw[key], file, f"{path}.{key}", label, key)
        elif kind == "obstacle":
            vals[key] = fallback
        else:
            raise InputError(file, f"{path}.{key}", f"{label}missing required key {key!r} "
                                                    f"(only obstacles may omit it)")
    height = 0.0
    if kind == "obstacle":
        height = DEFAULT_OBSTACLE_HEIGHT_M
        if "height_m" in raw:
            height = _positive(raw["height_m"], file, f"{path}.height_m", label, "height_m",
                               _MAX_COORD_M)
    common: dict[str, Any] = {"name": name, "kind": kind, "mu": vals["mu"],
                              "beta_s_per_m": vals["beta_s_per_m"], "shape": shape, "height_m": height}
    if shape == "circle":
        center = _pair(raw["center_m"], file, f"{path}.center_m", label, "center_m")
        radius = _positive(raw["radius_m"], file, f"{path}.radius_m", label, "radius_m",
                           _MAX_COORD_M)
        return Zone(center_m=center, radius_m=radius, **common)
    if shape == "rectangle":
        center = _pair(raw["center_m"], file, f"{path}.center_m", label, "center_m")
        sk = f"{path}.size_m"
        size = _pair(raw["size_m"], file, sk, label, "size_m")
        for i, s in enumerate(size):
            if not s > 0.0:
                raise InputError(file, f"{sk}[{i}]", f"{label}size_m must be > 0, got {s}")
        angle = 0.0
        if "angle_deg" in raw:
            angle = _number(raw["angle_deg"], file, f"{path}.angle_deg", label, "angle_deg")
        verts = _rectangle_vertices(center, size, angle)
        verts.flags.writeable = False
        return Zone(vertices_m=verts, center_m=center, size_m=size, angle_deg=angle, **common)
    key = f"{path}.vertices_m"
    ring = _parse_vertices(raw["vertices_m"], file, key, label)
    verts = _check_polygon(ring, file, key, label, convex=kind == "obstacle")
    verts.flags.writeable = False
    return Zone(vertices_m=verts, **common)


def terrain_from_dict(data: dict, source: str = "<dict>") -> TerrainMap:
    """Validate a parsed terrain map (the file format as a dict) and build it.

    Args:
        data: the parsed TOML/JSON document.
        source: the file name used in error messages.

    Raises:
        InputError: naming ``source``, the key path and what is wrong.
    """
    file = str(source)
    if not isinstance(data, dict):
        raise InputError(file, "", f"a terrain map must be a table/object, got {_show(data)}")
    _check_unknown(data, _TOP_KEYS, file, "", "")
    title = _string(data["name"], file, "name", "", "name") if "name" in data else ""
    desc = (_string(data["description"], file, "description", "", "description")
            if "description" in data else "")
    if "default" not in data:
        raise InputError(file, "default", "missing required table [default] (the zone "
                                          "everywhere no other zone covers)")
    default = _parse_default(data["default"], file)
    raw_zones = data.get("zones", [])
    if not isinstance(raw_zones, (list, tuple)):
        raise InputError(file, "zones", f"zones must be an array of tables ([[zones]]), "
                                        f"got {_show(raw_zones)}")
    zones = []
    seen = {default.name: "default"}
    for i, raw in enumerate(raw_zones):
        path = f"zones[{i}]"
        zone = _parse_zone(raw, file, path, default)
        if zone.name in seen:
            raise InputError(file, f"{path}.name", f"duplicate zone name {zone.name!r} "
                                                   f"(already used by {seen[zone.name]})")
        seen[zone.name] = path
        zones.append(zone)
    elevation = _parse_elevation(data["elevation"], file) if "elevation" in data else None
    if elevation is not None and len(elevation.ramps) + (elevation.grid_m is not None) > 1:
        _check_combined_grade(elevation, zones, file)
    return TerrainMap(default=default, zones=tuple(zones), source=file, name=title,
                      description=desc, elevation=elevation)


def _parse_elevation(raw: Any, file: str) -> Elevation:
    """``[elevation]``: ramps and/or a grid (docs/terrain-maps.md, "Elevation")."""
    if not isinstance(raw, dict):
        raise InputError(file, "elevation", f"elevation must be a table, got {_show(raw)}")
    _check_unknown(raw, _ELEVATION_KEYS, file, "elevation", "")
    ramps_raw = raw.get("ramps", [])
    if not isinstance(ramps_raw, (list, tuple)):
        raise InputError(file, "elevation.ramps", f"ramps must be an array of tables "
                         f"([[elevation.ramps]]), got {_show(ramps_raw)}")
    ramps, seen = [], set()
    for i, r in enumerate(ramps_raw):
        path = f"elevation.ramps[{i}]"
        if not isinstance(r, dict):
            raise InputError(file, path, f"a ramp must be a table, got {_show(r)}")
        _check_unknown(r, _RAMP_KEYS, file, path, "")
        name = _name(r, file, path)
        if name in seen:
            raise InputError(file, f"{path}.name", f"duplicate ramp name {name!r}")
        seen.add(name)
        label = f"ramp {name!r}: "
        for key in ("start_m", "uphill_deg", "length_m"):
            if key not in r:
                raise InputError(file, f"{path}.{key}", f"{label}missing required key '{key}'")
        if ("grade_deg" in r) == ("grade_pct" in r):
            raise InputError(file, f"{path}.grade_deg", f"{label}give exactly one of grade_deg "
                             "and grade_pct (rise over run, %)")
        if "grade_deg" in r:
            key, grade = f"{path}.grade_deg", _number(r["grade_deg"], file, f"{path}.grade_deg",
                                                      label, "grade_deg")
        else:
            key = f"{path}.grade_pct"
            pct = _number(r["grade_pct"], file, key, label, "grade_pct", 1e6)
            grade = math.degrees(math.atan(pct / 100.0))
        if not abs(grade) < MAX_GRADE_DEG:
            raise InputError(file, key, f"{label}a grade of {grade:g} deg is at or beyond "
                             f"+-{MAX_GRADE_DEG:g} deg (the slope model is for ground a rover "
                             "drives on, docs/physics.md)")
        ramps.append(Ramp(name, _pair(r["start_m"], file, f"{path}.start_m", label, "start_m"),
                          _number(r["uphill_deg"], file, f"{path}.uphill_deg", label,
                                  "uphill_deg", 1e6),
                          _positive(r["length_m"], file, f"{path}.length_m", label, "length_m",
                                    _MAX_COORD_M), grade))
    grid, grid_file = None, ""
    if "grid_m" in raw and "grid_file" in raw:
        raise InputError(file, "elevation.grid_file", "give grid_m (inline rows) or grid_file "
                         "(a .npy), not both")
    if "grid_m" in raw:
        rows = raw["grid_m"]
        if not (isinstance(rows, (list, tuple)) and rows
                and all(isinstance(row, (list, tuple)) for row in rows)):
            raise InputError(file, "elevation.grid_m", "grid_m must be a 2-D array of rows of "
                             f"heights (m), got {_show(rows)}")
        if len({len(row) for row in rows}) != 1:
            raise InputError(file, "elevation.grid_m", "every row of grid_m must have the same "
                             f"length, got {sorted({len(row) for row in rows})}")
        if len(rows) * len(rows[0]) > MAX_GRID_NODES:
            raise InputError(file, "elevation.grid_m", f"{len(rows)} x {len(rows[0])} nodes is "
                             f"more than the {MAX_GRID_NODES} allowed")
        grid = np.array([[_number(v, file, f"elevation.grid_m[{i}][{j}]", "", "a height",
                                  _MAX_COORD_M) for j, v in enumerate(row)]
                         for i, row in enumerate(rows)], dtype=np.float64)
    elif "grid_file" in raw:
        grid_file = _string(raw["grid_file"], file, "elevation.grid_file", "", "grid_file")
        grid = _load_grid(grid_file, file)
    if grid is not None:
        if grid.ndim != 2 or grid.shape[0] < 2 or grid.shape[1] < 2:
            raise InputError(file, "elevation.grid_m" if not grid_file else "elevation.grid_file",
                             f"the grid must be 2-D with at least 2 x 2 nodes, got shape "
                             f"{grid.shape}")
        if not np.all(np.isfinite(grid)):
            raise InputError(file, "elevation.grid_file" if grid_file else "elevation.grid_m",
                             "the grid has a NaN or infinite height")
        if "cell_m" not in raw:
            raise InputError(file, "elevation.cell_m", "a grid needs cell_m, its node spacing (m)")
        cell = _positive(raw["cell_m"], file, "elevation.cell_m", "", "cell_m", _MAX_COORD_M)
        steepest = max(float(np.abs(np.diff(grid, axis=0)).max()),
                       float(np.abs(np.diff(grid, axis=1)).max())) / cell
        if not math.degrees(math.atan(steepest)) < MAX_GRADE_DEG:
            raise InputError(file, "elevation.cell_m" if not grid_file else "elevation.grid_file",
                             f"the grid's steepest cell edge rises at "
                             f"{math.degrees(math.atan(steepest)):.1f} deg, at or beyond "
                             f"{MAX_GRADE_DEG:g} deg")
        origin = (_pair(raw["origin_m"], file, "elevation.origin_m", "", "origin_m")
                  if "origin_m" in raw else (0.0, 0.0))
        grid.flags.writeable = False
        return Elevation(tuple(ramps), grid, cell, origin, grid_file)
    for key in ("cell_m", "origin_m"):
        if key in raw:
            raise InputError(file, f"elevation.{key}", f"{key} belongs to a grid (grid_m or "
                             "grid_file), and there is none")
    return Elevation(tuple(ramps))


def _check_combined_grade(elev: Elevation, zones: list, file: str) -> None:
    """Ramps and a grid add up: the steepest grade of their sum, sampled on a lattice of at
    most 0.5 m (and 250 000 points) over the map's extent padded by 10 m, must stay below
    MAX_GRADE_DEG."""
    b = np.array([z.bounds_m() for z in zones] + elev.boxes_m(), dtype=float)
    x0, x1 = float(b[:, 0].min()) - 10.0, float(b[:, 2].max()) + 10.0
    y0, y1 = float(b[:, 1].min()) - 10.0, float(b[:, 3].max()) + 10.0
    step = max(0.5 if elev.grid_m is None else min(0.5, elev.cell_m / 2.0),
               math.sqrt((x1 - x0) * (y1 - y0) / 250_000.0))
    xx, yy = np.meshgrid(np.arange(x0, x1 + step, step), np.arange(y0, y1 + step, step))
    xy = np.c_[xx.ravel(), yy.ravel()]
    _, grad = elev.at(xy)
    steep = np.hypot(grad[:, 0], grad[:, 1])
    i = int(np.argmax(steep))
    deg = math.degrees(math.atan(float(steep[i])))
    if not deg < MAX_GRADE_DEG:
        raise InputError(file, "elevation", f"the ramps and the grid add up to a {deg:.1f} deg "
                         f"grade at ({xy[i, 0]:.1f}, {xy[i, 1]:.1f}) m, at or beyond "
                         f"{MAX_GRADE_DEG:g} deg")


def _load_grid(name: str, file: str) -> np.ndarray:
    """A .npy height grid, relative to the map file; its header is read first, so a grid
    beyond MAX_GRID_NODES is refused before its data are read."""
    base = Path(file).parent if file not in ("<dict>", "") else Path.cwd()
    path = base / name
    key = "elevation.grid_file"
    if not path.is_file():  # (a directory, a FIFO or a device is not a grid)
        raise InputError(file, key, f"{name}: not a regular file")
    try:
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                           else np.lib.format.read_array_header_2_0)
            shape, _, dtype = read_header(fh)
            if int(np.prod(shape)) > MAX_GRID_NODES:
                raise InputError(file, key, f"{name}: {shape} is more than the "
                                 f"{MAX_GRID_NODES} nodes allowed")
            if dtype.kind not in "fiu":
                raise InputError(file, key, f"{name}: heights must be numbers, got {dtype}")
            fh.seek(0)
            grid = np.asarray(np.load(fh, allow_pickle=False), dtype=np.float64)
    except InputError:
        raise
    except (OSError, ValueError) as exc:
        raise InputError(file, key, f"{name}: cannot read a .npy grid ({exc})") from None
    if not np.all(np.isfinite(grid)) or (grid.size and np.abs(grid).max() > _MAX_COORD_M):
        raise InputError(file, key, f"{name}: every height must be finite and within "
                         f"+-{_MAX_COORD_M:g} m")
    return grid


def load_terrain_map(path: str | os.PathLike) -> TerrainMap:
    """Read a terrain map from a TOML file (or JSON if the name ends in ``.json``).

    Raises:
        InputError: missing/unreadable file, syntax error or invalid content.
    """
    file = os.fspath(path)
    raw = read_input_bytes(file, "terrain map")
    try:
        if file.lower().endswith(".json"):
            data = json.loads(raw)
        else:
            data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise InputError(file, "", f"not UTF-8 text: {exc}") from None
    except json.JSONDecodeError as exc:
        raise InputError(file, "", f"JSON syntax error: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(file, "", f"TOML syntax error: {exc}") from None
    except RecursionError:
        raise InputError(file, "", "document is nested too deeply") from None
    return terrain_from_dict(data, source=file)


def uniform_terrain(mu: float, beta_s_per_m: float, name: str = "uniform") -> TerrainMap:
    """A map with only a default zone of kind ``"easy"`` (named ``name``).

    Args:
        mu: Coulomb coefficient (-), finite and >= 0.
        beta_s_per_m: viscous coefficient (s/m), finite and >= 0.
        name: zone and map name.
    """
    return terrain_from_dict({"name": name, "default": {
        "name": name, "kind": "easy", "mu": mu, "beta_s_per_m": beta_s_per_m}},
        source="<uniform_terrain>")
