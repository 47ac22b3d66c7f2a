"""Derive the route of the paper mission from its timed version (writes route.toml's numbers).

    python experiments/paper_mission_path/build_route.py

The timed mission (../paper_mission) draws its geometry with a clock: the leader's commands
are a speed and a turn rate, shaped and scaled by the speed rule. Its commanded path is
lines and arcs (10 m, 4 m and 5 m radii) joined by the shaper's 1 s turn-rate ramps, plus
one piece a route cannot copy: the first turn starts while the speed ramps up from rest, so
its first metre curves tighter than 10 m. This script runs the timed mission at nominal
terrain and reads, from its logged commands (arc length s = int v_0d dt, heading psi_0d):

- each joint between two pieces of constant curvature: where the headings of the two pieces,
  extended, meet (the route's curvature blend is centred there, so that the heading
  matches the timed one outside the blends);
- the entry arc standing for that first metre: the arc whose length and radius give the
  timed heading at the end of the speed ramp and the same heading integral (so the same
  lateral offset);
- the arc lengths at which the timed phases begin where the geometry does not change (the
  30 s patch crossing, the 40 s ladder, the 50 s convoy, the 80 s switch and the 90 s stop).

It prints the numbers that scenario.toml carries (rounded to the millimetre).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation

HERE = Path(__file__).resolve().parent
TIMED = HERE.parent / "paper_mission" / "scenario.toml"


def timed_commands() -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float]]:
    """(s, psi_0d, t) of the timed nominal run's commands, and the arc length at each phase start."""
    sc = load_scenario(TIMED)
    res = Simulation(sc).run()
    s = np.concatenate([[0.0], np.cumsum(res.v_cmd_m_s[:-1]) * sc.physics.dt_s])
    starts = [float(s[np.flatnonzero(res.phase == k)[0]]) for k in range(len(sc.phases))]
    return s, res.psi_cmd_rad, res.t_s, starts


def joint(s: np.ndarray, psi: np.ndarray, s_a: float, k_a: float, s_b: float, k_b: float) -> float:
    """Where the heading lines psi(s_a) + k_a (s - s_a) and psi(s_b) + k_b (s - s_b) meet."""
    pa, pb = np.interp(s_a, s, psi), np.interp(s_b, s, psi)
    return float((pb - pa - k_b * s_b + k_a * s_a) / (k_a - k_b))


def entry_arc(s: np.ndarray, psi: np.ndarray, s_ramp: float, k_main: float) -> tuple[float, float]:
    """(length, curvature) of the arc that replaces the timed turn's first ``s_ramp`` metres:
    the heading at s_ramp and the integral of the heading over [0, s_ramp] both match."""
    grid = np.linspace(0.0, s_ramp, 2001)
    h = np.interp(grid, s, psi) - psi[0]
    target_h, target_int = h[-1], float(np.trapezoid(h, grid))
    # an arc of curvature k over [0, L], then k_main: h(s_ramp) = k L + k_main (s_ramp - L),
    # int h = k L^2 / 2 + k L (s_ramp - L) + k_main (s_ramp - L)^2 / 2
    best = (np.inf, 0.0, 0.0)
    for length in np.linspace(1e-3, s_ramp, 20001):
        k = (target_h - k_main * (s_ramp - length)) / length
        integral = (k * length**2 / 2 + k * length * (s_ramp - length)
                    + k_main * (s_ramp - length) ** 2 / 2)
        err = abs(integral - target_int)
        if err < best[0]:
            best = (err, float(length), float(k))
    return best[1], best[2]


def main() -> dict:
    s, psi, _, starts = timed_commands()
    out: dict = {}
    k10, k4, k5 = -0.1, 0.25, -0.2  # the timed mission's curvatures: omega / v
    s_turn0 = starts[1]
    s_ramp = 1.0  # the speed ramp 0 -> 1 m/s at 0.5 m/s^2 covers 1 m (and the turn-rate ramp)
    length, k_entry = entry_arc(s, psi, s_turn0 + s_ramp, k10)
    out["entry_distance_m"], out["entry_radius_m"] = length, -1.0 / k_entry
    # 10 m turn -> straight (the ramp is over by +2 m, starts at the timed phase 2)
    j1 = joint(s, psi, starts[2] - 2.0, k10, starts[2] + 2.0, 0.0)
    out["turn_distance_m"] = j1 - length
    out["patch_at_m"] = starts[3]
    out["ladder_at_m"] = starts[4]
    j2 = joint(s, psi, starts[5] - 2.0, 0.0, starts[5] + 2.0, k4)  # straight -> 4 m left arc
    out["convoy_at_m"] = starts[5]  # the convoy starts on the straight, as the timed one ...
    out["convoy_turn_at_m"] = j2  # ... and its 4 m arc where the timed turn's heading says
    j3 = joint(s, psi, starts[6] - 2.0, k4, starts[6] + 2.0, 0.0)
    j4 = joint(s, psi, starts[7] - 2.0, 0.0, starts[7] + 2.0, k5)
    out["convoy_straight_m"] = j4 - j3
    out["switch_at_m"] = starts[9]
    out["stop_at_m"] = starts[10]
    for key, value in out.items():
        print(f"{key} = {value:.3f}")
    return out


if __name__ == "__main__":
    main()
