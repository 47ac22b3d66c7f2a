"""The end of a sweep: ``summary.md`` (counts, per-grid-point statistics) and PNG plots."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from .results import to_numpy
from .spec import DISTRIBUTION_METRICS, SweepSpec

#: the metrics plotted, one figure each: their distribution per grid point, side by side
PLOTTED = DISTRIBUTION_METRICS
_UNITS = {"peak_error_saturated": "fraction (Eq. 36)", "peak_error_unsaturated": "fraction (Eq. 36)",
          "saturation_time_s": "s", "mission_time_s": "s"}
_PCTS = (5, 50, 95)


def point_label(point: dict[str, Any]) -> str:
    """``a=1, b=true``; "all missions" for the one point of a sweep without a grid."""
    if not point:
        return "all missions"
    return ", ".join(f"{k}={_fmt(v)}" for k, v in point.items())


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def stats(values: np.ndarray) -> dict[str, float]:
    """n (finite values), mean, std (ddof 1), min, p5, p50, p95, max; NaN where undefined."""
    x = values[np.isfinite(values)]
    out = {"n": float(x.size), "mean": math.nan, "std": math.nan, "min": math.nan, "max": math.nan}
    out.update({f"p{p}": math.nan for p in _PCTS})
    if x.size:
        out.update(mean=float(x.mean()), std=float(x.std(ddof=1)) if x.size > 1 else math.nan,
                   min=float(x.min()), max=float(x.max()))
        out.update({f"p{p}": float(v) for p, v in zip(_PCTS, np.percentile(x, _PCTS), strict=True)})
    return out


def write_summary(out_dir: str | Path, spec: SweepSpec, table: pa.Table, wall_s: float,
                  ran: int) -> list[Path]:
    """Write ``summary.md`` and the plots for the rows of ``table`` (one per mission).

    ``wall_s`` is this invocation's wall time (s) and ``ran`` the missions it ran (the
    rate is ran / wall time). Returns the files written.
    """
    out = Path(out_dir)
    cols = to_numpy(table)
    ok = cols["ok"].astype(bool)
    gp = cols["grid_point"]
    points = spec.grid_points
    n = len(ok)
    lines = [f"# Sweep {spec.name}", ""]
    if spec.description:
        lines += [spec.description, ""]
    lines += [f"Spec `{Path(spec.file).name}`, base scenario `{Path(spec.base.scenario_file).name}`"
              + (f", terrain `{Path(spec.base.terrain_file).name}`" if spec.base.terrain_file else "")
              + f"; seed {spec.seed}; {spec.missions} draws x {len(points)} grid points.", "",
              f"- missions: {n}, ok: {int(ok.sum())}, failed: {int((~ok).sum())}, aborted: "
              f"{int((cols['aborted'] != '').sum())} (stopped before the timeline's end, e.g. a rendezvous "
              "timeout)",
              f"- this run: {ran} missions in {wall_s:.1f} s wall"
              + (f", {60.0 * ran / wall_s:.1f} missions per minute" if wall_s > 0 and ran else ""),
              f"- mission wall time (sum over all rows, s): {np.nansum(cols['wall_s']):.1f}; "
              f"simulated time (sum, s): {np.nansum(cols['sim_s']):.1f}", ""]
    for g, point in enumerate(points):
        sel = (gp == g) & ok
        lines += [f"## Grid point {g}: {point_label(point)}", "",
                  f"{int(sel.sum())} ok of {int((gp == g).sum())} missions.", "",
                  "| metric | n | mean | std | min | p5 | p50 | p95 | max |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for m in spec.metrics:
            s = stats(cols[m][sel])
            lines.append(f"| {m} | {int(s['n'])} | " + " | ".join(
                _num(s[k]) for k in ("mean", "std", "min", "p5", "p50", "p95", "max")) + " |")
        lines.append("")
    failed = np.flatnonzero(~ok)
    if failed.size:
        lines += ["## Failed missions", "", "| index | id | error |", "|---|---|---|"]
        for i in failed[:50]:
            err = str(cols["error"][i]).replace("|", "\\|").replace("\n", " ")
            lines.append(f"| {int(cols['index'][i])} | {cols['id'][i]} | {err[:200]} |")
        if failed.size > 50:
            lines.append(f"| ... | | {failed.size - 50} more (read_results) |")
        lines.append("")
    files = plot_distributions(out, spec, cols)
    if files:
        lines += ["## Plots", ""] + [f"![{f.stem}]({f.name})" for f in files] + [""]
    tmp = out / "summary.md.tmp"
    tmp.write_text("\n".join(lines))
    os.replace(tmp, out / "summary.md")
    return [out / "summary.md"] + files


def _num(x: float) -> str:
    return "" if math.isnan(x) else f"{x:.4g}"


def _bin_edges(v: np.ndarray) -> np.ndarray | int:
    """Histogram bins of ``v``: 5-30 edges over its range, or, for values equal to within
    1e-9 of their size (numpy refuses bins narrower than a few ULPs), 10 bins of +-0.1 %
    around them (+-0.5 around 0)."""
    if not v.size:
        return 10
    lo, hi = float(v.min()), float(v.max())
    size = max(abs(lo), abs(hi))
    if hi - lo > 1e-9 * size:
        return np.histogram_bin_edges(v, bins=min(30, max(5, int(np.sqrt(v.size)))))
    half = 1e-3 * size if size > 0 else 0.5
    return np.linspace(lo - half, hi + half, 11)


def plot_distributions(out: Path, spec: SweepSpec, cols: dict[str, np.ndarray]) -> list[Path]:
    """One PNG per distribution metric in the spec: a histogram per grid point, side by side
    (shared axes). Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = cols["ok"].astype(bool)
    points = spec.grid_points
    files = []
    for m in [k for k in PLOTTED if k in spec.metrics]:
        data = [cols[m][(cols["grid_point"] == g) & ok] for g in range(len(points))]
        data = [d[np.isfinite(d)] for d in data]
        allv = np.concatenate(data) if data else np.zeros(0)
        k = len(points)
        fig, axes = plt.subplots(1, k, figsize=(min(4.0 * k, 16.0), 3.2), sharex=True, sharey=True,
                                 squeeze=False)
        bins = _bin_edges(allv)
        for g, ax in enumerate(axes[0]):
            d = data[g]
            if d.size:
                ax.hist(d, bins=bins, color=f"C{g % 10}", alpha=0.85)
                ax.axvline(float(np.median(d)), color="k", lw=1, ls="--")
            ax.set_title(point_label(points[g]), fontsize=8)
            ax.set_xlabel(f"{m} ({_UNITS.get(m, '')})", fontsize=8)
            ax.text(0.98, 0.95, f"n = {d.size}", transform=ax.transAxes, ha="right", va="top",
                    fontsize=8)
        axes[0][0].set_ylabel("missions")
        fig.suptitle(f"{spec.name}: {m} (dashed: median)", fontsize=9)
        fig.tight_layout()
        path = out / f"hist_{m}.png"
        tmp = path.with_name(path.stem + ".tmp.png")
        fig.savefig(tmp, dpi=100)
        plt.close(fig)
        os.replace(tmp, path)
        files.append(path)
    return files


__all__ = ["plot_distributions", "point_label", "stats", "write_summary"]
