"""RerunSink: a short run written in blocks reads back with Rerun's own reader.

The .rrd is read with ``rerun.chunk.RrdReader`` (Rerun 0.41): a file holds a
``recording`` store (the data) and a ``blueprint`` store (the default layout),
both under the sink's application id.
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation
from rover_mj.sinks.rerun_sink import TIMELINE, RerunSink, map_bounds
from rover_mj.terrain import terrain_from_dict

SCENARIO = {
    "name": "rerun_sink_test",
    "rovers": [
        {"name": "leader", "mass_kg": 45.0, "f_max_n": 90.0},
        {"name": "follower1", "mass_kg": 30.0, "start_xy_m": [2.5, 0.0]},
        {"name": "follower2", "mass_kg": 15.0, "f_max_n": 30.0, "start_xy_m": [5.0, 0.0]},
    ],
    "phases": [
        {"kind": "straight", "duration_s": 3.0, "speed_m_s": 1.0},
        {"kind": "turn", "duration_s": 2.0, "turn_rate_rad_s": -0.1},
    ],
}
TERRAIN = {
    "default": {"name": "easy", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07},
    "zones": [
        {"name": "difficult patch", "kind": "difficult", "mu": 0.2, "beta_s_per_m": 0.14,
         "shape": "rectangle", "center_m": [2.5, 2.0], "size_m": [10.0, 1.0]},
        {"name": "rock", "kind": "obstacle", "shape": "circle", "center_m": [-6.0, 2.0],
         "radius_m": 1.0},
    ],
}
NAMES = ("leader", "follower1", "follower2")


@pytest.fixture(scope="module")
def setup():
    sc = scenario_from_dict(SCENARIO)
    tm = terrain_from_dict(TERRAIN)
    return sc, tm


@pytest.fixture(scope="module")
def run10(setup):
    sc, tm = setup
    return Simulation(sc, tm).run(log_every=10)  # rows at 100 Hz: nothing decimated


@pytest.fixture(scope="module")
def run1(setup):
    sc, tm = setup
    return Simulation(sc, tm).run(log_every=1)  # rows at 1 kHz: decimated to 100 Hz


def write(sc, tm, res, path, cuts, **kw) -> RerunSink:
    sink = RerunSink(sc, tm, res.names, path=path, **kw)
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        sink.write_block(res, a, b)
    sink.close()
    return sink


def read(path):
    """(reader, recording entry, chunks by entity path) of an .rrd file."""
    reader = RrdReader(path)
    recs = reader.recordings()
    assert len(recs) == 1
    by_entity = defaultdict(list)
    for c in reader.stream(store=recs[0]).to_chunks():
        by_entity[c.entity_path].append(c)
    return reader, recs[0], by_entity


def temporal(by_entity, path: str, component: str) -> tuple[np.ndarray, list]:
    """(sim_time in ns, values) of one temporal component of an entity, sorted by time."""
    times, values = [], []
    for c in by_entity[path]:
        if c.is_static:
            continue
        b = c.to_record_batch()
        if component not in b.schema.names:
            continue
        col = b.column(component)
        keep = np.asarray(col.is_valid())
        times.append(b.column(TIMELINE).cast(pa.int64()).to_numpy()[keep])
        values.extend(v for v, k in zip(col.to_pylist(), keep, strict=True) if k)
    t = np.concatenate(times) if times else np.zeros(0, np.int64)
    order = np.argsort(t, kind="stable")
    return t[order], [values[i] for i in order]


def ns(t_s) -> np.ndarray:
    return np.round(np.asarray(t_s) * 1e9).astype(np.int64)


def rover(name: str) -> str:
    return f"/map/rovers/{rr.escape_entity_path_part(name)}"


def test_blocks_round_trip(setup, run10, tmp_path):
    sc, tm = setup
    res = run10
    T = len(res.t_s)
    path = tmp_path / "run.rrd"
    sink = write(sc, tm, res, path, [0, 137, 301, T])
    assert sink.stride == 1 and sink.rows_sent == T

    reader, rec, by_entity = read(path)
    assert rec.application_id == "rover_mj"
    # the default blueprint travels as its own store, with the map and the figures
    bps = reader.blueprints()
    assert len(bps) == 1 and bps[0].application_id == "rover_mj"
    views = {}
    for c in reader.stream(store=bps[0]).to_chunks():
        b = c.to_record_batch()
        if "ViewBlueprint:class_identifier" in b.schema.names:
            (kind,) = b.column("ViewBlueprint:class_identifier").to_pylist()[0]
            (name,) = b.column("ViewBlueprint:display_name").to_pylist()[0]
            views[name] = kind
    assert sum(k == "2D" for k in views.values()) == 1
    assert views["Events"] == "TextLog"
    for fig in ("Fig. 3", "Fig. 4", "Fig. 5", "Fig. 6"):
        assert any(n.startswith(fig) and k == "TimeSeries" for n, k in views.items()), fig

    # every rover's position, heading and trace; the formation error
    for i, nm in enumerate(NAMES):
        t, pos = temporal(by_entity, f"{rover(nm)}/marker", "Points2D:positions")
        assert np.array_equal(t, ns(res.t_s))  # sim_time = the Result's t_s
        np.testing.assert_allclose(np.array(pos)[:, 0], res.xy_m[:, i], atol=1e-5)  # float32
        t, _ = temporal(by_entity, f"{rover(nm)}/heading", "Arrows2D:vectors")
        assert len(t) == T
        t, strips = temporal(by_entity, f"{rover(nm)}/trace", "LineStrips2D:strips")
        assert len(t) == T
        # segments join up across the block cuts: each starts where the last one ended
        seg = np.array([s[0] for s in strips])
        np.testing.assert_allclose(seg[1:, 0], seg[:-1, 1], atol=0)
    t, err = temporal(by_entity, "/plots/formation_error/percent", "Scalars:scalars")
    assert len(err) == T
    assert np.array_equal(t, ns(res.t_s))
    np.testing.assert_array_equal(np.array(err)[:, 0], 100.0 * res.formation_error)
    # Fig. 6: an estimate and the true value under the follower
    base = "/plots/estimates/follower2"
    _, est = temporal(by_entity, f"{base}/mu/mu_0n_y", "Scalars:scalars")
    np.testing.assert_array_equal(np.array(est)[:, 0], res.theta[:, 1, 1, 1])
    _, true = temporal(by_entity, f"{base}/beta/true_beta_n", "Scalars:scalars")
    np.testing.assert_array_equal(np.array(true)[:, 0], res.beta_s_per_m[:, 2])
    # the terrain is static: zones and obstacles, each with a fill, an outline and a label
    for group, zname in (("zones", "1_difficult patch"), ("obstacles", "2_rock")):
        zpath = f"/map/terrain/{group}/{rr.escape_entity_path_part(zname)}"
        for part in ("fill", "outline", "label"):
            assert by_entity[f"{zpath}/{part}"], f"{zpath}/{part}"
            assert all(c.is_static for c in by_entity[f"{zpath}/{part}"])
    # events at their times, each once
    t, text = temporal(by_entity, "/events", "TextLog:text")
    assert len(res.events) >= 3
    assert np.array_equal(t, np.sort(ns([e.t_s for e in res.events])))
    assert sorted(s for (s,) in text) == sorted(f"{e.kind}: {e.text}" for e in res.events)


def test_decimation_keeps_flag_changes(setup, run1, tmp_path):
    sc, tm = setup
    res = dataclasses.replace(run1, saturated=run1.saturated.copy(), signal=run1.signal.copy())
    T = len(res.t_s)
    assert T == 5000
    res.saturated[1234:1301, 1] = True  # flips at rows 1234 and 1301
    res.signal[3400:3405, 2] = True  # flips at 3400 (a block cut) and 3405
    path = tmp_path / "dec.rrd"
    sink = write(sc, tm, res, path, [0, 1700, 3400, T])
    assert sink.stride == 10
    expected = sorted(set(range(0, T, 10)) | {1233, 1234, 1300, 1301, 3399, 3400, 3404, 3405})
    assert sink.rows_sent == len(expected)
    _, _, by_entity = read(path)
    t, err = temporal(by_entity, "/plots/formation_error/percent", "Scalars:scalars")
    assert len(err) == len(expected)
    assert np.array_equal(t, ns(res.t_s[expected]))
    t, sat = temporal(by_entity, "/plots/flags/saturated/follower1", "Scalars:scalars")
    np.testing.assert_array_equal(np.array(sat)[:, 0], res.saturated[expected, 1].astype(float))
    t, sig = temporal(by_entity, "/plots/flags/signal/follower2", "Scalars:scalars")
    np.testing.assert_array_equal(np.array(sig)[:, 0], res.signal[expected, 2].astype(float))


def test_late_events_and_two_sinks(setup, run10, tmp_path):
    """Events that arrive after their block go out at close(); two sinks write side by side."""
    sc, tm = setup
    res = run10
    T = len(res.t_s)
    late = dataclasses.replace(res, events=[])
    a = RerunSink(sc, tm, res.names, path=tmp_path / "a.rrd")
    b = RerunSink(sc, tm, res.names, path=tmp_path / "b.rrd", application_id="other")
    cuts = [0, 100, 400, T]
    for k, (lo, hi) in enumerate(zip(cuts[:-1], cuts[1:], strict=True)):
        if k == 1:
            late.events.extend(res.events)  # the early events arrive one block late
        a.write_block(late, lo, hi)
        b.write_block(res, lo, hi)
    a.close()
    b.close()
    times = np.sort(ns([e.t_s for e in res.events]))
    for name, app in (("a.rrd", "rover_mj"), ("b.rrd", "other")):
        reader, rec, by_entity = read(tmp_path / name)
        assert rec.application_id == app and reader.blueprints()
        t, _ = temporal(by_entity, "/events", "TextLog:text")
        assert np.array_equal(t, times)
        t, _ = temporal(by_entity, "/plots/formation_error/percent", "Scalars:scalars")
        assert len(t) == T


def test_map_bounds_cover_the_mission(setup, run10):
    sc, tm = setup
    x0, y0, x1, y1 = map_bounds(sc, tm)
    xy = run10.xy_m.reshape(-1, 2)
    assert (xy[:, 0] >= x0).all() and (xy[:, 0] <= x1).all()
    assert (xy[:, 1] >= y0).all() and (xy[:, 1] <= y1).all()
    assert x0 <= -7.0 and y1 >= 2.5  # the terrain's zones too


def test_the_recording_is_named_rrd_only_once_complete(setup, run10, tmp_path):
    """Written as run.rrd.part and renamed on close (issue 18): a run killed mid-way leaves
    no footer-less run.rrd, only the .part (rover-mj view rebuilds it from the archive)."""
    sc, tm = setup
    path = tmp_path / "run.rrd"
    sink = RerunSink(sc, tm, run10.names, path=path)
    sink.write_block(run10, 0, len(run10.t_s) // 2)
    assert not path.exists() and path.with_name("run.rrd.part").exists()
    sink.close()
    assert path.exists() and not path.with_name("run.rrd.part").exists()
    _, rec, _ = read(path)
    assert rec.application_id == "rover_mj"


def test_a_sensed_rover_shows_what_it_saw_beside_the_truth(setup, tmp_path):
    """A follower with a sensing model gets /map/rovers/<name>/sensed: its sensed positions,
    row for row; rovers without one get no such entity."""
    import dataclasses

    from rover_mj.scenario import Sensing

    sc, tm = setup
    rovers = list(sc.rovers)
    rovers[1] = dataclasses.replace(rovers[1], sensing=Sensing(position_noise_std_m=0.05))
    sc = dataclasses.replace(sc, rovers=tuple(rovers))
    res = Simulation(sc, tm).run(2.0, log_every=10)
    path = tmp_path / "s.rrd"
    write(sc, tm, res, path, [0, res.t_s.size])
    _, _, by_entity = read(path)
    t, pos = temporal(by_entity, f"{rover(NAMES[1])}/sensed", "Points2D:positions")
    assert np.array_equal(t, ns(res.t_s))
    got = np.array(pos).reshape(-1, 2)  # float32 in the recording
    assert np.allclose(got, res.xy_sensed_m[:, 1], rtol=0, atol=1e-6)
    assert not np.allclose(got, res.xy_m[:, 1], rtol=0, atol=1e-3)  # not the truth
    assert f"{rover(NAMES[0])}/sensed" not in by_entity


def test_a_map_with_elevation_gets_a_3d_view_of_the_ground_and_the_rovers(setup, tmp_path):
    """A map with [elevation] adds /world/terrain (a static Mesh3D, vertices at the ground's
    height, coloured by zone) and /world/rovers/<name> (Points3D at each rover's logged
    ground height plus its hull radius), and a 3-D tab in the blueprint; the MCAP's
    /terrain/map carries the same mesh (test_mcap covers the flat map's fills)."""
    from rover_mj.sinks.mcap_sink import terrain_scene

    sc, _ = setup
    tm = terrain_from_dict(dict(TERRAIN, elevation={"ramps": [
        {"name": "rise", "start_m": [-20.0, 0.5], "uphill_deg": 90.0, "length_m": 40.0,
         "grade_deg": 5.0}]}))
    res = Simulation(sc, tm).run(2.0, log_every=10)
    assert res.z_m[-1, 0] > 0.0
    path = tmp_path / "e.rrd"
    write(sc, tm, res, path, [0, res.t_s.size])
    _, _, by_entity = read(path)
    (mesh,) = [c for c in by_entity["/world/terrain"] if c.is_static]
    verts = np.array(mesh.to_record_batch().column("Mesh3D:vertex_positions").to_pylist()[0])
    h, _ = tm.elevation.at(verts[:, :2])
    assert np.allclose(verts[:, 2], h, atol=1e-5) and verts[:, 2].max() > 0.3
    t, pos = temporal(by_entity, f"/world/rovers/{rr.escape_entity_path_part('leader')}",
                      "Points3D:positions")
    got = np.array(pos).reshape(-1, 3)
    assert np.array_equal(t, ns(res.t_s))
    assert np.allclose(got[:, 2], res.z_m[:, 0] + sc.rovers[0].radius_m, atol=1e-5)
    scene = terrain_scene(tm)
    ent = next(e for e in scene.entities if e.id == "terrain/elevation")
    tri = ent.triangles[0]
    assert len(tri.colors) == len(tri.points) and len(tri.indices) % 3 == 0
    zs = np.array([p.z for p in tri.points])
    assert zs.max() > 0.3 and not any(e.triangles for e in scene.entities if e.id != ent.id)
