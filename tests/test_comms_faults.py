"""Blackouts, stale leader state and expired reports (docs/coordination.md, "Comms faults").

A blackout window loses every message sent in it. With comms.on_stale = "extrapolate" a
follower extrapolates its last leader state to now and, once it is older than expiry_s,
brakes to a stop in place (leader_lost), until the leader is heard again (leader_heard).
With comms.on_report_expired = "wait" the leader slows the fleet to a stop while a follower
it heard before has been silent for expiry_s (fleet_waits, fleet_resumes).
"""

from __future__ import annotations

import numpy as np
import pytest

from rover_mj.errors import InputError
from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation

DT = 0.001


def fleet(down=None, up=None, **comms) -> dict:
    c = dict(comms)
    if down is not None:
        c["leader_to_followers"] = {"blackouts_s": down}
    if up is not None:
        c["followers_to_leader"] = {"blackouts_s": up}
    return {"rovers": [{"name": "leader", "start_heading_deg": 0.0},
                       {"name": "f1", "start_xy_m": [0.0, -2.5], "start_heading_deg": 0.0},
                       {"name": "f2", "start_xy_m": [0.0, -5.0], "start_heading_deg": 0.0}],
            "comms": c,
            "phases": [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 12.0},
                       {"kind": "turn", "turn_rate_rad_s": 0.1, "duration_s": 8.0},
                       {"kind": "stop", "duration_s": 6.0}]}


def run(d: dict):
    return Simulation(scenario_from_dict(d)).run()


def test_a_short_blackout_below_expiry_stops_nobody():
    """0.5 s without the leader (expiry 1 s), at 1 m/s on a straight: no follower stops.
    Extrapolating the last state keeps the formation error below 0.1 % (measured 0.01 %:
    the leader keeps its velocity); holding it, the followers lag by the blackout's
    distance and the error reaches ~7 % (measured 6.8 %, bound 10 %)."""
    ext = run(fleet(down=[[10.0, 10.5]], on_stale="extrapolate"))
    hold = run(fleet(down=[[10.0, 10.5]]))
    for r in (ext, hold):
        assert not r.events_of("leader_lost")
        w = (r.t_s > 9.0) & (r.t_s < 16.0)
        assert np.hypot(r.v_m_s[w, 1:, 0], r.v_m_s[w, 1:, 1]).min() > 0.5  # kept moving
    w = (ext.t_s > 9.0) & (ext.t_s < 16.0)
    assert ext.formation_error[w].max() < 0.001
    assert 0.03 < hold.formation_error[w].max() < 0.10


def test_a_long_blackout_stops_everyone_in_place_then_resumes():
    """3 s of silence both ways from 10 s: the followers' last leader state is from just
    before 10 s, so at 11 s (expiry) they brake to a stop (leader_lost); the leader's last
    reports expire at ~11 s too and the fleet waits (fleet_waits). Everyone is at rest
    within 1 s (braking at c_n v_n saturated at F_max, ~1 m/s over ~1 s), nothing collides,
    and after 13 s they are heard again and go on."""
    r = run(fleet(down=[[10.0, 13.0]], up=[[10.0, 13.0]], on_stale="extrapolate",
                  on_report_expired="wait"))
    lost = r.events_of("leader_lost")
    assert sorted(e.rover for e in lost) == ["f1", "f2"]
    assert all(e.t_s == pytest.approx(11.0, abs=2 * DT) for e in lost)
    waits = r.events_of("fleet_waits")
    assert len(waits) == 1 and 10.9 < waits[0].t_s < 11.3
    speed = np.hypot(r.v_m_s[:, :, 0], r.v_m_s[:, :, 1])
    still = (r.t_s > 12.0) & (r.t_s < 13.0)
    assert speed[still].max() < 1e-3  # all at rest in place
    assert not r.events_of("collision")
    heard = r.events_of("leader_heard")
    assert len(heard) == 2 and all(13.0 <= e.t_s < 13.0 + 2 * DT for e in heard)
    assert r.events_of("fleet_resumes")
    assert speed[(r.t_s > 16.0) & (r.t_s < 20.0), 0].min() > 0.9  # moving again (the turn)
    assert r.formation_error[-1] < 0.01  # and back in formation by the end


def test_without_the_policies_the_followers_chase_a_stale_state():
    """The paper's link model (hold, continue): the followers keep steering at the last
    state they heard, the leader drives on; nobody stops, and the error grows without
    bound during the blackout (measured 125 %)."""
    r = run(fleet(down=[[10.0, 13.0]], up=[[10.0, 13.0]]))
    assert not r.events_of("leader_lost") and not r.events_of("fleet_waits")
    w = (r.t_s > 10.0) & (r.t_s < 13.5)
    assert r.formation_error[w].max() > 0.5


@pytest.mark.parametrize(("window", "words"), [
    ([5.0, 5.0], "start < end"), ([6.0, 5.0], "start < end"), ([-1.0, 2.0], "0 <= start"),
])
def test_bad_blackout_windows_are_refused(window, words):
    with pytest.raises(InputError) as info:
        scenario_from_dict(fleet(down=[window]), source="s.toml")
    assert info.value.key == "comms.leader_to_followers.blackouts_s[0]" and words in str(info.value)


def test_burst_loss_follows_the_gilbert_elliott_chain():
    """A down-link that enters its bad state with p = 0.01 per message and leaves it with
    r = 0.2, losing every message there: the stationary bad fraction is p / (p + r) = 4.76 %
    of the messages, lost in bursts of mean length 1 / r = 5 (geometric). Over 100 000
    messages (~950 bursts, each of std ~ mean) both are within 15 % (about 4 standard errors
    of the burst count's own scatter)."""
    d = fleet(on_stale="hold")
    d["rovers"] = d["rovers"][:2]
    d["comms"]["leader_to_followers"] = {"burst_enter_probability": 0.01,
                                         "burst_exit_probability": 0.2}
    d["phases"] = [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 100.0}]
    sim = Simulation(scenario_from_dict(d))
    sim.run(log_every=100)
    sent, lost, bursts = sim.loop.fo.dn_counts[0]
    assert sent == 100_000
    assert lost / sent == pytest.approx(0.01 / 0.21, rel=0.15)
    assert lost / bursts == pytest.approx(5.0, rel=0.15)


def test_independent_loss_has_bursts_of_one_over_one_minus_p():
    """The plain drop_probability link for comparison: losses are independent, so a burst's
    mean length is 1 / (1 - p) = 1.25 at p = 0.2, and the loss fraction is p (within 5 %)."""
    d = fleet()
    d["rovers"] = d["rovers"][:2]
    d["comms"]["leader_to_followers"] = {"drop_probability": 0.2}
    d["phases"] = [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 50.0}]
    sim = Simulation(scenario_from_dict(d))
    sim.run(log_every=100)
    sent, lost, bursts = sim.loop.fo.dn_counts[0]
    assert lost / sent == pytest.approx(0.2, rel=0.05)
    assert lost / bursts == pytest.approx(1.25, rel=0.05)


@pytest.mark.parametrize(("key", "value"), [("burst_enter_probability", 1.0),
                                            ("burst_exit_probability", 0.0),
                                            ("burst_drop_probability", 1.5)])
def test_bad_burst_parameters_are_refused(key, value):
    d = fleet()
    d["comms"]["leader_to_followers"] = {key: value}
    with pytest.raises(InputError) as info:
        scenario_from_dict(d, source="s.toml")
    assert info.value.key == f"comms.leader_to_followers.{key}"


def _ages(d: dict, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Step by step: the age (s) of the leader message follower 1 holds, and the age of
    the newest report of follower 1 the leader holds, after each step's delivery."""
    sim = Simulation(scenario_from_dict(d))
    loop = sim.loop
    loop.begin()
    dn, up = np.empty(steps), np.empty(steps)
    for k in range(steps):
        loop.run_to(k + 1)
        t = k * DT
        dn[k] = t - loop.fo.msg_t[0]
        up[k] = t - loop.fo.lv_time[0]
    return dn, up


def _mean_age_s(delay_s: float, jitter_s: float) -> float:
    """E[age] of the newest arrived message, one message per step, each delayed by
    delay + U jitter (U uniform): the age is m dt for the first m whose message has arrived,
    P(age >= (m + 1) dt) = prod_{i <= m} (1 - p_i), p_i = clip((i dt - delay) / jitter, 0, 1)."""
    i = np.arange(int((delay_s + jitter_s) / DT) + 3)
    p = np.clip((i * DT - delay_s) / jitter_s, 0.0, 1.0)
    return DT * float(np.cumprod(1.0 - p).sum())


def test_jitter_delivers_the_newest_message_with_the_closed_form_age():
    """A down-link with 50 ms delay and 200 ms of uniform jitter: messages overtake one
    another and the follower keeps the newest that has arrived. Its age stays within
    [delay, delay + jitter], and its mean over 20 s is the closed form of _mean_age_s:
    0.0674 s, not the 0.15 s of the mean delay, because the newest of many wins. Within 2 %:
    across seeds 0-3 the mean scatters by 0.45 % (measured 0.0671-0.0676 s), so 2 % is over
    4 standard deviations. The leader's view of reports (30 ms delay and 100 ms jitter) never
    goes back in time, and is never older than resend_s + delay + jitter = 0.38 s."""
    d = fleet(leader_to_followers={"delay_s": 0.05, "jitter_s": 0.2},
              followers_to_leader={"delay_s": 0.03, "jitter_s": 0.1})
    d["rovers"] = d["rovers"][:2]
    d["phases"] = [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 21.0}]
    dn, up = _ages(d, 21_000)  # (seed 0)
    dn, up = dn[1000:], up[1000:]  # after the first messages arrived
    assert dn.min() >= 0.05 - 1e-9 and dn.max() <= 0.25 + 1e-9
    assert dn.mean() == pytest.approx(_mean_age_s(0.05, 0.2), rel=0.02)
    t = DT * np.arange(1000, 21_000)
    assert np.all(np.diff(t - up) >= 0.0)  # lv_time: the newest report's stamp never falls
    assert up.max() <= 0.25 + 0.03 + 0.1 + 1e-9


@pytest.mark.parametrize("value", [-0.1, float("nan"), float("inf")])
def test_a_bad_jitter_is_refused(value):
    d = fleet(leader_to_followers={"jitter_s": value})
    with pytest.raises(InputError) as info:
        scenario_from_dict(d, source="s.toml")
    assert info.value.key == "comms.leader_to_followers.jitter_s", str(info.value)
