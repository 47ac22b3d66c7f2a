"""The one mission loop (rover_mj.fleet_loop): a lone run is a batch of one, Python's part
does not change the bits, and a rover adapter written in plain Python runs through the
per-step fallback with the same trajectory as its compiled twin.

Identity is exact (np.array_equal on every logged array, events equal): the same operations
run in the same order whichever way the loop is driven.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from python_point_mass import PythonPointMass
from test_batch import PAPER, assert_same, perturbed

from rover_mj.batch import BatchSimulation
from rover_mj.rovers import REGISTRY
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation, terrain_of


def _fleets() -> list:
    """Eight different paper-mission fleets that may share a world (point masses, one map
    geometry): friction, starts, gains, seeds, lossy and delayed links both ways, sizes."""
    sc = load_scenario(PAPER)
    tm = terrain_of(sc)
    two = dataclasses.replace(sc, rovers=sc.rovers[:2], name="two rovers")
    alone = dataclasses.replace(sc, rovers=sc.rovers[:1], name="leader alone")
    lossy = load_scenario(PAPER, {"seed": 11, "comms": {
        "followers_to_leader": {"delay_s": 0.05, "drop_probability": 0.2},
        "leader_to_followers": {"delay_s": 0.02, "drop_probability": 0.1}}})
    return [(sc, tm), (sc, perturbed(tm, 1.25, 0.8)), (two, tm), (alone, tm), (lossy, tm),
            (load_scenario(PAPER, {"rovers[2]": {"start_xy_m": [-1.0, 1.2], "p_s1": 4.0}}), tm),
            (load_scenario(PAPER, {"coordination": {"speed_adaptation": False}}), tm),
            (load_scenario(PAPER, {"rovers[1]": {"k_s2": 20.0, "c_s1": 9.0}, "seed": 3}),
             perturbed(tm, 0.8, 1.3))]


def test_a_lone_run_equals_the_same_mission_in_a_batch_of_eight():
    jobs = _fleets()
    alone = [Simulation(sc, tm).run(16.0, log_every=10) for sc, tm in jobs]
    batch = BatchSimulation(jobs).run(16.0, log_every=10)
    assert alone[0].saturated[:, 1].any()  # the saturating patch is reached (from ~9.5 s)
    assert alone[4].events != alone[0].events  # the lossy fleet is another run
    for a, b in zip(alone, batch, strict=True):
        assert_same(a, b)


class _Blocks:
    """A sink that only counts what it is given."""

    def __init__(self) -> None:
        self.rows, self.closed = 0, False

    def write_block(self, log, start: int, stop: int) -> None:
        assert start == self.rows and stop >= start
        self.rows = stop

    def close(self, events) -> None:
        self.closed = True


def test_sinks_monitors_and_stop_polls_do_not_change_the_run():
    """Python's visits (sink blocks of 13 ms, a monitor every 7 steps, a stop poll every 100)
    leave every bit as in a run without them."""
    sc = load_scenario(PAPER)
    plain = Simulation(sc).run(12.0)
    calls = []
    sink = _Blocks()
    sim = Simulation(sc)
    busy = sim.run(12.0, sinks=(sink,), block_s=0.013,
                   monitors=((lambda s: calls.append(s.plant.t_s), 7),),
                   should_stop=lambda: False)
    assert_same(plain, busy)
    assert sink.closed and sink.rows == busy.t_s.size
    # the monitor saw the state after steps 0, 7, 14, ... (time after the step)
    assert np.allclose(calls[:3], [0.001, 0.008, 0.015], atol=1e-12)
    assert len(calls) == (busy.t_s.size - 1) // 7 + 1


def test_a_stop_request_ends_the_run_at_a_poll():
    sc = load_scenario(PAPER)
    polls = []

    def stop() -> bool:
        polls.append(1)
        return len(polls) == 3  # the third poll: after step 200

    res = Simulation(sc).run(5.0, should_stop=stop)
    assert res.aborted == "interrupted" and res.t_s.size == 201


@pytest.mark.parametrize("duration_s", [0.0004, 0.001, 0.0025])
def test_runs_of_zero_one_and_two_steps(duration_s):
    sc = load_scenario(PAPER)
    res = Simulation(sc).run(duration_s)
    steps = int(round(duration_s / sc.physics.dt_s))
    assert res.t_s.size == steps and np.array_equal(res.t_s, np.arange(steps) * 0.001)


def test_a_plain_python_adapter_runs_through_the_per_step_fallback(monkeypatch):
    """The same rovers through rover_mj's compiled point-mass kernel and through a plain
    Python adapter (tests/python_point_mass.py, kernel_kind 0): identical trajectories,
    the second with Plant.step called from Python at every step."""
    monkeypatch.setitem(REGISTRY, "python_point_mass", PythonPointMass())
    sc = load_scenario(PAPER)
    py = load_scenario(PAPER, {f"rovers[{i}]": {"model": "python_point_mass"} for i in range(3)})
    fast, slow = Simulation(sc), Simulation(py)
    assert fast.plant.kernel()[0] and not slow.plant.kernel()[0]
    a, b = fast.run(14.0, log_every=5), slow.run(14.0, log_every=5)
    assert fast.loop.python_steps == 0 and slow.loop.python_steps == 14000
    assert a.saturated[:, 1].any()  # saturation, stiction and the terrain patches covered
    assert_same(a, b)


@pytest.mark.parametrize("models", [("point_mass",) * 3, ("diff_drive",) * 3,
                                    ("point_mass", "diff_drive", "diff_drive"),
                                    ("external_diff_drive",) * 2])
def test_the_shipped_adapters_step_inside_compiled_code(models):
    """Point mass, diff drive, a user's MJCF (external) and a mixed fleet: no Python per step,
    and the trajectory is the per-step Python loop's (tests/oracle_sim.py), bit for bit."""
    from oracle_sim import OracleSimulation
    from test_rover_models import TENDON_CAR

    from rover_mj.scenario import scenario_from_dict

    rovers = [{"name": f"r{i}", "model": m, "mass_kg": 30.0, "f_max_n": 45.0,
               "start_xy_m": [0.0, -1.5 * i], "start_heading_deg": 90.0,
               **({"external": {"file": str(TENDON_CAR)}} if m == "external_diff_drive" else {})}
              for i, m in enumerate(models)]
    if models[0] != "external_diff_drive":  # (the fixture's mass is 30 kg, its limit 60 N)
        rovers[0] |= {"mass_kg": 45.0, "f_max_n": 90.0}
    sc = scenario_from_dict({"rovers": rovers, "formation": {"shape": "column", "spacing_m": 1.5},
                             "phases": [{"kind": "straight", "duration_s": 1.0, "speed_m_s": 0.3},
                                        {"kind": "turn", "duration_s": 1.5, "speed_m_s": 0.3,
                                         "turn_rate_rad_s": 0.2}]})
    sim = Simulation(sc)
    assert sim.plant.kernel()[0]
    res = sim.run()
    assert sim.loop.python_steps == 0 and res.t_s.size == 2500
    assert np.abs(res.v_m_s[-1, 0]).max() > 0.05  # the fleet moved
    assert_same(res, OracleSimulation(sc).run())


class _Failing(_Blocks):
    """Fails on its second block."""

    def write_block(self, log, start: int, stop: int) -> None:
        if self.rows:
            raise OSError("disk full")
        super().write_block(log, start, stop)


@pytest.mark.parametrize("threaded", [True, False])
def test_a_failing_sink_stops_every_sink_without_a_gap_and_all_are_closed(threaded):
    """A sink's error ends the run with that error; no sink gets rows past the failed block
    (a file with a hole would look complete), and every sink is closed."""
    sc = load_scenario(PAPER)
    good, bad = _Blocks(), _Failing()
    sim = Simulation(sc)
    with pytest.raises(OSError, match="disk full"):
        sim.loop.drive(5.0, 1, {0: (bad, good)}, 0.5, threaded=threaded)
    assert bad.closed and good.closed
    assert bad.rows == good.rows > 0  # both stopped after the first block
    assert good.rows < 5000


def test_the_loop_steps_without_mujocos_profiler_and_puts_it_back():
    """The bindings' clock (mjcb_time) times every mj_step into mjData.timer (~20 clock
    reads a step, which the loop never reads): the loop steps with it unset, and sets it
    back when it returns to its caller."""
    import mujoco

    from rover_mj.mjc import _time_callback

    before = _time_callback().value
    assert before  # (installed by the bindings on import)
    sim = Simulation(load_scenario(PAPER))
    timer = sim.plant.data.timer[mujoco.mjtTimer.mjTIMER_STEP]
    n0, spent0 = timer.number, timer.duration
    sim.run(0.5)
    assert _time_callback().value == before
    step = sim.plant.data.timer[mujoco.mjtTimer.mjTIMER_STEP]
    assert step.number == n0 + 500 and step.duration == spent0  # counted, not timed
    mujoco.mj_step(sim.plant.model, sim.plant.data)  # (outside the loop: timed again)
    assert sim.plant.data.timer[mujoco.mjtTimer.mjTIMER_STEP].duration > 0.0


def test_the_profiler_comes_back_when_the_last_of_overlapping_runs_returns():
    """Two threads whose runs overlap (dask's threaded workers): the clock is unset while
    either runs and set back only when both have returned (a save-and-restore per call
    left it unset for good when the first to enter left first)."""
    import threading

    from rover_mj.mjc import _time_callback, profiler_off

    before = _time_callback().value
    entered, release = threading.Event(), threading.Event()

    def second() -> None:
        with profiler_off():
            entered.set()
            release.wait(5)

    with profiler_off():
        t = threading.Thread(target=second)
        t.start()
        entered.wait(5)
    assert _time_callback().value is None  # the second run still steps
    release.set()
    t.join(5)
    assert _time_callback().value == before


def test_flat_and_graded_worlds_share_one_compiled_loop():
    """Every world passes the compiled loop arguments of the same types, so it is compiled
    once (~70-100 s cold). A map's height grid used to reach it read-only, a type of its
    own in numba: the first graded run compiled the whole loop a second time (~100 s of the
    suite, in every fresh environment)."""
    from rover_mj.fleet_loop import _run
    from rover_mj.terrain import terrain_from_dict

    ground = {"name": "ground", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07}
    graded = terrain_from_dict({"default": ground, "elevation": {
        "grid_m": [[0.0, 0.2], [0.1, 0.3]], "cell_m": 2.0, "origin_m": [-1.0, -1.0]}})
    assert not graded.elevation.grid_m.flags.writeable  # (the map's own grid stays frozen)
    sc = load_scenario(PAPER)
    Simulation(sc, terrain=terrain_of(sc)).run(0.01)
    flat = len(_run.signatures)
    Simulation(sc, terrain=graded).run(0.01)
    assert len(_run.signatures) == flat, _run.signatures  # the graded world added none
