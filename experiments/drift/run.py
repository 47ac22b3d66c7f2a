"""Estimator drift under sensing noise, with the paper's law and each robust modification.

    python experiments/drift/run.py [--out DIR] [--duration S] [--noise SIGMA]

A leader and one follower 2.5 m to its right drive a straight at 1 m/s on uniform easy
ground for 1200 s, the follower's velocity sensed with white noise (1 cm/s). The paper's
viscous estimator drifts at -sigma_v^2 per second across the track (docs/robust-adaptation.md,
"Drift"); the script runs adaptation = none, projection, sigma and dead_zone and writes
``drift.png`` (beta_hat_n,y and the formation error against time) and ``results.md/json``
(each estimate's growth rate over the second half, its final value, the formation error).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rover_mj.experiment import script_parser
from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation

MODES = {"none": {}, "projection": {"mu_hat_max": 0.5, "beta_hat_max_s_per_m": 0.5},
         "sigma": {"sigma_s1": 0.05}, "dead_zone": {"dead_zone_m": 0.02}}
KINDS = ("mu_n", "mu_0n", "beta_n", "beta_0n")


def scenario(mode: str, duration_s: float, noise_m_s: float):
    """The two rovers of the study with ``mode`` on the follower."""
    follower = {"name": "follower", "start_xy_m": [0.0, -2.5], "start_heading_deg": 0.0,
                "adaptation": mode, "sensing": {"velocity_noise_std_m_s": noise_m_s},
                **MODES[mode]}
    return scenario_from_dict({"name": f"drift_{mode}", "seed": 2006,
                               "rovers": [{"name": "leader", "start_heading_deg": 0.0}, follower],
                               "phases": [{"kind": "straight", "speed_m_s": 1.0,
                                           "duration_s": duration_s}]})


def measure(res) -> dict:
    """Growth rates over the second half (1/s), final estimates, formation error (%)."""
    th = res.theta[:, 0].reshape(res.t_s.size, -1)  # (T, 8): kinds x (X, Y)
    half = res.t_s >= res.t_s[-1] / 2
    slope = np.polyfit(res.t_s[half], th[half], 1)[0] if half.sum() > 2 else np.zeros(8)
    names = [f"{k}_{a}" for k in KINDS for a in "xy"]
    fe = 100 * res.formation_error[res.t_s > 5.0] if res.t_s[-1] > 5.0 else np.zeros(1)
    return {"growth_per_s": dict(zip(names, slope.tolist(), strict=True)),
            "final": dict(zip(names, th[-1].tolist(), strict=True)),
            "max_growth_per_s": float(np.abs(slope).max()),
            "formation_error_max_pct": float(fe.max()), "formation_error_mean_pct": float(fe.mean()),
            "saturated_fraction": float(res.saturated[:, 1].mean())}


def main(argv: list[str] | None = None) -> dict:
    ap = script_parser(__doc__, "drift")
    ap.add_argument("--noise", type=float, default=0.01, help="velocity noise std (m/s)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    duration = args.duration or 1200.0
    runs = {m: Simulation(scenario(m, duration, args.noise)).run(log_every=100) for m in MODES}
    results = {m: measure(r) for m, r in runs.items()}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.6))
    for m, r in runs.items():
        a.plot(r.t_s, r.theta[:, 0, 2, 1], label=m)
        b.plot(r.t_s, 100 * r.formation_error, label=m, lw=0.8)
    a.axhline(0.07, color="grey", ls=":", lw=0.8)
    a.set(xlabel="t (s)", ylabel="beta_hat_n,y (s/m)",
          title=f"viscous estimate across the track, velocity noise {args.noise:g} m/s")
    b.set(xlabel="t (s)", ylabel="formation error (%)", title="formation error (Eq. 36, true)")
    a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "drift.png", dpi=110)
    plt.close(fig)
    rows = ["| adaptation | largest growth (1/s) | beta_hat_n,y growth (1/s) | final beta_hat_n,y "
            "(s/m) | final mu_hat_n,x | formation error max / mean (%) |", "|---|---|---|---|---|---|"]
    for m, v in results.items():
        rows.append(f"| {m} | {v['max_growth_per_s']:.2e} | {v['growth_per_s']['beta_n_y']:.2e} | "
                    f"{v['final']['beta_n_y']:.4f} | {v['final']['mu_n_x']:.4f} | "
                    f"{v['formation_error_max_pct']:.3f} / {v['formation_error_mean_pct']:.3f} |")
    (out / "results.md").write_text(f"# Drift, {duration:g} s, velocity noise {args.noise:g} m/s\n\n"
                                    + "\n".join(rows) + "\n")
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    print("\n".join(rows))
    return results


if __name__ == "__main__":
    main()
