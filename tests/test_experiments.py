"""Every experiment script runs headless (short), and the wedge on a random map start to stop."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from rover_mj.paths import experiments_dir


def load(name: str, script: str = "run.py"):
    path = experiments_dir() / name / script
    spec = importlib.util.spec_from_file_location(f"exp_{name}_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_mission", "paper_mission_path", "wedge_random",
                                  "paper_mission_wheeled"])
def test_experiment_scripts_run_headless(name, tmp_path):
    mod = load(name)
    mod.main(["--out", str(tmp_path), "--duration", "6"])
    for f in ("run.mcap", "run.rrd", "results.md", "results.json", "fig2_map.png",
              "fig6_estimates.png"):
        assert (tmp_path / f).stat().st_size > 0, f


@pytest.mark.slow
def test_the_faults_scenario_runs_and_rides_out_its_faults():
    """experiments/faults, whole (100 s) and headless. The 3 s blackout at 60 s stops both
    followers (leader_lost at 61 s, 1 s of expiry), the fleet waits, and at 63 s they are
    heard again; follower 2's y motor dies at 88 s and it is lost at 89 s; follower 1 goes
    on in formation (its error as it senses it below 1 % from 1 s after the loss: the true
    error also carries its drifting position bias, ~2 cm by then); nothing collides."""
    from rover_mj.scenario import load_scenario
    from rover_mj.sim import Simulation

    res = Simulation(load_scenario(experiments_dir() / "faults" / "scenario.toml")).run(
        log_every=10)
    lost = res.events_of("leader_lost")
    assert sorted(e.rover for e in lost) == ["follower1", "follower2"]
    assert all(abs(e.t_s - 61.0) < 0.01 for e in lost)
    assert res.events_of("fleet_waits") and res.events_of("fleet_resumes")
    assert len(res.events_of("leader_heard")) == 2
    assert not res.events_of("collision")
    assert not np.array_equal(res.xy_sensed_m[:, 2], res.xy_m[:, 2])  # follower 2 is noisy
    faults = [(round(e.t_s, 3), e.rover, e.text.split(": ", 1)[-1]) for e in res.events_of("fault")]
    assert [f[:2] for f in faults] == [(85.0, "follower1"), (88.0, "follower2"),
                                       (89.0, "follower2")]
    assert "closes up" in faults[2][2]
    assert res.formation_error_perceived[res.t_s > 90.0].max() < 0.01


@pytest.mark.slow
def test_drift_script_runs_headless(tmp_path):
    mod = load("drift")
    res = mod.main(["--out", str(tmp_path), "--duration", "8"])
    assert set(res) == {"none", "projection", "sigma", "dead_zone"}
    for f in ("drift.png", "results.md", "results.json"):
        assert (tmp_path / f).stat().st_size > 0, f


def test_random_maps_are_reproducible():
    from rover_mj.terrain_gen import random_map

    a, b, c = random_map(3), random_map(3), random_map(4)
    assert a.to_dict() == b.to_dict() and a.to_dict() != c.to_dict()


@pytest.mark.slow
def test_wedge_of_five_on_a_random_map_start_to_stop(tmp_path):
    mod = load("wedge_random")
    res = mod.main(["--out", str(tmp_path)])
    assert res.aborted == "" and res.events_of("mission_end")
    after = res.phase >= 1  # after the rendezvous
    # bounded error: the same bound as the paper mission's while saturated (8 %)
    assert res.formation_error[after].max() < 0.08
    assert res.saturated[after, 1:].any()  # the map does make followers saturate
    assert np.all(np.isfinite(res.xy_m))
    assert res.speed_m_s()[-1].max() < 0.01  # at rest at the end


@pytest.mark.slow
def test_mixed_fleet_wedge_start_to_stop(tmp_path):
    """Point-mass leader, four wheeled followers (non-contiguous groups in the plant: rover 0
    point mass, 1-4 diff_drive), the same map and timeline: the same checks as above
    (measured: 4.1 % peak error after the rendezvous, point-mass fleet 3.4 %)."""
    mod = load("wedge_random")
    res = mod.main(["--out", str(tmp_path), "--fleet", "mixed"])
    sc, _ = mod.build(None, "mixed")
    assert [r.model for r in sc.rovers] == ["point_mass"] + ["diff_drive"] * 4
    assert res.aborted == "" and res.events_of("mission_end")
    after = res.phase >= 1
    assert res.formation_error[after].max() < 0.08
    assert res.saturated[after, 1:].any()
    assert not res.events_of("collision")
    assert res.speed_m_s()[-1].max() < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("spec", ["spec.toml", "spec_path.toml"])
def test_monte_carlo_runs_headless(tmp_path, spec):
    """The Monte Carlo script on each spec (timed, route), cut short: 4 missions of 3 s (2
    draws x with and without speed adaptation), the comparison figure, the paired
    comparison, one row per mission."""
    import json

    from rover_mj.sweep.results import read_results

    mod = load("monte_carlo")
    rep = mod.main(["--out", str(tmp_path), "--engine", "serial", "--limit", "4",
                    "--duration", "3", "--spec", spec])
    paired = json.loads((tmp_path / "paired.json").read_text())
    assert paired["missions_adapted"] == paired["missions_not_adapted"] == 2
    assert paired["contact_missions_adapted"] == 0  # 3 s: still in the rendezvous
    assert rep["ran"] == 4 and rep["failed"] == 0
    table = read_results(tmp_path)
    assert table.num_rows == 4 and len(set(table.column("id").to_pylist())) == 4
    assert sorted(table.column("coordination.speed_adaptation").to_pylist()) == [False, False,
                                                                                 True, True]
    assert (tmp_path / "comparison.png").stat().st_size > 0
    assert (tmp_path / "summary.md").stat().st_size > 0
    if spec == "spec.toml":  # the same folder, a quick look of other draws (another
        # --duration: other ids): the paired comparison counts only its own 2 missions
        again = mod.main(["--out", str(tmp_path), "--engine", "serial", "--limit", "2",
                          "--duration", "2", "--spec", spec])
        assert again["ran"] == 2 and read_results(tmp_path).num_rows == 6
        assert again["paired"]["missions_adapted"] == again["paired"]["missions_not_adapted"] == 1


@pytest.mark.slow
def test_noise_monte_carlo_runs_headless(tmp_path):
    """experiments/faults/noise_mc.py cut short: 4 missions of 2 s through the sweep, the
    figure and the table, one row per grid point run, each with its 4 missions."""
    mod = load("faults", "noise_mc.py")
    rows = mod.main(["--out", str(tmp_path), "--engine", "serial", "--limit", "4",
                     "--duration", "2"])
    assert sum(r["missions"] for r in rows) == 4
    assert all(np.isfinite(r["peak_error_pct_p50"]) for r in rows)
    for f in ("noise_mc.png", "noise_mc.md", "noise_mc.json", "summary.md"):
        assert (tmp_path / f).stat().st_size > 0, f


@pytest.mark.slow
def test_slopes_script_runs_headless(tmp_path):
    """experiments/slopes cut to 8 s: both variants, the table, the figure."""
    mod = load("slopes")
    res = mod.main(["--out", str(tmp_path), "--duration", "8"])
    assert set(res) == {"without the estimator", "with the estimator"}
    for f in ("slopes.png", "results.md", "results.json"):
        assert (tmp_path / f).stat().st_size > 0, f


@pytest.mark.no_loop
@pytest.mark.parametrize("name,script,argv", [
    ("paper_mission", "run.py", ["--duration", "-1"]),  # wrote its figures, then crashed
    ("wedge_random", "run.py", ["--duration", "nan"]),  # ran, "max formation error nan %"
    ("slopes", "run.py", ["--duration", "0"]),
    ("monte_carlo", "run.py", ["--limit", "0"]),  # a traceback and a half-made folder
    ("monte_carlo", "run.py", ["--workers", "0"]),  # silently the CPU count
    ("faults", "noise_mc.py", ["--duration", "inf"]),
])
def test_a_scripts_bad_numbers_are_refused_before_anything_runs(tmp_path, capsys, name, script,
                                                                 argv):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        load(name, script).main(["--out", str(out), *argv])
    assert info.value.code == 2
    assert argv[0] in capsys.readouterr().err and not out.exists()
