"""The paper mission with all three rovers wheeled, beside the point-mass fleet.

    python experiments/paper_mission_wheeled/run.py [--out DIR] [--duration S]

Writes what `rover-mj run` writes for the wheeled fleet (run.mcap, run.rrd, Figs. 2-6,
results.md/json), then a second table: the paper's numbers, the point-mass fleet's and the
wheeled fleet's side by side, and the checks of a real vehicle: steady formation error on
easy ground against the ultimate bound of WHEELED-NOTES, largest chassis tilt, obstacle
contacts.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from rover_mj.experiment import run_recorded, script_parser
from rover_mj.metrics import paper_metrics
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "scenario.toml"
POINT_MASS = HERE.parent / "paper_mission" / "scenario.toml"


class TiltMonitor:
    """Largest chassis tilt seen (rad), sampled every ``every`` steps."""

    every = 20

    def __init__(self) -> None:
        self.max_rad = 0.0

    def __call__(self, sim: Simulation) -> None:
        self.max_rad = max(self.max_rad, float(sim.plant.tilt_rad().max()))

    def close(self) -> None:
        pass


def steady_turn_error_mm(model: str, turn_s: float = 40.0) -> dict[str, float]:
    """The mission's fleet on uniform easy ground in the first turn's motion (1 m/s,
    -0.1 rad/s) for ``turn_s``: the largest |e_n| (mm) over the last 10 s (at most a quarter
    of the turn), i.e. the ultimate
    bound the controllers reach (asymptotically 0 for the point mass, Theorem 1)."""
    overrides = {"terrain_map": "", "duration_s": 0.0, "rovers[*]": {"model": model},
                 "phases": [{"kind": "rendezvous", "timeout_s": 30.0},
                            {"kind": "turn", "duration_s": turn_s, "speed_m_s": 1.0,
                             "turn_rate_rad_s": -0.1}]}
    res = Simulation(load_scenario(SCENARIO, overrides)).run(log_every=10)
    last = res.t_s > res.t_s[-1] - min(10.0, turn_s / 4)
    err = np.hypot(res.e_m[last, :, 0], res.e_m[last, :, 1]).max(axis=0)
    return {n: 1e3 * float(e) for n, e in zip(res.names[1:], err, strict=True)}


def ultimate_bound_mm(sc) -> dict[str, float]:
    """WHEELED-NOTES' estimate g mu d |omega| / (k v) on easy ground, for the mission's
    largest rigid turn rate at its speed (the first turn: 0.1 rad/s at 1 m/s)."""
    turns = [p for p in sc.phases if p.kind == "turn" and p.turn_rate_rad_s]
    w = max(abs(p.turn_rate_rad_s) for p in turns)
    v = next(p.speed_m_s for p in turns if abs(p.turn_rate_rad_s) == w)
    mu = 0.1  # easy ground
    return {r.name: 1e3 * sc.physics.g_m_s2 * mu * r.lookahead_m * w / (r.k_s2 * v)
            for r in sc.rovers[1:]}


def wheeled_bounds(res, rows) -> list[tuple[str, float, str, bool, str]]:
    """The wheeled fleet's own bounds, where a wheeled rover differs from the point mass:
    (row key, measured, bound, whether it holds, reason) (docs/wheeled-notes.md, "The
    wheeled mission's table"). tests/test_paper_mission_wheeled.py asserts every one."""
    m = {r.key: r for r in rows}
    f = res.names.index("follower1")
    t_on = m["t_saturation"].ours
    t_turn_end = next((e.t_s for e in res.events
                       if e.kind == "phase_start" and e.text.startswith("phase 2:")), math.nan)
    w = (res.t_s >= t_on + 2.0) & (res.t_s < t_turn_end)  # the omega_adapted row's window
    if not w.any():  # a short run (--duration): no saturated turn to measure
        return []
    v_bar_turn = float(np.median(res.speed_m_s()[w, f]))
    v_m, w_m = res.v_mission_m_s[w], res.omega_mission_rad_s[w]
    q_n, q_s = res.q_n_m[w, f - 1], res.q_s_m[w, f - 1]
    slot = float(np.median(np.hypot(v_m + w_m * q_n, w_m * q_s)))  # |v_nd| (Eq. 22)
    expected = float(np.median(w_m)) * v_bar_turn / slot  # lambda omega_0d (Eqs. 70-71)
    omega = m["omega_adapted"].ours
    reports = m["signal_reports_patch"].ours
    return [
        ("omega_adapted", omega,
         f"lambda omega_0d = {expected:.5f} rad/s within 1 % (lambda = v_bar / slot speed = "
         f"{v_bar_turn:.4f} / {slot:.3f}: follower 1's own saturated speed in the turn)",
         abs(omega - expected) <= 0.01 * abs(expected),
         "a wheeled follower saturates slower in a turn than on the straight (0.362 against "
         "0.376 m/s): the yaw moment takes part of its wheels' torque box, which Eq. 68's "
         "point mass does not have; the regulator slows the fleet to the measured speed, as "
         "it should, so Eq. 70 holds with that v_bar, not Eq. 68's"),
        ("error_convoy", m["error_convoy"].ours, "< 1 %", m["error_convoy"].ours < 1.0,
         "the convoy path is the path of the leader's look-ahead point (its direction of "
         "travel, fleet_laws.travel_heading), not of its chassis heading: 1.92 % before"),
        ("signal_reports_patch", reports, "<= 2", reports <= 2,
         "the turn-to-straight transition frees a wheeled follower for ~1.5 s (it can now go "
         "4 % faster and is ahead of its decelerating slot): the signal clears and rises "
         "again; a hold long enough to bridge it (2 s) would delay the clear at 30 s as much"),
    ]


def main(argv: list[str] | None = None) -> dict:
    ap = script_parser(__doc__, "paper_mission_wheeled")
    args = ap.parse_args(argv)
    out = Path(args.out)
    sc = load_scenario(SCENARIO)
    tilt = TiltMonitor()
    sim, res, summary = run_recorded(sc, out, args.duration, monitors=((tilt, tilt.every),))
    pm = Simulation(load_scenario(POINT_MASS)).run(args.duration)
    rows_w, rows_p = paper_metrics(res), {r.key: r for r in paper_metrics(pm)}
    groups = [g for g, _ in sim.plant.world.groups]
    m_v = {n: float(m) for g, (_, idx) in zip(groups, sim.plant.world.groups, strict=True)
           if hasattr(g, "effective_mass_kg")
           for n, m in zip((res.names[i] for i in idx), g.effective_mass_kg, strict=True)}
    bound = ultimate_bound_mm(sc)
    turn_s = 40.0 if args.duration is None else args.duration  # a quick look: a short turn
    steady = steady_turn_error_mm("diff_drive", turn_s)
    steady_pm = steady_turn_error_mm("point_mass", turn_s)
    contacts = [e for e in res.events if e.kind == "collision"]
    checks = {
        "max_tilt_deg": math.degrees(tilt.max_rad),
        "obstacle_contacts": len(contacts),
        "steady_turn_error_mm": steady,
        "steady_turn_error_point_mass_mm": steady_pm,
        "ultimate_bound_mm": bound,
        "effective_mass_kg": m_v,
        "max_formation_error_outside_step_switches":
            summary["max_formation_error_outside_step_switches"],
    }
    summary["wheeled_checks"] = checks
    md = ["", "## Point mass against wheeled (same controllers, gains and timeline)", "",
          "| quantity | unit | paper | point mass | wheeled |", "|---|---|---|---|---|"]
    for r in rows_w:
        p = rows_p.get(r.key)
        paper = "" if r.paper is None else f"{r.paper:g}"
        md.append(f"| {r.quantity} | {r.unit} | {paper} | {p.ours:.4g} | {r.ours:.4g} |")
    bounds = wheeled_bounds(res, rows_w)
    summary["wheeled_bounds"] = [{"key": k, "measured": v, "bound": b, "holds": ok, "reason": why}
                                 for k, v, b, ok, why in bounds]
    md += ["", "## The wheeled fleet's own bounds (where a wheeled rover differs)", "",
           "| quantity | wheeled | bound | holds | reason |", "|---|---|---|---|---|"]
    md += [f"| {k} | {v:.4g} | {b} | {'yes' if ok else 'NO'} | {why} |"
           for k, v, b, ok, why in bounds]
    md += ["", "## Checks of the wheeled fleet", "",
           f"- largest chassis tilt: {checks['max_tilt_deg']:.2f} deg (no tipping)",
           f"- obstacle contacts: {len(contacts)}",
           "- effective masses M_v (wheel spin included): "
           + ", ".join(f"{k} {v:.2f} kg" for k, v in m_v.items()),
           f"- ultimate bound reached: largest |e_n| over the last {min(10.0, turn_s / 4):g} s of a "
           f"{turn_s:g} s turn at 1 m/s, -0.1 rad/s on uniform easy ground: wheeled "
           + ", ".join(f"{k} {v:.2f} mm" for k, v in steady.items()) + "; point mass "
           + ", ".join(f"{k} {v:.3f} mm" for k, v in steady_pm.items()),
           "- WHEELED-NOTES' ultimate bound g mu d |w| / (k v) at the first turn (0.1 rad/s, "
           "1 m/s): " + ", ".join(f"{k} {v:.2f} mm" for k, v in bound.items()), ""]
    with (out / "results.md").open("a") as fh:
        fh.write("\n".join(md))
    (out / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"paper mission, wheeled: outputs in {out}")
    return summary


if __name__ == "__main__":
    main()
