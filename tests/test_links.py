"""Per-follower links (issue 14): each follower's own down-link and up-link delay and loss.

``rovers[n].downlink`` / ``.uplink`` override ``[comms]`` for that follower
(docs/coordination.md). The loop is held to the oracle bit for bit on a fleet with mixed
links in tests/test_batch.py; here: that each follower really gets its own link.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from coordination_helpers import fleet, rect_zone, run

from rover_mj.errors import InputError
from rover_mj.scenario import scenario_from_dict


def _line(**links) -> dict:
    rovers = fleet([2.5, 5.0], [0.0, 0.0])
    for i, spec in links.items():
        rovers[int(i[1:])].update(spec)
    return {"physics": {"g_m_s2": 3.7}, "formation": {"shape": "line", "spacing_m": 2.5},
            "seed": 4, "rovers": rovers,
            "phases": [{"kind": "straight", "duration_s": 2.0, "speed_m_s": 1.0},
                       {"kind": "turn", "duration_s": 4.0, "turn_rate_rad_s": 0.1}]}


def _true_e(r) -> np.ndarray:
    """e_n = r_0 - r_n + q_n on the logged positions (Eqs. 23, 32), (T, F, 2)."""
    psi = r.heading_rad[:, 0]
    s0 = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    n0 = np.stack([-s0[:, 1], s0[:, 0]], axis=1)
    q = -r.q_n_m[..., None] * n0[:, None] - r.q_s_m[..., None] * s0[:, None]
    return r.xy_m[:, :1] - r.xy_m[:, 1:] + q


def test_each_follower_hears_the_leader_over_its_own_down_link():
    """follower2 alone has a 0.1 s, 30 %-loss down-link: follower1's error is computed on
    the leader's true state (to rounding), follower2's on an older one."""
    r = run(_line(f2={"downlink": {"delay_s": 0.1, "drop_probability": 0.3}}), [], 6.0)
    gap = np.linalg.norm(r.e_m - _true_e(r), axis=2)[r.t_s > 0.2]
    assert gap[:, 0].max() < 1e-12
    assert gap[:, 1].max() > 1e-2  # 0.1 s at ~1 m/s: centimetres
    # the fleet's true error is the one on positions; the perceived one differs
    assert np.abs(r.formation_error - r.formation_error_perceived).max() > 1e-3


def test_each_follower_reports_over_its_own_up_link():
    """follower1 saturates on a patch; with a 0.3 s up-link of its own the leader slows
    0.3 s later (to a step), follower2's link and everything before are unchanged."""
    strip = rect_zone("sand", (0.3, 0.28), (2.5, 6.0), (3.0, 6.0))

    def first_slowdown(sc: dict) -> float:
        r = run(sc, [strip], 6.0)
        return float(r.t_s[np.argmax(r.speed_factor < 1.0)])

    base = _line()
    late = _line(f1={"uplink": {"delay_s": 0.3}})
    other = _line(f2={"uplink": {"delay_s": 0.3}})
    t0, t1, t2 = first_slowdown(base), first_slowdown(late), first_slowdown(other)
    assert t0 > 1.0
    assert t1 - t0 == pytest.approx(0.3, abs=1.5e-3)
    assert t2 == t0  # follower2 does not saturate: its slow link changes nothing here


@pytest.mark.parametrize("rover, key, spec, why", [
    (0, "rovers[0].downlink", {"delay_s": 0.1}, "the leader has no link of its own"),
    (1, "rovers[1].uplink.drop_probability", {"drop_probability": 1.0}, "must be in [0, 1)"),
    (2, "rovers[2].downlink.delay_s", {"delay_s": -0.1}, ">= 0"),
    (1, "rovers[1].uplink.delya_s", {"delya_s": 0.1}, "unknown key"),
])
def test_bad_links_are_refused_naming_the_key(rover, key, spec, why):
    sc = copy.deepcopy(_line())
    name = key.split(".")[1]
    sc["rovers"][rover][name] = spec
    with pytest.raises(InputError) as exc:
        scenario_from_dict(sc)
    assert exc.value.key == key and why in exc.value.message


def test_the_expiry_check_uses_the_slowest_up_link():
    sc = _line(f2={"uplink": {"delay_s": 0.9}})  # resend 0.25 + 0.9 > expiry 1.0
    with pytest.raises(InputError) as exc:
        scenario_from_dict(sc)
    assert exc.value.key == "comms.expiry_s" and "0.9 s" in exc.value.message


def test_a_follower_that_has_heard_nothing_is_not_in_formation():
    """follower2 starts 4.5 m from its slot behind a 0.6 s down-link. Before, its untouched
    error (0) made it report "in formation" at 0.5 s and the rendezvous end at once."""
    sc = _line(f2={"downlink": {"delay_s": 0.6}})
    sc["rovers"][2]["start_xy_m"] = [5.0, -4.5]
    sc["phases"] = [{"kind": "rendezvous", "timeout_s": 20.0},
                    {"kind": "straight", "duration_s": 1.0, "speed_m_s": 0.5}]
    r = run(sc, [], 12.0)
    inform = {e.rover: e.t_s for e in r.events if e.kind == "in_formation"}
    done = [e.t_s for e in r.events if e.kind == "rendezvous_done"]
    assert inform["follower2"] > 0.6 + 0.5  # heard at 0.6 s, then held 0.5 s at the least
    assert done and done[0] >= inform["follower2"]
    i = int(np.searchsorted(r.t_s, inform["follower2"]))
    assert np.hypot(*r.e_m[i, 1]) < 0.05  # and by then really in its slot
    # the true error counts it from the first step (4.5 m of 5 m: 90 %), heard or not
    assert r.formation_error[0] == pytest.approx(np.linalg.norm(_true_e(r)[0], axis=1).sum() / 5.0)
    assert r.formation_error[0] > 0.85
