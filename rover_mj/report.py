"""Figures equivalent to the paper's Figs. 2-6, from a run (matplotlib, headless).

Each function draws one figure from a :class:`~rover_mj.sim.Result` and returns the
matplotlib Figure; :func:`save_figures` writes them all as PNG files.
"""

from __future__ import annotations

import gc
import json
import os
import signal
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: figures are files
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Polygon

from .atomic import write_text
from .metrics import (
    is_paper_timeline,
    paper_metrics,
    rows_json,
    summarize,
    table_markdown,
)

KIND_COLOR = {"easy": "#c89f73", "difficult": "#d98c26", "saturating": "#bf4026",
              "impassable": "#401a1a", "obstacle": "#595048"}
ROVER_COLOR = ["#1f3b73", "#2a9d8f", "#e76f51", "#6a4c93", "#8ab17d", "#e9c46a", "#264653"]


def _color(i: int) -> str:
    return ROVER_COLOR[i % len(ROVER_COLOR)]


#: a plotted time series keeps at most this many points (2 per bucket: its min and max)
PLOT_POINTS = 4000
#: the forked child gets this long from the fork to draw its figures (s; ~1 s here); past
#: it, it is killed and this process draws them: a child stuck on a lock that a thread of
#: the parent held at the fork costs this, not a hang
CHILD_TIMEOUT_S = 60.0


def envelope(t: np.ndarray, y: np.ndarray, points: int = PLOT_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` thinned for drawing: each of ``points / 2`` buckets of rows keeps its
    minimum and maximum, in time order, so peaks and spikes stay exactly as logged (a figure
    is a few hundred pixels wide; drawing 98 000 points per line cost seconds)."""
    n = t.size
    if n <= points:
        return t, y
    size = -(-n // (points // 2))  # rows per bucket
    nb = -(-n // size)
    pad = np.concatenate([y, np.full(nb * size - n, y[-1])]).reshape(nb, size)
    base = np.arange(nb) * size
    lo = np.minimum(base + np.argmin(pad, axis=1), n - 1)
    hi = np.minimum(base + np.argmax(pad, axis=1), n - 1)
    keep = np.stack([np.minimum(lo, hi), np.maximum(lo, hi)], axis=1).ravel()
    return t[keep], y[keep]


def _plot(ax, t: np.ndarray, y: np.ndarray, *args, **kwargs):
    """``ax.plot`` of a time series through :func:`envelope`."""
    return ax.plot(*envelope(t, y), *args, **kwargs)



#: a fleet larger than this gets no per-rover legend, and Fig. 6 shows only the first
#: FIGURE_FOLLOWERS followers (a panel pair each: 499 followers made a 7 MB, 4-minute figure;
#: every rover is in run.mcap and run.rrd)
FIGURE_ROVERS = 12
FIGURE_FOLLOWERS = 6


def fig_map(res, terrain, masses, snapshots_s=(5, 15, 28, 45, 52, 70, 86, 95)):
    """Fig. 2: terrain map, traces and snapshots (markers sized by mass)."""
    fig, ax = plt.subplots(figsize=(8, 7))
    labelled = terrain.labelled_zones()
    for i, zone in enumerate(terrain.zones):
        poly = zone.outline_m()
        ax.add_patch(Polygon(poly, closed=True, color=KIND_COLOR.get(zone.kind, "grey"),
                             alpha=0.9 if zone.kind == "obstacle" else 0.55, lw=0))
        if i in labelled:
            cx, cy = poly.mean(axis=0)
            ax.text(cx, cy, zone.name, ha="center", va="center", fontsize=7, color="black")
    scale = 0.35 / max(masses)
    for n, name in enumerate(res.names):
        stride = max(1, res.t_s.size // PLOT_POINTS)  # a 98 s trace at 1 kHz: every ~25th point
        ax.plot(res.xy_m[::stride, n, 0], res.xy_m[::stride, n, 1], color=_color(n), lw=1.0, label=name)
        for t in snapshots_s:
            i = int(np.searchsorted(res.t_s, t))
            if i >= res.t_s.size:
                continue
            x, y = res.xy_m[i, n]
            ax.add_patch(Circle((x, y), 0.25 + masses[n] * scale, fc=_color(n), ec="k", lw=0.5))
            h = res.heading_rad[i, n]
            ax.arrow(x, y, 0.8 * np.cos(h), 0.8 * np.sin(h), width=0.05, color="k", lw=0)
    for t in snapshots_s:
        i = int(np.searchsorted(res.t_s, t))
        if i < res.t_s.size:
            ax.annotate(f"{t:g} s", res.xy_m[i, 0] + np.array([0.6, 0.6]), fontsize=7)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("X east (m)")
    ax.set_ylabel("Y north (m)")
    ax.set_title("Traces of the rovers over the terrain (cf. the paper's Fig. 2)")
    if len(res.names) <= FIGURE_ROVERS:
        ax.legend(loc="upper left", fontsize=8)  # fixed: "best" searches ~1 s per figure
    return fig


def fig_commands(res):
    """Fig. 3: the leader's formation-speed commands."""
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    _plot(a, res.t_s, res.v_mission_m_s, "--", color="grey", label="mission v0d")
    _plot(a, res.t_s, res.v_cmd_m_s, color=_color(0), label="command (shaped, adapted)")
    a.set_ylabel("speed (m/s)")
    a.legend(loc="upper right", fontsize=8)
    _plot(b, res.t_s, res.omega_mission_rad_s, "--", color="grey", label="mission omega0d")
    _plot(b, res.t_s, res.omega_cmd_rad_s, color=_color(0), label="command")
    b.set_ylabel("turn rate (rad/s)")
    b.set_xlabel("time (s)")
    b.legend(loc="upper right", fontsize=8)
    a.set_title("Leader's formation-speed commands (cf. Fig. 3)")
    return fig


def fig_error(res):
    """Fig. 4: percent overall formation error (Eq. 36 on true positions)."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    _plot(ax, res.t_s, 100 * res.formation_error, color="k", lw=1)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("formation error (%)")
    ax.set_title("Percent overall formation error (cf. Fig. 4)")
    ax.grid(alpha=0.3)
    return fig


def fig_force_speed(res, f_max):
    """Fig. 5: control force magnitude and speed per rover."""
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    force = np.hypot(res.f_applied_n[..., 0], res.f_applied_n[..., 1])
    speed = res.speed_m_s()
    for n, name in enumerate(res.names):
        _plot(a, res.t_s, force[:, n], color=_color(n), lw=0.8, label=f"{name} (F_max {f_max[n]:g} N)")
        a.axhline(f_max[n], color=_color(n), ls=":", lw=0.6)
        _plot(b, res.t_s, speed[:, n], color=_color(n), lw=0.8, label=name)
    a.set_ylabel("|F| (N)")
    if len(res.names) <= FIGURE_ROVERS:
        a.legend(loc="upper right", fontsize=7)
    b.set_ylabel("speed (m/s)")
    b.set_xlabel("time (s)")
    a.set_title("Control force magnitude and speed (cf. Fig. 5)")
    return fig


def fig_estimates(res):
    """Fig. 6: estimated against true friction per follower (columns: followers)."""
    nf = len(res.names) - 1
    if nf == 0:  # a leader alone: no follower, no estimate
        fig, ax = plt.subplots(figsize=(4.5, 2.0))
        ax.axis("off")
        ax.text(0.5, 0.5, "a leader alone: no follower estimates friction", ha="center",
                va="center")
        return fig
    shown = min(nf, FIGURE_FOLLOWERS)
    fig, axes = plt.subplots(2, shown, figsize=(4.5 * shown, 5.5), sharex=True, squeeze=False)
    for f in range(shown):
        a, b = axes[0, f], axes[1, f]
        th = res.theta[:, f]
        _plot(a, res.t_s, res.mu[:, f + 1], "k", lw=1.2, label="true mu (own)")
        _plot(a, res.t_s, res.mu[:, 0], "k--", lw=0.8, label="true mu (leader)")
        for k, lab in ((0, "mu_hat"), (1, "mu0_hat")):
            for j, ax_name in enumerate("XY"):
                _plot(a, res.t_s, th[:, k, j], lw=0.7, label=f"{lab} {ax_name}")
        _plot(b, res.t_s, res.beta_s_per_m[:, f + 1], "k", lw=1.2, label="true beta (own)")
        _plot(b, res.t_s, res.beta_s_per_m[:, 0], "k--", lw=0.8, label="true beta (leader)")
        for k, lab in ((2, "beta_hat"), (3, "beta0_hat")):
            for j, ax_name in enumerate("XY"):
                _plot(b, res.t_s, th[:, k, j], lw=0.7, label=f"{lab} {ax_name}")
        a.set_title(res.names[f + 1])
        a.set_ylabel("Coulomb mu")
        b.set_ylabel("viscous beta (s/m)")
        b.set_xlabel("time (s)")
        if f == 0:
            a.legend(loc="upper right", fontsize=6, ncol=2)
            b.legend(loc="upper right", fontsize=6, ncol=2)
    more = f" (followers 1-{shown} of {nf}; all are in run.mcap)" if shown < nf else ""
    fig.suptitle(f"Estimated and true friction (cf. Fig. 6){more}")
    return fig


def _save_one(name: str, draw: Callable[[], Any], out: Path) -> None:
    """Draw one figure, write it as ``out/<name>.png`` (whole or not at all), close it."""
    fig = draw()
    path = out / f"{name}.png"
    fig.tight_layout()
    fig.savefig(path.with_suffix(".png.part"), dpi=110, format="png")
    path.with_suffix(".png.part").replace(path)
    plt.close(fig)


def save_figures(res, terrain, masses, f_max, out: Path, parallel: bool = True) -> list[Path]:
    """Write fig2_map.png ... fig6_estimates.png into ``out``.

    ``parallel`` (and Linux, and two cores): a forked child draws two of the five (about
    half of the ~2.5 s matplotlib takes) while this process draws the others. matplotlib
    is not thread-safe, and a child forked now needs no imports and no copy of the run. If
    the child fails, or is not done within CHILD_TIMEOUT_S (it is then killed), this
    process draws its figures too: the same files either way (tests/test_edges.py compares
    them byte for byte)."""
    out = Path(out)
    jobs = [("fig2_map", lambda: fig_map(res, terrain, masses)),
            ("fig3_commands", lambda: fig_commands(res)),
            ("fig4_formation_error", lambda: fig_error(res)),
            ("fig5_force_speed", lambda: fig_force_speed(res, f_max)),
            ("fig6_estimates", lambda: fig_estimates(res))]
    # (fork only on Linux: macOS's system libraries are not safe to use in a forked child)
    theirs = [jobs[2], jobs[4]] if (parallel and sys.platform.startswith("linux")
                                    and (os.cpu_count() or 1) > 1) else []
    deadline = time.monotonic() + CHILD_TIMEOUT_S
    child = _fork_drawing(theirs, out) if theirs else None
    # one figure at a time: each is drawn, written and closed before the next exists
    try:
        for name, draw in jobs:
            if child is None or (name, draw) not in theirs:
                _save_one(name, draw, out)
    finally:
        ok = child is None or _reap(child, deadline)
    if not ok:  # (the child could not, or not in time: the same figures, drawn here)
        for name, draw in theirs:
            _save_one(name, draw, out)
    return [out / f"{name}.png" for name, _ in jobs]


def _reap(pid: int, deadline: float) -> bool:
    """Wait for the child ``pid`` until ``deadline`` (time.monotonic); whether it exited
    with status 0. A child still running then is killed (SIGKILL) and reaped, and so is one
    left behind by an exception here (Ctrl-C): no orphan draws on into the folder. A child
    reaped by someone else (SIGCHLD ignored) counts as failed: its figures are redrawn."""
    pause = 0.001
    try:
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                return os.waitstatus_to_exitcode(status) == 0
            if time.monotonic() >= deadline:
                break
            time.sleep(pause)
            pause = min(2 * pause, 0.05)
    except ChildProcessError:
        return False
    except BaseException:
        _kill(pid)
        raise
    _kill(pid)
    return False


def _kill(pid: int) -> None:
    """SIGKILL the child ``pid`` and reap it (nothing if it is gone already)."""
    try:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):
        pass


def _fork_drawing(jobs: list, out: Path) -> int | None:
    """Fork a child that draws ``jobs`` and exits (0: all written); its pid, or None when
    the fork fails. The child leaves by ``os._exit``: no exit handlers (the Rerun recording's
    flush, the folder lock) and no buffered output of this process run twice; the objects
    that exist now are frozen out of its garbage collector, so it finalises nothing of the
    parent's (a sink's handle, a thread's lock)."""
    gc.freeze()
    try:
        with warnings.catch_warnings():  # (Python >= 3.12 warns of fork beside threads)
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
    except OSError:
        gc.unfreeze()
        return None
    if pid:
        gc.unfreeze()
        return pid
    code = 1
    try:
        for name, draw in jobs:
            _save_one(name, draw, out)
        code = 0
    finally:
        os._exit(code)


def write_outputs(res, sc, sim, out: Path, wall_s: float, timing_s: dict | None = None,
                  extra: dict | None = None) -> dict:
    """Figures (PNG), results.json and results.md of a finished run. ``timing_s``: wall time
    by phase so far (s); the figures' and the results' own are added to it. ``extra``: more
    entries for results.json."""
    t0 = time.perf_counter()
    save_figures(res, sim.terrain, list(sim.mass), list(sim.fmax), out)
    t1 = time.perf_counter()
    summary = summarize(res, sc, sim.terrain) | {"wall_time_s": wall_s} | (extra or {})
    md = [f"# {sc.name}", "", f"{summary['duration_s']:.1f} s simulated in {wall_s:.1f} s wall.", "",
          "Formation errors are Eq. 36 on the rovers' true positions (the error the followers "
          "perceive from the leader state they receive is logged beside it).", ""]
    if is_paper_timeline(sc):
        rows = paper_metrics(res)
        summary["paper_table"] = rows_json(rows)
        md.append(table_markdown(rows, "The paper's numbers and ours"))
    md.append("Events:\n")
    md += [f"- {e.t_s:.3f} s {e.kind} {e.rover} {e.text}" for e in res.events]
    if timing_s is not None:
        summary["timing_s"] = dict(timing_s) | {"figures": t1 - t0,
                                                "results": time.perf_counter() - t1}
    write_text(out / "results.json", json.dumps(summary, indent=2) + "\n")
    write_text(out / "results.md", "\n".join(md) + "\n")
    return summary
