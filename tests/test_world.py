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
        if zone.kind == "obstacle":
            assert m.geom_contype[g.id] == 0 and m.geom_conaffinity[g.id] & 2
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
