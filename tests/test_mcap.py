"""The MCAP archive: complete, decodable, equal to the in-memory run, self-contained, crash-safe."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.reader import make_reader

from rover_mj.paths import experiments_dir
from rover_mj.scenario import load_scenario, scenario_from_dict
from rover_mj.sim import Simulation
from rover_mj.sinks.mcap_sink import McapSink, read_archive, recover
from rover_mj.terrain import terrain_from_dict

DEMO = experiments_dir() / "demo" / "scenario.toml"
TOPICS = ["/rovers/{}/state", "/rovers/{}/control"]


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mcap") / "run.mcap"
    sc = load_scenario(DEMO)
    sim = Simulation(sc)
    sink = McapSink(out, sc, sim.terrain, sim.plant.names, sim.plant.world.to_xml(),
                    sc.physics.dt_s, seed=sc.seed)
    res = sim.run(25.0, sinks=(sink,), block_s=1.0)
    return sc, res, out, sink


def test_every_topic_present_and_equal_to_the_run(demo_run):
    sc, res, out, sink = demo_run
    assert out.exists() and not Path(str(out) + ".part").exists()
    arch = read_archive(out)
    names = res.names
    expected = {t.format(n) for t in TOPICS for n in names}
    expected |= {f"/rovers/{n}/tracking" for n in names[1:]}
    expected |= {"/leader/command", "/fleet/formation_error", "/fleet/events", "/rovers/poses",
                 "/terrain/map"}
    assert expected <= set(arch.topics)
    rows = sink.rows(res, 0, res.t_s.size)
    assert len(arch.topics["/rovers/leader/state"]) == rows.size
    # log time = simulation time in ns from 0
    t_log = np.array([t for t, _ in arch.topics["/rovers/follower1/state"]])
    assert np.array_equal(t_log, np.round(res.t_s[rows] * 1e9).astype(np.int64))
    st = arch.topics["/rovers/follower1/state"]
    x = np.array([m.x for _, m in st])
    speed = np.array([m.speed for _, m in st])
    assert np.array_equal(x, res.xy_m[rows, 1, 0])
    assert np.array_equal(speed, res.speed_m_s()[rows, 1])
    assert {m.zone for _, m in st} <= set(res.zone_names)
    tr = arch.topics["/rovers/follower2/tracking"]
    assert np.array_equal([m.mu_hat_y for _, m in tr], res.theta[rows, 1, 0, 1])
    assert np.array_equal([m.lyapunov for _, m in tr], res.lyapunov[rows, 1])
    fe = arch.topics["/fleet/formation_error"]
    assert np.array_equal([m.value for _, m in fe], res.formation_error[rows])
    ctl = arch.topics["/rovers/leader/control"]
    assert np.array_equal([m.fx for _, m in ctl], res.f_applied_n[rows, 0, 0])
    cmd = arch.topics["/leader/command"]
    assert np.array_equal([m.v_desired for _, m in cmd], res.v_cmd_m_s[rows])
    ev = arch.topics["/fleet/events"]
    assert [m.kind for _, m in ev] == [e.kind for e in res.events]
    assert [t for t, _ in ev] == [round(e.t_s * 1e9) for e in res.events]
    poses = arch.topics["/rovers/poses"]  # every rover's position and heading, each row
    assert [t for t, _ in poses] == t_log.tolist()
    assert all(len(m.poses) == len(names) and m.frame_id == "world" for _, m in poses)
    stamp = np.array([m.timestamp.seconds * 10**9 + m.timestamp.nanos for _, m in poses])
    assert np.array_equal(stamp, t_log)
    for i in range(len(names)):
        px = np.array([[m.poses[i].position.x, m.poses[i].position.y, m.poses[i].position.z]
                       for _, m in poses])
        assert np.array_equal(px[:, :2], res.xy_m[rows, i]) and np.array_equal(px[:, 2], res.z_m[rows, i])
        q = np.array([[getattr(m.poses[i].orientation, a) for a in "xyzw"] for _, m in poses])
        half = res.heading_rad[rows, i] / 2.0  # (a rotation by the heading about +Z)
        assert np.array_equal(q[:, :2], np.zeros((rows.size, 2)))
        assert np.array_equal(q[:, 2], np.sin(half)) and np.array_equal(q[:, 3], np.cos(half))
    scene = arch.topics["/terrain/map"][0][1]
    assert {e.id for e in scene.entities} == {f"zone/{z.name}" for z in sim_terrain(sc).zones}
    # the clearance monitor: per block the smallest clearance over every row, at its time
    terrain = sim_terrain(sc)
    c, _ = terrain.clearance_m(res.xy_m, np.array([r.radius_m for r in sc.rovers]))
    for i, n in enumerate(names):
        msgs = arch.topics[f"/rovers/{n}/clearance"]
        assert len(msgs) == 50  # a block each 0.5 s of the 25 s run (block_s = 1: halves)
        assert min(m.clearance for _, m in msgs) == c[:, i].min()
        j = int(np.argmin(c[:, i]))
        best = min(msgs, key=lambda tm: tm[1].clearance)
        assert best[1].t_min == res.t_s[j] and best[0] == round(res.t_s[j] * 1e9)
        assert best[1].obstacle == "crater"


def sim_terrain(sc):
    from rover_mj.sim import terrain_of

    return terrain_of(sc)


def test_default_rate_is_100_hz_plus_exact_decisions():
    # a follower that saturates: every saturation flip is written at its own step
    tm = terrain_from_dict({
        "default": {"name": "easy", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07},
        "zones": [{"name": "sat", "kind": "saturating", "mu": 0.3, "beta_s_per_m": 0.28,
                   "shape": "rectangle", "center_m": [2.5, 6.0], "size_m": [2.0, 3.0]}]})
    sc = scenario_from_dict({"rovers": [
        {"name": "leader", "mass_kg": 45, "f_max_n": 90},
        {"name": "f1", "mass_kg": 30, "f_max_n": 45, "k_s2": 36, "c_s1": 24, "p_s1": 2.25,
         "start_xy_m": [2.5, 0.0]}],
        "phases": [{"kind": "straight", "duration_s": 25, "speed_m_s": 1.0}]})
    res = Simulation(sc, terrain=tm).run()
    sink = McapSink.__new__(McapSink)
    sink.decim = 10
    rows = sink.rows(res, 0, res.t_s.size)
    flips = np.flatnonzero((res.saturated[1:] != res.saturated[:-1]).any(axis=1)) + 1
    assert flips.size >= 2
    assert set(flips) <= set(rows)
    gaps = np.diff(res.t_s[rows])
    assert gaps.max() <= 0.010 + 1e-9  # >= 100 Hz


def test_metadata_and_attachments_rebuild_the_run(demo_run, tmp_path):
    sc, res, out, _ = demo_run
    arch = read_archive(out)
    meta = arch.metadata
    import mujoco

    import rover_mj
    assert meta["version"] == rover_mj.__version__ and meta["mujoco_version"] == mujoco.__version__
    assert meta["seed"] == str(sc.seed)
    scen = arch.scenario_dict()
    assert scen["physics"]["dt_s"] == sc.physics.dt_s and len(scen["rovers"]) == 3
    assert scen["rovers"][1]["k_s2"] == 36.0 and scen["rovers"][0]["f_max_n"] == 90.0
    assert {"model.xml", "scenario.toml", "terrain.toml"} <= set(arch.attachments)
    m = mujoco.MjModel.from_xml_string(arch.attachments["model.xml"].decode())
    assert m.nu == 6
    # rebuild from the archive alone: the resolved scenario and terrain give the same run
    scen["terrain_map"] = ""
    tm = terrain_from_dict(arch.terrain_dict())
    again = Simulation(scenario_from_dict(scen), terrain=tm).run(25.0)
    assert np.array_equal(again.xy_m, res.xy_m)


def _child(tmp_path: Path, duration: float) -> subprocess.Popen:
    """``rover-mj run`` of the demo for ``duration`` simulated s (120 s: ~4 s of wall time,
    so a signal sent after the first blocks cannot arrive after the run has ended)."""
    return subprocess.Popen(
        [sys.executable, "-m", "rover_mj", "run", str(DEMO), "--out", str(tmp_path / "out"),
         "--duration", str(duration), "--progress", "lines"],
        stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=tmp_path)


def _wait_for_lines(proc: subprocess.Popen, n: int, timeout: float = 120.0) -> list[str]:
    lines, t0 = [], time.time()
    while len(lines) < n and time.time() - t0 < timeout:
        line = proc.stderr.readline()
        if not line:
            break
        if "written" in line:
            lines.append(line)
    return lines


def test_blocks_are_flushed_each_and_fsynced_at_most_once_a_wall_second(demo_run, tmp_path,
                                                                      monkeypatch):
    """Every block reaches the kernel (what SIGKILL needs: the test below); the fsync, which
    only a stopped machine needs, runs when FSYNC_EVERY_S of wall time has passed since the
    last, and at the close. A clock that advances 0.3 s a block: blocks 4, 8, ... sync."""
    import rover_mj.sinks.mcap_sink as ms

    sc, res, _, _ = demo_run
    clock = iter(np.arange(200) * 0.3)
    fake = SimpleNamespace(**{n: getattr(time, n) for n in dir(time) if not n.startswith("_")})
    fake.monotonic = lambda: float(next(clock))
    monkeypatch.setattr(ms, "time", fake)  # (the sink's clock alone; time itself untouched)
    synced, flushed = [], []
    real_fsync = os.fsync
    monkeypatch.setattr(ms.os, "fsync", lambda fd: (synced.append(len(flushed)), real_fsync(fd)))
    sim = Simulation(sc)
    sink = McapSink(tmp_path / "run.mcap", sc, sim.terrain, sim.plant.names,
                    sim.plant.world.to_xml(), sc.physics.dt_s, seed=sc.seed)
    real_flush = sink._w.flush

    class Writer:  # foxglove's writer, its flushes counted
        def __getattr__(self, name):
            return getattr(real_w, name)

        def flush(self):
            flushed.append(1)
            return real_flush()

    real_w, sink._w = sink._w, Writer()
    block = int(round(1.0 / sc.physics.dt_s))
    starts = range(0, res.t_s.size, block)
    for start in starts:
        sink.write_block(res, start, min(res.t_s.size, start + block))
    assert len(flushed) == len(starts) == 25  # (25 s in 1 s blocks)
    # the clock read at the open (0) and after each block (0.3 k): due at 1.2, 2.4, ...
    assert synced == [4, 8, 12, 16, 20, 24]
    sink.close(res.events)
    assert synced[6:] == [25]  # the close: after the last block
    assert len(read_archive(tmp_path / "run.mcap").topics["/rovers/leader/state"]) > 0


@pytest.mark.slow
def test_sigkill_then_recover_loses_at_most_one_second(tmp_path):
    proc = _child(tmp_path, 120.0)
    lines = _wait_for_lines(proc, 4)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    part = tmp_path / "out" / "run.mcap.part"
    assert part.exists() and not (tmp_path / "out" / "run.mcap").exists()
    t_written = float(lines[-1].split("t = ")[1].split(" s")[0])
    fixed = tmp_path / "fixed.mcap"
    n = recover(part, fixed)
    assert n > 0
    with open(fixed, "rb") as fh:
        summary = make_reader(fh).get_summary()  # the standard reader indexes it
    assert summary is not None and summary.statistics.message_count == n
    arch = read_archive(fixed)
    t_last = max(t for t, _ in arch.topics["/rovers/leader/state"]) / 1e9
    # every block reported written before the kill is there; the kill came < 1 s of sim
    # time after the last report (blocks are 1 s), so at most the last second is lost
    assert t_last >= t_written - 0.011
    assert json.loads(arch.metadata["scenario_json"])["name"] == "demo"


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_finishes_a_valid_file(tmp_path, sig):
    proc = _child(tmp_path, 120.0)
    _wait_for_lines(proc, 3)
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    final = tmp_path / "out" / "run.mcap"
    assert final.exists() and not Path(str(final) + ".part").exists()
    with open(final, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics.message_count > 1000
    assert "Traceback" not in err


@pytest.mark.slow
def test_view_rebuilds_the_run_from_the_archive(demo_run, tmp_path):
    # rover-mj view: the archive alone gives the same rows to the Rerun layout
    from rerun.chunk import RrdReader  # noqa: F401 - the reader exists in this rerun version

    from rover_mj.sinks.archive import result_from_archive

    sc, res, out, sink = demo_run
    sc2, terrain, res2 = result_from_archive(out)
    rows = sink.rows(res, 0, res.t_s.size)
    assert res2.names == res.names and len(sc2.rovers) == 3
    assert np.array_equal(res2.xy_m, res.xy_m[rows])
    assert np.array_equal(res2.theta, res.theta[rows])
    assert np.array_equal(res2.formation_error, res.formation_error[rows])
    assert [e.kind for e in res2.events] == [e.kind for e in res.events]
    rrd = tmp_path / "view.rrd"
    proc = subprocess.run([sys.executable, "-m", "rover_mj", "view", str(out), "--rrd", str(rrd)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert rrd.stat().st_size > 10000


def test_a_truncated_archive_is_refused_in_one_line(demo_run, tmp_path, capsys):
    """view (and result_from_archive) of a cut archive, or of a stub that only has MCAP's
    magic bytes: exit 2, one line naming the file and saying to recover it; no recording."""
    from rover_mj.cli import main

    out = demo_run[2]
    data = out.read_bytes()
    for name, cut in (("cut.mcap", data[:100000]), ("stub.mcap", data[:20])):
        bad = tmp_path / name
        bad.write_bytes(cut)
        rrd = tmp_path / f"{name}.rrd"
        assert main(["view", str(bad), "--rrd", str(rrd)]) == 2
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and str(bad) in err[0] and "recover it first" in err[0], err
        assert not rrd.exists()


@pytest.mark.slow
def test_an_archive_reruns_alone_bit_identical(tmp_path, monkeypatch):
    """A scenario in a subfolder that ``extends`` a base in another, whose map lies in a
    third: its archive attaches the resolved scenario (extends merged, map pointing at the
    attached terrain.toml), and ``rover-mj rerun`` rebuilds the run from the archive alone,
    in an empty folder, after the original files are gone."""
    import shutil

    from rover_mj.cli import main
    from rover_mj.sinks.archive import result_from_archive

    paper = experiments_dir() / "paper_mission"
    for d in ("base", "maps", "sub", "empty"):
        (tmp_path / d).mkdir()
    shutil.copy(paper / "terrain.toml", tmp_path / "maps" / "x.toml")
    text = (paper / "scenario.toml").read_text()
    assert 'terrain_map = "terrain.toml"' in text
    (tmp_path / "base" / "base.toml").write_text(
        text.replace('terrain_map = "terrain.toml"', 'terrain_map = "../maps/x.toml"'))
    (tmp_path / "sub" / "child.toml").write_text(
        'extends = "../base/base.toml"\nname = "child"\nseed = 3\n'
        '[comms.leader_to_followers]\ndelay_s = 0.02\ndrop_probability = 0.1\n')
    first = tmp_path / "first"
    assert main(["run", str(tmp_path / "sub" / "child.toml"), "--out", str(first),
                 "--duration", "6", "--no-rrd", "--progress", "off"]) == 0
    for d in ("base", "maps", "sub"):
        shutil.rmtree(tmp_path / d)
    monkeypatch.chdir(tmp_path / "empty")
    assert main(["rerun", str(first / "run.mcap"), "--out", "again", "--no-rrd",
                 "--progress", "off"]) == 0
    again = tmp_path / "empty" / "again"
    assert (again / "inputs" / "scenario.toml").is_file()
    assert (again / "inputs" / "terrain.toml").is_file()
    sc_a, tm_a, a = result_from_archive(first / "run.mcap")
    sc_b, tm_b, b = result_from_archive(again / "run.mcap")
    assert sc_a == sc_b and tm_a.to_dict() == tm_b.to_dict()
    assert sc_a.name == "child" and sc_a.comms.leader_to_followers.drop_probability == 0.1
    assert a.t_s.size > 500 and a.t_s[-1] > 5.9
    for name, value in vars(a).items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(value, getattr(b, name)), name
    assert [(e.t_s, e.kind, e.rover) for e in a.events] == [(e.t_s, e.kind, e.rover)
                                                             for e in b.events]
    # an archive without its inputs is refused in one line (exit status 2)
    assert main(["rerun", str(first / "results.json"), "--out", "x"]) == 2


def test_the_inputs_carry_a_terrain_given_in_code(tmp_path):
    """A terrain built in code (experiments/wedge_random, a sweep's terrain_data) has no map
    file: the resolved inputs still carry it, and load back to the same map."""
    from rover_mj.inputs import resolved_inputs, write_inputs
    from rover_mj.terrain import load_terrain_map

    sc = load_scenario(DEMO)
    tm = terrain_from_dict({"default": {"name": "easy", "kind": "easy", "mu": 0.1,
                                        "beta_s_per_m": 0.07},
                            "zones": [{"name": "mud", "kind": "saturating", "mu": 0.3,
                                       "beta_s_per_m": 0.28, "shape": "circle",
                                       "center_m": [3.0, 4.0], "radius_m": 2.0}]})
    path = write_inputs(resolved_inputs(sc, tm), tmp_path)
    again = load_scenario(path)
    assert again.terrain_map == "terrain.toml"
    assert load_terrain_map(again.terrain_path()).to_dict() == tm.to_dict()


def test_the_block_encoders_give_what_protobuf_decodes_to_the_same_values():
    """rover_mj.sinks.schemas encodes the archive's per-row messages for a block at once,
    without protobuf's objects: each decodes with protobuf to exactly the values given."""
    from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
    from google.protobuf.timestamp_pb2 import Timestamp

    from rover_mj.sinks.schemas import MESSAGES, FixedEncoder, RoverState, poses_in_frame
    from rover_mj.sinks.schemas import _timestamp_fields as stamps

    # the varints of a Timestamp at its edges: 0 left out, 7-bit boundaries, 2**62 s
    sec = np.array([0, 0, 1, 127, 128, 16383, 16384, 2**40, 2**62, 97])
    nanos = np.array([0, 5, 0, 127, 128, 999_999_999, 1, 0, 7, 654_000_001])
    assert stamps(sec, nanos) == [Timestamp(seconds=int(s), nanos=int(n)).SerializeToString()
                                  for s, n in zip(sec, nanos, strict=True)]
    rng = np.random.default_rng(3)
    x, y, z, h = (rng.normal(size=(4, 3)) * 10.0 for _ in range(4))
    z[0], h[1, 2] = 0.0, -0.0
    t_ns = [0, 999_999_999, 1_000_000_000, 97_654_000_001]
    for r, raw in enumerate(poses_in_frame(t_ns, x, y, z, h)):
        m = PosesInFrame.FromString(raw)
        assert m.frame_id == "world" and m.timestamp.seconds * 10**9 + m.timestamp.nanos == t_ns[r]
        got = [(p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                p.orientation.z, p.orientation.w) for p in m.poses]
        half = h[r] / 2.0
        assert got == list(zip(x[r], y[r], z[r], [0.0] * 3, [0.0] * 3, np.sin(half),
                               np.cos(half), strict=True))
    fields = [f for f, k in MESSAGES["RoverState"] if k in ("double", "bool")]
    cols = {f: rng.normal(size=5) for f in fields}
    for r, raw in enumerate(FixedEncoder("RoverState", fields).encode(cols)):
        m = RoverState.FromString(raw)
        assert [getattr(m, f) for f in fields] == [cols[f][r] for f in fields]
