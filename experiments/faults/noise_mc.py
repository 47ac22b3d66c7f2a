"""Monte Carlo over sensing noise x robust modification (issue 16), through rover-mj sweep.

    python experiments/faults/noise_mc.py [--out DIR] [--workers N] [--limit N] [--duration S]

Runs ``noise_sweep.toml`` (4 velocity-noise levels x 4 adaptations x 100 draws of 300 s,
the same as ``rover-mj sweep experiments/faults/noise_sweep.toml --out DIR``: Parquet
parts, summary.md, resumable), then writes ``noise_mc.png`` (the peak formation error and
the estimates' growth rate against the noise level, one curve per modification: the
median and the 5-95 % band over the draws) and ``noise_mc.md`` / ``noise_mc.json`` (the
table). ``--duration S`` cuts every mission to S simulated seconds (a quick look, e.g. in
the tests); ``--limit N`` runs only the first N missions.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rover_mj.sweep.driver import run_script_sweep, sweep_script_parser
from rover_mj.sweep.results import read_results, to_numpy

SPEC = Path(__file__).resolve().parent / "noise_sweep.toml"
NOISE = "rovers[1].sensing.velocity_noise_std_m_s"
MODE = "rovers[1].adaptation"
MODES = ("none", "projection", "sigma", "dead_zone")
#: each curve's style (none and projection coincide until the box is reached: dashed over solid)
STYLE = {"none": dict(ls="-", lw=3.0, alpha=0.6), "projection": dict(ls="--", marker="s"),
         "sigma": dict(ls="-", marker="o"), "dead_zone": dict(ls=":", marker="^")}


def table(out: Path, ids: Sequence[str] | None = None) -> list[dict]:
    """Per (noise level, modification): missions, the peak formation error (%, median and
    95th percentile), the estimates' growth rate (median, 1/s), their smallest value, the
    followers' saturated time (median, s). Over the rows of ``ids`` (the sweep's missions;
    None: every row in ``out``)."""
    cols = to_numpy(read_results(out, ids=ids))
    ok = np.asarray(cols["ok"], dtype=bool)
    noise = np.asarray(cols[NOISE], dtype=float)
    mode = np.asarray(cols[MODE]).astype(str)
    rows = []
    for sv in sorted(set(noise[ok].tolist())):
        for m in MODES:
            w = ok & (noise == sv) & (mode == m)
            if not w.any():
                continue
            pk = 100.0 * np.asarray(cols["max_formation_error"], dtype=float)[w]
            gr = np.asarray(cols["estimate_growth_per_s"], dtype=float)[w]
            rows.append({"noise_m_s": sv, "adaptation": m, "missions": int(w.sum()),
                         "peak_error_pct_p50": float(np.median(pk)),
                         "peak_error_pct_p5": float(np.percentile(pk, 5)),
                         "peak_error_pct_p95": float(np.percentile(pk, 95)),
                         "growth_per_s_p50": float(np.median(gr)),
                         "growth_per_s_p5": float(np.percentile(gr, 5)),
                         "growth_per_s_p95": float(np.percentile(gr, 95)),
                         "estimate_min": float(np.min(np.asarray(cols["estimate_min"])[w])),
                         "estimate_max": float(np.max(np.asarray(cols["estimate_max"])[w])),
                         "saturation_time_s_p50": float(np.median(
                             np.asarray(cols["saturation_time_s"], dtype=float)[w]))})
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| velocity noise (m/s) | adaptation | missions | peak formation error, median "
             "(p95) (%) | estimate growth, median (p95) (1/s) | smallest estimate | "
             "saturated time, median (s) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['noise_m_s']:g} | {r['adaptation']} | {r['missions']} | "
                     f"{r['peak_error_pct_p50']:.3f} ({r['peak_error_pct_p95']:.3f}) | "
                     f"{r['growth_per_s_p50']:.2e} ({r['growth_per_s_p95']:.2e}) | "
                     f"{r['estimate_min']:.4f} | {r['saturation_time_s_p50']:.2f} |")
    return "\n".join(lines) + "\n"


def figure(rows: list[dict], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for m in MODES:
        rs = [r for r in rows if r["adaptation"] == m]
        if not rs:
            continue
        x = 1000.0 * np.array([r["noise_m_s"] for r in rs])  # mm/s
        for ax, key in zip(axes, ("peak_error_pct", "growth_per_s"), strict=True):
            mid = np.array([r[f"{key}_p50"] for r in rs])
            lo, hi = (np.array([r[f"{key}_p{q}"] for r in rs]) for q in (5, 95))
            (line,) = ax.plot(x, mid, label=m, **STYLE[m])
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.15)
    axes[0].set(xlabel="velocity noise std (mm/s)", ylabel="peak formation error (%)",
                title="peak formation error (Eq. 36), median and 5-95 %")
    axes[1].set(xlabel="velocity noise std (mm/s)", ylabel="largest estimate growth (1/s)",
                title="estimates' growth rate over the second half", yscale="symlog")
    axes[1].set_yscale("symlog", linthresh=1e-6)
    axes[0].legend(fontsize=8, loc="upper left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> list[dict]:
    args = sweep_script_parser(__doc__, "noise_mc").parse_args(argv)
    out = Path(args.out)

    def outputs(rep):  # (written while the sweep's folder is still locked)
        rows = table(out, rep.ids)
        n = sum(r["missions"] for r in rows)
        figure(rows, out / "noise_mc.png", f"{n} missions: a follower under velocity noise, "
               "300 s (240 s straight, 60 s turn), friction +-30 %")
        (out / "noise_mc.md").write_text(markdown(rows))
        (out / "noise_mc.json").write_text(json.dumps(rows, indent=2) + "\n")
        return rep, rows

    rep, rows = run_script_sweep(SPEC, args, then=outputs)
    print(markdown(rows))
    print(f"noise mc: {rep.ran} missions run ({rep.failed} failed) in {rep.wall_s:.0f} s; "
          f"{out / 'noise_mc.png'}")
    return rows


if __name__ == "__main__":
    main()
