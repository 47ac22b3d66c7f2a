"""Monte Carlo of the paper mission: 1000 missions, with and without speed adaptation.

    python experiments/monte_carlo/run.py [--spec spec.toml] [--out DIR] [--workers N]
                                          [--limit N] [--duration S]

The same as ``rover-mj sweep experiments/monte_carlo/spec.toml --out DIR`` (Parquet parts,
summary.md, histograms; resumable), plus ``comparison.png``: the distributions with and
without speed adaptation side by side on common random numbers (draw i is the same terrain
and start at both grid points). ``--duration S`` (a quick look, e.g. in the tests) ends each
mission after S simulated seconds; ``--limit N`` runs only the first N missions.
``--spec spec_path.toml``: the same study on the route version of the mission (issue 15).
``paired.json``: the paired comparison (draw i with and without adaptation).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rover_mj.sweep.driver import run_script_sweep, sweep_script_parser
from rover_mj.sweep.results import read_results, to_numpy

HERE = Path(__file__).resolve().parent
SPEC = HERE / "spec.toml"
SPECS = {"spec.toml": SPEC, "spec_path.toml": HERE / "spec_path.toml"}
#: metric -> (label, unit, scale, log axis); the peak errors are fractions (Eq. 36), shown
#: in % on a log axis (their tails span four decades)
PANELS = {"peak_error_saturated": ("peak formation error while saturated", "%", 100.0, True),
          "peak_error_unsaturated": ("peak formation error while not saturated", "%", 100.0,
                                     True),
          "saturation_time_s": ("followers' saturated time", "s", 1.0, False),
          "mission_time_s": ("mission time", "s", 1.0, False),
          "collisions": ("obstacle contacts begun", "count", 1.0, False),
          "clearance_m": ("smallest clearance to an obstacle", "m", 1.0, False)}


def comparison(out: Path, title: str = "paper mission", ids: Sequence[str] | None = None) -> Path:
    """comparison.png: each panel metric's distribution with vs without speed adaptation
    (over the rows of ``ids``, the sweep's missions; None: every row in ``out``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = to_numpy(read_results(out, ids=ids))
    ok = np.asarray(cols["ok"], dtype=bool)
    adapt = np.asarray(cols["coordination.speed_adaptation"], dtype=bool)
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.4))
    for ax, (key, (label, unit, scale, log)) in zip(axes, PANELS.items(), strict=True):
        if key not in cols:  # a sweep that did not keep this metric
            ax.set_visible(False)
            continue
        v = np.asarray(cols[key], dtype=float) * scale
        keep = np.isfinite(v) & (v > 0) if log else np.isfinite(v)
        data = [v[ok & adapt & keep], v[ok & ~adapt & keep]]
        if log:  # the violins of log10(v), ticked in v
            data = [np.log10(d) for d in data]
        if any(d.size for d in data):
            ax.violinplot([d if d.size else np.array([np.nan]) for d in data], showmedians=True)
        if log:
            lo, hi = ax.get_ylim()
            ticks = np.arange(np.floor(lo), np.ceil(hi) + 1)
            ax.set_yticks(ticks, [f"{10 ** t:g}" for t in ticks])
        ax.set_xticks([1, 2], ["with adaptation", "without"])
        ax.set_title(label, fontsize=9)
        ax.set_ylabel(unit + (" (log)" if log else ""))
    fig.suptitle(f"{title}, {int(ok.sum())} missions: friction +-30 %, starts jittered")
    fig.tight_layout()
    path = out / "comparison.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def paired(out: Path, ids: Sequence[str] | None = None) -> dict:
    """The paired comparison, draw i with vs without adaptation (common random numbers),
    written to ``paired.json``: missions with an obstacle contact per arm; among the draws
    in which a follower saturates in both arms, how often the adapted peak error while
    saturated is the lower; the median smallest clearance per arm (m). Over the rows of
    ``ids`` (the sweep's missions; None: every row in ``out``)."""
    import json

    cols = to_numpy(read_results(out, ids=ids))
    ok = np.asarray(cols["ok"], dtype=bool)
    adapt = np.asarray(cols["coordination.speed_adaptation"], dtype=bool)
    draw = np.asarray(cols["draw"], dtype=np.int64)
    out_d: dict = {}
    for arm, mask in (("adapted", adapt), ("not_adapted", ~adapt)):
        m = ok & mask
        out_d[f"missions_{arm}"] = int(m.sum())
        if "collisions" in cols:
            out_d[f"contact_missions_{arm}"] = int((np.asarray(cols["collisions"])[m] > 0).sum())
        if "clearance_m" in cols:
            c = np.asarray(cols["clearance_m"], dtype=float)[m]
            out_d[f"median_clearance_m_{arm}"] = float(np.nanmedian(c)) if c.size else None
    if "peak_error_saturated" in cols:
        pk = np.asarray(cols["peak_error_saturated"], dtype=float)
        a = {int(d): p for d, p, k in zip(draw, pk, ok & adapt, strict=True) if k}
        b = {int(d): p for d, p, k in zip(draw, pk, ok & ~adapt, strict=True) if k}
        both = [d for d in a if d in b and np.isfinite(a[d]) and np.isfinite(b[d])]
        out_d["paired_saturated_draws"] = len(both)
        out_d["adapted_lower_peak"] = int(sum(a[d] < b[d] for d in both))
    (out / "paired.json").write_text(json.dumps(out_d, indent=2) + "\n")
    return out_d


def main(argv: list[str] | None = None) -> dict:
    ap = sweep_script_parser(__doc__, "monte_carlo")
    ap.add_argument("--spec", default="spec.toml", choices=sorted(SPECS))
    args = ap.parse_args(argv)
    out = Path(args.out)

    def outputs(rep):  # (written while the sweep's folder is still locked)
        title = "paper mission as a route" if args.spec == "spec_path.toml" else "paper mission"
        return rep, comparison(out, title, rep.ids), paired(out, rep.ids)

    rep, fig, pairs = run_script_sweep(SPECS[args.spec], args, then=outputs)
    print(f"monte carlo: {rep.ran} missions run ({rep.failed} failed) in {rep.wall_s:.0f} s; "
          f"{out / 'summary.md'}, {fig}; paired: {pairs}")
    return {"ran": rep.ran, "failed": rep.failed, "wall_s": rep.wall_s, "out": str(out),
            "paired": pairs}


if __name__ == "__main__":
    main()
