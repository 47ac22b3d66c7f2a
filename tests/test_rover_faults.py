"""Actuator and rover faults (docs/faults.md): a dead actuator delivers nothing, on every
rover model; a lost follower brakes to rest and falls silent, and the fleet stops in
formation or closes up without it, as coordination.on_rover_lost says."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import make_plant
from test_rover_models import CASES, IDS
from test_rover_models import fleet as model_fleet

from rover_mj.batch import BatchSimulation
from rover_mj.errors import InputError
from rover_mj.fleet_laws import REST_SPEED_M_S
from rover_mj.record import FIELD_NAMES
from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation, terrain_of

G, MU, BETA = 3.7, 0.1, 0.07  # Mars, the uniform default terrain


def line_fleet(faults: list[dict], n_followers: int = 3, policy: str = "stop",
               formation: dict | None = None, speed: float = 1.0) -> dict:
    """A leader and n followers in a line on its right (2.5 m), a 40 s straight and a
    40 s turn at -0.05 rad/s."""
    rovers = [{"name": "leader", "start_heading_deg": 0.0, "f_max_n": 90.0, "mass_kg": 45.0}]
    rovers += [{"name": f"f{j}", "start_xy_m": [0.0, -2.5 * j], "start_heading_deg": 0.0}
               for j in range(1, n_followers + 1)]
    return {"rovers": rovers,
            "formation": formation or {"shape": "line", "spacing_m": 2.5, "side": "right"},
            "coordination": {"on_rover_lost": policy},
            "phases": [{"kind": "straight", "speed_m_s": speed, "duration_s": 40.0},
                       {"kind": "turn", "turn_rate_rad_s": -0.05, "duration_s": 40.0}],
            "faults": faults}


def run(d: dict):
    return Simulation(scenario_from_dict(d)).run()


def speeds(r) -> np.ndarray:
    return np.hypot(r.v_m_s[..., 0], r.v_m_s[..., 1])


# -- a dead actuator ----------------------------------------------------------------------
def test_a_dead_x_motor_lets_the_point_mass_coast_to_rest_by_the_closed_form():
    """Follower 1's x motor dies at 10 s while it runs along x at 1 m/s. From then on its x
    force is exactly 0 and only terrain acts along x: m v_dot = -mu m g - beta m g v, so
    v(t) = (v0 + mu/beta) exp(-beta g t) - mu/beta, at rest after
    ln((v0 + mu/beta) / (mu/beta)) / (beta g) = 2.048 s. Within 1e-4 m/s: the semi-implicit
    Euler step's error over those 2 s is below t (beta g)^2 v0 dt / 2 = 7e-5 m/s. It is
    saturated (the dead motor withholds its share) and its estimates halt."""
    r = run(line_fleet([{"t_s": 10.0, "rover": "f1", "kind": "actuator_dead", "axis": "x"}],
                       n_followers=1))
    (fault,) = r.events_of("fault")
    assert fault.t_s == pytest.approx(10.0) and "actuator x dead" in fault.text
    after = r.t_s > 10.0 + 1e-9
    assert np.all(r.f_applied_n[after, 1, 0] == 0.0)
    assert r.saturated[after & (r.t_s < 12.0), 1].all()
    assert not r.estimating[after & (r.t_s < 12.0), 0].any()
    i0 = int(np.flatnonzero(after)[0])
    v0, tt = r.v_m_s[i0, 1, 0], r.t_s[i0:] - r.t_s[i0]
    closed = np.maximum((v0 + MU / BETA) * np.exp(-BETA * G * tt) - MU / BETA, 0.0)
    w = tt < 3.0
    assert np.abs(r.v_m_s[i0:, 1, 0][w] - closed[w]).max() < 1e-4
    t_rest = math.log((v0 + MU / BETA) / (MU / BETA)) / (BETA * G)
    stopped = tt[np.flatnonzero(r.v_m_s[i0:, 1, 0] == 0.0)[0]]
    assert stopped == pytest.approx(t_rest, abs=2e-3)  # two steps
    assert np.all(r.v_m_s[i0:, 1, 0][tt > t_rest + 2e-3] == 0.0)  # stiction holds it


def _dead_joint(adapter, rover, axis: str) -> str:
    """The joint a model's actuator ``axis`` drives (point mass: the slide of that name)."""
    if adapter.name == "point_mass":
        return axis
    joints = adapter.names(rover)["joint"]
    return next(j for j in joints if axis in j) if adapter.name == "diff_drive" else \
        joints[adapter.actuators.index(axis)]  # external: (right_joint, left_joint)


@pytest.mark.parametrize("path,adapter,extra", CASES, ids=IDS)
def test_every_model_can_lose_each_actuator(path, adapter, extra):
    """The seam's conformance for actuator faults, on every model in models/rovers/: for
    each actuator the model names, once dead its joint gets no actuator force (|qfrc| below
    1e-9 of what a live one gets), the rover reports saturation while its twin, pushed the
    same way, does not, and the other actuator still drives."""
    assert adapter.actuators, f"{adapter.name} names no actuator that can fail"
    d = model_fleet(adapter.name, 2, heading_deg=30.0, **extra)
    rover = scenario_from_dict(d).rovers[0]
    a = math.radians(30.0)
    push = np.array([[30.0 * math.cos(a), 30.0 * math.sin(a)]] * 2)
    for axis in adapter.actuators:
        p = make_plant(d)
        p.set_actuator_dead(0, axis)
        for _ in range(200):
            sat = p.step(push)
        dead = p.model.joint(f"r0/{_dead_joint(adapter, rover, axis)}").dofadr[0]
        live = p.model.joint(f"r1/{_dead_joint(adapter, rover, axis)}").dofadr[0]
        assert abs(p.data.qfrc_actuator[live]) > 0.1
        assert abs(p.data.qfrc_actuator[dead]) <= 1e-9 * abs(p.data.qfrc_actuator[live])
        assert sat[0] and not sat[1]
        others = [x for x in adapter.actuators if x != axis]
        other = p.model.joint(f"r0/{_dead_joint(adapter, rover, others[0])}").dofadr[0]
        assert abs(p.data.qfrc_actuator[other]) > 0.1


def test_a_dead_wheel_in_the_compiled_loop():
    """The compiled step takes the same fault: a diff-drive follower's right wheel dies at
    3 s; from then on its right wheel hinge gets no torque, it is saturated, and the fault
    is an event."""
    d = line_fleet([{"t_s": 3.0, "rover": "f1", "kind": "actuator_dead", "axis": "right"}],
                   n_followers=1, speed=0.5)
    for rv in d["rovers"]:
        rv["model"] = "diff_drive"
    d["phases"] = [{"kind": "straight", "speed_m_s": 0.5, "duration_s": 6.0}]
    sim = Simulation(scenario_from_dict(d))
    r = sim.run()
    assert sim.loop.python_steps == 0  # it ran in the compiled step
    dof = sim.plant.model.joint("f1/right_spin").dofadr[0]
    assert sim.plant.data.qfrc_actuator[dof] == 0.0
    assert r.saturated[(r.t_s > 3.01), 1].all()
    (fault,) = r.events_of("fault")
    assert fault.t_s == pytest.approx(3.0) and fault.text == "f1: actuator right dead"


# -- a lost rover ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lost_runs():
    """Follower 1 degraded to 30 % at 5 s (the fleet slows to its Eq. 68 speed), then lost
    at 30 s, with each policy."""
    faults = [{"t_s": 5.0, "rover": "f1", "kind": "f_max", "fraction": 0.3},
              {"t_s": 30.0, "rover": "f1", "kind": "rover_lost"}]
    return {p: run(line_fleet(faults, policy=p)) for p in ("stop", "continue")}


#: on_rover_lost = "stop": every rover at rest within this long of the loss (s). The
#: speed factor falls to 0 at LAMBDA_DROP_PER_S = 2 /s (0.5 s from 1), the leader's PI
#: brakes at up to F_max / m = 2 m/s^2 and the followers track their slots down; measured
#: 0.62 s from 1 m/s (test_a_lost_rover_at_full_speed_stops_the_fleet_in_time)
STOP_WITHIN_S = 3.0


def test_a_lost_rover_stops_the_fleet_in_formation(lost_runs):
    """With "stop" everyone is at rest within STOP_WITHIN_S of the loss and stays there,
    the remaining followers in formation (error below 1 %), with the event."""
    r = lost_runs["stop"]
    (lost,) = [e for e in r.events_of("fault") if "lost" in e.text]
    assert lost.t_s == pytest.approx(30.0) and "the fleet stops" in lost.text
    w = r.t_s > 30.0 + STOP_WITHIN_S
    assert speeds(r)[w].max() < REST_SPEED_M_S
    assert r.formation_error[w].max() < 0.01
    assert np.all(r.speed_factor[w] == 0.0)


def test_a_lost_rover_at_full_speed_stops_the_fleet_in_time():
    """The same from the mission speed of 1 m/s (no fault before)."""
    r = run(line_fleet([{"t_s": 20.0, "rover": "f2", "kind": "rover_lost"}]))
    at_rest = np.all(speeds(r) < REST_SPEED_M_S, axis=1) & (r.t_s > 20.0)
    t_rest = r.t_s[np.flatnonzero(at_rest)[0]] - 20.0
    assert t_rest < STOP_WITHIN_S
    assert np.all(at_rest[r.t_s > 20.0 + t_rest])  # and they stay there
    assert r.formation_error[r.t_s > 20.0 + STOP_WITHIN_S].max() < 0.01


def test_with_continue_the_formation_closes_up_and_the_leader_ignores_the_lost(lost_runs):
    """With "continue" the lost follower brakes to rest; the others take the line's first
    two slots (2.5 m, 5 m) by a close_up_s ladder, and their formation error is below 1 %
    within 30 s (measured: from the end of the ladder on, below 1e-3). Its report of 0.31
    m/s, in force before, no longer holds the fleet: the speed factor returns to 1. Nobody
    passes near the rover left behind (rovers do not collide with one another in the model,
    so this is measured: more than 2 m)."""
    r = lost_runs["continue"]
    (lost,) = [e for e in r.events_of("fault") if "lost" in e.text]
    assert "closes up" in lost.text and "2 followers left" in lost.text
    before = (r.t_s > 25.0) & (r.t_s < 30.0)
    assert r.speed_factor[before].max() < 0.35  # held by follower 1's report
    late = r.t_s > 30.0 + 30.0
    assert r.formation_error[late].max() < 0.01
    assert np.all(r.speed_factor[r.t_s > 35.0] == 1.0)
    assert speeds(r)[r.t_s > 35.0, 1].max() < REST_SPEED_M_S
    q_n = r.q_n_m[-1]  # follower 2 and 3 in slots 1 and 2 of the line (right: Q_N < 0)
    assert np.allclose(np.abs(q_n[1:]), [2.5, 5.0])
    gap = np.hypot(*(r.xy_m[r.t_s > 30.0][:, 2:, :] - r.xy_m[r.t_s > 30.0][:, 1:2, :]).T)
    assert gap.min() > 2.0


def _two_degraded(lost: str) -> dict:
    """f1 at 30 % (it holds the fleet at 0.31 m/s), f2 at 35 % (Eq. 68: 0.598 m/s), then
    ``lost`` lost at 30 s, with "continue"."""
    return line_fleet([{"t_s": 5.0, "rover": "f1", "kind": "f_max", "fraction": 0.3},
                       {"t_s": 5.0, "rover": "f2", "kind": "f_max", "fraction": 0.35},
                       {"t_s": 30.0, "rover": lost, "kind": "rover_lost"}], policy="continue")


def test_the_speed_rule_stays_on_through_a_close_up():
    """Losing f1 lets the fleet speed up to f2's limit; the close-up's ladder keeps the
    speed rule on, so f2's own report takes over: in the turn (its slot 2.5 m inside,
    0.875 of the leader's speed) the speed factor is 0.598 / 0.875 = 0.683 (within 2 %,
    Eq. 71), not 1. Losing f3, whose loss moves nobody's slot, starts no ladder at all: the
    factor stays at f1's 0.31 through the loss."""
    r = run(_two_degraded("f1"))
    turn = r.t_s > 55.0
    assert np.median(r.speed_factor[turn]) == pytest.approx(0.5985 / 0.875, rel=0.02)
    r = run(_two_degraded("f3"))
    assert r.speed_factor[(r.t_s > 30.0) & (r.t_s < 40.0)].max() < 0.32


def test_a_loss_during_a_ladder_waits_for_it():
    """f3 lost halfway through a 10 s ladder to a wedge: the close-up waits for that ladder
    to end (a new ladder would restart the slots from rest), so the error stays what it is
    without the loss (below 1e-4), and then the two others close up."""
    d = line_fleet([{"t_s": 25.0, "rover": "f3", "kind": "rover_lost"}], policy="continue")
    d["phases"] = [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 20.0},
                   {"kind": "switch", "transition": "ladder", "duration_s": 10.0,
                    "formation": {"shape": "wedge", "spacing_m": 2.5,
                                  "wedge_half_angle_deg": 45.0}},
                   {"kind": "straight", "duration_s": 30.0}]
    r = run(d)
    assert r.formation_error[r.t_s > 20.0].max() < 1e-4
    q = np.hypot(r.q_n_m[-1], r.q_s_m[-1])
    assert np.allclose(q[:2], 2.5)  # f1 and f2 on the wedge's first rank


def test_a_halted_fleet_keeps_its_formation_through_a_switch():
    """With "stop", a later formation switch does not move the stopped followers."""
    d = line_fleet([{"t_s": 10.0, "rover": "f2", "kind": "rover_lost"}])
    d["phases"] = [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 20.0},
                   {"kind": "switch", "transition": "ladder", "duration_s": 10.0,
                    "formation": {"shape": "column", "spacing_m": 2.5}},
                   {"kind": "straight", "duration_s": 10.0}]
    r = run(d)
    assert speeds(r)[r.t_s > 13.0].max() < REST_SPEED_M_S


def test_a_general_formation_keeps_every_slot():
    """A general formation has no order to close up in: the others keep their slots."""
    form = {"shape": "general", "q_n_m": [-2.5, -5.0, -7.5], "q_s_m": [0.0, 0.0, 0.0]}
    r = run(line_fleet([{"t_s": 10.0, "rover": "f2", "kind": "rover_lost"}],
                       policy="continue", formation=form))
    assert np.allclose(r.q_n_m[-1], [-2.5, -5.0, -7.5])
    assert r.formation_error[r.t_s > 20.0].max() < 0.01


def test_a_lost_rover_is_not_waited_for_and_its_silence_is_no_expiry():
    """comms.on_report_expired = "wait" makes the fleet wait for a silent follower; a lost
    one is silent by definition, and with "continue" it is not waited for."""
    d = line_fleet([{"t_s": 10.0, "rover": "f1", "kind": "rover_lost"}], policy="continue")
    d["comms"] = {"on_report_expired": "wait"}
    r = run(d)
    assert not r.events_of("fleet_waits")
    assert np.all(r.speed_factor[r.t_s > 12.0] == 1.0)


def test_faults_in_a_batch_are_exact():
    """Each fleet of a batch takes its own faults and random delays, bit for bit as alone."""
    faults = [{"t_s": 5.0, "rover": "f1", "kind": "f_max", "fraction": 0.3},
              {"t_s": 8.0, "rover": "f3", "kind": "actuator_dead", "axis": "y"},
              {"t_s": 12.0, "rover": "f1", "kind": "rover_lost"}]
    jitter = {"leader_to_followers": {"delay_s": 0.02, "jitter_s": 0.05},
              "followers_to_leader": {"jitter_s": 0.1}}  # (random delays both ways)
    scs = [scenario_from_dict(dict(line_fleet(faults, policy=p), duration_s=20.0, comms=c))
           for p, c in (("stop", {}), ("continue", jitter))]
    alone = [Simulation(sc).run() for sc in scs]
    batch = BatchSimulation([(sc, terrain_of(sc)) for sc in scs]).run()
    for a, b in zip(alone, batch, strict=True):
        for name in FIELD_NAMES:
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert [e.text for e in a.events] == [e.text for e in b.events]


def test_the_draw_block_must_hold_a_step():
    """A step may draw up to four numbers per follower and direction (loss, burst state and
    loss, jitter): a block smaller than a step's draws would never refill enough (the run
    hung), and is refused. Two followers with jitter only: 2 x 2 = 4 draws."""
    from rover_mj.sim import terrain_of as tof

    d = line_fleet([], n_followers=2)
    d["comms"] = {"leader_to_followers": {"jitter_s": 0.01}}
    sc = scenario_from_dict(d)
    with pytest.raises(ValueError, match="rand_block"):
        BatchSimulation([(sc, tof(sc))], rand_block=3)


@pytest.mark.parametrize(("faults", "key", "words"), [
    ([{"t_s": 80.0, "rover": "f1", "kind": "rover_lost"}], "faults[0].t_s", "never act"),
    ([{"t_s": 5.0, "rover": "f1", "kind": "rover_lost"},
      {"t_s": 9.0, "rover": "f1", "kind": "rover_lost"}], "faults[1].rover", "lost at 5 s"),
    ([{"t_s": 9.0, "rover": "f1", "kind": "f_max", "fraction": 0.5},
      {"t_s": 5.0, "rover": "f1", "kind": "rover_lost"}], "faults[0].rover", "lost at 5 s"),
])
def test_faults_that_could_not_act_are_refused(faults, key, words):
    with pytest.raises(InputError) as info:
        scenario_from_dict(line_fleet(faults), source="s.toml")
    assert info.value.key == key and words in str(info.value), str(info.value)


def test_a_link_longer_than_the_run_is_refused():
    d = line_fleet([])
    d["comms"] = {"leader_to_followers": {"delay_s": 1.0, "jitter_s": 1e7}}
    with pytest.raises(InputError) as info:
        scenario_from_dict(d, source="s.toml")
    assert info.value.key == "comms.leader_to_followers.jitter_s" and "longer than the run" \
        in str(info.value)


@pytest.mark.parametrize(("fault", "key", "words"), [
    ({"kind": "actuator_dead"}, "faults[0].axis", "has no actuator ''"),
    ({"kind": "actuator_dead", "axis": "left"}, "faults[0].axis", "'x', 'y'"),
    ({"kind": "f_max", "fraction": 0.5, "axis": "x"}, "faults[0].axis", "only an actuator_dead"),
    ({"kind": "rover_lost", "fraction": 0.5}, "faults[0].fraction", "only an f_max"),
    ({"kind": "rover_lost", "rover": "leader"}, "faults[0].rover", "the leader cannot be lost"),
])
def test_bad_rover_faults_are_refused(fault, key, words):
    d = line_fleet([{"t_s": 1.0, "rover": "f1", **fault}])
    with pytest.raises(InputError) as info:
        scenario_from_dict(d, source="s.toml")
    assert info.value.key == key and words in str(info.value), str(info.value)


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan")])
def test_a_bad_close_up_time_is_refused(value):
    d = line_fleet([])
    d["coordination"]["close_up_s"] = value
    with pytest.raises(InputError) as info:
        scenario_from_dict(d, source="s.toml")
    assert info.value.key == "coordination.close_up_s"
