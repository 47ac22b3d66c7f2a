"""The composed world: attachment with prefixes, zones drawn, obstacles colliding, the map visible."""

from __future__ import annotations

import os

import mujoco
import numpy as np
import pytest

from rover_mj.paths import experiments_dir
from rover_mj.scenario import load_scenario
from rover_mj.sim import terrain_of
from rover_mj.world import KIND_RGBA, build_world

DEMO = experiments_dir() / "demo" / "scenario.toml"


@pytest.fixture(scope="module")
def demo_world():
    sc = load_scenario(DEMO)
    return sc, terrain_of(sc), build_world(sc, terrain_of(sc))


def test_rovers_attached_with_prefixes(demo_world):
    sc, _, w = demo_world
    m = w.model
    for r in sc.rovers:
        body = m.body(f"{r.name}/base")
        assert m.body_mass[body.id] == r.mass_kg
        for a in ("fx", "fy"):
            act = m.actuator(f"{r.name}/{a}")
            assert np.allclose(m.actuator_ctrlrange[act.id], [-r.f_max_n, r.f_max_n])
            assert np.allclose(m.actuator_forcerange[act.id], [-r.f_max_n, r.f_max_n])
            assert m.actuator_gear[act.id, 0] == 1.0
        assert np.allclose(m.body_pos[body.id, :2], r.start_xy_m)


def test_zones_are_visual_and_obstacles_collide(demo_world):
    _, tm, w = demo_world
    m = w.model
    for zone in tm.zones:
        g = m.geom(f"zone/{zone.name}")
        if zone.kind == "obstacle":  # every hull touches it: by its bits, or by a pair
            hulls = [i for i in range(m.ngeom) if m.geom(i).name.endswith("hull")]
            paired = {int(h) for w, h in zip(m.pair_geom1, m.pair_geom2, strict=True) if w == g.id}
            assert m.geom_contype[g.id] == 0 and (m.geom_conaffinity[g.id] & 2
                                                  or paired == set(hulls))
        else:
            assert m.geom_contype[g.id] == 0 and m.geom_conaffinity[g.id] == 0
        assert np.allclose(m.geom_rgba[g.id, :3], KIND_RGBA[zone.kind][:3])


def test_compiled_xml_round_trips_for_simulate(demo_world, tmp_path):
    # simulate / mujoco.viewer open the compiled world from its MJCF
    _, tm, w = demo_world
    path = tmp_path / "model.xml"
    path.write_text(w.to_xml())
    m2 = mujoco.MjModel.from_xml_path(str(path))
    assert m2.ngeom == w.model.ngeom and m2.nu == w.model.nu
    for zone in tm.zones:
        assert m2.geom(f"zone/{zone.name}").id >= 0


@pytest.mark.no_loop
@pytest.mark.skipif(os.environ.get("MUJOCO_GL", "egl") not in ("egl", "osmesa"),
                    reason="offscreen rendering needs MUJOCO_GL=egl or osmesa")
def test_map_is_visible_from_the_overview_camera(demo_world):
    _, tm, w = demo_world
    mujoco.mj_forward(w.model, w.data)
    try:
        renderer = mujoco.Renderer(w.model, 240, 320)
    except Exception as exc:  # noqa: BLE001 - no GL on this machine
        pytest.skip(f"no offscreen GL context: {exc}")
    cam = w.model.camera("overview")
    renderer.update_scene(w.data, camera="overview")
    img = renderer.render().astype(float)
    # project the crater's centre through the overview camera (looking straight down)
    crater = next(z for z in tm.zones if z.kind == "obstacle")
    patch = next(z for z in tm.zones if z.kind == "difficult")
    fovy = np.deg2rad(w.model.cam_fovy[cam.id])
    h, wpx = img.shape[:2]
    cam_pos = w.model.cam_pos[cam.id]

    def pixel(xy):
        scale = (h / 2) / (cam_pos[2] * np.tan(fovy / 2))
        return (int(h / 2 - (xy[1] - cam_pos[1]) * scale), int(wpx / 2 + (xy[0] - cam_pos[0]) * scale))

    ground = img[5, wpx // 2]
    r, c = pixel(crater.center_m)
    rp, cp = pixel(patch.center_m)
    # the crater (grey) and the difficult patch (orange) differ from the bare ground
    assert np.abs(img[r, c] - ground).max() > 30
    assert np.abs(img[rp, cp] - ground).max() > 30
    assert np.abs(img[r, c] - img[rp, cp]).max() > 30


def test_geoms_that_can_touch_nothing_lose_their_bits_and_nothing_else():
    """prune_collision_bits zeroes a geom's bits only when no other geom's bits match them
    (the bitmask filter would reject each of its pairs), and the bodies' bits follow."""
    from rover_mj.world import prune_collision_bits

    xml = """<mujoco><worldbody>
      <geom name="floor" type="plane" size="5 5 .1" contype="0" conaffinity="1"/>
      <body name="a" pos="0 0 1"><freejoint/><geom name="a" size=".1" contype="1" conaffinity="0"/></body>
      <body name="b" pos="1 0 1"><freejoint/><geom name="b" size=".1" contype="2" conaffinity="0"/>
        <geom name="b2" size=".1" pos="0 .3 0" contype="1" conaffinity="0"/></body>
      <body name="c" pos="2 0 1"><freejoint/><geom name="c" size=".1" contype="8" conaffinity="8"/></body>
      <body name="d" pos="3 0 1"><freejoint/><geom name="d" size=".1" contype="16" conaffinity="16"/></body>
      <body name="e" pos="4 0 1"><freejoint/><geom name="e" size=".1" contype="16" conaffinity="0"/></body>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    assert prune_collision_bits(m) == 2  # b (bit 2: nobody's affinity) and c (bit 8: only itself)
    bits = {m.geom(i).name: (int(m.geom_contype[i]), int(m.geom_conaffinity[i]))
            for i in range(m.ngeom)}
    assert bits == {"floor": (0, 1), "a": (1, 0), "b": (0, 0), "b2": (1, 0), "c": (0, 0),
                    "d": (16, 16), "e": (16, 0)}
    body = {m.body(i).name: (int(m.body_contype[i]), int(m.body_conaffinity[i]))
            for i in range(m.nbody)}
    assert body["b"] == (1, 0) and body["c"] == (0, 0) and body["d"] == (16, 16)
    assert prune_collision_bits(m) == 0  # (nothing left to prune)


@pytest.mark.parametrize("model", ["point_mass", "diff_drive"])
def test_a_world_without_obstacles_runs_bit_for_bit_as_compiled(model, monkeypatch):
    """On a map without obstacles a point mass's hull can touch nothing: its body leaves
    MuJoCo's broadphase. Wheeled rovers keep their tires' contacts with the ground. Either
    way every logged array and event is the one of the world with its bits as written."""
    import rover_mj.world as world_mod
    from rover_mj.scenario import scenario_from_dict
    from rover_mj.sim import Simulation
    from rover_mj.terrain import uniform_terrain

    sc = scenario_from_dict({
        "rovers": [{"name": f"r{i}", "model": model, "start_xy_m": [-1.5 * i, 0.3 * i]}
                   for i in range(3)],
        "phases": [{"kind": "straight", "duration_s": 1.0, "speed_m_s": 0.5},
                   {"kind": "turn", "duration_s": 1.0, "speed_m_s": 0.5, "turn_rate_rad_s": 0.3}]})
    tm = uniform_terrain(0.1, 0.07)
    pruned = Simulation(sc, terrain=tm)
    m = pruned.plant.model
    hulls = [i for i in range(m.ngeom) if m.geom(i).name.endswith("hull")]
    assert hulls and all(m.geom_contype[i] == 0 for i in hulls)
    if model == "point_mass":
        assert not m.body_contype.any() and not m.body_conaffinity.any()
    else:
        assert m.geom_contype.any() and m.geom_conaffinity.any()  # (tires and ground)
    a = pruned.run()
    monkeypatch.setattr(world_mod, "prune_collision_bits", lambda model: 0)
    plain = Simulation(sc, terrain=tm)
    assert any(plain.plant.model.geom_contype[i] for i in hulls)
    b = plain.run()
    if model == "diff_drive":
        assert plain.plant.data.ncon > 0  # (the comparison covers contacts)
    from test_batch import assert_same

    assert_same(a, b)


def test_contacts_with_obstacles_as_explicit_pairs_are_the_same_bit_for_bit(monkeypatch):
    """Point masses driving into a cylinder and a prism obstacle: their hulls leave the
    broadphase, their contacts become explicit pairs (rover_mj.world.pair_static_contacts),
    and every logged array and event is the one of the world as written, contacts included."""
    from test_batch import assert_same

    import rover_mj.world as world_mod
    from rover_mj.scenario import scenario_from_dict
    from rover_mj.sim import Simulation
    from rover_mj.terrain import terrain_from_dict

    sc = scenario_from_dict({
        "rovers": [{"name": f"r{i}", "start_xy_m": [0.0, 1.2 * i]} for i in range(3)],
        "formation": {"shape": "line", "spacing_m": 1.2},
        "phases": [{"kind": "straight", "duration_s": 6.0, "speed_m_s": 1.0}]})
    tm = terrain_from_dict({
        "default": {"name": "e", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07},
        # (north of every start: a rover starting inside an obstacle is refused)
        "zones": [{"name": "rock", "kind": "obstacle", "shape": "circle", "center_m": [0.0, 4.0],
                   "radius_m": 1.0, "height_m": 0.6},
                  {"name": "wall", "kind": "obstacle", "shape": "polygon", "height_m": 0.6,
                   "vertices_m": [[2.0, 4.0], [2.9, 4.0], [2.9, 5.0], [2.0, 5.0], [2.0, 4.0]]}]})
    paired = Simulation(sc, terrain=tm)
    m = paired.plant.model
    assert m.npair == 3 * 2 and not m.body_contype[1:].any()  # each hull with each obstacle
    a = paired.run()
    monkeypatch.setattr(world_mod, "pair_static_contacts", lambda spec, model: 0)
    monkeypatch.setattr(world_mod, "prune_collision_bits", lambda model: 0)
    plain = Simulation(sc, terrain=tm)
    assert plain.plant.model.npair == 0 and plain.plant.model.body_contype[1:].all()
    b = plain.run()
    hits = {e.rover for e in b.events if e.kind == "collision"}
    assert hits == {"r0", "r1", "r2"}, "the comparison covers contacts (rock and wall)"
    assert_same(a, b)


def test_rovers_that_may_touch_each_other_stay_in_the_broadphase():
    """Geoms whose bits match a moving geom (here: hulls that touch each other) keep them, and
    no pair is written: explicit pairs only stand in for contacts with the world's geoms."""
    from rover_mj.world import pair_static_contacts

    xml = """<mujoco><worldbody>
      <geom name="rock" type="cylinder" size=".5 .3" contype="0" conaffinity="2"/>
      <body name="a" pos="2 0 .3"><joint type="slide" axis="1 0 0"/>
        <geom name="a" size=".3" contype="2" conaffinity="2"/></body>
      <body name="b" pos="4 0 .3"><joint type="slide" axis="1 0 0"/>
        <geom name="b" size=".3" contype="2" conaffinity="0"/></body>
    </worldbody></mujoco>"""
    spec = mujoco.MjSpec.from_string(xml)
    m = spec.compile()
    assert pair_static_contacts(spec, m) == 0  # b may touch a (a moving geom): nothing moves
    spec2 = mujoco.MjSpec.from_string(xml.replace('contype="2" conaffinity="2"/>',
                                                  'contype="2" conaffinity="0"/>'))
    m2 = spec2.compile()
    assert pair_static_contacts(spec2, m2) == 2
    m3 = spec2.compile()
    assert m3.npair == 2 and not m3.geom_contype[1:].any() and not m3.body_contype[1:].any()


def _written_and_paired(xml: str):
    """(the model as written, the model with its static contacts paired and bits pruned,
    the pairs added) for an MJCF string."""
    from rover_mj.world import pair_static_contacts, prune_collision_bits

    written = mujoco.MjSpec.from_string(xml).compile()
    spec = mujoco.MjSpec.from_string(xml)
    n = pair_static_contacts(spec, spec.compile())
    paired = spec.compile()
    prune_collision_bits(paired)
    return written, paired, n


@pytest.mark.no_loop
def test_a_body_touching_several_world_geoms_gets_the_same_contacts_in_the_same_order():
    """A box (condim 3, its own friction) pressed into a mesh, a cylinder, a sphere and the
    ground at once, with margins: the paired world's contact list (geoms, positions, frames,
    distances, parameters) and state equal the dynamic world's, step by step, bit for bit."""
    xml = """<mujoco><option gravity="0 0 -9.81"/>
      <asset><mesh name="m" vertex="0 0 0  1 0 0  0 1 0  0 0 1  1 1 0  1 0 1  0 1 1  1 1 1"/></asset>
      <worldbody>
        <geom name="ground" type="plane" size="5 5 .1" friction="0.8 0.01 0.001" contype="0" conaffinity="1"/>
        <geom name="wall" type="mesh" mesh="m" pos="0.24 -0.5 0" contype="0" conaffinity="1" margin="0.01"/>
        <geom name="post" type="cylinder" size=".2 .3" pos="-0.44 0 .3" contype="0" conaffinity="1"/>
        <geom name="ball" type="sphere" size=".15" pos="0 0.39 .15" contype="0" conaffinity="1"
              friction="1.3 0.02 0.002"/>
        <body name="box" pos="0 0 .25"><freejoint/>
          <geom name="box" type="box" size=".25 .25 .25" condim="3" friction="0.5 0.005 0.0001"
                contype="1" conaffinity="0" margin="0.005"/></body>
      </worldbody></mujoco>"""
    written, paired, n = _written_and_paired(xml)
    assert n == 4 and paired.npair == 4 and paired.body_contype[1] == 0
    d0, d1 = mujoco.MjData(written), mujoco.MjData(paired)
    d0.qvel[:3] = d1.qvel[:3] = [0.0, 0.3, 0.0]  # wedged between the wall and the post
    most = 0
    for _ in range(300):
        mujoco.mj_step(written, d0)
        mujoco.mj_step(paired, d1)
        assert d0.ncon == d1.ncon
        most = max(most, len({int(c.geom[0]) for c in d0.contact}
                             | {int(c.geom[1]) for c in d0.contact}) - 1)
        for c0, c1 in zip(d0.contact, d1.contact, strict=True):
            assert (list(c0.geom), c0.dim) == (list(c1.geom), c1.dim)
            for f in ("pos", "frame", "dist", "friction", "solref", "solimp", "includemargin"):
                assert np.array_equal(getattr(c0, f), getattr(c1, f)), f
        assert np.array_equal(d0.qpos, d1.qpos) and np.array_equal(d0.qvel, d1.qvel)
    assert most == 4, "the box touches the four world geoms at once"


def test_heightfields_jointless_bodies_and_mocap_bodies_keep_their_dynamic_contacts():
    """Not paired: a geom that may touch a heightfield (MuJoCo lists those contacts last),
    a body welded to the world or a mocap body (no degrees of freedom: MuJoCo never tests
    it against the world), a world with the midphase off."""
    hfield = """<mujoco><asset><hfield name="h" nrow="4" ncol="4" size="2 2 .2 .1"/></asset>
      <worldbody><geom name="h" type="hfield" hfield="h" contype="0" conaffinity="1"/>
        <geom name="rock" type="box" size=".2 .2 .2" pos="1 0 .2" contype="0" conaffinity="1"/>
        <body name="b" pos="0 0 .5"><freejoint/><geom name="b" size=".1" contype="1" conaffinity="0"/></body>
      </worldbody></mujoco>"""
    assert _written_and_paired(hfield)[2] == 0
    still = """<mujoco><worldbody>
        <geom name="rock" type="box" size=".2 .2 .2" contype="0" conaffinity="1"/>
        <body name="fixed" pos="1 0 .5"><geom name="f" size=".1" contype="1" conaffinity="0"/></body>
        <body name="hand" mocap="true" pos="2 0 .5">
          <geom name="m" size=".1" contype="1" conaffinity="0"/></body>
      </worldbody></mujoco>"""
    assert _written_and_paired(still)[2] == 0
    moving = still.replace('<body name="fixed" pos="1 0 .5">', '<body name="fixed" pos="1 0 .5"><freejoint/>')
    assert _written_and_paired(moving)[2] == 1  # (the same body with a joint: paired)
    off = moving.replace("<worldbody>", '<option><flag midphase="disable"/></option><worldbody>', 1)
    assert _written_and_paired(off)[2] == 0
