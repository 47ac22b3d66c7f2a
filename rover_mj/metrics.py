"""The paper mission's reported quantities, computed from a run (library: data only).

``paper_metrics(result)`` returns one row per quantity the paper reports (Sec. VII),
with the paper's value, ours and the difference; the windows are found from the
run's own events (phase starts, saturation signals), not from fixed times.

Every metric reads the run's metric series (rover_mj.record.Series): a Result's own rows,
or, for a bounded run, the series its digest kept (every row up to rover_mj.digest's
budget, every s-th past it: ``Series.stride``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .record import Series

#: Eq. 68 for follower 1 on the saturating patch: (45 - 0.3 30 3.7) / (0.28 30 3.7)
V_BAR_EQ68 = (45.0 - 0.3 * 30.0 * 3.7) / (0.28 * 30.0 * 3.7)


@dataclass
class Row:
    """One quantity of the results table."""

    key: str  # machine name
    quantity: str  # what it is
    unit: str
    paper: float | None  # the paper's value (None: the paper gives none)
    ours: float
    note: str = ""

    @property
    def difference(self) -> float | None:
        return None if self.paper is None else self.ours - self.paper


#: the paper timeline's phases by role, as the timed mission numbers them
_PAPER_ROLES = {"turn": 1, "turn_end": 2, "ladder": 4, "convoy": 5, "switch": 9, "stop": 10}


def paper_phases(kinds: dict[int, str]) -> dict[str, int]:
    """The phase index of each role of the paper timeline (``kinds``: index -> kind): the
    first turn, the first straight after it (the turn's end), the first switch (the ladder),
    the first convoy, the last switch and the last stop. The route version of the mission
    (experiments/paper_mission_path) splits the first turn in two, so roles, not indices."""
    order = sorted(i for i in kinds if i >= 0)
    if not order:
        return dict(_PAPER_ROLES)

    def first(kind: str, after: int = -1) -> int:
        return next((i for i in order if kinds[i] == kind and i > after), -1)

    def last(kind: str) -> int:
        return max((i for i in order if kinds[i] == kind), default=-1)

    turn = first("turn")
    return {"turn": turn, "turn_end": first("straight", turn), "ladder": first("switch"),
            "convoy": first("convoy"), "switch": last("switch"), "stop": last("stop")}


def series_of(res) -> Series:
    """The metric series of ``res``: a bounded run's digest, or the Result's own rows."""
    if isinstance(res, Series):
        return res
    return res.series if res.series is not None else Series.of(res)


def _phase_t(res, kind_index: int) -> float:
    for e in res.events:
        if e.kind == "phase_start" and e.text.startswith(f"phase {kind_index}:"):
            return e.t_s
    return math.nan


def _window(res, t0: float, t1: float) -> np.ndarray:
    return (res.t_s >= t0) & (res.t_s < t1)


def _max(values: np.ndarray, mask: np.ndarray) -> float:
    """Largest value inside the window, NaN for an empty window (a run cut short)."""
    return float(values[mask].max()) if mask.any() else math.nan


def paper_metrics(res, follower: str = "follower1") -> list[Row]:
    """The paper's numbers against this run's (see docs/paper-mission.md for each window)."""
    res = series_of(res)
    f = res.names.index(follower)
    # reports while on rougher ground than the run's easiest (the saturating patch); a run
    # of no row has no such ground (every number is then NaN, as for a run too short)
    mu_easy = float(res.mu[:, f].min()) if res.t_s.size else math.inf

    def rough(t: float) -> bool:
        i = min(int(np.searchsorted(res.t_s, t)), res.t_s.size - 1)
        return bool(res.mu[i, f] > mu_easy)

    role = paper_phases(getattr(res, "phase_kinds", {}) or {})
    on = [e.t_s for e in res.events if e.kind == "saturation_reported" and e.rover == follower
          and e.t_s > _phase_t(res, role["turn"]) and rough(e.t_s)]
    off = [e.t_s for e in res.events if e.kind == "saturation_cleared" and e.rover == follower
           and on and e.t_s > on[0]]
    if on and off and len(on) > 1:  # chatter: the signal off for good after the patch
        exit_t = t_patch_exit(res, f, on[0])
        off = [t for t in off if t >= exit_t] or off
    t_on = on[0] if on else math.nan
    t_off = off[0] if off else math.nan
    t_turn_end = _phase_t(res, role["turn_end"])  # turn ends, straight cruise starts
    t_ladder = _phase_t(res, role["ladder"])
    t_convoy = _phase_t(res, role["convoy"])
    t_switch = _phase_t(res, role["switch"])
    t_stop = _phase_t(res, role["stop"])
    speed = res.speed_m_s()
    fe = res.formation_error
    rows: list[Row] = []
    # saturated straight cruise: the second half of [turn end, signal off - hold]
    w_sat_straight = _window(res, t_turn_end + 0.5 * (t_off - 0.5 - t_turn_end), t_off - 0.5)
    v_bar = float(np.median(speed[w_sat_straight, f])) if w_sat_straight.any() else math.nan
    rows.append(Row("v_bar_follower1", "follower 1 saturation speed", "m/s", 0.375, v_bar,
                    f"Eq. 68 gives {V_BAR_EQ68:.4f}"))
    w_turn = _window(res, t_on + 2.0, t_turn_end)
    rows.append(Row("omega_adapted", "leader's adapted turn rate after the signal", "rad/s",
                    -0.05, float(np.median(res.omega_cmd_rad_s[w_turn])) if w_turn.any() else math.nan,
                    "Eq. 70"))
    rows.append(Row("v_adapted_turn", "leader's adapted speed in the turn", "m/s", 0.5,
                    float(np.median(res.v_cmd_m_s[w_turn])) if w_turn.any() else math.nan, "Eq. 71"))
    rows.append(Row("v_cmd_straight_saturated", "speed command on the straight while saturated",
                    "m/s", 0.375, float(np.median(res.v_cmd_m_s[w_sat_straight]))
                    if w_sat_straight.any() else math.nan, "Eq. 69"))
    w_sat = _window(res, t_on + 2.0, t_off - 0.5)
    rows.append(Row("error_saturated", "steady formation error while saturated (max)", "%",
                    4.0, 100 * _max(fe, w_sat),
                    "the paper's ~4 %; bound 8 %"))
    half = _window(res, 0.5 * (t_on + t_off), t_off - 0.5)
    growth = 100 * float(fe[half][-1] - fe[half][0]) if half.any() else math.nan
    rows.append(Row("error_saturated_growth", "change of that error over the last half of the "
                    "saturated interval", "%", None, growth, "bounded, not growing (<= 0)"))
    w_diff = _window(res, t_off + 1.0, t_ladder)
    rows.append(Row("error_difficult", "formation error across the difficult patch (max)", "%",
                    0.0, 100 * _max(fe, w_diff), "~0 in the paper; bound 1 %"))
    w_lad = _window(res, t_ladder, t_convoy)
    rows.append(Row("error_ladder", "formation error during the ladder (max)", "%", None,
                    100 * _max(fe, w_lad), "small transient in the paper"))
    w_conv = _window(res, t_convoy, t_switch)
    rows.append(Row("error_convoy", "formation error during the convoy (max)", "%", 0.0,
                    100 * _max(fe, w_conv), "~0 in the paper; bound 1 %"))
    after = _window(res, t_switch, t_stop)
    above = np.flatnonzero(fe[after] >= 0.01)
    decay = float(res.t_s[after][above[-1]] - t_switch) if above.size else 0.0
    if not after.any():
        decay = math.nan
    rows.append(Row("decay_after_switch", "time for the error to stay below 1 % after the 80 s switch",
                    "s", 8.0, decay, "the paper: the manoeuvre takes ~8 s"))
    rows.append(Row("t_switch", "time of the switch to a 1.5 m line", "s", 80.0, t_switch))
    rows.append(Row("t_saturation", "follower 1 saturation signal on", "s", 10.0, t_on))
    rows.append(Row("t_unsaturation", "follower 1 saturation signal off", "s", 30.0, t_off))
    rows.append(Row("t_stop", "stop command", "s", 90.0, t_stop))
    rows.append(Row("rest_speed_end", "largest rover speed at the end", "m/s", 0.0,
                    float(speed[-1].max()) if speed.size else math.nan, "at rest: < 0.01 m/s"))
    toggles = sum(1 for e in res.events if e.kind == "saturation_reported" and e.rover == follower
                  and t_on - 1.0 <= e.t_s <= t_patch_exit(res, f, t_on))
    rows.append(Row("signal_reports_patch", "follower 1 saturation reports on the patch", "",
                    1.0, float(toggles), "1 = no chatter"))
    w_exit = _window(res, t_off - 0.5, t_off + 5.0)
    rows.append(Row("error_after_unsaturation", "formation error in the 5 s after follower 1 "
                    "unsaturates (max)", "%", None, 100 * _max(fe, w_exit),
                    "estimator windup shows here"))
    return rows


def t_patch_exit(res, f: int, t_on: float) -> float:
    """When rover f leaves the saturating zone it was on at t_on (end of the run if never)."""
    if math.isnan(t_on):
        return math.nan
    res = series_of(res)
    i = int(np.searchsorted(res.t_s, t_on))
    z = res.zone[i, f]
    later = np.flatnonzero(res.zone[i:, f] != z)
    return float(res.t_s[i + later[0]]) if later.size else float(res.t_s[-1])


def table_markdown(rows: list[Row], title: str = "") -> str:
    """The rows as a Markdown table."""
    out = [f"## {title}", ""] if title else []
    out += ["| quantity | unit | paper | ours | difference | note |", "|---|---|---|---|---|---|"]
    for r in rows:
        paper = "" if r.paper is None else f"{r.paper:g}"
        diff = "" if r.difference is None else f"{r.difference:+.4g}"
        out.append(f"| {r.quantity} | {r.unit} | {paper} | {r.ours:.4g} | {diff} | {r.note} |")
    return "\n".join(out) + "\n"


def rows_json(rows: list[Row]) -> list[dict]:
    """JSON-ready rows."""
    return [asdict(r) | {"difference": r.difference} for r in rows]


#: the ablations of the paper's mechanisms: name -> (scenario overrides, what it removes)
ABLATIONS: dict[str, tuple[dict, str]] = {
    "no_speed_adaptation": ({"coordination": {"speed_adaptation": False}},
                            "the leader ignores saturation signals (Sec. VI.A)"),
    "no_estimator_freeze": ({"coordination": {"freeze_estimates": False}},
                            "estimates keep integrating while saturated (windup)"),
    "pd_follower": ({"rovers[*]": {"estimate": False}},
                    "followers keep the easy-terrain estimates: a PD law with feed-forward"),
    "no_saturation_delay": ({"rovers[*]": {"saturation_delay_s": 0.0}},
                            "tau = 0: saturation reported at once (chatter, Sec. VI.B)"),
}

#: the metrics of the ablation table
ABLATION_KEYS = ("error_saturated", "error_saturated_growth", "error_after_unsaturation",
                 "error_difficult", "error_convoy", "signal_reports_patch", "v_cmd_straight_saturated")


def ablation_table(base: list[Row], variants: dict[str, list[Row]]) -> str:
    """Markdown table: one row per variant, the ablation metrics as columns."""
    names = {r.key: r for r in base}
    head = "| variant | " + " | ".join(f"{names[k].quantity} ({names[k].unit})" for k in ABLATION_KEYS)
    lines = ["## Ablations", "", head + " |", "|---" * (len(ABLATION_KEYS) + 1) + "|"]
    for label, rows in [("paper mission", base)] + list(variants.items()):
        by = {r.key: r.ours for r in rows}
        lines.append(f"| {label} | " + " | ".join(f"{by[k]:.4g}" for k in ABLATION_KEYS) + " |")
    return "\n".join(lines) + "\n"


def clearance(res, sc, terrain) -> dict:
    """Each rover's smallest clearance to the obstacles over the run (m, its hull radius
    off; < 0: it overlapped one), the obstacle and the time, and the fleet's smallest; None
    where there is no obstacle or no step (JSON-ready)."""
    per: dict[str, dict | None] = {n: None for n in res.names}
    kept = series_of(res).clearance  # a bounded run's, over every row
    if terrain is None:
        smallest = []
    elif kept is not None:
        smallest = kept
    else:
        smallest = [(c, obstacle, float(res.t_s[j])) for c, obstacle, j
                    in terrain.smallest_clearance(res.xy_m, hull_radii(sc))]
    if not smallest:
        return {"min_clearance_m": None, "per_rover": per}
    for name, (c, obstacle, t) in zip(res.names, smallest, strict=True):
        per[name] = {"clearance_m": c, "obstacle": obstacle, "t_s": t}
    return {"min_clearance_m": min(c for c, _, _ in smallest), "per_rover": per}


def estimate_drift(res) -> dict[str, float]:
    """How the followers' estimates (``theta``, (T, F, 4, 2)) moved: ``estimate_growth_per_s``,
    the largest |least-squares slope| of any estimate over the run's second half (per s);
    ``estimate_min`` / ``estimate_max``, the extreme values any estimate took (drift below
    0 is a negative friction coefficient). NaN without a follower or with under 3 rows."""
    th = res.theta
    if th.shape[0] < 3 or th.shape[1] == 0:
        return {"estimate_growth_per_s": math.nan, "estimate_min": math.nan,
                "estimate_max": math.nan}
    flat = th.reshape(th.shape[0], -1)
    half = res.t_s >= res.t_s[0] + (res.t_s[-1] - res.t_s[0]) / 2
    t = res.t_s[half] - res.t_s[half].mean()
    y = flat[half] - flat[half].mean(axis=0)
    denom = float(t @ t)
    slope = (t @ y) / denom if denom > 0 else np.zeros(flat.shape[1])
    return {"estimate_growth_per_s": float(np.abs(slope).max()),
            "estimate_min": float(flat.min()), "estimate_max": float(flat.max())}


def hull_radii(sc) -> np.ndarray:
    """(N,) each rover's hull radius (m): its body for the clearance to obstacles."""
    return np.array([r.radius_m for r in sc.rovers])


def summarize(res, sc, terrain=None) -> dict:
    """Headline numbers of a run (JSON-ready); with the run's ``terrain``, the clearance to
    its obstacles (:func:`clearance`)."""
    kept = res
    aborted = getattr(kept, "aborted", "")
    res = series_of(res)
    speed = res.speed_m_s()
    rows = res.rows  # 0 for a run of no step (no phases, or a duration below dt)
    return {
        "scenario": sc.name,
        "duration_s": float(res.t_s[-1]) if rows else 0.0,
        "steps": rows,
        "max_formation_error": _top(res.phase_max.values()),
        "max_formation_error_after_rendezvous": _after_rendezvous_max(res, sc, aborted),
        "max_formation_error_outside_step_switches": _outside_step_switches_max(res, sc, aborted),
        "final_formation_error": float(res.formation_error[-1]) if rows else 0.0,
        "final_speed_m_s": {n: float(speed[-1, i]) if rows else 0.0
                            for i, n in enumerate(res.names)},
        "saturated_fraction": {n: float(res.saturated_rows[i] / rows) if rows else 0.0
                               for i, n in enumerate(res.names)},
        "clearance": clearance(kept, sc, terrain),
        "aborted": aborted,  # why the mission stopped early ("": it did not)
    }


def _after_rendezvous_max(res, sc, aborted: str = "") -> float:
    """Largest formation error once the rendezvous (if any) is over (``res``: a Series);
    NaN if the mission aborted in its rendezvous (timed out: there is no such error, and 0
    would read as a perfect formation)."""
    first = 1 if sc.phases and sc.phases[0].kind == "rendezvous" else 0
    if _aborted_in_rendezvous(res, first, aborted):
        return math.nan
    return _top(v for p, v in res.phase_max.items() if p >= first)


def _aborted_in_rendezvous(res, first: int, aborted: str) -> bool:
    """The mission began with a rendezvous (``first`` 1), aborted, and never logged a row of
    a phase after it (a rendezvous that succeeded as the only phase is not this)."""
    return first == 1 and bool(aborted) and not any(p >= 1 for p in res.phase_max)


def _top(values) -> float:
    """The largest of ``values`` (0 for none; NaN if any is NaN, whatever their order)."""
    values = list(values)
    return float(np.max(values)) if values else 0.0


def step_switch_phases(sc) -> list[int]:
    """Indices of the phases that begin with a step switch of formation (the slots jump:
    the formation error restarts there by design)."""
    return [i for i, ph in enumerate(sc.phases) if ph.kind == "switch" and ph.transition == "step"]


def _outside_step_switches_max(res, sc, aborted: str = "") -> float:
    """Largest formation error after the rendezvous, leaving out the phases that start with a
    step switch of formation (the error restarts there by design: the slots jump)."""
    first = 1 if sc.phases and sc.phases[0].kind == "rendezvous" else 0
    if _aborted_in_rendezvous(res, first, aborted):
        return math.nan
    skip = set(step_switch_phases(sc))
    return _top(v for p, v in res.phase_max.items() if p >= first and p not in skip)


def is_paper_timeline(sc) -> bool:
    """The paper mission and its variants (the table's windows follow its phases)."""
    kinds = [p.kind for p in sc.phases]
    merged = [k for i, k in enumerate(kinds) if i == 0 or not (k == "turn" == kinds[i - 1])]
    return (merged[:5] == ["rendezvous", "turn", "straight", "straight", "switch"]
            and len(merged) >= 11)
