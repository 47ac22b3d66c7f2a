"""Sweeps: spec checking, deterministic expansion, engines agree, failures, resume, outputs.

The missions are the tiny 3-rover fixture (tests/fixtures/sweep/, 3 s simulated, ~0.4 s
each); most tests run its first 4 missions.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from sweep_helpers import (
    PAPER,
    SPEC,
    fixture_body,
    metric_values,
    same_bits,
    write_spec,
)

from rover_mj.cli import main
from rover_mj.errors import InputError
from rover_mj.sweep.driver import run_sweep
from rover_mj.sweep.engine import DaskEngine, ProcessEngine, SerialEngine
from rover_mj.sweep.results import PartWriter, part_files, read_results, schema_for
from rover_mj.sweep.runner import FAULT_ENV, run_batch
from rover_mj.sweep.spec import expand, load_sweep

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def spec():
    return load_sweep(SPEC)


@pytest.fixture(scope="module")
def missions(spec):
    return expand(spec, limit=4)


@pytest.fixture(scope="module")
def serial_rows(missions):
    return run_batch(missions)


# --------------------------------------------------------------------------------------------
# The spec
# --------------------------------------------------------------------------------------------


def test_fixture_spec_loads(spec):
    assert spec.name == "tiny" and spec.missions == 3 and spec.seed == 7
    assert spec.total_missions() == 6
    assert spec.grid_points == [{"coordination.speed_adaptation": True},
                                {"coordination.speed_adaptation": False}]
    cols = spec.columns
    # wildcards: one column per concrete target; every non-obstacle kind of the map
    assert [c for c in cols if c.startswith("rovers[") and c.endswith("saturation_delay_s")] == [
        "rovers[0].saturation_delay_s", "rovers[1].saturation_delay_s", "rovers[2].saturation_delay_s"]
    assert "terrain.kind.easy.beta_s_per_m" in cols and "terrain.kind.saturating.beta_s_per_m" in cols
    assert not any("obstacle" in c for c in cols)
    assert cols["rovers[1].start_xy_m"].kind == "vector"
    # default metrics: the distribution and summary metrics (not the paper's: another timeline)
    assert spec.metrics[:4] == ("peak_error_saturated", "peak_error_unsaturated",
                                "saturation_time_s", "mission_time_s")
    assert "error_saturated" not in spec.metrics


def test_unquoted_dotted_keys_are_the_same_paths(tmp_path):
    a = load_sweep(write_spec(tmp_path, """
        [grid]
        "coordination.speed_adaptation" = [true, false]
        [random]
        "terrain.kind.saturating.mu" = { perturb_pct = 30 }
        """, name="a.toml"))
    b = load_sweep(write_spec(tmp_path, """
        [grid.coordination]
        speed_adaptation = [true, false]
        [random.terrain.kind.saturating]
        mu = { perturb_pct = 30 }
        """, name="b.toml"))
    assert [(m.id, m.params) for m in expand(a)] == [(m.id, m.params) for m in expand(b)]


BAD = [
    # (spec body, key named in the error, words in the message)
    ("mision = 3\n", "mision", "did you mean 'missions'"),
    ("missions = 0\n", "missions", "must be >= 1"),
    ("seed = -1\n", "seed", "must be >= 0"),
    ("missions = 2.5\n", "missions", "must be an integer"),
    ("missions = 1000000000\n", "missions", "more than the 1000000 one sweep holds"),
    ('[grid]\n"rovers[1].mas_kg" = [30.0]\n', "grid.rovers[1].mas_kg", "did you mean 'mass_kg'"),
    ('[grid]\n"coordination.speed_adaption" = [true]\n', "grid.coordination.speed_adaption",
     "did you mean 'speed_adaptation'"),
    ('[grid]\n"coordinaton.hold_s" = [1.0]\n', "grid.coordinaton.hold_s", "did you mean 'coordination'"),
    ('[grid]\n"rovers[1]" = [1.0]\n', "grid.rovers[1]", "is a table"),
    ('[grid]\n"rovers.mass_kg" = [1.0]\n', "grid.rovers.mass_kg", "give an index"),
    ('[grid]\nseed = [1, 2]\n', "grid.seed", "cannot be swept"),
    ('[grid]\n"rovers[1].mass_kg" = []\n', "grid.rovers[1].mass_kg", "non-empty list"),
    ('[grid]\n"rovers[1].mass_kg" = ["heavy"]\n', "grid.rovers[1].mass_kg", "must be a number"),
    ('[grid]\n"rovers[1].mass_kg" = [30.0, -1.0]\n', "grid.rovers[1].mass_kg", "mission 1"),
    ('[random]\n"rovers[7].k_s2" = { uniform = [1, 2] }\n', "random.rovers[7].k_s2", "no rovers[7]"),
    ('[random]\n"terrain.kind.sand.mu" = { perturb_pct = 10 }\n', "random.terrain.kind.sand.mu",
     "unknown zone kind 'sand'"),
    ('[random]\n"terrain.kind.difficult.mu" = { perturb_pct = 10 }\n',
     "random.terrain.kind.difficult.mu", "has no zone of kind 'difficult'"),
    ('[random]\n"terrain.zone.pach.mu" = { perturb_pct = 10 }\n', "random.terrain.zone.pach.mu",
     "did you mean 'patch'"),
    ('[random]\n"terrain.zone.rock.mu" = { perturb_pct = 10 }\n', "random.terrain.zone.rock.mu",
     "obstacle"),
    ('[random]\n"terrain.zone.patch.muu" = { perturb_pct = 10 }\n', "random.terrain.zone.patch.muu",
     "did you mean 'mu'"),
    ('[random]\n"rovers[1].k_s2" = { uniform = [2.0, 1.0] }\n', "random.rovers[1].k_s2.uniform",
     "low (2.0) > high (1.0)"),
    ('[random]\n"rovers[1].k_s2" = { perturb_pct = -5 }\n', "random.rovers[1].k_s2.perturb_pct",
     "[0, 100]"),
    ('[random]\n"rovers[1].start_xy_m" = { jitter_m = -0.1 }\n', "random.rovers[1].start_xy_m.jitter_m",
     ">= 0"),
    ('[random]\n"rovers[2].k_s2" = { choice = [] }\n', "random.rovers[2].k_s2.choice", "non-empty"),
    ('[random]\n"rovers[2].k_s2" = { choice = [12.0, "x"] }\n', "random.rovers[2].k_s2.choice",
     "must be a number"),
    ('[random]\n"rovers[1].k_s2" = { uniform = "a" }\n', "random.rovers[1].k_s2.uniform",
     "must be a pair"),
    ('[random]\n"rovers[1].k_s2" = { normal = [16.0, -1.0] }\n', "random.rovers[1].k_s2.normal",
     "standard deviation must be >= 0"),
    ('[random]\n"rovers[1].k_s2" = { normal = [16.0, 1.0], min = 20.0, max = 10.0 }\n',
     "random.rovers[1].k_s2", "min (20.0) > max (10.0)"),
    ('[random]\n"rovers[1].k_s2" = { unifrom = [1.0, 2.0] }\n', "random.rovers[1].k_s2.unifrom",
     "did you mean 'uniform'"),
    ('[random]\n"rovers[1].k_s2" = { uniform = [1.0, 2.0], normal = [1.0, 0.1] }\n',
     "random.rovers[1].k_s2", "exactly one distribution"),
    ('[random]\n"rovers[1].k_s2" = 3.0\n', "random.rovers[1].k_s2", "a random entry is a table"),
    ('[random]\n"coordination.speed_adaptation" = { perturb_pct = 10 }\n',
     "random.coordination.speed_adaptation.perturb_pct", "use choice"),
    ('[random]\n"rovers[1].start_xy_m" = { uniform = [0.0, 1.0] }\n',
     "random.rovers[1].start_xy_m.uniform", "use jitter_m"),
    ('[random]\n"rovers[1].p_s1" = { uniform = [30.0, 40.0] }\n', "random.rovers[1].p_s1", "Eq. 49"),
    ('[random]\n"rovers[*].mass_kg" = { uniform = [-2.0, -1.0] }\n', "random.rovers[*].mass_kg", "> 0"),
    ('[random]\n"rovers[*].k_s2" = { uniform = [10.0, 20.0] }\n"rovers[1].k_s2" = { choice = [1.0] }\n',
     "random.rovers[1].k_s2", "already set by random.rovers[*].k_s2"),
    ('[grid]\n"rovers[1].k_s2" = [10.0]\n[random]\n"rovers[1].k_s2" = { choice = [1.0] }\n',
     "random.rovers[1].k_s2", "already set by grid.rovers[1].k_s2"),
    # one field written twice, quoted and as a table (TOML keeps both: the driver once
    # dropped one of them silently)
    ('[grid]\n"coordination.speed_adaptation" = [true]\n[grid.coordination]\n'
     'speed_adaptation = [false]\n', "grid.coordination.speed_adaptation", "is set twice"),
    ('[random]\n"rovers[1].k_s2" = { choice = [1.0] }\n[random."rovers[1]"]\n'
     'k_s2 = { choice = [2.0] }\n', "random.rovers[1].k_s2", "is set twice"),
    ('metrics = ["peak_eror_saturated"]\n', "metrics[0]", "did you mean 'peak_error_saturated'"),
    ('metrics = ["v_bar_follower1"]\n', "metrics[0]", "only for the paper mission's timeline"),
    ('metrics = []\n', "metrics", "at least one metric"),
]


@pytest.mark.parametrize("body,key,words", BAD, ids=[b[1] + ":" + b[2][:20] for b in BAD])
def test_bad_specs_name_the_file_the_field_and_what_is_wrong(tmp_path, body, key, words):
    path = write_spec(tmp_path, body)
    with pytest.raises(InputError) as info:
        expand(load_sweep(path))
    err = info.value
    assert err.file == str(path)
    assert err.key == key, str(err)
    assert words in str(err)


def test_scenario_file_missing_or_invalid(tmp_path):
    p = tmp_path / "spec.toml"
    p.write_text('scenario = "nowhere.toml"\n')
    with pytest.raises(InputError, match="scenario file not found") as info:
        load_sweep(p)
    assert info.value.file == str(p) and info.value.key == "scenario"


def test_relative_draw_on_a_kind_with_several_base_values(tmp_path):
    terrain = tmp_path / "terrain.toml"
    terrain.write_text((SPEC.parent / "terrain.toml").read_text() + textwrap_zone())
    scenario = tmp_path / "scenario.toml"
    scenario.write_text((SPEC.parent / "scenario.toml").read_text())
    spec = write_spec(tmp_path, '[random]\n"terrain.kind.saturating.mu" = { perturb_pct = 10 }\n',
                      scenario=scenario)
    with pytest.raises(InputError, match=r"different mu \(0.3, 0.5\).*terrain.zone") as info:
        load_sweep(spec)
    assert info.value.key == "random.terrain.kind.saturating.mu"
    # an absolute draw is fine: every zone of the kind gets it
    spec = write_spec(tmp_path, '[random]\n"terrain.kind.saturating.mu" = { uniform = [0.2, 0.4] }\n',
                      scenario=scenario)
    from rover_mj.sweep.spec import build

    m = expand(load_sweep(spec))[0]
    _, terrain_map = build(m)
    mus = [z.mu for z in terrain_map.zones if z.kind == "saturating"]
    assert len(mus) == 2 and mus[0] == mus[1] == m.params["terrain.kind.saturating.mu"]


def textwrap_zone() -> str:
    return ('\n[[zones]]\nname = "patch2"\nkind = "saturating"\nmu = 0.5\nbeta_s_per_m = 0.28\n'
            'shape = "circle"\ncenter_m = [20.0, 20.0]\nradius_m = 1.0\n')


def test_bad_spec_on_the_cli_is_one_line_status_2_and_writes_nothing(tmp_path, capsys):
    path = write_spec(tmp_path, '[grid]\n"rovers[1].mass_kg" = [30.0, -1.0]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--engine", "serial"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "grid.rovers[1].mass_kg" in err[0]
    assert not out.exists()


@pytest.mark.parametrize("args,key", [
    (["--record", "no-such-mission"], "--record"),
    (["--record", "first:0"], "--record"),
    (["--batch-size", "0"], "--batch-size"),
    (["--limit", "0"], "--limit"),
    (["--workers", "0"], "--workers"),
    (["--address", "tcp://localhost:8786"], "--address"),
])
def test_bad_cli_arguments(tmp_path, capsys, args, key):
    out = tmp_path / "out"
    assert main(["sweep", str(SPEC), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert key in err and "Traceback" not in err
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# Expansion
# --------------------------------------------------------------------------------------------


def test_expansion_is_deterministic_and_independent_of_the_mission_count(tmp_path, spec):
    a = expand(spec)
    b = expand(load_sweep(SPEC))
    assert [(m.id, m.params, m.seed) for m in a] == [(m.id, m.params, m.seed) for m in b]
    assert len({m.id for m in a}) == len(a) == 6
    # draw-major order: missions 2i and 2i+1 are draw i at both grid points, same draws, same seed
    assert [(m.draw, m.grid_point) for m in a] == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    for m0, m1 in zip(a[::2], a[1::2], strict=True):
        assert m0.seed == m1.seed
        assert {k: v for k, v in m0.params.items() if not k.startswith("coordination")} == \
               {k: v for k, v in m1.params.items() if not k.startswith("coordination")}
    # more missions: the first ones are unchanged; --limit is a prefix
    more = expand(load_sweep(write_spec(tmp_path, fixture_body(missions=5))))
    assert [(m.id, m.params) for m in more[:6]] == [(m.id, m.params) for m in a]
    assert [m.id for m in expand(spec, limit=3)] == [m.id for m in a[:3]]
    # another random field does not move the draws of the others
    extra = '"rovers[1].c_s1" = { uniform = [20.0, 28.0] }\n'
    wider = expand(load_sweep(write_spec(tmp_path, fixture_body(extra_random=extra), name="w.toml")))
    for m, w in zip(a, wider, strict=True):
        assert {k: w.params[k] for k in m.params} == m.params and m.id != w.id
    # draws stay in their ranges
    for m in a:
        assert 0.3 <= m.params["rovers[0].saturation_delay_s"] <= 1.0
        assert 0.21 <= m.params["terrain.kind.saturating.mu"] <= 0.39
        assert m.params["rovers[2].k_s2"] in (12.0, 16.0, 20.0)
        assert abs(m.params["rovers[1].start_xy_m"][0] - 2.5) <= 0.2
        assert m.params["comms.followers_to_leader.delay_s"] >= 0.0


def test_missions_build_their_overrides(missions):
    from rover_mj.sweep.spec import build

    m = missions[1]
    sc, terrain = build(m)
    assert sc.seed == m.seed
    assert sc.coordination.speed_adaptation is False
    assert sc.rovers[1].start_xy_m == tuple(m.params["rovers[1].start_xy_m"])
    assert sc.rovers[2].saturation_delay_s == m.params["rovers[2].saturation_delay_s"]
    assert sc.comms.followers_to_leader.delay_s == m.params["comms.followers_to_leader.delay_s"]
    patch = next(z for z in terrain.zones if z.name == "patch")
    assert patch.mu == m.params["terrain.kind.saturating.mu"]
    assert terrain.default.beta_s_per_m == m.params["terrain.kind.easy.beta_s_per_m"]


# --------------------------------------------------------------------------------------------
# Rows, engines
# --------------------------------------------------------------------------------------------


def test_rows_have_every_column(spec, missions, serial_rows):
    names = schema_for(spec).names
    for m, row in zip(missions, serial_rows, strict=True):
        assert list(row) == names
        assert row["id"] == m.id and row["ok"] and row["error"] == "" and row["aborted"] == ""
        assert row["sim_s"] == pytest.approx(3.0) and row["mission_time_s"] == pytest.approx(3.0)
        assert row["wall_s"] > 0
        assert 0 < row["peak_error_saturated"] < 1 and 0 < row["saturation_time_s"] <= 3.0
    # speed adaptation keeps the saturated formation error smaller, on the same draws
    assert serial_rows[0]["peak_error_saturated"] < serial_rows[1]["peak_error_saturated"]


@pytest.mark.slow
def test_same_results_from_every_engine(tmp_path, spec, missions, serial_rows):
    ref = metric_values(serial_rows, spec.metrics)
    engines = {"serial": (SerialEngine(), 3), "process1": (ProcessEngine(1), 4),
               "process2": (ProcessEngine(2), 1)}
    for name, (engine, batch) in engines.items():
        out = tmp_path / name
        rep = run_sweep(spec, missions, out, engine, batch_size=batch, summary=False)
        assert rep.ok == 4 and not rep.interrupted
        rows = read_results(out).to_pylist()
        assert same_bits(metric_values(rows, spec.metrics), ref), name


def test_same_results_however_many_fleets_share_a_world(spec, missions, serial_rows):
    """run_batch with every mission in its own world, and with all four as fleets of one
    world (rover_mj.batch): the same metric bits as the serial reference."""
    import warnings

    import rover_mj.batch as batch

    ref = metric_values(serial_rows, spec.metrics)
    worlds = []
    real = batch.BatchSimulation.__init__

    def counting(self, jobs):
        worlds.append(len(jobs))
        real(self, jobs)

    batch.BatchSimulation.__init__ = counting
    try:
        for fleets in (1, 4):
            worlds.clear()
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # a batch falling back would warn: fail
                rows = run_batch(missions, fleets_per_world=fleets)
            assert worlds == ([] if fleets == 1 else [4])  # the batch really ran
            assert all(r["ok"] for r in rows)
            assert same_bits(metric_values(rows, spec.metrics), ref), fleets
    finally:
        batch.BatchSimulation.__init__ = real


@pytest.mark.slow
def test_same_results_on_dask(spec, missions, serial_rows):
    pytest.importorskip("distributed", reason="dask[distributed] is not installed "
                        "(pip install 'rover_mj[dask]')")
    engine = DaskEngine(workers=1, processes=False)
    got = dict(engine.map_batches(run_batch, [missions[:2], missions[2:]]))
    rows = got[0] + got[1]
    assert same_bits(metric_values(rows, spec.metrics), metric_values(serial_rows, spec.metrics))


@pytest.mark.slow
def test_a_mission_that_raises_is_a_failed_row_and_is_rerun_on_resume(tmp_path, spec, missions,
                                                                     monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setenv(FAULT_ENV, json.dumps({"raise": [1]}))
    rep = run_sweep(spec, missions, out, SerialEngine(), batch_size=2)
    assert (rep.ok, rep.failed, rep.interrupted) == (3, 1, False)
    rows = read_results(out).to_pylist()
    assert [r["ok"] for r in rows] == [True, False, True, True]
    assert rows[1]["error"] == "RuntimeError: injected failure of mission 1"
    assert np.isnan(rows[1]["peak_error_saturated"]) and rows[1]["id"] == missions[1].id
    assert (out / "summary.md").is_file() and "failed: 1" in (out / "summary.md").read_text()
    monkeypatch.delenv(FAULT_ENV)
    rep = run_sweep(spec, missions, out, SerialEngine(), batch_size=2)
    assert (rep.skipped, rep.ran, rep.ok) == (3, 1, 1)  # only the failed one again
    rows = read_results(out).to_pylist()
    assert [r["ok"] for r in rows] == [True] * 4 and len({r["id"] for r in rows}) == 4
    every = pa.concat_tables([pq.read_table(p) for p in part_files(out)])
    assert every.num_rows == 5  # the failed row is kept in its part; the table has one row per id


@pytest.mark.slow
def test_a_killed_worker_is_replaced_and_its_batch_retried(tmp_path, spec, missions, monkeypatch):
    marker = tmp_path / "killed-once"
    monkeypatch.setenv(FAULT_ENV, json.dumps({"kill": {"index": 2, "marker": str(marker)}}))
    engine = ProcessEngine(2)
    rep = run_sweep(spec, missions, tmp_path / "out", engine, batch_size=1, summary=False)
    assert marker.exists() and engine.rebuilds >= 1
    assert (rep.ok, rep.failed) == (4, 0)
    rows = read_results(tmp_path / "out").to_pylist()
    assert [r["index"] for r in rows] == [0, 1, 2, 3] and all(r["ok"] for r in rows)


@pytest.mark.slow
def test_a_batch_that_always_kills_its_worker_fails_alone(tmp_path, spec, missions, monkeypatch):
    monkeypatch.setenv(FAULT_ENV, json.dumps({"kill": {"index": 1, "marker": ""}}))
    engine = ProcessEngine(2)
    rep = run_sweep(spec, missions, tmp_path / "out", engine, batch_size=1, summary=False)
    rows = read_results(tmp_path / "out").to_pylist()
    assert [r["ok"] for r in rows] == [True, False, True, True] and rep.failed == 1
    assert rows[1]["error"].startswith("BrokenProcessPool")


# --------------------------------------------------------------------------------------------
# Files: schema, atomic parts, resume after SIGINT
# --------------------------------------------------------------------------------------------


def test_parts_have_the_explicit_schema_and_no_tmp_is_left(tmp_path, spec, missions, serial_rows):
    out = tmp_path / "out"
    w = PartWriter(out, schema_for(spec))
    w.write(serial_rows[:2])
    w.write(serial_rows[2:])
    assert [p.name for p in part_files(out)] == ["part-00000.parquet", "part-00001.parquet"]
    assert not list(out.glob("*.tmp"))
    schema = pq.read_schema(out / "part-00000.parquet")
    assert schema.equals(schema_for(spec), check_metadata=False)
    assert schema.field("id").type == pa.string() and schema.field("index").type == pa.int64()
    assert schema.field("coordination.speed_adaptation").type == pa.bool_()
    assert schema.field("rovers[1].start_xy_m").type == pa.list_(pa.float64(), 2)
    assert schema.field("rovers[2].k_s2").type == pa.float64()
    assert all(schema.field(m).type == pa.float64() for m in spec.metrics)
    assert schema.field("ok").type == pa.bool_() and schema.field("wall_s").type == pa.float64()


def test_a_part_is_whole_or_absent(tmp_path, spec, serial_rows, monkeypatch):
    out = tmp_path / "out"
    w = PartWriter(out, schema_for(spec))

    def crash(src, dst):
        raise OSError("killed before the rename")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError):
        w.write(serial_rows)
    monkeypatch.undo()
    assert part_files(out) == [] and len(list(out.glob("*.tmp"))) == 1
    PartWriter(out, schema_for(spec))  # a new driver removes the leftover
    assert not list(out.glob("*.tmp"))


def test_an_out_folder_of_another_sweep_is_refused(tmp_path, spec, serial_rows):
    out = tmp_path / "out"
    PartWriter(out, schema_for(spec)).write(serial_rows)
    other = load_sweep(write_spec(tmp_path, '[grid]\n"rovers[1].mass_kg" = [30.0]\n'))
    with pytest.raises(InputError, match="another sweep"):
        PartWriter(out, schema_for(other))


def _sweep_cmd(spec_path: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "rover_mj", "sweep", str(spec_path), "--out", str(out),
            "--engine", "process", "--workers", "1", "--batch-size", "1", "--progress"]


@pytest.mark.slow
def test_sigint_stops_the_sweep_and_the_same_command_resumes_it(tmp_path):
    # 20 missions of ~0.1 s: the signal, sent within ~0.05 s of the first part, lands with
    # ~2 s of missions left (6 missions could all finish first: a CI run saw it)
    n = 20
    spec_path = write_spec(tmp_path, fixture_body(missions=n // 2))
    out = tmp_path / "out"
    env = dict(os.environ, MUJOCO_GL="egl")
    proc = subprocess.Popen(_sweep_cmd(spec_path, out), cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300  # a cold numba cache compiles first (1-3 min)
    while not part_files(out) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert part_files(out), proc.communicate()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr
    assert not list(out.glob("*.tmp")) and not (out / "summary.md").exists()
    first = read_results(out)
    assert 1 <= first.num_rows < n
    rerun = subprocess.run(_sweep_cmd(spec_path, out), cwd=ROOT, env=env, capture_output=True,
                           text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    final = read_results(out)
    ids = final.column("id").to_pylist()
    assert final.num_rows == n and len(set(ids)) == n and all(final.column("ok").to_pylist())
    assert ids == [m.id for m in expand(load_sweep(spec_path))]
    every = pa.concat_tables([pq.read_table(p) for p in part_files(out)])
    assert every.num_rows == n  # nothing run twice
    assert set(first.column("id").to_pylist()) <= set(ids)
    assert (out / "summary.md").is_file() and (out / "hist_peak_error_saturated.png").is_file()


@pytest.mark.no_loop
@pytest.mark.parametrize("error", [EOFError("unexpected EOF"), OSError(32, "Broken pipe")])
def test_a_pool_that_cannot_start_its_workers_during_a_stop_just_stops(monkeypatch, error):
    """A signal to the whole process group while the pool starts: the forkserver dies and
    submit raises EOFError or OSError (not BrokenProcessPool). With the stop asked for,
    the engine stops with nothing run (it was a ~40-line traceback and exit 1)."""
    from rover_mj.sweep import engine as eng

    class Dead:  # a pool whose forkserver died
        def submit(self, fn, *a):
            raise error

        def shutdown(self, wait=True, cancel_futures=False):
            pass

    e = eng.ProcessEngine(2)
    monkeypatch.setattr(e, "_pool", Dead)
    assert list(e.map_batches(len, [[1], [2]], should_stop=iter([False, True, True]).__next__)) == []
    # without a stop: a pool that can never start (a forkserver whose warm-up fails) is an
    # error after MAX_DEAD_POOLS tries, not an endless rebuild (a review found one)
    e = eng.ProcessEngine(2)
    monkeypatch.setattr(e, "_pool", Dead)
    with pytest.raises(RuntimeError, match="could not start its workers 3 times"):
        list(e.map_batches(len, [[1], [2]]))
    assert e.rebuilds == eng.MAX_DEAD_POOLS - 1


def test_a_stop_after_the_last_batch_still_stops_and_the_same_call_writes_the_summary(
        tmp_path, spec, missions, serial_rows):
    out = tmp_path / "out"
    stop = {"requested": False}
    by_id = {r["id"]: r for r in serial_rows}

    class Last:  # the stop is asked for while the last batch's rows are being handed over
        def map_batches(self, fn, batches, should_stop=None):
            for i, batch in enumerate(batches):
                stop["requested"] = i == len(batches) - 1
                yield i, [by_id[m.id] for m in batch]

        def describe(self):
            return "last"

    rep = run_sweep(spec, missions, out, Last(), batch_size=2,
                    should_stop=lambda: stop["requested"])
    assert rep.ran == len(missions) and rep.interrupted and rep.summary == ()
    assert not (out / "summary.md").exists()
    stop["requested"] = False
    again = run_sweep(spec, missions, out, Last(), batch_size=2,
                      should_stop=lambda: stop["requested"])
    assert again.ran == 0 and again.skipped == len(missions) and not again.interrupted
    assert (out / "summary.md").is_file()


@pytest.mark.slow
def test_summary_and_plots(tmp_path, spec, missions, serial_rows):
    out = tmp_path / "out"
    PartWriter(out, schema_for(spec)).write(serial_rows)

    class Done:  # every row is there: the driver only writes the summary
        def map_batches(self, fn, batches, should_stop=None):
            return iter(())

        def describe(self):
            return "none"

    rep = run_sweep(spec, missions, out, Done(), batch_size=4)
    assert rep.skipped == 4 and rep.ran == 0
    text = (out / "summary.md").read_text()
    assert "missions: 4, ok: 4, failed: 0" in text
    assert "## Grid point 0: coordination.speed_adaptation=true" in text
    assert "## Grid point 1: coordination.speed_adaptation=false" in text
    assert "| peak_error_saturated | 2 |" in text
    for m in ("peak_error_saturated", "peak_error_unsaturated", "saturation_time_s", "mission_time_s"):
        assert (out / f"hist_{m}.png").stat().st_size > 1000
    assert json.loads((out / "sweep.json").read_text())["grid_points"] == 2


@pytest.mark.parametrize("values", [
    [1.0, 1.0 + 2.2e-16, 1.0 + 4.4e-16, 1.0],  # equal up to rounding: numpy refuses the bins
    [0.0, 0.0, 0.0, 0.0],
    [3e-300, 3e-300, 3e-300, 3.0000000000000003e-300],
    [0.1, 0.2, 0.3, 0.4],
])
def test_histograms_of_values_equal_up_to_rounding_are_drawn(tmp_path, spec, values):
    """A metric equal in every mission up to a few ULPs (a sweep of a parameter that does not
    change it) once crashed the summary, so the sweep could never finish."""
    from rover_mj.sweep.summary import PLOTTED, plot_distributions

    plotted = [k for k in PLOTTED if k in spec.metrics]
    cols = {"ok": np.ones(4, bool), "grid_point": np.array([0, 1, 0, 1]),
            **{k: np.array(values) for k in plotted}}
    files = plot_distributions(tmp_path, spec, cols)
    assert [p.name for p in files] == [f"hist_{k}.png" for k in plotted] and plotted
    assert all(p.stat().st_size > 1000 for p in files)


def test_paper_mission_metrics(tmp_path):
    spec = load_sweep(write_spec(tmp_path, '[grid]\nduration_s = [1.0]\n', scenario=PAPER))
    assert "v_bar_follower1" in spec.metrics and "error_saturated" in spec.metrics
    [row] = run_batch(expand(spec))
    assert row["ok"] and row["sim_s"] == pytest.approx(1.0)
    assert np.isnan(row["v_bar_follower1"])  # the window is not reached in 1 s
    assert row["t_switch"] != row["t_switch"] and row["rest_speed_end"] >= 0.0
    bad = write_spec(tmp_path, 'metrics = ["v_bar"]\n', scenario=PAPER, name="bad.toml")
    with pytest.raises(InputError, match="did you mean 'v_bar_follower1'"):
        load_sweep(bad)


def test_collisions_metric_counts_contacts_begun():
    """A rover driven north into a rock: one contact begins (it stays against the rock);
    past a rock 0.2 m to its side: none."""
    from rover_mj.scenario import scenario_from_dict
    from rover_mj.sim import Simulation
    from rover_mj.sweep.runner import mission_metrics
    from rover_mj.terrain import terrain_from_dict

    easy = {"name": "easy", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07}
    rock = {"name": "rock", "kind": "obstacle", "shape": "circle", "center_m": [0.0, 6.0],
            "radius_m": 1.0}
    sc = scenario_from_dict({"rovers": [{"name": "solo", "radius_m": 0.3}],
                             "phases": [{"kind": "straight", "duration_s": 8, "speed_m_s": 1.0}]})
    hit = Simulation(sc, terrain=terrain_from_dict({"default": easy, "zones": [rock]})).run(
        log_every=10)
    beside = rock | {"center_m": [1.5, 6.0]}  # hull 0.3 m: a 0.2 m gap
    free = Simulation(sc, terrain=terrain_from_dict({"default": easy, "zones": [beside]})).run(
        log_every=10)
    assert mission_metrics(hit, sc)["collisions"] == 1.0
    assert mission_metrics(free, sc)["collisions"] == 0.0


# --------------------------------------------------------------------------------------------
# Recording chosen missions
# --------------------------------------------------------------------------------------------


def _messages(path: Path) -> dict:
    from rover_mj.sinks.mcap_sink import read_archive

    arch = read_archive(path)
    return {topic: [(t, msg.SerializeToString()) for t, msg in rows]
            for topic, rows in arch.topics.items()}


@pytest.mark.slow
def test_record_archives_chosen_missions_as_a_lone_run_would(tmp_path, spec, missions, serial_rows):
    """--record first:2 of a sweep batched 4 fleets per world: each chosen mission's archive
    holds exactly the messages of that mission's lone run archived at the same interval
    (Simulation with the sweep's archive sink), and the rows are those of a sweep without it."""
    from rover_mj.sim import Simulation
    from rover_mj.sweep.runner import _log_every, archive_sink
    from rover_mj.sweep.spec import build

    out = tmp_path / "out"
    assert main(["sweep", str(SPEC), "--out", str(out), "--engine", "serial", "--limit", "4",
                 "--fleets-per-world", "4", "--record", "first:2"]) == 0
    records = sorted(p.name for p in (out / "records").iterdir())
    assert records == sorted(m.id for m in missions[:2])
    for m in missions[:2]:
        sc, terrain = build(m)
        alone = tmp_path / "alone" / m.id / "run.mcap"
        Simulation(sc, terrain).run(log_every=_log_every(sc),
                                    sinks=(archive_sink(alone, sc, terrain),))
        got, want = _messages(out / "records" / m.id / "run.mcap"), _messages(alone)
        assert got.keys() == want.keys() and len(got["/rovers/poses"]) > 100
        assert got == want
    rows = read_results(out).to_pylist()
    assert same_bits(metric_values(rows, spec.metrics), metric_values(serial_rows, spec.metrics))


@pytest.mark.slow
def test_workers_and_forkserver_die_with_a_killed_driver(tmp_path):
    """SIGKILL the sweep driver while its workers run (each mission sleeps 30 s): the
    forkserver dies with it (PR_SET_PDEATHSIG) and each worker with the forkserver, well
    within the 120 s the issue allows (bound 20 s; measured ~1 s). Linux only."""
    import signal
    import subprocess
    import sys
    import time

    import psutil

    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    from rover_mj.sweep.runner import FAULT_ENV

    spec = Path(__file__).parent / "fixtures" / "sweep" / "spec.toml"
    env = dict(os.environ, **{FAULT_ENV: '{"sleep_s": 30}'})
    driver = subprocess.Popen([sys.executable, "-m", "rover_mj", "sweep", str(spec), "--out",
                               str(tmp_path / "out"), "--workers", "2"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        proc = psutil.Process(driver.pid)
        deadline = time.time() + 90.0
        kids: list = []
        while time.time() < deadline:  # the forkserver and the two workers
            kids = proc.children(recursive=True)
            if len(kids) >= 3:
                break
            time.sleep(0.5)
        assert len(kids) >= 3, "the workers never started"
        time.sleep(2.0)
        os.kill(driver.pid, signal.SIGKILL)
        driver.wait(10)
        gone, alive = psutil.wait_procs(kids, timeout=20.0)
        assert not alive, [p.pid for p in alive]
    finally:
        if driver.poll() is None:
            driver.kill()


def test_a_long_validation_reports_its_progress(spec):
    """expand() calls progress(done, total) every progress_every_s of wall time and once at
    the end; with 0 s it reports before every mission: 0 ... 5 of 6, then 6 of 6. The CLI
    prints these as one line each to stderr when validation takes longer than 2 s."""
    seen = []
    missions = expand(spec, progress=lambda d, t: seen.append((d, t)), progress_every_s=0.0)
    n = len(missions)
    assert seen == [(i, n) for i in range(n)] + [(n, n)]
    quiet = []
    expand(spec, progress=lambda d, t: quiet.append((d, t)))
    assert quiet == [(n, n)]  # (a short one: only the final call)
