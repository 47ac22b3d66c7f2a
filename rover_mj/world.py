"""Compose the MuJoCo world with ``mujoco.MjSpec``.

world.xml (ground, light, camera) + one attached copy of a rover model per rover
(name prefix ``"<rover name>/"``; each model file is loaded once and attached with
``copy_during_attach``) + terrain zones drawn as flat visual geoms (no collision)
+ obstacles as collision geoms that block rovers.

Rovers are attached grouped by model, so that each rover model's joints,
dofs and actuators are contiguous (its adapter then works on views).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import mujoco
import numpy as np

from .errors import InputError
from .paths import models_dir
from .route import is_route, plan_route, route_points
from .rovers import REGISTRY, RoverGroup
from .scenario import Scenario
from .terrain import TerrainMap, Zone

#: RGBA per zone kind (zones are drawn flat, a few mm above the ground)
KIND_RGBA = {
    "easy": (0.78, 0.62, 0.45, 1.0),
    "difficult": (0.85, 0.55, 0.15, 1.0),
    "saturating": (0.75, 0.25, 0.15, 1.0),
    "impassable": (0.25, 0.1, 0.1, 1.0),
    "obstacle": (0.35, 0.3, 0.28, 1.0),
}
ZONE_THICKNESS_M = 0.002  # visual zone slabs
OBSTACLE_CONTYPE, OBSTACLE_CONAFFINITY = 0, 6  # touched by chassis (bit 2) and wheels (bit 4)


@dataclass
class World:
    """A compiled world and the rover groups bound to it."""

    spec: Any  # mujoco.MjSpec (compiled)
    model: Any  # mujoco.MjModel
    data: Any  # mujoco.MjData
    rover_names: tuple[str, ...]  # fleet order (index 0 = leader)
    groups: list[tuple[RoverGroup, np.ndarray]]  # (group, fleet indices of its rovers)

    def to_xml(self) -> str:
        """The compiled world as MJCF (for archives)."""
        return self.spec.to_xml()


def triangulate(poly: np.ndarray) -> list[tuple[int, int, int]]:
    """Ear-clipping triangulation of a simple CCW polygon (K, 2) -> K-2 index triangles."""
    poly = np.asarray(poly, dtype=float)
    idx = list(range(len(poly)))
    tris: list[tuple[int, int, int]] = []
    while len(idx) > 3:
        p = poly[idx]
        prev, nxt = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
        # convex corners (CCW: positive cross product)
        convex = ((p[:, 0] - prev[:, 0]) * (nxt[:, 1] - prev[:, 1])
                  - (p[:, 1] - prev[:, 1]) * (nxt[:, 0] - prev[:, 0])) > 0
        for k in np.flatnonzero(convex):
            a, b, c = prev[k], p[k], nxt[k]
            others = np.delete(p, [(k - 1) % len(p), k, (k + 1) % len(p)], axis=0)

            def side(o, d, q=others):
                return (d[0] - o[0]) * (q[:, 1] - o[1]) - (d[1] - o[1]) * (q[:, 0] - o[0])

            if not np.any((side(a, b) >= 0) & (side(b, c) >= 0) & (side(c, a) >= 0)):
                n = len(idx)
                tris.append((idx[(k - 1) % n], idx[k], idx[(k + 1) % n]))
                idx.pop(k)
                break
        else:  # numerically degenerate remainder: fan it
            tris += [(idx[0], idx[i], idx[i + 1]) for i in range(1, len(idx) - 1)]
            return tris
    tris.append((idx[0], idx[1], idx[2]))
    return tris


def _prism_mesh(spec: Any, name: str, poly: np.ndarray, height: float) -> None:
    """A vertical prism over polygon ``poly`` (K, 2, CCW) from z=0 to z=height."""
    k = len(poly)
    verts = np.concatenate([np.c_[poly, np.zeros(k)], np.c_[poly, np.full(k, height)]])
    faces = []
    for a, b, c in triangulate(poly):
        faces += [(a + k, b + k, c + k), (a, c, b)]  # top up, bottom down
    for i in range(k):
        j = (i + 1) % k
        faces += [(i, j, j + k), (i, j + k, i + k)]
    spec.add_mesh(name=name, uservert=verts.ravel().tolist(),
                  userface=np.asarray(faces).ravel().tolist(),
                  inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)


def _add_zone_geom(spec: Any, zone: Zone, i: int, collide: bool, base_m: float = 0.0) -> None:
    """A zone's geom: an obstacle a collision body from ``base_m`` (its lowest ground, on a
    map with elevation) up its height; another zone a thin visual slab at the ground."""
    body = spec.worldbody
    rgba = list(KIND_RGBA.get(zone.kind, (0.5, 0.5, 0.5, 1.0)))
    if collide:
        h, z0, contype, conaff = zone.height_m, base_m, OBSTACLE_CONTYPE, OBSTACLE_CONAFFINITY
    else:
        rgba[3] = 0.9
        h, z0, contype, conaff = ZONE_THICKNESS_M, 0.0005 * i, 0, 0
    name = f"zone/{zone.name}"
    common = dict(name=name, rgba=rgba, contype=contype, conaffinity=conaff, group=1 if not collide else 0)
    if zone.shape == "circle":
        cx, cy = cast("tuple[float, float]", zone.center_m)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[zone.radius_m, h / 2, 0],
                      pos=[cx, cy, z0 + h / 2], condim=1, **common)
    else:
        mesh = f"zonemesh/{zone.name}"
        _prism_mesh(spec, mesh, np.asarray(zone.vertices_m), h)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh, pos=[0, 0, z0], condim=1, **common)


def _tilt_quat(gx: float, gy: float) -> list[float]:
    """The rotation (w, x, y, z) of +Z onto the ground's normal (-gx, -gy, 1) / |.|."""
    nx, ny, nz = -gx, -gy, 1.0
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / norm, ny / norm, nz / norm
    s = math.hypot(nx, ny)  # |ez x n| = sin(angle)
    if s < 1e-12:
        return [1.0, 0.0, 0.0, 0.0]
    half = 0.5 * math.atan2(s, nz)
    return [math.cos(half), -ny / s * math.sin(half), nx / s * math.sin(half), 0.0]


#: a map's elevation becomes a MuJoCo heightfield with samples this far apart (m) ...
HFIELD_CELL_M = 0.2
#: ... and at most this many per side (2001 x 2001 float32: 16 MB); a mission whose reach
#: needs more gets coarser samples, with a warning
HFIELD_MAX_SIDE = 2001


def _add_heightfield(spec: Any, terrain: TerrainMap, cx: float, cy: float, half: float) -> bool:
    """The map's elevation as an ``hfield`` geom that wheeled rovers drive on (contype 0,
    conaffinity 4, the ground plane's friction), covering the ground's square; the plane
    stays as a picture only. Returns False (and adds nothing) when the square is level."""
    assert terrain.elevation is not None
    n = min(HFIELD_MAX_SIDE, int(math.ceil(2.0 * half / HFIELD_CELL_M)) + 1)
    spacing = 2.0 * half / (n - 1)
    if spacing > 1.5 * HFIELD_CELL_M:
        import warnings

        from .errors import InputWarning

        warnings.warn(f"{terrain.source}: elevation: the heightfield for this mission's reach "
                      f"({2.0 * half:.0f} m square) is sampled every {spacing:.2f} m, coarser "
                      f"than {HFIELD_CELL_M:g} m (at most {HFIELD_MAX_SIDE} samples a side): "
                      "wheeled rovers drive on the coarser ground", InputWarning, stacklevel=3)
    xs, ys = cx + np.linspace(-half, half, n), cy + np.linspace(-half, half, n)
    xx, yy = np.meshgrid(xs, ys)  # row r at y = ys[r]: MjSpec's hfield rows run bottom to top
    h = terrain.elevation.at(np.c_[xx.ravel(), yy.ravel()])[0]
    lo, hi = float(h.min()), float(h.max())
    if hi - lo < 1e-9:
        return False
    spec.add_hfield(name="terrain", size=[half, half, hi - lo, 0.5], nrow=n, ncol=n,
                    userdata=((h - lo) / (hi - lo)).tolist())
    plane = spec.geom("ground")
    plane.conaffinity = 0
    spec.worldbody.add_geom(name="ground_hfield", type=mujoco.mjtGeom.mjGEOM_HFIELD,
                            hfieldname="terrain", pos=[cx, cy, lo], contype=0, conaffinity=4,
                            condim=3, friction=list(plane.friction), material="ground")
    return True


def prune_collision_bits(model: Any) -> int:
    """Zero the collision bits of every geom whose bits no other geom's bits can match;
    returns how many geoms were pruned.

    Such a geom can never touch anything: MuJoCo's bitmask filter rejects each of its pairs
    (contype_1 & conaffinity_2 or contype_2 & conaffinity_1, docs: "Collision detection").
    But MuJoCo only drops a body from its broadphase when the body's bits are all zero, so
    before that filter it swept and paired every such body with every other one whose box
    overlapped: a point mass's hull (contype 2) on a map without obstacles (the only geoms
    with conaffinity bit 2), and in a batch's world each fleet's rovers overlap every other
    fleet's copy of them. 100 fleets of 3 on such a map: the broadphase was 177 of 285 us
    of a bare ``mj_step``, with no contact ever found. The contacts, and so the run, are the
    same bit for bit (tests/test_world.py). The spec (``World.to_xml``) keeps the bits as
    written (a world built from it prunes them again), except those that
    :func:`pair_static_contacts` zeroed there.
    """
    ct = np.asarray(model.geom_contype, np.int64)
    ca = np.asarray(model.geom_conaffinity, np.int64)
    if ct.size == 0 or model.nflex:  # (flexes collide by their own bits: not pruned)
        return 0
    bits = 1 << np.arange(32, dtype=np.int64)
    has_ct, has_ca = (ct[:, None] & bits) != 0, (ca[:, None] & bits) != 0  # (G, 32)
    # a bit set by another geom than this one (a geom cannot touch itself): (G,) bit sets
    other_ct = ((has_ct.sum(axis=0)[None, :] - has_ct) > 0) @ bits
    other_ca = ((has_ca.sum(axis=0)[None, :] - has_ca) > 0) @ bits
    dead = ((ct & other_ca) == 0) & ((ca & other_ct) == 0) & ((ct != 0) | (ca != 0))
    if not dead.any():
        return 0
    body = np.asarray(model.geom_bodyid)
    body_ct, body_ca = _body_bits(model.nbody, body, ct), _body_bits(model.nbody, body, ca)
    if not (np.array_equal(body_ct, model.body_contype)
            and np.array_equal(body_ca, model.body_conaffinity)):
        return 0  # (a MuJoCo whose body bits are not its geoms' union: leave it as compiled)
    ct, ca = np.where(dead, 0, ct), np.where(dead, 0, ca)
    model.geom_contype[:], model.geom_conaffinity[:] = ct, ca
    model.body_contype[:] = _body_bits(model.nbody, body, ct)
    model.body_conaffinity[:] = _body_bits(model.nbody, body, ca)
    return int(dead.sum())


def _body_bits(nbody: int, body: np.ndarray, geom_bits: np.ndarray) -> np.ndarray:
    """A body's collision bits: the union of its geoms', as MuJoCo compiles them (nbody,)."""
    out = np.zeros(nbody, np.int64)
    np.bitwise_or.at(out, body, geom_bits)
    return out


#: at most this many world geoms a moving geom may touch for its contacts to be listed as
#: explicit pairs: each pair costs a bounding-sphere test every step (~15 ns)
MAX_STATIC_PARTNERS = 16


def pair_static_contacts(spec: Any, model: Any) -> int:
    """List the contacts of moving bodies that can touch only world geoms as explicit
    ``<pair>``s, and take those bodies out of MuJoCo's broadphase; returns the pairs added
    to ``spec`` (0: ``spec`` unchanged). ``model``: ``spec`` compiled.

    A point mass's hull can touch only the map's obstacles, which are world geoms. MuJoCo
    still sweeps every collidable body against every other one (the broadphase) before its
    bitmask filter drops each hull-hull pair: in a batch's world, where every fleet's rovers
    overlap every other fleet's copies of them, 8 fleets of the paper mission spent 7.6 of a
    bare step's 20.4 us on collisions that never happen. An explicit pair is tested every
    step with a bounding-sphere check, without the sweep. Each pair gets the parameters
    MuJoCo mixes for the dynamic contact, and the pairs are listed in the order MuJoCo sorts
    that body pair's contacts, so the contacts are the same, in the same order (tests/
    test_world.py checks a collision run and contact lists bit for bit). Done only where
    that is exact, geom by geom (a body leaves the broadphase only if all its geoms do):
    partners of the same priority with equal solref and solimp (their average is then the
    value itself, :func:`_same_mix`), no heightfield partner (MuJoCo lists its contacts
    last), named geoms, at most MAX_STATIC_PARTNERS partners; the world not at all with
    flexes, pairs or excludes written already, or the midphase off.

    The spec then holds the pairs and the zeroed bits: ``World.to_xml`` (``rover-mj world
    --xml``, an archive's ``model.xml``) writes the world as it runs. An obstacle added to
    that file by hand would need its pairs too; a scenario's map gets them from here.
    """
    if (model.nflex or model.npair or model.nexclude
            or model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MIDPHASE):
        return 0  # (without the midphase MuJoCo orders a body pair's contacts by geom id)
    ct = np.asarray(model.geom_contype, np.int64)
    ca = np.asarray(model.geom_conaffinity, np.int64)
    body = np.asarray(model.geom_bodyid)
    weld = np.asarray(model.body_weldid)[body]
    dofs = np.asarray(model.body_dofnum)[weld]
    # a moving geom: on a body with degrees of freedom (not welded to the world, not mocap)
    moving = np.flatnonzero((weld != 0) & (dofs > 0) & ((ct != 0) | (ca != 0)))
    if not np.any(body == 0) or moving.size == 0:
        return 0
    match = (((ct[moving, None] & ca[None, :]) | (ca[moving, None] & ct[None, :])) != 0)
    match[np.arange(moving.size), moving] = False
    pairs = []
    listed = set()
    for row, gid in enumerate(moving):
        g = int(gid)
        partners = np.flatnonzero(match[row])
        if np.any(body[partners] == body[g]):
            continue  # (its own body's geoms: never a contact, but not for explicit pairs)
        if np.any(body[partners] != 0):
            continue  # it may touch another body than the world's: it stays in the broadphase
        if np.any(model.geom_type[partners] == mujoco.mjtGeom.mjGEOM_HFIELD):
            continue  # (MuJoCo lists a heightfield's contacts after the others': not this order)
        if partners.size > MAX_STATIC_PARTNERS:
            continue  # (a test per pair and step: the sweep is cheaper)
        if not all(_same_mix(model, int(wid), g) for wid in partners):
            continue  # (the mix would not be exactly either geom's own: stays dynamic)
        listed.add(g)
        pairs += [(int(body[g]), int(wid), g) for wid in partners]
    # a body leaves the broadphase only if all its geoms did
    out = {b for b in {int(body[g]) for g in listed}
           if all(int(h) in listed for h in moving[body[moving] == b])}
    pairs = [p for p in pairs if p[0] in out]
    if not pairs:
        return 0
    names = {g: model.geom(g).name for _, w, g in pairs} | {w: model.geom(w).name for _, w, _ in pairs}
    if not all(names.values()):
        return 0
    # MuJoCo's order: by body pair, then (within one) by the contact's geoms, lower geom type
    # first (engine_collision_driver.c, contactcompare)
    def key(p):
        b, w, g = p
        first, second = (g, w) if model.geom_type[g] < model.geom_type[w] else (w, g)
        return b, first, second
    mix = (np.minimum if model.opt.fricmix == mujoco.mjtFricMix.mjFRICMIX_MIN
           else np.maximum)  # (geometric: only equal frictions, so either)
    for _b, w, g in sorted(pairs, key=key):
        pair = spec.add_pair()
        pair.geomname1, pair.geomname2 = names[w], names[g]
        pair.condim = int(max(model.geom_condim[w], model.geom_condim[g]))  # same priority: max
        fri = mix(model.geom_friction[w], model.geom_friction[g])
        pair.friction = [fri[0], fri[0], fri[1], fri[2], fri[2]]  # 3 -> 5, as MuJoCo expands
        pair.solref = list(model.geom_solref[g])  # (equal on both: their average)
        pair.solimp = list(model.geom_solimp[g])
        pair.margin = float(model.geom_margin[w] + model.geom_margin[g])  # margins and gaps add
        pair.gap = float(model.geom_gap[w] + model.geom_gap[g])
        pair.adhesion = 0.0
    for g in {g for b, _, g in pairs}:
        geom = spec.geom(names[g])
        geom.contype, geom.conaffinity = 0, 0
    return len(pairs)


def _same_mix(model: Any, a: int, b: int) -> bool:
    """Whether MuJoCo's mix of two geoms' contact parameters is exactly what
    :func:`pair_static_contacts` writes (docs: "Contact parameters"): the same priority,
    solref and solimp under ``solmix="average"`` (the average of two equal values is that
    value), friction mixed by ``max`` or ``min`` or equal, and no adhesion."""
    return bool(model.opt.solmix == mujoco.mjtSolMix.mjSOLMIX_AVERAGE
                and model.geom_priority[a] == model.geom_priority[b]
                and np.array_equal(model.geom_solref[a], model.geom_solref[b])
                and np.array_equal(model.geom_solimp[a], model.geom_solimp[b])
                and model.geom_adhesion[a] == 0.0 and model.geom_adhesion[b] == 0.0
                and (model.opt.fricmix != mujoco.mjtFricMix.mjFRICMIX_GEOMETRIC
                     or np.array_equal(model.geom_friction[a], model.geom_friction[b])))


def build_world(scenario: Scenario, terrain: TerrainMap, jacobian: Any = None) -> World:
    """Compose, compile and bind the world of ``scenario`` on ``terrain``.

    ``jacobian``: a ``mujoco.mjtJacobian`` to force (default: MuJoCo's auto, dense below 60
    dofs); a batch of fleets forces the mode each fleet would get alone (rover_mj.batch).
    """
    world = mujoco.MjSpec.from_file(str(models_dir() / "world.xml"))
    world.option.timestep = scenario.physics.dt_s
    if jacobian is not None:
        world.option.jacobian = jacobian
    world.option.gravity = [0.0, 0.0, -scenario.physics.g_m_s2]
    if all(r.model == "point_mass" for r in scenario.rovers):
        # Point masses meet constraints only against obstacles, one island at a time. MuJoCo
        # then decides between the warm start and the smooth acceleration on the whole
        # model's cost, so other fleets' free rovers in a batch's world changed a touching
        # rover's contact solution (by ~1e-11 m/s, docs/sweeps.md). Without the warm start
        # each island starts from the smooth acceleration, the same alone and in a batch;
        # the solve converges to the same tolerance, and costs nothing without a contact.
        world.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
    xmin, ymin, xmax, ymax = terrain.bounds_m()
    points = [r.start_xy_m for r in scenario.rovers]
    if is_route(scenario):  # the ground holds the planned route too (wheeled rovers need it)
        points += [tuple(p) for p in route_points(plan_route(scenario), step_m=1.0)]
    for x, y in points:
        xmin, ymin, xmax, ymax = min(xmin, x), min(ymin, y), max(xmax, x), max(ymax, y)
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    half = max(xmax - xmin, ymax - ymin) / 2 + 10.0
    ground = world.geom("ground")
    ground.size = [half, half, 0.1]
    ground.pos = [cx, cy, 0.0]
    cam = world.camera("overview")
    cam.pos = [cx, cy, 2.2 * half]

    elev = terrain.elevation
    wheeled = any(r.model != "point_mass" for r in scenario.rovers)
    # a wheeled rover drives on the map's elevation as a heightfield, under MuJoCo's gravity;
    # a point mass feels it through the plant (docs/physics.md, "Slopes")
    if elev is not None and wheeled:
        # off the heightfield a wheeled rover would fall: it covers every point the mission
        # could reach. A route's points are in ``points`` already: its followers stay
        # within the formation's size of it. A timed mission could go anywhere within its
        # fastest phase for the whole run, from any start.
        from .formations import formation_size_m, slots
        from .route import run_time_s

        n_f = len(scenario.rovers) - 1
        size = formation_size_m(*slots(scenario.formation, n_f)) if n_f else 0.0
        size = max([size] + [formation_size_m(*slots(ph.formation, n_f)) for ph in scenario.phases
                             if ph.formation is not None and n_f])
        reach = size if is_route(scenario) else (
            max((ph.speed_m_s or 0.0 for ph in scenario.phases), default=0.0) * run_time_s(scenario))
        half = max(half, reach + 10.0 + max(abs(x - cx) for x, _ in points),
                   reach + 10.0 + max(abs(y - cy) for _, y in points))
        ground.size = [half, half, 0.1]
    hfield = elev is not None and wheeled and _add_heightfield(world, terrain, cx, cy, half)
    for i, zone in enumerate(terrain.zones):
        base = 0.0
        if hfield and zone.kind == "obstacle":
            assert elev is not None
            base = float(elev.at(zone.outline_m(32))[0].min())  # standing on its lowest ground
        _add_zone_geom(world, zone, i + 1, collide=zone.kind == "obstacle", base_m=base)

    # one spec per rover model file; rovers attached grouped by (model, file)
    by_model: dict[tuple[str, str], list[int]] = {}
    for i, r in enumerate(scenario.rovers):
        path = str(REGISTRY[r.model].mjcf_path(r, scenario.base_dir))
        by_model.setdefault((r.model, path), []).append(i)
    for (model_name, path), members in by_model.items():
        adapter = REGISTRY[model_name]
        try:
            child = mujoco.MjSpec.from_file(path)
        except Exception as exc:  # noqa: BLE001 - MuJoCo raises ValueError with its message
            raise InputError(path, "", f"rover model does not load: {exc}") from None
        first = scenario.rovers[members[0]]
        adapter.check_names(child, first, path)
        world.copy_during_attach = True  # attach deep copies: one child spec, N rovers
        root = adapter.root_body(child, first)
        for i in members:
            r = scenario.rovers[i]
            z0, quat = 0.0, [1.0, 0.0, 0.0, 0.0]
            if hfield and elev is not None and r.model != "point_mass":
                # a wheeled rover starts on the heightfield, tilted with its grade (a point
                # mass stays planar: the plant gives it the slope, docs/physics.md)
                h, grad = elev.at(np.array([r.start_xy_m], float))
                z0, quat = float(h[0]), _tilt_quat(float(grad[0, 0]), float(grad[0, 1]))
            frame = world.worldbody.add_frame(pos=[r.start_xy_m[0], r.start_xy_m[1], z0],
                                              quat=quat)
            frame.attach_body(root, f"{r.name}/", "")
            adapter.configure(world, f"{r.name}/", r)
    try:
        model = world.compile()
    except Exception as exc:  # noqa: BLE001
        raise InputError(scenario.source, "", f"the world does not compile: {exc}") from None
    if pair_static_contacts(world, model):
        model = world.compile()  # (the same world, its static contacts as explicit pairs)
    prune_collision_bits(model)
    data = mujoco.MjData(model)
    groups = []
    for (model_name, _), members in by_model.items():
        rovers = [scenario.rovers[i] for i in members]
        group = REGISTRY[model_name].bind(
            model, data, [f"{r.name}/" for r in rovers], rovers, scenario.physics.g_m_s2
        )
        groups.append((group, np.asarray(members)))
    mujoco.mj_resetData(model, data)
    return World(world, model, data, tuple(r.name for r in scenario.rovers), groups)
