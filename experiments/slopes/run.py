"""The paper mission over hills, with and without the slope estimator (issue 17).

    python experiments/slopes/run.py [--out DIR] [--duration S]

Runs ``scenario.toml`` (the route version of the Sec. VII mission on the paper's map with
three bumps, built by build_map.py) twice: the followers without and with
``estimate_slope`` (docs/slopes.md). Writes ``results.md`` / ``results.json`` (per phase:
the peak and mean formation error; the followers' saturation episodes; for each report made
on a grade, the reported speed against Eq. 68 on that grade) and ``slopes.png`` (the
formation error, follower 2's slope estimate against the true Delta = g (a_0 - a_n), and
each rover's ground height, against time).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from rover_mj.experiment import script_parser
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "scenario.toml"
VARIANTS = {"without the estimator": False, "with the estimator": True}
#: the estimator's gain gamma here (1/s^2): the bumps pass under a rover in ~5 s, so the
#: estimate must follow faster than the default's (README: a sweep of 4, 20 and 60)
SLOPE_GAIN_S2 = 60.0
#: a report counts as made on a grade above this (deg)
GRADE_MIN_DEG = 2.0


def run_variant(estimate: bool, duration_s: float | None = None):
    """(simulation, result) of the mission with the followers' estimate_slope = ``estimate``."""
    follower = {"estimate_slope": estimate, "slope_gain_s2": SLOPE_GAIN_S2}
    sc = load_scenario(SCENARIO, {"rovers[1]": follower, "rovers[2]": follower})
    sim = Simulation(sc)
    return sim, sim.run(duration_s, log_every=10)


def true_delta(sim, res) -> np.ndarray:
    """(T, F, 2) Delta = g (a_0 - a_n): the slope acceleration each follower lacks against its
    leader (docs/slopes.md, Eq. S1), from the logged true positions."""
    elev = sim.terrain.elevation
    t, n = res.xy_m.shape[:2]
    _, grad = elev.at(res.xy_m.reshape(-1, 2))
    a = -grad / np.sqrt(1.0 + (grad ** 2).sum(axis=1))[:, None]
    a = a.reshape(t, n, 2) * sim.sc.physics.g_m_s2
    return a[:, :1] - a[:, 1:]


def grade_along(sim, xy: np.ndarray, heading_rad: float) -> float:
    """The grade (deg) along a heading at a point: > 0 uphill."""
    _, grad = sim.terrain.elevation.at(np.asarray(xy, float)[None, :])
    rise = grad[0, 0] * math.cos(heading_rad) + grad[0, 1] * math.sin(heading_rad)
    return math.degrees(math.atan(rise))


def measure(sim, res) -> dict:
    """Per phase: peak and mean formation error (%); saturation episodes; reports on grades."""
    sc = sim.sc
    phases = {}
    for idx in sorted(set(res.phase.tolist()) - {-1}):  # (-1: after the last phase)
        w = res.phase == idx
        kind = res.phase_kinds.get(idx, "end")
        fe = 100.0 * res.formation_error[w]
        phases[f"{idx}: {kind}"] = {"peak_pct": float(fe.max()), "mean_pct": float(fe.mean())}
    reports = []
    for e in res.events_of("saturation_reported"):
        i = int(np.searchsorted(res.t_s, e.t_s))
        k = next(j for j, r in enumerate(sc.rovers) if r.name == e.rover)
        grade = grade_along(sim, res.xy_m[i, k], float(res.heading_rad[i, k]))
        if abs(grade) < GRADE_MIN_DEG:
            continue
        rv, g = sc.rovers[k], sc.physics.g_m_s2
        th = math.radians(grade)
        m_g = rv.mass_kg * g
        f_max = rv.f_max_n
        # Eq. 68 on the grade: (F_max - mu m g cos - m g sin) / (beta m g cos)
        v68 = ((f_max - res.mu[i, k] * m_g * math.cos(th) - m_g * math.sin(th))
               / (res.beta_s_per_m[i, k] * m_g * math.cos(th)))
        reports.append({"t_s": round(e.t_s, 3), "rover": e.rover, "grade_deg": grade,
                        "reported_m_s": e.value, "eq68_on_grade_m_s": v68,
                        "ratio": e.value / v68 if v68 > 0 else math.nan})
    episodes = {r.name: len([e for e in res.events_of("saturation_reported") if e.rover == r.name])
                for r in sc.rovers[1:]}
    return {"phases": phases, "saturation_episodes": episodes, "reports_on_grades": reports,
            "max_height_m": float(res.z_m.max()), "collisions": len(res.events_of("collision"))}


def table(results: dict) -> str:
    names = list(results)
    lines = ["| phase | " + " | ".join(f"{n}: peak / mean (%)" for n in names) + " |",
             "|---|" + "---|" * len(names)]
    for ph in results[names[0]]["phases"]:
        cells = [f"{results[n]['phases'][ph]['peak_pct']:.3f} / "
                 f"{results[n]['phases'][ph]['mean_pct']:.3f}" if ph in results[n]["phases"]
                 else "-" for n in names]
        lines.append(f"| {ph} | " + " | ".join(cells) + " |")
    for n in names:
        r = results[n]
        lines.append(f"\n**{n}:** saturation episodes {r['saturation_episodes']}; "
                     f"collisions {r['collisions']}.")
        for rep in r["reports_on_grades"]:
            lines.append(f"- {rep['t_s']:g} s, {rep['rover']} on {rep['grade_deg']:+.1f} deg: "
                         f"reported {rep['reported_m_s']:.3f} m/s, Eq. 68 on the grade "
                         f"{rep['eq68_on_grade_m_s']:.3f} m/s (ratio {rep['ratio']:.3f})")
    return "\n".join(lines) + "\n"


def figure(runs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 3.8))
    for name, (_sim, res) in runs.items():
        a.plot(res.t_s, 100.0 * res.formation_error, lw=0.8, label=name)
    a.set(xlabel="t (s)", ylabel="formation error (%)", yscale="log",
          title="formation error (Eq. 36)")
    a.legend(fontsize=8)
    sim, res = runs["with the estimator"]
    delta = true_delta(sim, res)
    for j, axis in enumerate("XY"):
        (line,) = b.plot(res.t_s, res.slope_hat[:, 1, j], lw=0.9, label=f"Delta_hat {axis}")
        b.plot(res.t_s, delta[:, 1, j], ls=":", color=line.get_color(), label=f"true {axis}")
    b.set(xlabel="t (s)", ylabel="m/s^2", title="follower 2: slope estimate and truth")
    b.legend(fontsize=7, ncol=2)
    for k, rv in enumerate(sim.sc.rovers):
        c.plot(res.t_s, res.z_m[:, k], lw=0.9, label=rv.name)
    c.set(xlabel="t (s)", ylabel="ground height (m)", title="the hills under each rover")
    c.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = script_parser(__doc__, "slopes")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = {name: run_variant(est, args.duration) for name, est in VARIANTS.items()}
    results = {name: measure(sim, res) for name, (sim, res) in runs.items()}
    figure(runs, out / "slopes.png")
    md = "# The paper mission over hills\n\n" + table(results)
    (out / "results.md").write_text(md)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    print(md)
    return results


if __name__ == "__main__":
    main()
