"""Degenerate runs (issue 18): a leader alone, a scenario with no phase, a run shorter than
one step. Each runs and reports what exists: the archive, the recording, five figures and
the results, exit status 0, no traceback."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from rover_mj.cli import main
from rover_mj.sinks.archive import result_from_archive

SOLO = 'name = "solo"\n[[rovers]]\nname = "leader"\n' \
       '[[phases]]\nkind = "straight"\nduration_s = 3.0\nspeed_m_s = 0.5\n'
NO_PHASE = 'name = "nophase"\n[[rovers]]\nname = "leader"\n' \
           '[[rovers]]\nname = "f1"\nstart_xy_m = [2.5, 0.0]\n'
OUTPUTS = {"run.mcap", "run.rrd", "results.json", "results.md", "fig2_map.png",
           "fig3_commands.png", "fig4_formation_error.png", "fig5_force_speed.png",
           "fig6_estimates.png"}


@pytest.mark.parametrize("text, extra, steps", [
    (SOLO, [], 3000),  # a leader alone: 3 s
    (NO_PHASE, [], 0),  # no phase: a run of 0 s
    (SOLO, ["--duration", "1e-9"], 0),  # below one 1 ms step
])
def test_degenerate_runs_report_what_exists(tmp_path, text, extra, steps):
    sc = tmp_path / "scenario.toml"
    sc.write_text(text)
    out = tmp_path / "out"
    assert main(["run", str(sc), "--out", str(out), "--progress", "off", *extra]) == 0
    assert OUTPUTS <= {p.name for p in out.iterdir()}
    summary = json.loads((out / "results.json").read_text())
    assert summary["steps"] == steps
    assert summary["duration_s"] == pytest.approx(steps * 1e-3 - (1e-3 if steps else 0.0))
    _, _, res = result_from_archive(out / "run.mcap")
    assert res.names[0] == "leader"


def test_a_mujoco_warning_stops_the_run_with_an_error(tmp_path, capsys):
    """An absurd F_max (1e300 N) makes MuJoCo find a huge qacc and reset its data. Before,
    the run went on from t = 0 each step and exited 0 after "0.001 s simulated". Now the
    step's warning stops every fleet with a mujoco_warning event naming the rover, the
    outputs up to there are written, and the CLI says so in one line, exit status 1."""
    code, sc, out = _run(tmp_path, 'name = "huge"\n[[rovers]]\nname = "leader"\nf_max_n = '
                         '1e300\nk_p_s1 = 1e290\n[[phases]]\nkind = "straight"\nduration_s = '
                         '3.0\nspeed_m_s = 0.5\n')
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "MuJoCo warned" in err[0] and "at leader" in err[0]
    _, _, res = result_from_archive(out / "run.mcap")
    warned = res.events_of("mujoco_warning")
    assert warned and warned[0].rover == "leader"
    assert res.t_s.size <= 1 and np.all(np.diff(res.t_s) > 0)  # stopped in the first step
    assert json.loads((out / "results.json").read_text())["steps"] <= 1


def test_an_unstable_mission_does_not_stop_the_missions_sharing_its_world():
    """In a sweep's shared world MuJoCo's reset stops every fleet; the group then runs again
    one world per mission, so only the unstable mission carries the warning."""
    from rover_mj.scenario import scenario_from_dict
    from rover_mj.sweep.runner import simulate

    good = {"name": "good", "rovers": [{"name": "leader"}],
            "phases": [{"kind": "straight", "duration_s": 0.5, "speed_m_s": 0.5}]}
    bad = {"name": "bad", "rovers": [{"name": "leader", "f_max_n": 1e300, "k_p_s1": 1e290}],
           "phases": [{"kind": "straight", "duration_s": 0.5, "speed_m_s": 0.5}]}
    out = simulate([(scenario_from_dict(good), None), (scenario_from_dict(bad), None)],
                   fleets_per_world=2)
    (res_good, _), (res_bad, _) = out
    assert not res_good.events_of("mujoco_warning") and not res_good.aborted
    assert res_good.t_s[-1] == pytest.approx(0.5, abs=0.02)
    assert res_bad.events_of("mujoco_warning") and res_bad.aborted


def _run(tmp_path: Path, text: str) -> tuple[int, Path, Path]:
    """rover-mj run of the scenario ``text`` (no recording, no progress): (exit status, the
    scenario's path, the output folder)."""
    sc = tmp_path / "scenario.toml"
    sc.write_text(text)
    out = tmp_path / "out"
    return main(["run", str(sc), "--out", str(out), "--progress", "off", "--no-rrd"]), sc, out


def _err(capsys) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


def test_outputs_that_cannot_be_written_are_refused_in_one_line(tmp_path, capsys):
    """An --out that is a file, a recover or world --xml into a missing folder, random bytes
    to recover or view, an MCAP that is not rover_mj's: exit 2, one line, nothing written."""
    from mcap.writer import Writer

    sc = tmp_path / "solo.toml"
    sc.write_text(SOLO)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(bytes(range(256)) * 4)
    other = tmp_path / "other.mcap"
    with other.open("wb") as fh:  # a valid MCAP from another tool: no rover_mj metadata
        w = Writer(fh)
        w.start()
        w.finish()
    cases = [
        (["run", str(sc), "--out", str(a_file)], "is not a folder"),
        (["recover", str(junk), str(tmp_path / "fixed.mcap")], "not an MCAP file"),
        (["recover", str(other), str(tmp_path / "missing" / "fixed.mcap")], "no such folder"),
        (["world", str(sc), "--xml", str(tmp_path / "missing" / "w.xml")], "no such folder"),
        (["view", str(junk), "--rrd", str(tmp_path / "v.rrd")], "not an MCAP file"),
        (["view", str(other), "--rrd", str(tmp_path / "v.rrd")], "not a rover_mj archive"),
    ]
    for argv, words in cases:
        assert main(argv) == 2, argv
        err = _err(capsys)
        assert len(err) == 1 and words in err[0], (argv, err)
    assert not (tmp_path / "missing").exists() and not (tmp_path / "v.rrd").exists()


def test_two_writers_on_one_output_folder_are_refused(tmp_path, capsys):
    """A run or sweep driver holds a lock on its --out: a second one is refused in one line
    naming the holder (before, two runs on one folder corrupted run.mcap). Released after."""
    import os

    from rover_mj.atomic import FolderLock

    sc = tmp_path / "solo.toml"
    sc.write_text(SOLO)
    out = tmp_path / "out"
    out.mkdir()
    held = FolderLock(out)
    assert main(["run", str(sc), "--out", str(out), "--progress", "off", "--no-rrd"]) == 2
    err = _err(capsys)
    assert len(err) == 1 and f"pid {os.getpid()}" in err[0] and "in use" in err[0]
    assert not (out / "run.mcap").exists()
    held.close()
    assert main(["run", str(sc), "--out", str(out), "--progress", "off", "--no-rrd",
                 "--duration", "0.1"]) == 0
    assert main(["run", str(sc), "--out", str(out), "--progress", "off", "--no-rrd",
                 "--duration", "0.1"]) == 0  # the lock went with the first run


def test_every_writer_of_a_folder_takes_its_lock(tmp_path, capsys):
    """Not only the CLI's run and sweep: the library's run_sweep and run_recorded, a script's
    Monte Carlo helper, and rerun (before it writes the inputs it reruns) are refused on a
    folder another writer holds, and write nothing there (two Monte Carlo scripts on one
    --out once overwrote each other's result parts)."""
    import argparse
    from pathlib import Path

    from rover_mj.atomic import FolderLock
    from rover_mj.errors import InputError
    from rover_mj.experiment import run_recorded
    from rover_mj.scenario import scenario_from_dict
    from rover_mj.sweep.driver import run_script_sweep, run_sweep
    from rover_mj.sweep.engine import SerialEngine
    from rover_mj.sweep.spec import expand, load_sweep

    spec_path = Path(__file__).parent / "fixtures" / "sweep" / "spec.toml"
    sc = tmp_path / "solo.toml"
    sc.write_text(SOLO)
    src = tmp_path / "src"
    assert main(["run", str(sc), "--out", str(src), "--progress", "off", "--no-rrd",
                 "--duration", "0.1"]) == 0
    capsys.readouterr()
    busy = tmp_path / "busy"
    busy.mkdir()
    held = FolderLock(busy)
    spec = load_sweep(spec_path)
    quick = argparse.Namespace(out=str(busy), duration=1.0, limit=2, engine="serial", workers=1)
    calls = [
        lambda: run_sweep(spec, expand(spec, limit=2), busy, SerialEngine()),
        lambda: run_script_sweep(spec_path, quick),
        lambda: run_recorded(scenario_from_dict({"rovers": [{"name": "leader"}]}), busy, 0.1),
    ]
    for call in calls:
        with pytest.raises(InputError, match="in use by another rover-mj"):
            call()
    assert main(["rerun", str(src / "run.mcap"), "--out", str(busy), "--no-rrd"]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "in use" in err[0], err
    assert sorted(p.name for p in busy.iterdir()) == [FolderLock.NAME]  # nothing else
    held.close()
    rep = run_sweep(spec, expand(spec, limit=2), busy, SerialEngine(), summary=False)
    assert rep.ran == 2 and not rep.interrupted
    FolderLock(busy).close()  # run_sweep released it


def test_a_disk_that_fills_stops_the_run_with_its_files_complete(tmp_path, capsys, monkeypatch):
    """The disk's free space falls below what the run keeps to close its files after 2 s of
    a 3 s run (statvfs faked: the guard is the only reader). Before, a full disk ended in a
    traceback (or, in the Rerun writer, hung) with two .part files. Now: one line naming the
    folder and the time, exit status 1, run.mcap and run.rrd complete up to the block
    before; the archive reads back."""
    from rover_mj.sinks import space

    written = {"blocks": 0}

    def free(path) -> int:
        written["blocks"] += 1  # the archive's room, the guard's start, then each 0.5 s block
        return 10 * space.MIN_FREE_BYTES if written["blocks"] <= 6 else space.MIN_FREE_BYTES - 1

    monkeypatch.setattr(space, "free_bytes", free)
    sc = tmp_path / "scenario.toml"
    sc.write_text(SOLO)
    out = tmp_path / "out"
    assert main(["run", str(sc), "--out", str(out), "--progress", "off"]) == 1
    err = _err(capsys)
    assert len(err) == 1 and str(out) in err[0] and "free on its disk" in err[0]
    assert "at t = 2.000 s" in err[0]
    assert {"run.mcap", "run.rrd"} <= {p.name for p in out.iterdir()}
    assert not list(out.glob("*.part"))
    _, _, res = result_from_archive(out / "run.mcap")
    assert res.t_s[-1] == pytest.approx(1.99, abs=1e-9)  # the blocks before (100 Hz rows)


def test_a_disk_already_full_refuses_the_run_before_it_writes(tmp_path, capsys, monkeypatch):
    """No room for the run's archive: refused as input (exit 2, one line naming the key that
    sets the run's length), nothing written. Room for the archive's estimate but not for the
    margin the guard keeps: refused by the guard before the first block (exit 1)."""
    from rover_mj.sinks import space

    monkeypatch.setattr(space, "free_bytes", lambda path: 0)
    sc = tmp_path / "scenario.toml"
    sc.write_text(SOLO)
    out = tmp_path / "out"
    assert main(["run", str(sc), "--out", str(out), "--progress", "off"]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "phases: 3 s at 100 Hz needs an archive" in err[0]
    assert "GB free" in err[0] and not out.exists()
    calls = iter([10 * space.MIN_FREE_BYTES] + [space.MIN_FREE_BYTES - 1] * 10)
    monkeypatch.setattr(space, "free_bytes", lambda path: next(calls))
    assert main(["run", str(sc), "--out", str(out), "--progress", "off"]) == 1
    err = _err(capsys)
    assert len(err) == 1 and "before the run" in err[0]
    assert {p.name for p in out.iterdir()} <= {".rover_mj.lock"}


@pytest.mark.no_loop
@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_an_interrupt_while_waiting_for_the_figures_child_kills_it():
    """rover_mj.report._reap: Ctrl-C (any exception) while it waits for the forked child
    kills and reaps the child before it propagates: no orphan goes on drawing into the run's
    folder after the run has given it up."""
    import signal
    import time

    from rover_mj import report

    pid = os.fork()
    if pid == 0:  # the child: a drawing that takes long
        time.sleep(30.0)
        os._exit(0)

    def interrupt(*_):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, 0.3)
    t0 = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            report._reap(pid, time.monotonic() + 20.0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)
    assert time.monotonic() - t0 < 10.0
    with pytest.raises(ChildProcessError):  # killed and reaped: gone
        os.waitpid(pid, os.WNOHANG)
    # a child reaped by someone else counts as failed (its figures are redrawn), no error
    pid = os.fork()
    if pid == 0:
        os._exit(0)
    os.waitpid(pid, 0)
    assert report._reap(pid, time.monotonic() + 5.0) is False


def test_figures_from_the_forked_child_are_the_ones_drawn_alone(tmp_path, monkeypatch):
    """rover_mj.report.save_figures: two figures drawn by a forked child, the others here,
    give the same files byte for byte as all five drawn in one process; and when the child
    fails, or hangs past CHILD_TIMEOUT_S, this process draws its figures itself."""
    import sys
    import time

    from rover_mj import report
    from rover_mj.paths import experiments_dir
    from rover_mj.scenario import load_scenario
    from rover_mj.sim import Simulation

    if not sys.platform.startswith("linux"):
        pytest.skip("the figures are forked only on Linux")
    monkeypatch.setattr(report.os, "cpu_count", lambda: 2)  # (it forks on two cores or more)
    children, fork = [], report._fork_drawing

    def counted_fork(*a):
        children.append(fork(*a))
        return children[-1]

    monkeypatch.setattr(report, "_fork_drawing", counted_fork)
    sc = load_scenario(experiments_dir() / "demo" / "scenario.toml")
    sim = Simulation(sc)
    res = sim.run(3.0, log_every=10)
    args = (res, sim.terrain, list(sim.mass), list(sim.fmax))
    outs = {k: tmp_path / k for k in ("alone", "forked", "child_failed")}
    for p in outs.values():
        p.mkdir()
    report.save_figures(*args, outs["alone"], parallel=False)
    report.save_figures(*args, outs["forked"], parallel=True)
    parent, real = os.getpid(), report.fig_error

    def fails_in_a_child(r):
        if os.getpid() != parent:
            raise RuntimeError("a child that cannot draw")
        return real(r)

    monkeypatch.setattr(report, "fig_error", fails_in_a_child)
    report.save_figures(*args, outs["child_failed"], parallel=True)

    def hangs_in_a_child(r):  # (a lock a thread of the parent held at the fork, say)
        if os.getpid() != parent:
            time.sleep(60.0)
        return real(r)

    monkeypatch.setattr(report, "fig_error", hangs_in_a_child)
    monkeypatch.setattr(report, "CHILD_TIMEOUT_S", 1.0)
    outs["child_stuck"] = tmp_path / "child_stuck"
    outs["child_stuck"].mkdir()
    t0 = time.monotonic()
    report.save_figures(*args, outs["child_stuck"], parallel=True)
    assert time.monotonic() - t0 < 30.0  # killed after 1 s, not waited for (60 s)
    assert len(children) == 3 and all(children)  # (forked each time)
    for pid in children:  # each reaped: none left running, none a zombie
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)
    names = sorted(p.name for p in outs["alone"].iterdir())
    assert names == sorted(o for o in OUTPUTS if o.endswith(".png"))
    for other in ("forked", "child_failed", "child_stuck"):
        assert sorted(p.name for p in outs[other].iterdir()) == names
        for n in names:
            assert (outs[other] / n).read_bytes() == (outs["alone"] / n).read_bytes(), (other, n)


def test_a_timed_turn_that_ends_on_a_heading_runs_every_phase_after_it():
    """A timed mission whose turn ends only on a heading: the run lasts until the mission
    ends (it once lasted the sum of the durations, 0 s for the turn, and cut the mission
    inside the turn). Closed form: a turn from 90 to 180 deg at 0.2 rad/s takes
    (pi/2) / 0.2 = 7.854 s; the turn's ramp is compensated at its end (rover_mj.mission).
    Each phase starts on the step after the one its predecessor ended on, so phase k starts
    within k + 1 steps (1 ms each) of its nominal time, and the mission ends within 5."""
    from rover_mj.route import ROUTE_TIME_MARGIN, expected_time_s, run_time_s
    from rover_mj.scenario import scenario_from_dict
    from rover_mj.sim import Simulation

    sc = scenario_from_dict({"rovers": [{"name": "leader", "start_heading_deg": 90.0}],
                             "phases": [
        {"kind": "straight", "duration_s": 2.0, "speed_m_s": 1.0},
        {"kind": "turn", "turn_rate_rad_s": 0.2, "until_heading_deg": 180.0},
        {"kind": "straight", "duration_s": 3.0},
        {"kind": "stop", "duration_s": 2.0}]})
    turn_s = (np.pi / 2) / 0.2
    assert expected_time_s(sc) == pytest.approx(7.0 + turn_s)
    assert run_time_s(sc) == pytest.approx(7.0 + ROUTE_TIME_MARGIN * turn_s)
    r = Simulation(sc).run()
    starts = [e.t_s for e in r.events if e.kind == "phase_start"]
    nominal = np.cumsum([0.0, 2.0, turn_s, 3.0])
    assert len(starts) == 4, starts
    assert np.all(np.abs(np.array(starts) - nominal) <= 1e-3 * np.arange(1, 5) + 1e-9), starts
    [end] = [e.t_s for e in r.events if e.kind == "mission_end"]
    assert abs(end - (nominal[-1] + 2.0)) <= 5e-3 + 1e-9 and r.t_s[-1] == pytest.approx(end)
    assert np.degrees(r.psi_cmd_rad[-1]) == pytest.approx(180.0, abs=0.1)  # turned to 180


def test_an_aborted_mission_is_not_reported_as_a_success(tmp_path, capsys):
    """A rendezvous that times out (a follower 200 m away, 2 s): the outputs are written,
    results.json says why it aborted and has no error "after the rendezvous" (NaN, not the
    0 % of a perfect formation: no phase after it ran), and the exit status is 1 with one
    line naming the file."""
    import math

    code, sc, out = _run(tmp_path, 'name = "rdv"\n[[rovers]]\nname = "leader"\n[[rovers]]\n'
                         'name = "f1"\nstart_xy_m = [200.0, 0.0]\n[[phases]]\nkind = '
                         '"rendezvous"\ntimeout_s = 2.0\n[[phases]]\nkind = "straight"\n'
                         'duration_s = 5.0\nspeed_m_s = 1.0\n')
    assert code == 1
    err = _err(capsys)
    assert len(err) == 1 and str(sc) in err[0] and "rendezvous timed out" in err[0], err
    summary = json.loads((out / "results.json").read_text())
    assert "rendezvous timed out" in summary["aborted"]
    assert math.isnan(summary["max_formation_error_after_rendezvous"])
    assert math.isnan(summary["max_formation_error_outside_step_switches"])
    assert summary["max_formation_error"] > 0.5  # 200 m off its slot the whole time
    assert OUTPUTS - {"run.rrd"} <= {p.name for p in out.iterdir()}


@pytest.mark.no_loop
def test_figures_of_a_large_fleet_show_a_few_rovers_and_say_so():
    """500 rovers once took ~4 min of figures (a Fig. 6 panel pair per follower, a 7 MB PNG,
    legends of 500 entries). Above FIGURE_ROVERS there is no per-rover legend, and Fig. 6
    shows FIGURE_FOLLOWERS followers with a title that says how many there are."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rover_mj.record import Result
    from rover_mj.report import FIGURE_FOLLOWERS, FIGURE_ROVERS, fig_estimates, fig_force_speed

    for n in (3, FIGURE_ROVERS + 1, 40):
        res = Result.empty(tuple(f"r{i}" for i in range(n)), 50)
        res.t_s[:] = np.arange(50) * 1e-3
        fig = fig_estimates(res)
        shown = min(n - 1, FIGURE_FOLLOWERS)
        assert len(fig.axes) == 2 * shown
        title = fig._suptitle.get_text()
        assert (f"of {n - 1}" in title) == (shown < n - 1), title
        plt.close(fig)
        fig = fig_force_speed(res, np.full(n, 10.0))
        assert (fig.axes[0].get_legend() is not None) == (n <= FIGURE_ROVERS)
        plt.close(fig)


def test_a_rendezvous_that_succeeds_as_the_only_phase_is_not_an_abort():
    """The NaN of an aborted rendezvous is for an abort only: a follower already at its slot,
    a rendezvous as the only phase, done at once: the error after it is a number (0: no row
    after it), and nothing says aborted (a review found the NaN here too)."""
    from rover_mj.metrics import summarize
    from rover_mj.scenario import scenario_from_dict
    from rover_mj.sim import Simulation

    sc = scenario_from_dict({"rovers": [{"name": "leader"},
                                        {"name": "f1", "start_xy_m": [2.5, 0.0]}],
                             "phases": [{"kind": "rendezvous", "timeout_s": 5.0}]})
    res = Simulation(sc).run()
    assert res.events_of("rendezvous_done") and not res.aborted
    s = summarize(res, sc)
    assert s["aborted"] == "" and s["max_formation_error_after_rendezvous"] == 0.0
    assert s["max_formation_error_outside_step_switches"] == 0.0


def test_a_heading_turn_whose_target_lies_in_the_ramps_lag_still_runs_to_the_end():
    """A left turn (0.1 rad/s, 10 s: the rates' integral at 90 + 57.30 deg), then a right
    turn until 0.5 deg short of that. The shaped command lags the integral by 0.1 x 1 s / 2 =
    0.05 rad (2.9 deg), so it lies 2.4 deg *past* the target: the right turn goes nearly a
    full circle (~63 s). The run's bound covers it (a review found the run cut inside it,
    when the bound took the target as already reached), and every phase runs."""
    from rover_mj.route import timed_phases_s
    from rover_mj.scenario import scenario_from_dict
    from rover_mj.sim import Simulation

    sc = scenario_from_dict({"rovers": [{"name": "leader", "start_heading_deg": 90.0}],
                             "phases": [
        {"kind": "turn", "turn_rate_rad_s": 0.1, "duration_s": 10.0, "speed_m_s": 1.0},
        {"kind": "turn", "turn_rate_rad_s": -0.1,
         "until_heading_deg": 90.0 + np.degrees(1.0) - 0.5},
        {"kind": "straight", "duration_s": 3.0},
        {"kind": "stop", "duration_s": 2.0}]})
    fixed, nominal, bound = timed_phases_s(sc)
    # closed form: the command starts at 1 - 0.05 rad, 2.4 deg past the target going right
    angle = 2 * np.pi - (0.05 - np.radians(0.5))
    assert fixed == 15.0 and nominal == pytest.approx((angle + 0.05) / 0.1, rel=1e-9)
    assert bound >= nominal
    r = Simulation(sc).run()
    starts = [e.t_s for e in r.events if e.kind == "phase_start"]
    assert len(starts) == 4 and r.events_of("mission_end")
    assert starts[2] - starts[1] == pytest.approx(nominal, abs=0.05)  # the turn's closed form


def test_small_refusals_of_the_archive_commands(tmp_path, capsys):
    """recover of an MCAP with no message (nothing to recover: an archive view would refuse)
    exits 1 and writes nothing; run --log-rate above one row per step (3000 Hz, inf: the
    archive logged every step and said 3000) and view of a folder: one line, exit 2."""
    from mcap.writer import Writer

    empty = tmp_path / "empty.mcap"
    with empty.open("wb") as fh:
        w = Writer(fh)
        w.start()
        w.finish()
    fixed = tmp_path / "fixed.mcap"
    assert main(["recover", str(empty), str(fixed)]) == 1
    err = _err(capsys)
    assert len(err) == 1 and "no message to recover" in err[0] and not fixed.exists()
    sc = tmp_path / "solo.toml"
    sc.write_text(SOLO)
    for rate in ("3000", "inf"):
        assert main(["run", str(sc), "--out", str(tmp_path / "o"), "--log-rate", rate]) == 2
        err = _err(capsys)
        assert len(err) == 1 and "--log-rate" in err[0] and "1000 Hz" in err[0], err
    assert not (tmp_path / "o").exists()
    assert main(["view", str(tmp_path), "--rrd", str(tmp_path / "v.rrd")]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "is a folder" in err[0]


def test_the_run_arguments_of_the_api_are_checked_and_a_second_run_goes_on():
    """Simulation.run's own arguments from code: log_every 0, -1, 2.5 and a negative
    duration are a ValueError (they were a ZeroDivisionError, "the log window is full ...
    (a bug)", and a silent empty run); a monitor every 0 steps too. A second run() goes on
    with the first one's mission: its rows carry the phase the mission is in, as one run of
    the whole length does (they were logged as phase -1, "done"). paper_metrics of a run of
    no row is a table of NaN, as summarize's is of zeros."""
    from rover_mj import metrics
    from rover_mj.scenario import scenario_from_dict
    from rover_mj.sim import Simulation

    sc = scenario_from_dict({"rovers": [{"name": "leader"},
                                        {"name": "follower1", "start_xy_m": [2.5, 0.0]}],
                             "phases": [{"kind": "straight", "duration_s": 1.0, "speed_m_s": 1.0},
                                        {"kind": "straight", "duration_s": 1.0}]})
    sim = Simulation(sc)
    for kw in ({"log_every": 0}, {"log_every": -1}, {"log_every": 2.5}, {"duration_s": -1.0},
               {"monitors": ((lambda: None, 0),)}):
        with pytest.raises(ValueError, match="must be"):
            sim.run(**({"duration_s": 0.1} | kw))
    first = Simulation(sc)
    first.run(duration_s=0.5)
    second = first.run(duration_s=1.0)
    whole = Simulation(sc).run(duration_s=1.5)
    assert np.array_equal(second.phase, whole.phase[-second.phase.size:])
    assert set(second.phase.tolist()) == {0, 1}
    empty = Simulation(sc).run(duration_s=0.0)
    rows = {r.key: r.ours for r in metrics.paper_metrics(empty)}
    assert rows.pop("signal_reports_patch") == 0.0  # (a count: no report)
    assert rows and all(np.isnan(v) for v in rows.values())
