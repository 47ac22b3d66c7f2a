"""Fleet coordination (paper Sec. VI, Eqs. 68-71; docs/coordination.md) against closed forms.

Every scenario uses the paper's fleet (Sec. VII): leader m=45 kg F_max=90 N, follower1
m=30 F_max=45 k=36 c=24 p=2.25 tau=0.5 s, follower2 m=15 F_max=30 k=16 c=16 p=1 tau=1 s,
g = 3.7 m/s^2, easy ground mu=0.1 beta=0.07 everywhere outside small patches. Patches
lie on one follower's nominal track (tests/coordination_helpers.py); which rover drove
on which patch is checked from Result.zone, never assumed.

The simulations are cached per module (each scenario runs once), short, and logged at
1 ms where a test times events, else every 10 ms.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import fields

import numpy as np
import pytest
from coordination_helpers import (
    EASY,
    FOLLOWER1,
    FOLLOWER2,
    LEADER,
    SATURATING,
    edges,
    eq71,
    fleet,
    float_arrays,
    path_projection,
    poly_zone,
    rect_zone,
    run,
    runs_of,
    slot_speed,
    turn_patch,
    v_bar,
)
from oracle_parts import Broadcast

from rover_mj.config import read_toml
from rover_mj.errors import InputError
from rover_mj.scenario import Comms, Coordination, load_scenario, scenario_from_dict

DT = 1e-3  # physics step (s); runs whose tests time events log every step, others 10 ms
CO = Coordination()  # documented defaults: hold_s = 0.5 s, restore_per_s = 0.5 /s
HOLD_S, RESTORE_PER_S = CO.hold_s, CO.restore_per_s
CO_RESEND_S = Comms().resend_s  # followers re-send their flags every 0.25 s
# Timing tolerance of an event against its documented instant: one logged row (1 ms) plus
# one step of the rule's own test (the drive-limited flag is evaluated after the step).
T_TOL = 2.0 * DT
# Speed time constant of a saturated rover on a patch: m v' = F_max - m g (mu + beta v)
# relaxes with 1 / (beta g) (Eq. 16): 0.97 s on the saturating patch. Seven time constants
# after entry the speed is within e^-7.2 < 0.1 % of the entry gap (<= 0.9 m/s) of Eq. 68,
# i.e. within 0.2 % of v_bar: a steady window starts 7 s after the follower enters.
SETTLE_S = 7.0
REL = 0.01  # the 1 % on speeds, turn rates and the speed factor

VBAR1 = v_bar(FOLLOWER1, *SATURATING)  # Eq. 68: (45 - 0.3*30*3.7) / (0.28*30*3.7) = 0.3764 m/s


def test_eq68_paper_number():
    # the closed form every test below relies on, with the paper's figures (PAPER-NOTES)
    assert VBAR1 == pytest.approx(0.3764, abs=5e-5)
    assert v_bar(LEADER, *SATURATING) == pytest.approx(0.859, abs=5e-4)
    assert v_bar(FOLLOWER1, *EASY) == pytest.approx(4.36, abs=5e-3)


# ------------------------------------------------------------------------------------------
# Scenarios
# ------------------------------------------------------------------------------------------

LINE = {"shape": "line", "spacing_m": 2.5}
STRAIGHT_PATCH = rect_zone("patch", SATURATING, (2.5, 7.5), (1.6, 5.0))  # x 1.7..3.3, y 5..10


def straight_scenario(**extra) -> dict:
    """Line north at 1 m/s; follower1's track (x = 2.5) crosses y = 5..10 (leader x=0, f2 x=5)."""
    sc = {"rovers": fleet([2.5, 5.0], [0.0, 0.0]), "formation": LINE,
          "phases": [{"kind": "straight", "duration_s": 60.0, "speed_m_s": 1.0}]}
    sc.update(copy.deepcopy(extra))
    return sc


# Turn cases of item 1: (formation, Q_N, Q_S, omega0d, patch half-width).
#   inside:  the paper's clockwise turn, follower1 on the inside (v_nd = 0.75 m/s).
#   outside: a left turn with follower1 right of the leader (outside, v_nd = 1.25 m/s) and
#            follower2 on the left (inside, 0.75 m/s): a line to the right would put
#            follower2 at 1.5 m/s, and the speed factor's 2 /s fall then asks it to brake
#            at 3 m/s^2, more than its (F_max + friction)/m = 2.76 m/s^2 (a braking saturation
#            of a rover that is not on the patch; the issue wants only follower1 saturated).
#   column:  Q_S != 0 (v_nd = sqrt(1 + (0.1*2.5)^2)); the tracks of a column in a 10 m turn
#            are 0.31 m (follower1) and 1.18 m (follower2) outside the leader's, so the band is
#            +-0.12 m around follower1's circle.
TURNS = {
    "inside": ({"shape": "line", "spacing_m": 2.5}, (2.5, 5.0), (0.0, 0.0), -0.1, 0.8),
    "outside": ({"shape": "general", "q_n_m": [2.5, -2.5], "q_s_m": [0.0, 0.0]}, (2.5, -2.5),
                (0.0, 0.0), 0.1, 0.8),
    "column": ({"shape": "column", "spacing_m": 2.5}, (0.0, 0.0), (2.5, 5.0), 0.1, 0.12),
}
T_TURN = 3.0  # the turn starts after 3 s straight (speed ramp 2 s at 0.5 m/s^2)
PATCH_AT = 6.0  # the patch begins where follower1's slot is at 6 s (turn ramped in at 4 s)
PATCH_ARC = 5.0  # m along follower1's circle


def turn_case(name: str) -> tuple[dict, list, float, float, float]:
    """Scenario dict, zones, Q_N, Q_S, omega0d of follower1's turn case."""
    form, q_n, q_s, w, half = TURNS[name]
    ring, _ = turn_patch(T_TURN, 1.0, w, q_n[0], q_s[0], PATCH_AT, PATCH_ARC, half)
    sc = {"rovers": fleet(q_n, q_s), "formation": form,
          "phases": [{"kind": "straight", "duration_s": T_TURN, "speed_m_s": 1.0},
                     {"kind": "turn", "duration_s": 60.0, "turn_rate_rad_s": w}]}
    return sc, [poly_zone("patch", SATURATING, ring)], q_n[0], q_s[0], w


@functools.cache
def single_run(name: str):
    """Item 1's runs: follower1 crosses one saturating patch (straight or in a turn)."""
    if name == "straight":
        return run(straight_scenario(), [STRAIGHT_PATCH], 25.0)
    sc, zones, *_ = turn_case(name)
    return run(sc, zones, 25.0)


def case_geometry(name: str) -> tuple[float, float, float]:
    """(Q_N, Q_S, omega0d) of follower1 in a case of item 1."""
    if name == "straight":
        return 2.5, 0.0, 0.0
    _, _, q_n, q_s, w = turn_case(name)
    return q_n, q_s, w


def patch_interval(res, rover: int, zone: int = 1) -> tuple[int, int]:
    """[first, last] row of a rover on a patch; the patch must be crossed once, entirely."""
    on = res.zone[:, rover] == zone
    spans = runs_of(on)
    assert len(spans) == 1, f"rover {rover} should cross zone {zone} exactly once: {spans}"
    a, b = spans[0]
    assert 0 < a and b < len(on), "the patch must be entered and left within the run"
    return a, b - 1


def steady_window(res, rover: int, zone: int = 1) -> np.ndarray:
    """Rows on the patch at least SETTLE_S after entering it (steady saturation)."""
    a, b = patch_interval(res, rover, zone)
    rows = np.arange(a, b + 1)
    rows = rows[res.t_s[rows] >= res.t_s[a] + SETTLE_S]
    assert len(rows) and res.t_s[rows[-1]] - res.t_s[rows[0]] >= 2.0, "steady window too short"
    return rows


def speed(res) -> np.ndarray:
    return np.hypot(res.v_m_s[..., 0], res.v_m_s[..., 1])


def err(res, follower: int) -> np.ndarray:
    """|e_n| (m) of follower ``follower`` (1-based)."""
    return np.hypot(res.e_m[:, follower - 1, 0], res.e_m[:, follower - 1, 1])


# ------------------------------------------------------------------------------------------
# 1. One follower saturated: Eqs. 68-71, hold, restore, no chatter
# ------------------------------------------------------------------------------------------

CASES = ("straight", "inside", "outside", "column")


@pytest.mark.parametrize("name", CASES)
def test_only_follower1_drives_on_the_patch_and_saturates_there(name):
    res = single_run(name)
    a, b = patch_interval(res, 1)
    assert not (res.zone[:, [0, 2]] == 1).any(), "only follower1 may touch the patch"
    # no other rover saturates, ever (the turn keeps every slot feasible)
    assert not res.saturated[:, [0, 2]].any()
    # follower1 saturates on entry: at its mission speed the patch's friction alone exceeds
    # F_max (v_nd > v_bar of Eq. 68 <=> m g (mu + beta v_nd) > F_max). Its law still holds
    # the easy-ground estimates, so F_d reaches F_max only once the error builds up: the
    # friction excess g (0.2 + 0.21 v) >= 1.3 m/s^2 makes c e_dot grow by >= 24 * 1.3 N/kg
    # per second, past the <= 1 N/kg margin in < 40 ms; 0.1 s allows for the k e term lag.
    spans = runs_of(res.saturated[:, 1])
    assert len(spans) == 1, f"follower1 should saturate once: {spans}"
    s0, s1 = spans[0]
    assert 0.0 <= res.t_s[s0] - res.t_s[a] <= 0.1
    assert s1 - 1 >= b, "follower1 must stay saturated while on the patch"
    q_n, q_s, w = case_geometry(name)
    assert slot_speed(1.0, w, q_n, q_s) > VBAR1


@pytest.mark.parametrize("name", CASES)
def test_saturated_follower_speed_is_eq68(name, record_property):
    res = single_run(name)
    rows = steady_window(res, 1)
    v = speed(res)[rows, 1]
    # Eq. 68 ignores the centripetal share of F_max: (m v^2 / R)^2 <= 0.6 N of 45 N here,
    # which lowers v_bar by < 0.01 %; the steady window removes the entry transient (0.2 %).
    assert np.abs(v / VBAR1 - 1.0).max() < REL
    record_property(f"{name}_v_bar_measured", float(v.mean()))
    print(f"{name}: follower1 steady speed {v.mean():.5f} m/s, Eq. 68 {VBAR1:.5f} m/s "
          f"({(v.mean() / VBAR1 - 1) * 100:+.3f} %)")


@pytest.mark.parametrize("name", CASES)
def test_leader_commands_follow_eqs_70_71(name, record_property):
    res = single_run(name)
    rows = steady_window(res, 1)
    q_n, q_s, w = case_geometry(name)
    v_nd = slot_speed(1.0, w, q_n, q_s)  # follower1's mission slot speed (Eq. 22)
    v_meas = speed(res)[rows, 1]
    # the mission itself is unchanged (the adaptation scales commands, not the targets)
    assert np.all(res.v_mission_m_s[rows] == 1.0) and np.all(res.omega_mission_rad_s[rows] == w)
    lam = res.speed_factor[rows]
    w_cmd, v_cmd = res.omega_cmd_rad_s[rows], res.v_cmd_m_s[rows]
    # lambda = v_bar / v_nd with v_bar from Eq. 68 (the paper's 0.376 / 0.75 = 0.50 in the turn)
    assert np.abs(lam / (VBAR1 / v_nd) - 1.0).max() < REL
    if w == 0.0:
        # straight: the leader's speed is v_bar itself (Eq. 69), no turn
        assert np.abs(v_cmd / v_meas - 1.0).max() < REL
        assert np.all(w_cmd == 0.0)
    else:
        # Eq. 70: omega_bar = (v_bar / v_nd) omega0d, v_bar the follower's measured speed
        w_expect = (v_meas / v_nd) * w
        assert np.abs(w_cmd / w_expect - 1.0).max() < REL
        # Eq. 71 with the commanded omega_bar and the measured v_bar
        v_expect = np.array([eq71(vb, wb, q_n, q_s) for vb, wb in zip(v_meas, w_cmd, strict=True)])
        assert np.abs(v_cmd / v_expect - 1.0).max() < REL
    ratio = float(lam.mean())
    record_property(f"{name}_lambda", ratio)
    print(f"{name}: lambda {ratio:.5f} vs v_bar/v_nd = {VBAR1 / v_nd:.5f} "
          f"({(ratio / (VBAR1 / v_nd) - 1) * 100:+.3f} %); v_cmd {v_cmd.mean():.5f} m/s, "
          f"omega_cmd {w_cmd.mean():+.5f} rad/s")


@pytest.mark.parametrize("name", CASES)
def test_signal_toggles_once_per_patch_with_tau_and_hold(name):
    res = single_run(name)
    on, off = edges(res.signal[:, 1])
    assert len(on) == 1 and len(off) == 1, "follower1's signal must toggle once on, once off"
    assert not res.signal[:, [0, 2]].any()
    kinds = [(e.kind, e.rover) for e in res.events if e.kind.startswith("saturation")]
    assert kinds == [("saturation_reported", "follower1"), ("saturation_cleared", "follower1")]
    s0, s1 = runs_of(res.saturated[:, 1])[0]
    # on after saturation held for tau_1 (0.5 s); off after hold_s free of it
    assert abs(res.t_s[on[0]] - res.t_s[s0] - FOLLOWER1["saturation_delay_s"]) <= T_TOL
    assert abs(res.t_s[off[0]] - res.t_s[s1] - HOLD_S) <= T_TOL
    ev = {e.kind: e for e in res.events if e.rover == "follower1"}
    assert abs(ev["saturation_reported"].t_s - res.t_s[on[0]]) <= T_TOL
    assert abs(ev["saturation_cleared"].t_s - res.t_s[off[0]]) <= T_TOL


@pytest.mark.parametrize("name", CASES)
def test_commands_restore_after_hold_and_at_the_restore_rate(name, record_property):
    res = single_run(name)
    s0, s1 = runs_of(res.saturated[:, 1])[0]
    t_unsat = res.t_s[s1]  # first row free of saturation after the patch
    _, off = edges(res.signal[:, 1])
    k_off = off[0]
    lam_off = res.speed_factor[k_off - 1]
    assert lam_off < 0.9  # still adapted when the signal clears
    # lambda rises no faster than restore_per_s once the signal is off
    rise = np.diff(res.speed_factor[k_off - 1:]) / DT
    assert rise.max() <= RESTORE_PER_S * (1 + 1e-9)
    back = k_off + int(np.argmax(res.speed_factor[k_off:] >= 1.0))
    assert res.speed_factor[back] == 1.0
    t_back = res.t_s[back]
    # documented: hold_s after the follower unsaturates, then (1 - lambda) / restore_per_s
    budget = HOLD_S + (1.0 - lam_off) / RESTORE_PER_S
    assert t_back - t_unsat <= budget + T_TOL
    assert t_back - t_unsat <= 4.0  # the bound
    assert res.t_s[-1] - t_back >= 1.0, "run too short to see the restored commands"
    tail = slice(back, None)
    np.testing.assert_allclose(res.v_cmd_m_s[tail], res.v_mission_m_s[tail], rtol=1e-12)
    np.testing.assert_allclose(res.omega_cmd_rad_s[tail], res.omega_mission_rad_s[tail],
                               rtol=1e-12, atol=1e-15)
    record_property(f"{name}_restore_s", float(t_back - t_unsat))


# ------------------------------------------------------------------------------------------
# 2. Ablation: without speed adaptation the error grows without bound
# ------------------------------------------------------------------------------------------


@functools.cache
def ablation_run():
    sc = straight_scenario(coordination={"speed_adaptation": False})
    return run(sc, [STRAIGHT_PATCH], 21.0, log_every=10)


def last_half(res, rover: int = 1) -> tuple[int, int]:
    """(mid, end) rows of the saturated interval on the patch: saturation onset to patch exit."""
    a, b = patch_interval(res, rover)
    s0 = a + int(np.argmax(res.saturated[a:, rover]))
    assert res.t_s[s0] - res.t_s[a] <= 0.1  # saturates on entry (see the test above)
    assert res.saturated[s0:b + 1, rover].all(), "saturated over the whole patch interval"
    return (s0 + b) // 2, b


def test_without_adaptation_error_grows_at_v_nd_minus_v_bar():
    res = ablation_run()
    mid, end = last_half(res)
    assert np.all(res.speed_factor == 1.0)  # ablation: the leader ignores the signal
    assert res.signal[:, 1].any()  # ... which is still raised
    e1 = err(res, 1)
    assert np.all(np.diff(e1[mid:end + 1]) > 0.0), "the error grows monotonically"
    growth = e1[end] - e1[mid]
    # the slot runs at v_nd = 1 m/s, the follower at v_bar: growth = (v_nd - v_bar) dt;
    # 1 %: the speed is within 0.2 % of v_bar there (SETTLE_S), so the rate within 0.2 %.
    expect = (1.0 - VBAR1) * (res.t_s[end] - res.t_s[mid])
    assert growth == pytest.approx(expect, rel=REL)
    assert growth > 3.0  # metres: no formation left


def test_with_adaptation_error_stays_bounded():
    res = single_run("straight")
    mid, end = last_half(res)
    e1 = err(res, 1)
    # no growth over the last half: at most 1 mm (0.03 % of the ablation's ~4 m)
    assert e1[mid:end + 1].max() - e1[mid] <= 1e-3
    # paper: "~4 %" steady formation error; PAPER-NOTES: a bound to stay under
    assert res.formation_error.max() < 0.04


# ------------------------------------------------------------------------------------------
# 3. Two followers saturated: the most limiting ratio wins; then the other's takes over
# ------------------------------------------------------------------------------------------

# Paper's clockwise turn (omega0d = -0.1): slot speeds 0.75 (follower1) and 0.5 m/s (follower2).
# follower1's patch: saturating, v_bar1 = 0.376 -> ratio 0.502.
# follower2's patch: mu = 0.3, beta = 0.7, v_bar2 = (30 - 0.3*15*3.7) / (0.7*15*3.7) = 0.344
#   -> ratio 0.687. follower1 MOVES FASTER (0.376 > 0.344) but LIMITS MORE (0.502 < 0.687):
#   Eq. 69's "lowest communicated speed" would pick follower2 and let follower1 fall behind.
# follower2 enters its (long) patch first and limits alone; then follower1 enters its patch
# (both signals on), wins, and later leaves it while follower2 is still on its own.
TWO_W = -0.1
PATCH2 = (0.3, 0.7)
VBAR2 = v_bar(FOLLOWER2, *PATCH2)
VND1, VND2 = slot_speed(1.0, TWO_W, 2.5, 0.0), slot_speed(1.0, TWO_W, 5.0, 0.0)


@functools.cache
def two_run():
    ring2, _ = turn_patch(T_TURN, 1.0, TWO_W, 5.0, 0.0, PATCH_AT, 12.0, 0.8)
    # follower1's patch starts 0.5 rad further round the turn centre (3.75 m on its 7.5 m
    # circle): follower2 has been limiting alone, in steady state, for ~7 s by then
    ring1, _ = turn_patch(T_TURN, 1.0, TWO_W, 2.5, 0.0, PATCH_AT, PATCH_ARC, 0.8, start_arc_m=3.75)
    sc = {"rovers": fleet([2.5, 5.0], [0.0, 0.0]), "formation": LINE,
          "phases": [{"kind": "straight", "duration_s": T_TURN, "speed_m_s": 1.0},
                     {"kind": "turn", "duration_s": 100.0, "turn_rate_rad_s": TWO_W}]}
    zones = [poly_zone("patch1", SATURATING, ring1), poly_zone("patch2", PATCH2, ring2)]
    return run(sc, zones, 46.0)


def latched_bracket(res, rover: int, v_nd: float, rows: np.ndarray) -> tuple[np.ndarray, ...]:
    """Bounds on the leader's latched ratio of ``rover`` at ``rows`` (docs/coordination.md).

    A report carries the rover's current speed, is sent when its flags change and re-sent
    every resend_s; the leader latches the minimum ratio over the episode. So at row k it
    holds min over the sent speeds, which lies between the running minimum of all speeds of
    the episode up to row k (lower bound; a report sent in step k-1 carries the speed measured
    at its end, row k) and the running minimum up to row k - resend - 2 (upper bound).
    """
    on, _ = edges(res.signal[:, rover])
    start = max(o for o in on if o <= rows[0])
    ratio = speed(res)[:, rover] / v_nd
    cm = np.minimum.accumulate(ratio[start:])
    lag = int(round(CO_RESEND_S / DT)) + 2
    lo = cm[rows - start]
    hi = cm[np.maximum(rows - start - lag, 0)]
    return lo, hi


def test_two_saturated_most_limiting_ratio_wins():
    res = two_run()
    assert VBAR1 > VBAR2 and VBAR1 / VND1 < VBAR2 / VND2  # the scenario's premise
    assert not (res.zone[:, [0, 2]] == 1).any() and not (res.zone[:, [0, 1]] == 2).any()
    both = res.signal[:, 1] & res.signal[:, 2]
    spans = runs_of(both)
    assert spans, "both followers' signals must be on at the same time"
    a, b = max(spans, key=lambda s: s[1] - s[0])
    on1, _ = edges(res.signal[:, 1])
    assert on1[0] == a, "follower2 reports first, follower1 joins"
    # skip the first 0.3 s: the commanded factor falls at most 2 /s (0.18 s for this step)
    rows = np.arange(a + 300, b)
    assert len(rows) > 500
    lo1, hi1 = latched_bracket(res, 1, VND1, rows)
    lo2, _ = latched_bracket(res, 2, VND2, rows)
    lam = res.speed_factor[rows]
    # lambda = min over active reports of the ratio: follower1's, though it moves faster
    assert np.all(lam >= lo1 * (1 - 1e-12)) and np.all(lam <= hi1 * (1 + 1e-12))
    assert np.all(hi1 < lo2), "follower1's ratio is the smaller one throughout"
    v = speed(res)
    assert np.all(v[rows, 1] > v[rows, 2]), "follower1 is the faster-moving one"


def test_two_saturated_steady_lambda_is_the_smaller_ratio():
    res = two_run()
    rows = steady_window(res, 1, zone=1)
    assert np.all(res.zone[rows, 2] == 2), "follower2 is on its patch meanwhile"
    assert not res.saturated[rows, 2].any(), "follower2 is not limited at follower1's pace"
    lam = res.speed_factor[rows]
    assert np.abs(lam / (VBAR1 / VND1) - 1.0).max() < REL
    # the other rule (lowest speed, Eq. 69 read literally) would give v_bar2 / v_nd2 = 0.687
    assert lam.max() < 0.9 * VBAR2 / VND2


def _takeover_rows(res):
    """Rows after follower1's signal has cleared while follower2 is on its patch."""
    _, off1 = edges(res.signal[:, 1])
    a2, b2 = patch_interval(res, 2, zone=2)
    assert off1[-1] < b2, "follower1 must clear while follower2 is still on its patch"
    return off1[-1], b2


def test_when_the_limiting_one_clears_the_other_takes_over_at_its_ratio():
    res = two_run()
    k0, b2 = _takeover_rows(res)
    on2, off2 = edges(res.signal[:, 2])
    later = [o for o in on2 if o > k0]
    assert later, "follower2 must report again once follower1 no longer limits"
    # steady once follower2's speed settles (1/(beta g) = 0.39 s on its patch) and the
    # leader has caught up: from 3 s after the report to the end of the patch (or of this
    # report, if it ends earlier: the chatter is the next test's subject)
    k = later[0] + 3000
    end = min([b2] + [o for o in off2 if o > later[0]])
    rows = np.arange(k, end)
    assert len(rows) > 2000
    lam = res.speed_factor[rows]
    assert np.abs(lam / (VBAR2 / VND2) - 1.0).max() < REL


def test_after_the_takeover_no_chatter_on_the_patch():
    res = two_run()
    k0, b2 = _takeover_rows(res)
    on2, off2 = edges(res.signal[:, 2])
    assert len([o for o in on2 if o > k0]) == 1, "one report per patch after the takeover"
    assert all(o > b2 for o in off2 if o > k0), "cleared only after leaving the patch"


# ------------------------------------------------------------------------------------------
# 4. Impassable patch: the fleet stops, in formation, with an event, no NaN
# ------------------------------------------------------------------------------------------

IMPASSABLE = (0.6, 0.28)  # follower1: mu m g = 66.6 N > F_max = 45 N -> v_bar < 0 (Eq. 68)


@functools.cache
def impassable_run():
    zone = rect_zone("wall", IMPASSABLE, (2.5, 9.0), (1.6, 8.0), kind="impassable")
    return run(straight_scenario(), [zone], 16.0, log_every=10)


def test_impassable_patch_stops_the_fleet_with_an_event_and_no_nan():
    assert v_bar(FOLLOWER1, *IMPASSABLE) <= 0.0
    assert v_bar(LEADER, *IMPASSABLE) <= 0.0 and v_bar(FOLLOWER2, *IMPASSABLE) <= 0.0
    res = impassable_run()
    bad = [k for k, v in float_arrays(res).items() if not np.isfinite(v).all()]
    assert not bad, f"non-finite values in {bad}"
    ev = res.events_of("impassable")
    assert len(ev) == 1 and ev[0].rover == "follower1" and "follower1" in ev[0].text
    a = int(np.argmax(res.zone[:, 1] == 1))
    assert ev[0].t_s > res.t_s[a]
    # the commanded factor falls at 2 /s at most: zero within 0.5 s, and zero for good
    k0 = int(np.searchsorted(res.t_s, ev[0].t_s + 0.5))
    assert np.all(res.speed_factor[k0:] == 0.0) and np.all(res.v_cmd_m_s[k0:] == 0.0)
    assert np.all(res.omega_cmd_rad_s[k0:] == 0.0)
    # at rest by the end: the last 2 s, no motion at all (stiction holds every rover)
    tail = res.t_s >= res.t_s[-1] - 2.0
    assert speed(res)[tail].max() < 1e-6
    assert np.abs(res.xy_m[tail] - res.xy_m[-1]).max() < 1e-6
    assert res.aborted == ""  # a stop, not an abort: the run continues at rest


def test_impassable_stop_keeps_the_formation():
    res = impassable_run()
    # follower1 stops on the patch; its lag <= v_nd tau_1 (0.5 m: the leader runs on at full
    # speed until the report) + the leader's stopping distance once lambda -> 0 (< 0.25 m at
    # the 2 /s fall): sum |e_n| <= 0.75 m, i.e. formation error (L = 5 m) <= 15 %
    assert res.formation_error.max() <= 0.15
    assert np.abs(res.heading_rad - math.pi / 2).max() < math.radians(1.0)
    assert not (res.zone[:, [0, 2]] == 1).any()


# ------------------------------------------------------------------------------------------
# 5. Convoy on a 4 m radius; ladder transition line -> column
# ------------------------------------------------------------------------------------------

CONVOY_Q = 2.5


@functools.cache
def convoy_run(direction: str):
    sc = {"rovers": fleet([0.0, 0.0], [CONVOY_Q, 2 * CONVOY_Q]),
          "formation": {"shape": "column", "spacing_m": CONVOY_Q},
          "phases": [{"kind": "straight", "duration_s": 4.0, "speed_m_s": 1.0},
                     {"kind": "convoy", "duration_s": 14.0, "turn_radius_m": 4.0,
                      "turn_direction": direction,
                      "formation": {"shape": "convoy", "spacing_m": CONVOY_Q}}]}
    return run(sc, [], 18.0, log_every=10)


@pytest.mark.parametrize("direction", ["left", "right"])
def test_convoy_followers_tailgate_on_the_leaders_path(direction, record_property):
    res = convoy_run(direction)
    assert not res.saturated.any()
    w = (1 if direction == "left" else -1) * 1.0 / 4.0
    t_c = next(e.t_s for e in res.events_of("phase_start") if "convoy" in e.text)
    conv = res.t_s >= t_c
    assert np.all(res.omega_mission_rad_s[conv] == w)
    path = res.xy_m[:, 0]  # the leader's travelled path, logged every 10 ms (1 cm)
    arc = np.r_[0.0, np.cumsum(np.hypot(*np.diff(path, axis=0).T))]
    # the path turns at least a quarter circle, else this would be a straight-line test
    heading = np.unwrap(res.heading_rad[:, 0])
    assert abs(heading[-1] - heading[conv][0]) > math.pi / 2
    for n in (1, 2):
        q = n * CONVOY_Q
        # steady: the follower has been on the arc (Q_n / v0 after the leader) for 2 s,
        # i.e. more than two of its slowest closed-loop time constants (0.93 s, follower2)
        rows = np.flatnonzero(res.t_s >= t_c + 1.0 + q / 1.0 + 2.0)
        assert len(rows) > 300
        dist, s = path_projection(path, res.xy_m[rows, n])
        along = arc[rows] - s
        # the figures: 2 cm off the path, 2 cm in arc distance (a rigid column would
        # be sqrt(4^2 + Q^2) - 4 = 0.72 m / 2.4 m off the path on this radius)
        assert dist.max() < 0.02
        assert np.abs(along - q).max() < 0.02
        record_property(f"convoy_{direction}_f{n}_max_path_dev_m", float(dist.max()))
        record_property(f"convoy_{direction}_f{n}_max_arc_err_m", float(np.abs(along - q).max()))


LADDER_T = 10.0


@functools.cache
def ladder_run():
    sc = {"rovers": fleet([2.5, 5.0], [0.0, 0.0]), "formation": LINE,
          "phases": [{"kind": "straight", "duration_s": 3.0, "speed_m_s": 1.0},
                     {"kind": "switch", "duration_s": LADDER_T, "transition": "ladder",
                      "formation": {"shape": "column", "spacing_m": 2.5}},
                     {"kind": "straight", "duration_s": 3.0}]}
    return run(sc, [], 16.0, log_every=10)


def test_ladder_keeps_each_followers_distance_without_saturating():
    res = ladder_run()
    q = np.array([2.5, 5.0])
    d = np.hypot(*(res.xy_m[:, 1:] - res.xy_m[:, :1]).transpose(2, 0, 1))
    assert np.abs(d / q - 1.0).max() < 0.02  # the 2 %, throughout the run
    assert not res.saturated.any()
    assert np.all(res.speed_factor == 1.0)  # no adaptation during a switch


def test_ladder_bearing_follows_the_c2_profile():
    res = ladder_run()
    t0 = next(e.t_s for e in res.events_of("phase_start") if "switch" in e.text)
    q_n, q_s = res.q_n_m, res.q_s_m
    np.testing.assert_allclose(np.hypot(q_n, q_s), np.broadcast_to([2.5, 5.0], q_n.shape),
                               rtol=1e-12)
    tau = np.clip((res.t_s - t0) / LADDER_T, 0.0, 1.0)
    x = tau**3 * (10 - 15 * tau + 6 * tau**2)  # quintic smootherstep: C2 at both ends
    bearing = np.arctan2(q_n, q_s)  # of Z = Q_S + i Q_N: pi/2 beside (line), 0 behind (column)
    expect = (math.pi / 2) * (1 - x)
    # the row's slot is that of its own step, at t_s (1e-9: round-off of atan2 and the clock)
    np.testing.assert_allclose(bearing, np.broadcast_to(expect[:, None], bearing.shape),
                               atol=1e-9)
    end = res.t_s >= t0 + LADDER_T + 0.01
    assert np.all(np.abs(q_n[end]) < 1e-12) and np.allclose(q_s[end], [2.5, 5.0])


# ------------------------------------------------------------------------------------------
# 6. Rendezvous: the leader waits for every flag; a blocked follower is named, then abort
# ------------------------------------------------------------------------------------------

TOL_M, TOL_M_S, TOL_HOLD = CO.in_formation_tol_m, CO.in_formation_tol_m_s, CO.in_formation_hold_s


def rendezvous_scenario(f2_start, stall_s=3.0, timeout_s=8.0) -> dict:
    rov = fleet([2.5, 5.0], [0.0, 0.0])
    rov[1]["start_xy_m"] = [-3.0, -4.0]  # from the south-west, as in the paper
    rov[2]["start_xy_m"] = list(f2_start)
    return {"rovers": rov, "formation": LINE, "coordination": {"stall_s": stall_s},
            "phases": [{"kind": "rendezvous", "timeout_s": timeout_s},
                       {"kind": "straight", "duration_s": 3.0, "speed_m_s": 1.0}]}


@functools.cache
def rendezvous_run():
    return run(rendezvous_scenario((1.0, -6.0), timeout_s=30.0), [], 11.0)


ROCK = {"name": "rock", "kind": "obstacle", "shape": "circle", "center_m": [5.0, -3.0],
        "radius_m": 1.0}


@functools.cache
def blocked_run():
    # follower2 starts due south of its slot (5, 0) with a rock in between
    return run(rendezvous_scenario((5.0, -6.0)), [ROCK], 20.0)


def test_rendezvous_leader_leaves_only_after_every_flag():
    res = rendezvous_run()
    e0 = np.hypot(*res.e_m[0].T)
    assert np.all(e0 > 5.0), "scattered starts, metres from the slots"
    all_up = res.in_formation.all(axis=1)
    k = int(np.argmax(all_up))
    assert all_up[k] and k > 0
    done = res.events_of("rendezvous_done")
    assert len(done) == 1 and abs(done[0].t_s - res.t_s[k]) <= T_TOL
    v0 = speed(res)[:, 0]
    assert v0[:k + 1].max() < 1e-9, "the leader waits at rest"
    assert v0[res.t_s >= done[0].t_s + 1.0][0] > 0.1, "... and leaves once every flag is up"
    # the followers rushed (saturated: a start-up transient, so no report; even a report
    # would be ignored) and nothing adapted during the rendezvous
    assert res.saturated[:k, 1:].any()
    assert np.all(res.speed_factor[:k + 1] == 1.0)


def test_in_formation_flag_follows_the_documented_rule():
    res = rendezvous_run()
    hold = int(round(TOL_HOLD / DT))
    for f in range(2):
        on, _ = edges(res.in_formation[:, f])
        assert len(on) >= 1
        k = on[0]
        ok = (np.hypot(*res.e_m[:, f].T) < TOL_M) & (np.hypot(*res.e_dot_m_s[:, f].T) < TOL_M_S)
        # up after |e| < 5 cm and |e_dot| < 5 cm/s held for 0.5 s, not before
        assert ok[k - hold + 1:k + 1].all()
        assert not ok[k - hold]


def test_blocked_follower_is_named_then_the_mission_aborts():
    res = blocked_run()
    # the rock blocked follower2: it never got within hull radius of the rock's inside
    c, r = np.array(ROCK["center_m"]), ROCK["radius_m"]
    assert np.hypot(*(res.xy_m[:, 2] - c).T).min() > r + 0.3 - 0.02
    assert np.hypot(*res.e_m[-1, 1]) > 1.0
    assert res.in_formation[-1, 0] and not res.in_formation[:, 1].any()
    stalled = res.events_of("rendezvous_stalled")
    assert [e.rover for e in stalled] == ["follower2"] and "follower2" in stalled[0].text
    assert 3.0 <= stalled[0].t_s < 8.0  # after stall_s of no progress, before the timeout
    aborted = res.events_of("mission_aborted")
    assert len(aborted) == 1 and abs(aborted[0].t_s - 8.0) <= T_TOL
    assert "rendezvous" in res.aborted and "timed out" in res.aborted
    assert res.t_s[-1] <= 8.0 + T_TOL, "the run stops at the timeout, not at the end (20 s)"
    assert speed(res)[:, 0].max() < 1e-9, "the leader never left"


# ------------------------------------------------------------------------------------------
# 7. Lossy, delayed follower -> leader channel
# ------------------------------------------------------------------------------------------

LOSSY = {"followers_to_leader": {"delay_s": 0.2, "drop_probability": 0.1}}


@functools.cache
def lossy_run(seed: int):
    return run(straight_scenario(comms=LOSSY, seed=seed), [STRAIGHT_PATCH], 25.0, log_every=10)


def test_lossy_channel_bounded_error_and_lambda(record_property):
    res, ideal = lossy_run(0), single_run("straight")
    peak, peak_ideal = float(res.formation_error.max()), float(ideal.formation_error.max())
    record_property("lossy_peak_formation_error", peak)
    print(f"lossy channel (0.2 s, 10 % loss): peak formation error {peak * 100:.2f} % "
          f"(ideal channel {peak_ideal * 100:.2f} %)")
    mid, end = last_half(res)
    e1 = err(res, 1)
    assert e1[mid:end + 1].max() - e1[mid] <= 1e-3  # no growth over the last half (1 mm)
    # extra lag: the leader learns of the saturation up to one delay plus one lost report
    # (a resend period) late, while the slot outruns the follower by at most v_nd - v_bar
    extra = (0.2 + 0.25) * (1.0 - VBAR1) / 5.0  # / L
    assert peak <= peak_ideal + extra
    rows = steady_window(res, 1)
    assert np.abs(res.speed_factor[rows] / VBAR1 - 1.0).max() < REL
    # the clear gets through (or the flag expires): back at the mission speed within 4 s
    s0, s1 = runs_of(res.saturated[:, 1])[0]
    back = s1 + int(np.argmax(res.speed_factor[s1:] >= 1.0))
    assert res.speed_factor[back] == 1.0 and res.t_s[back] - res.t_s[s1] <= 4.0


def _results_equal(a, b) -> bool:
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                return False
        elif x != y:
            return False
    return True


def test_lossy_runs_are_bit_identical_for_a_seed_and_differ_across_seeds():
    a = lossy_run(0)
    b = run(straight_scenario(comms=LOSSY, seed=0), [STRAIGHT_PATCH], 25.0, log_every=10)
    assert _results_equal(a, b)
    c = lossy_run(1)
    assert not np.array_equal(a.speed_factor, c.speed_factor)


def test_channel_drop_pattern_depends_on_the_seed_only():
    def pattern(seed):
        ch = Broadcast([0.0], [0.1], seed=seed)  # one follower's link
        got = []
        for i in range(4000):
            ch.send(i, float(i))
            got.append(ch.receive(0, float(i)) == i)
        return np.array(got)

    p0, p0b, p1 = pattern(7), pattern(7), pattern(8)
    assert np.array_equal(p0, p0b) and not np.array_equal(p0, p1)
    for p in (p0, p1):  # Binomial(4000, 0.1): sd = 19 drops; 4 sd = +-0.019
        assert abs((~p).mean() - 0.1) < 0.019


def test_leader_to_followers_delay_does_not_crash():
    sc = straight_scenario(comms={"leader_to_followers": {"delay_s": 0.2}})
    res = run(sc, [], 4.0, log_every=10)
    assert all(np.isfinite(v).all() for v in float_arrays(res).values())
    # the followers follow (0.2 s late): at the end all three cruise at the mission's 1 m/s
    np.testing.assert_allclose(speed(res)[-1], 1.0, rtol=0.1)


# ------------------------------------------------------------------------------------------
# 8. Mission-timeline validation: load-time errors name the file, the key and the reason
# ------------------------------------------------------------------------------------------

GO = {"kind": "straight", "duration_s": 2.0, "speed_m_s": 1.0}
BAD_PHASES = {
    "misspelt kind": ([{"kind": "strait", "duration_s": 5.0}], "phases[0].kind",
                      ["did you mean 'straight'"]),
    "unknown key": ([{"kind": "straight", "durration_s": 5.0}], "phases[0].durration_s",
                    ["unknown key", "duration_s"]),
    "negative duration": ([{"kind": "straight", "duration_s": -1.0}], "phases[0].duration_s",
                          [">= 0"]),
    "turn with rate and radius": ([GO, {"kind": "turn", "duration_s": 5.0, "turn_rate_rad_s": 0.1,
                                        "turn_radius_m": 10.0}], "phases[1]",
                                  ["turn_rate_rad_s", "turn_radius_m"]),
    "switch without formation": ([GO, {"kind": "switch", "duration_s": 5.0}],
                                 "phases[1].formation", ["formation"]),
    "ladder of zero duration": ([GO, {"kind": "switch", "duration_s": 0.0, "transition": "ladder",
                                      "formation": {"shape": "column"}}],
                                "phases[1].duration_s", ["ladder", "> 0"]),
    "convoy without convoy formation": ([GO, {"kind": "convoy", "duration_s": 5.0}], "phases[1]",
                                        ["convoy formation"]),
    "rendezvous with a speed": ([{"kind": "rendezvous", "speed_m_s": 0.5}], "phases[0].speed_m_s",
                                ["rest"]),
}
BAD_COMMS = {
    "drop probability 1": ({"followers_to_leader": {"drop_probability": 1.0}},
                           "comms.followers_to_leader.drop_probability", ["[0, 1)"]),
    "drop probability > 1": ({"leader_to_followers": {"drop_probability": 1.5}},
                             "comms.leader_to_followers.drop_probability", ["[0, 1)"]),
    "expiry = resend + delay": ({"resend_s": 0.25, "expiry_s": 0.5,
                                 "followers_to_leader": {"delay_s": 0.25}},
                                "comms.expiry_s", ["resend_s", "delay"]),
    "expiry < resend": ({"resend_s": 0.5, "expiry_s": 0.4}, "comms.expiry_s", ["resend_s"]),
}


def _base() -> dict:
    return {"rovers": fleet([2.5, 5.0], [0.0, 0.0]), "formation": LINE, "phases": [GO]}


@pytest.mark.parametrize("case", list(BAD_PHASES))
def test_bad_phase_refused_at_load(case):
    phases, key, words = BAD_PHASES[case]
    d = _base()
    d["phases"] = copy.deepcopy(phases)
    with pytest.raises(InputError) as exc:
        scenario_from_dict(d, source="mission.toml")
    e = exc.value
    assert e.file == "mission.toml" and e.key == key
    assert all(w in e.message for w in words), e.message
    assert str(e).startswith(f"mission.toml: {key}: ")


@pytest.mark.parametrize("case", list(BAD_COMMS))
def test_bad_comms_refused_at_load(case):
    comms, key, words = BAD_COMMS[case]
    d = _base()
    d["comms"] = copy.deepcopy(comms)
    with pytest.raises(InputError) as exc:
        scenario_from_dict(d)
    assert exc.value.key == key and all(w in exc.value.message for w in words)


def test_valid_neighbours_of_the_bad_cases_load():
    # the checks are not over-strict: each fixed variant loads
    ok = [
        [GO, {"kind": "turn", "duration_s": 5.0, "turn_radius_m": 10.0, "turn_direction": "right"}],
        [GO, {"kind": "switch", "duration_s": 10.0, "transition": "ladder",
              "formation": {"shape": "column"}}],
        [GO, {"kind": "switch", "duration_s": 0.0, "formation": {"shape": "column"}}],
        [GO, {"kind": "convoy", "duration_s": 5.0, "turn_radius_m": 4.0,
              "formation": {"shape": "convoy", "spacing_m": 2.5}}],
        [{"kind": "rendezvous", "timeout_s": 10.0}, GO],
        [{"kind": "straight", "duration_s": 0.0}, GO],
    ]
    for phases in ok:
        d = _base()
        d["phases"] = copy.deepcopy(phases)
        scenario_from_dict(d)
    d = _base()
    d["comms"] = {"resend_s": 0.25, "expiry_s": 0.46,
                  "followers_to_leader": {"delay_s": 0.2, "drop_probability": 0.999}}
    scenario_from_dict(d)


TOML_BAD = """
[[rovers]]
name = "leader"
[[rovers]]
name = "follower1"
start_xy_m = [2.5, 0.0]

[[phases]]
kind = "straight"
duration_s = 2.0
speed_m_s = 1.0

[[phases]]
kind = "swich"
duration_s = 10.0
"""


def test_toml_file_error_names_the_file_and_key(tmp_path):
    path = tmp_path / "mission.toml"
    path.write_text(TOML_BAD)
    assert read_toml(path)["phases"][1]["kind"] == "swich"
    with pytest.raises(InputError) as exc:
        load_scenario(path)
    e = exc.value
    assert e.file == str(path) and e.key == "phases[1].kind" and "did you mean 'switch'" in e.message
    assert str(e).startswith(f"{path}: phases[1].kind: ")
    path.write_text(TOML_BAD.replace('"swich"\nduration_s = 10.0',
                                     '"switch"\nduration_s = 10.0\ntransition = "ladder"'))
    with pytest.raises(InputError) as exc:
        load_scenario(path)
    assert exc.value.file == str(path) and exc.value.key == "phases[1].formation"
