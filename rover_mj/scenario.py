"""Scenarios loaded from TOML and validated (the types: rover_mj.scenario_types).

A scenario file holds only what differs from the defaults below; a misspelt
key is an error (see :mod:`rover_mj.config`). Units are in the field names,
paper symbols in the comments. ``load_scenario`` validates everything (rover
models, gains, formation feasibility) before anything is simulated.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import cast

from .config import from_dict, read_toml
from .errors import InputError, InputWarning
from .scenario_types import (
    ChannelSpec,
    Comms,
    Coordination,
    ExternalModel,
    Fault,
    Formation,
    Guidance,
    PathSpec,
    Phase,
    Physics,
    Rover,
    Scenario,
    Sensing,
    Shaping,
    follower_links,
    phase_motion,
    turn_rate,
)


def scenario_from_dict(data: dict, source: str = "<dict>", run_s: float | None = None
                       ) -> Scenario:
    """Build and validate a scenario from a mapping (as read from TOML). ``run_s``: the
    run's length when the caller sets it (``rover-mj run --duration``), else its own."""
    if "source" in data:
        raise InputError(source, "source", "unknown key (set by the loader)")
    sc = from_dict(Scenario, data, source)
    sc = replace(sc, source=source)
    validate_scenario(sc, run_s)
    return sc


def load_scenario(path: str | Path, overrides: dict | None = None,
                  run_s: float | None = None) -> Scenario:
    """Read, type-check and validate a scenario TOML file, with optional overrides; faults
    and link delays are checked against ``run_s`` (s) if given (a ``--duration``).

    ``overrides`` is merged into the file's tables before validation (see
    :func:`merge_overrides`): ``{"coordination": {"speed_adaptation": False}}``, or a
    value for every rover with the key ``"rovers[*]"``.
    """
    data = read_scenario_tables(path)
    if overrides:
        data = merge_overrides(data, overrides, str(path))
    return scenario_from_dict(data, str(path), run_s)


def read_scenario_tables(path: str | Path, _seen: tuple[str, ...] = ()) -> dict:
    """The scenario file's mapping, with ``extends`` resolved.

    ``extends = "../other/scenario.toml"`` (relative to this file) starts from that
    scenario's tables and merges this file's over them (:func:`merge_overrides`: tables
    key by key, ``["rovers[*]"]`` / ``["rovers[N]"]`` into the base's rovers, lists and
    values replaced). The base's relative file paths (``terrain_map``, rovers' external
    model files) stay relative to the base file. Chains are allowed, cycles are an error.
    """
    import copy
    import os

    path = Path(path)
    data = read_toml(path)
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise InputError(str(path), "extends", f"must be a path to a scenario file, got {base!r}")
    base_path = (path.parent / base) if not Path(base).is_absolute() else Path(base)
    if str(base_path.resolve()) in _seen + (str(path.resolve()),):
        raise InputError(str(path), "extends", f"scenario files extend each other in a cycle: {base}")
    if not base_path.is_file():
        raise InputError(str(path), "extends", f"no such scenario file: {base_path}")
    tables = read_scenario_tables(base_path, _seen + (str(path.resolve()),))
    # the base must be a valid scenario on its own: its errors name its own file, and the
    # values below have the types the rebasing expects
    scenario_from_dict(copy.deepcopy(tables), str(base_path))

    def rebase(p: str) -> str:  # a path relative to the base file, made relative to this one
        if not p or Path(p).is_absolute():
            return p
        return os.path.relpath(base_path.parent / p, path.parent)

    if "terrain_map" in tables:
        tables["terrain_map"] = rebase(tables["terrain_map"])
    for rover in tables.get("rovers", []):
        ext = rover.get("external") if isinstance(rover, dict) else None
        if isinstance(ext, dict) and isinstance(ext.get("file"), str):
            ext["file"] = rebase(ext["file"])
    return merge_overrides(tables, data, str(path))


def merge_overrides(data: dict, overrides: dict, file: str = "<overrides>") -> dict:
    """Deep-merge ``overrides`` into a scenario mapping (returns a new mapping).

    Tables merge key by key; ``"rovers[*]"`` applies its table to every rover,
    ``"rovers[N]"`` to rover N; any other value replaces. Unknown keys are caught
    by the scenario's own validation afterwards.
    """
    import copy

    out = copy.deepcopy(data)
    for key, value in overrides.items():
        if key.startswith("rovers[") and key.endswith("]"):
            sel = key[len("rovers["):-1]
            rovers = out.get("rovers", [])
            if not (sel == "*" or sel.isdigit()):
                raise InputError(file, key, f"select rovers with rovers[*] or rovers[N] (N = 0, 1, "
                                 f"...), not {sel!r}")
            if not isinstance(value, dict):
                raise InputError(file, key, f"must be a table of rover keys ([\"{key}\"] with "
                                 f"key = value lines), got {type(value).__name__} {value!r}")
            if not isinstance(rovers, list) or not all(isinstance(r, dict) for r in rovers):
                raise InputError(file, "rovers", "must be a list of rover tables ([[rovers]])")
            idx = range(len(rovers)) if sel == "*" else [int(sel)]
            for i in idx:
                if not 0 <= i < len(rovers):
                    raise InputError(file, key, f"no rover {i} (the scenario has {len(rovers)})")
                rovers[i] = merge_overrides(rovers[i], value, file)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_overrides(out[key], value, file)
        else:
            out[key] = copy.deepcopy(value)
    return out


#: the largest start coordinate accepted (m): beyond it float32 rendering and MuJoCo's
#: contact tolerances lose the centimetres the laws work in
MAX_COORDINATE_M = 1e6
#: the finest physics step a run may take (s): 1 us (a run of MAX_STEPS is then 12 days)
MIN_DT_S = 1e-6


def _check_link(file: str, key: str, ch: ChannelSpec) -> None:
    import math

    _positive(file, f"{key}.delay_s", ch.delay_s, strict=False)
    if not math.isfinite(ch.jitter_s):
        raise InputError(file, f"{key}.jitter_s", f"must be finite, got {ch.jitter_s!r}")
    _positive(file, f"{key}.jitter_s", ch.jitter_s, strict=False)
    if not math.isfinite(ch.delay_s):
        raise InputError(file, f"{key}.delay_s", f"must be finite, got {ch.delay_s!r}")
    for i, (t0, t1) in enumerate(ch.blackouts_s):
        if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1):
            raise InputError(file, f"{key}.blackouts_s[{i}]", f"a window [start, end) with 0 <= "
                             f"start < end, got [{t0!r}, {t1!r}]")
    if not 0.0 <= ch.drop_probability < 1.0:
        raise InputError(file, f"{key}.drop_probability",
                         f"must be in [0, 1), got {ch.drop_probability}")
    for name, lo, hi, closed_lo, closed_hi in (("burst_enter_probability", 0.0, 1.0, True, False),
                                               ("burst_exit_probability", 0.0, 1.0, False, True),
                                               ("burst_drop_probability", 0.0, 1.0, True, True)):
        x = getattr(ch, name)
        ok = (x >= lo if closed_lo else x > lo) and (x <= hi if closed_hi else x < hi)
        if not ok:
            raise InputError(file, f"{key}.{name}", f"must be in {'[' if closed_lo else '('}{lo:g}, "
                             f"{hi:g}{']' if closed_hi else ')'}, got {x!r}")


def _positive(file: str, key: str, value: float, strict: bool = True) -> None:
    if not (value > 0.0 if strict else value >= 0.0):
        raise InputError(file, key, f"must be {'>' if strict else '>='} 0, got {value!r}")


def validate_scenario(sc: Scenario, run_s: float | None = None) -> None:
    """Check everything a run needs; raise InputError naming the key. ``run_s``: the run's
    length (s) when the caller sets it, else the scenario's (rover_mj.route.run_time_s)."""
    from .rovers import REGISTRY  # late import: rovers import mujoco

    f = sc.source
    _positive(f, "physics.dt_s", sc.physics.dt_s)
    if sc.physics.dt_s > 0.01:
        raise InputError(f, "physics.dt_s", f"{sc.physics.dt_s} s is too coarse (at most 0.01 s)")
    if sc.physics.dt_s < MIN_DT_S:
        raise InputError(f, "physics.dt_s", f"{sc.physics.dt_s:g} s is finer than the "
                         f"{MIN_DT_S:g} s a run may step (a rover's dynamics need no finer)")
    _positive(f, "physics.g_m_s2", sc.physics.g_m_s2)
    _positive(f, "duration_s", sc.duration_s, strict=False)
    _positive(f, "uniform_mu", sc.uniform_mu, strict=False)
    _positive(f, "uniform_beta_s_per_m", sc.uniform_beta_s_per_m, strict=False)
    _positive(f, "shaping.accel_m_s2", sc.shaping.accel_m_s2)
    _positive(f, "shaping.turn_ramp_s", sc.shaping.turn_ramp_s, strict=False)
    _positive(f, "guidance.lookahead_m", sc.guidance.lookahead_m)
    _positive(f, "guidance.curvature_ramp_m", sc.guidance.curvature_ramp_m, strict=False)
    if not sc.rovers:
        raise InputError(f, "rovers", "at least one rover is required")
    if not 0 <= sc.seed < 2**63:
        raise InputError(f, "seed", f"must be in [0, 2^63), got {sc.seed}")
    tm = None
    if sc.terrain_path() is not None:
        from .terrain import load_terrain_map

        tm = load_terrain_map(cast(Path, sc.terrain_path()))  # a bad map is refused now
    names: set[str] = set()
    for i, r in enumerate(sc.rovers):
        key = f"rovers[{i}]"
        if not r.name.strip() or r.name in names:
            raise InputError(f, f"{key}.name", f"rover names must be unique and non-blank: {r.name!r}")
        if not r.name.isprintable():
            raise InputError(f, f"{key}.name", f"control characters are not allowed in a rover "
                             f"name: {r.name!r}")
        if max(abs(r.start_xy_m[0]), abs(r.start_xy_m[1])) > MAX_COORDINATE_M:
            raise InputError(f, f"{key}.start_xy_m", f"beyond +-{MAX_COORDINATE_M:g} m: "
                             f"{list(r.start_xy_m)}")
        if r.model != "external_diff_drive" and r.external != ExternalModel():
            raise InputError(f, f"{key}.external", f"an [external] table is only read for "
                             f"model = \"external_diff_drive\", not {r.model!r}")
        if "/" in r.name:
            raise InputError(f, f"{key}.name", f"'/' is not allowed in a rover name: {r.name!r}")
        names.add(r.name)
        if r.model not in REGISTRY:
            raise InputError(
                f, f"{key}.model",
                f"unknown rover model {r.model!r}; known: {', '.join(sorted(REGISTRY))}",
            )
        REGISTRY[r.model].validate(r, f, key)
        if r.model != "diff_drive":  # (ignored by these models, but a negative size is a slip)
            for name in ("wheel_radius_m", "track_m"):
                _positive(f, f"{key}.{name}", getattr(r, name))
        _positive(f, f"{key}.saturation_delay_s", r.saturation_delay_s, strict=False)
        if i == 0:
            _positive(f, f"{key}.k_p_s1", r.k_p_s1)
            _positive(f, f"{key}.k_i_s2", r.k_i_s2, strict=False)
            _positive(f, f"{key}.omega_filter_s", r.omega_filter_s, strict=False)
        elif r.omega_filter_s != 0.0:
            raise InputError(f, f"{key}.omega_filter_s", "only the leader senses omega_0 (a "
                             "leader's key)")
        else:
            validate_follower_gains(r, f, key)
        _positive(f, f"{key}.mu_hat0", r.mu_hat0, strict=False)
        _positive(f, f"{key}.beta_hat0_s_per_m", r.beta_hat0_s_per_m, strict=False)
        _validate_adaptation(r, f, key, leader=i == 0, dt_s=sc.physics.dt_s)
        if r.sensing is not None:
            _validate_sensing(r.sensing, sc.physics.dt_s, f, f"{key}.sensing")
        for name in ("downlink", "uplink"):
            ch = getattr(r, name)
            if ch is not None and i == 0:
                raise InputError(f, f"{key}.{name}", "the leader has no link of its own: "
                                 "a follower's downlink/uplink override [comms] for that follower")
            if ch is not None:
                _check_link(f, f"{key}.{name}", ch)
    if tm is not None:
        check_starts_clear(sc, tm)
    for i, ph in enumerate(sc.phases):
        _validate_phase(sc, ph, f, f"phases[{i}]")
    for i, ((speed, _), ph) in enumerate(zip(phase_motion(sc), sc.phases, strict=True)):
        key = f"phases[{i}]"  # (each phase valid: its motion can be worked out)
        if ph.kind == "stop" and ph.duration_s <= 0 and i < len(sc.phases) - 1:
            raise InputError(f, f"{key}.duration_s", (
                "a stop of duration 0 lasts to the end of the run: only the last phase may "
                "have one, or the phases after it never run"))
        if ph.kind in ("turn", "convoy") and speed <= 0 and turn_rate(ph, 1.0) != 0.0:
            raise InputError(f, f"{key}.speed_m_s", (
                "a turn at speed 0 (set here or carried over from the phase before) turns "
                "nothing: the leader's heading is that of its velocity (Eq. 5); give it a "
                "speed_m_s > 0"))
    for name in ("leader_to_followers", "followers_to_leader"):
        _check_link(f, f"comms.{name}", getattr(sc.comms, name))
    _positive(f, "comms.resend_s", sc.comms.resend_s)
    up_delay = max((up.delay_s + up.jitter_s for _, up in follower_links(sc.comms, sc.rovers)),
                   default=sc.comms.followers_to_leader.delay_s
                   + sc.comms.followers_to_leader.jitter_s)
    if not sc.comms.expiry_s > sc.comms.resend_s + up_delay:
        raise InputError(f, "comms.expiry_s", "must exceed resend_s + the follower->leader delay "
                         f"({up_delay:g} s, the largest, jitter included), or flags expire "
                         "between two resends")
    co = sc.coordination
    for name in ("hold_s", "restore_per_s", "in_formation_tol_m", "in_formation_tol_m_s", "stall_s"):
        _positive(f, f"coordination.{name}", getattr(co, name))
    _positive(f, "coordination.in_formation_hold_s", co.in_formation_hold_s, strict=False)
    _positive(f, "coordination.estimate_resume_s", co.estimate_resume_s, strict=False)
    # formation feasibility needs the formation module (pure numpy)
    from .formations import check_feasible, slots

    n_f = len(sc.rovers) - 1
    slots(sc.formation, n_f, f, "formation")
    check_feasible(sc, f)  # (a route is laid out here: its errors name their keys)
    import warnings

    from .route import RouteWarning, bounds_warning, is_route, plan_route
    from .sensing import SensingWarning, sensing_warnings

    _validate_faults(sc, names, run_s)
    _validate_link_lengths(sc, run_s)
    for text in sensing_warnings(sc):
        warnings.warn(text, SensingWarning, stacklevel=2)
    zones = [] if tm is None else [tm.default, *tm.zones]
    for i, r in enumerate(sc.rovers[1:], start=1):
        if r.adaptation != "projection":
            continue
        for z in zones:
            if z.kind != "obstacle" and (z.mu > r.mu_hat_max or z.beta_s_per_m > r.beta_hat_max_s_per_m):
                warnings.warn(f"{f}: rovers[{i}].mu_hat_max: the projection box [0, {r.mu_hat_max:g}] x "
                              f"[0, {r.beta_hat_max_s_per_m:g}] excludes zone {z.name!r}'s mu, "
                              f"beta = {z.mu:g}, {z.beta_s_per_m:g}: Theorem 1's argument needs the "
                              "truth inside (docs/robust-adaptation.md)", InputWarning, stacklevel=2)
                break
    if tm is not None and is_route(sc):
        text = bounds_warning(plan_route(sc), tm.bounds_m(), f)
        if text:
            warnings.warn(text, RouteWarning, stacklevel=2)
    if tm is not None and tm.elevation is not None:
        for text in start_grade_warnings(sc, tm):
            warnings.warn(text, InputWarning, stacklevel=2)


def start_grade_warnings(sc: Scenario, tm) -> list[str]:
    """One line per rover that starts on a grade it cannot climb with its F_max and the
    zone's mu (F_max <= m g (sin theta + mu cos theta)), or cannot even hold (F_max below
    m g (sin theta - mu cos theta)): docs/physics.md, "Slopes"."""
    import math

    import numpy as np

    out = []
    xy = np.array([r.start_xy_m for r in sc.rovers], dtype=float)
    _, grad = tm.elevation.at(xy)
    mu, _, _ = tm.lookup(xy)
    g = sc.physics.g_m_s2
    for i, r in enumerate(sc.rovers):
        slope = math.hypot(grad[i, 0], grad[i, 1])
        if slope == 0.0:
            continue
        th = math.atan(slope)
        m_g = r.mass_kg * g
        hold = m_g * (math.sin(th) - mu[i] * math.cos(th))
        climb = m_g * (math.sin(th) + mu[i] * math.cos(th))
        what = ("cannot even hold there" if r.f_max_n < hold else
                "cannot climb it" if r.f_max_n <= climb else "")
        if what:
            out.append(f"{sc.source}: rovers[{i}].start_xy_m: {r.name} starts on a "
                       f"{math.degrees(th):.1f} deg grade it {what} (F_max {r.f_max_n:g} N; "
                       f"climbing needs more than m g (sin + mu cos) = {climb:.1f} N)")
    return out


def _validate_link_lengths(sc: Scenario, run_s: float | None) -> None:
    """A link's delay + jitter within the run: a message that could not arrive before the
    end means nothing, and the loop keeps (delay + jitter) / dt messages in flight."""
    end, run = _run_end(sc, run_s)
    links = [(f"comms.{n}", getattr(sc.comms, n)) for n in ("leader_to_followers",
                                                           "followers_to_leader")]
    for i, r in enumerate(sc.rovers):
        links += [(f"rovers[{i}].{n}", getattr(r, n)) for n in ("downlink", "uplink")
                  if getattr(r, n) is not None]
    for key, ch in links:
        if ch.delay_s + ch.jitter_s > end:
            raise InputError(sc.source, f"{key}.{'jitter_s' if ch.jitter_s else 'delay_s'}",
                             f"delay_s + jitter_s = {ch.delay_s + ch.jitter_s:g} s is longer "
                             f"than the run ({end:g} s{run})")


def check_starts_clear(sc: Scenario, tm) -> None:
    """No rover starts with its hull inside an obstacle of the terrain map ``tm``: MuJoCo's
    contact would throw it out at many times what its F_max allows (a follower left at
    11 m/s), or wedge a wheeled rover in it. Run at load for the scenario's own map, and by
    the mission loop for a terrain given in code (experiments/wedge_random, a sweep's)."""
    import numpy as np

    xy = np.array([[r.start_xy_m for r in sc.rovers]], dtype=float)  # (1, N, 2)
    radii = np.array([r.radius_m for r in sc.rovers], dtype=float)
    for i, (c, name, _) in enumerate(tm.smallest_clearance(xy, radii)):
        if c < 0.0:
            r = sc.rovers[i]
            raise InputError(sc.source, f"rovers[{i}].start_xy_m", (
                f"{r.name} starts inside obstacle {name!r}: its hull (radius_m = {r.radius_m:g})"
                f" overlaps it by {-c:.3g} m; start it outside"))


def _run_end(sc: Scenario, run_s: float | None) -> tuple[float, str]:
    """The run's length (s) and how the messages name it (", --duration" if the caller's)."""
    from .route import run_time_s

    return (run_s, ", --duration") if run_s is not None else (run_time_s(sc), "")


def _validate_faults(sc: Scenario, names: set[str], run_s: float | None) -> None:
    """Each fault names a rover of the fleet, a time within the run, a fraction in (0, 1],
    an actuator its rover has (actuator_dead), a follower (rover_lost)."""
    import math

    from .rovers import REGISTRY  # late import: rovers import mujoco

    end, run = _run_end(sc, run_s)
    lost_at: dict[str, float] = {}
    order = sorted(range(len(sc.faults)), key=lambda j: (sc.faults[j].t_s, j))
    for i in order:  # (in time order: a fault after its rover's loss is refused)
        fault = sc.faults[i]
        key = f"faults[{i}]"
        if fault.rover not in names:
            raise InputError(sc.source, f"{key}.rover", f"no rover named {fault.rover!r}; rovers: "
                             f"{', '.join(r.name for r in sc.rovers)}")
        if not (math.isfinite(fault.t_s) and 0.0 <= fault.t_s < end):
            raise InputError(sc.source, f"{key}.t_s", f"{fault.t_s!r} s is not within the run "
                             f"([0, {end:g}) s{run}: a fault at its end would never act)")
        if fault.rover in lost_at and fault.t_s >= lost_at[fault.rover]:
            raise InputError(sc.source, f"{key}.rover", f"{fault.rover} is lost at "
                             f"{lost_at[fault.rover]:g} s (a rover_lost fault), before this one")
        if not 0.0 < fault.fraction <= 1.0:
            raise InputError(sc.source, f"{key}.fraction", f"must be in (0, 1], got {fault.fraction!r}")
        if fault.kind != "f_max" and fault.fraction != 1.0:
            raise InputError(sc.source, f"{key}.fraction", f"only an f_max fault has a fraction "
                             f"(this one is {fault.kind})")
        rover = next(r for r in sc.rovers if r.name == fault.rover)
        if fault.kind == "actuator_dead":
            axes = REGISTRY[rover.model].actuators
            if fault.axis not in axes:
                raise InputError(sc.source, f"{key}.axis", (
                    f"{rover.name} ({rover.model}) has no actuator {fault.axis!r}; it has "
                    + (", ".join(repr(a) for a in axes) if axes else "none that can fail")))
        elif fault.axis:
            raise InputError(sc.source, f"{key}.axis", f"only an actuator_dead fault names an "
                             f"axis (this one is {fault.kind})")
        if fault.kind == "rover_lost" and rover is sc.rovers[0]:
            raise InputError(sc.source, f"{key}.rover", (
                "the leader cannot be lost (a rover_lost fault is a follower's); model a silent "
                "leader as a blackout of its down-link, with comms.on_stale = \"extrapolate\""))
        if fault.kind == "rover_lost":
            lost_at[fault.rover] = fault.t_s
    if not (math.isfinite(sc.coordination.close_up_s) and sc.coordination.close_up_s > 0.0):
        raise InputError(sc.source, "coordination.close_up_s",
                         f"must be a finite number > 0, got {sc.coordination.close_up_s!r}")


def _validate_sensing(s: Sensing, dt_s: float, file: str, key: str) -> None:
    """Noise stds, walks and the rate >= 0 and finite; biases finite; a rate at most 1/dt."""
    import math

    for name in ("position_noise_std_m", "velocity_noise_std_m_s", "position_walk_m_per_sqrt_s",
                 "velocity_walk_m_s_per_sqrt_s", "rate_hz"):
        value = getattr(s, name)
        if not math.isfinite(value):
            raise InputError(file, f"{key}.{name}", f"must be finite, got {value!r}")
        if not value >= 0.0:
            raise InputError(file, f"{key}.{name}", f"must be finite and >= 0, got {value!r}")
    for name in ("position_bias_m", "velocity_bias_m_s"):
        if not all(math.isfinite(x) for x in getattr(s, name)):
            raise InputError(file, f"{key}.{name}", f"must be finite, got {list(getattr(s, name))}")
    if s.rate_hz > 0:
        steps = 1.0 / (s.rate_hz * dt_s)
        if not (math.isfinite(steps) and steps >= 1.0 - 1e-9
                and abs(steps - round(steps)) <= 1e-6 * steps):
            raise InputError(file, f"{key}.rate_hz", (
                f"{s.rate_hz:g} Hz is not the step rate ({1.0 / dt_s:g} Hz) over a whole number "
                "of steps (samples are taken on steps); 0 samples every step"))


def _validate_adaptation(r: Rover, file: str, key: str, leader: bool, dt_s: float) -> None:
    """The robust modification's parameters (docs/robust-adaptation.md)."""
    import math

    if leader and r.adaptation != "none":
        raise InputError(file, f"{key}.adaptation", "the leader does not estimate (a follower's key)")
    if leader and r.estimate_slope:
        raise InputError(file, f"{key}.estimate_slope", "the leader does not estimate (its PI "
                         "integrates a grade away: docs/slopes.md); a follower's key")
    if not (math.isfinite(r.slope_gain_s2) and r.slope_gain_s2 > 0.0):
        raise InputError(file, f"{key}.slope_gain_s2",
                         f"must be a finite number > 0, got {r.slope_gain_s2!r}")
    _positive(file, f"{key}.sigma_s1", r.sigma_s1, strict=r.adaptation == "sigma")
    if r.sigma_s1 * dt_s >= 1.0:
        raise InputError(file, f"{key}.sigma_s1", f"sigma dt = {r.sigma_s1 * dt_s:g} must be below "
                         "1 (the leak's Euler step would overshoot: docs/robust-adaptation.md)")
    _positive(file, f"{key}.dead_zone_m", r.dead_zone_m, strict=r.adaptation == "dead_zone")
    _positive(file, f"{key}.mu_hat_max", r.mu_hat_max)
    _positive(file, f"{key}.beta_hat_max_s_per_m", r.beta_hat_max_s_per_m)
    if r.adaptation == "projection":
        for name, x0, hi in (("mu_hat", r.mu_hat0, r.mu_hat_max),
                             ("beta_hat", r.beta_hat0_s_per_m, r.beta_hat_max_s_per_m)):
            if not x0 <= hi:
                raise InputError(file, f"{key}.{name}_max" + ("_s_per_m" if name == "beta_hat"
                                                              else ""),
                                 f"the projection's bounds [0, {hi:g}] exclude the initial "
                                 f"estimate {x0:g}")


def validate_follower_gains(r: Rover, file: str, key: str) -> None:
    """k_n > 0, c_n > 0 and 0 < p_n < c_n (Eq. 49), else an error naming the follower."""
    who = f"follower {r.name!r}"
    if not r.k_s2 > 0.0:
        raise InputError(file, f"{key}.k_s2", f"{who}: k_n must be > 0, got k_s2={r.k_s2}")
    if not r.c_s1 > 0.0:
        raise InputError(file, f"{key}.c_s1", f"{who}: c_n must be > 0, got c_s1={r.c_s1}")
    if not 0.0 < r.p_s1 < r.c_s1:
        raise InputError(
            file, f"{key}.p_s1",
            f"{who}: the gain condition 0 < p_n < c_n (Eq. 49) fails: p_s1={r.p_s1}, c_s1={r.c_s1}",
        )


def _validate_phase(sc: Scenario, ph: Phase, f: str, key: str) -> None:
    _positive(f, f"{key}.duration_s", ph.duration_s, strict=False)
    if ph.speed_m_s is not None and ph.speed_m_s < 0:
        raise InputError(f, f"{key}.speed_m_s", f"must be >= 0, got {ph.speed_m_s}")
    if ph.kind == "turn":
        if (ph.turn_rate_rad_s is None) == (ph.turn_radius_m is None):
            raise InputError(f, key, "a turn needs exactly one of turn_rate_rad_s or turn_radius_m")
    if ph.kind in ("turn", "convoy"):
        if ph.turn_rate_rad_s is not None and ph.turn_radius_m is not None:
            raise InputError(f, key, "give turn_rate_rad_s or turn_radius_m, not both")
        if ph.turn_radius_m is not None and not ph.turn_radius_m > 0:
            raise InputError(f, f"{key}.turn_radius_m", f"must be > 0, got {ph.turn_radius_m}")
    elif ph.goto_xy_m is not None and ph.turn_rate_rad_s is None:
        pass  # a goto's turn_radius_m: the arc that turns it towards its waypoint
    elif ph.turn_rate_rad_s is not None or ph.turn_radius_m is not None:
        raise InputError(f, key, f"a {ph.kind!r} phase takes no turn rate or radius")
    if ph.until_heading_deg is not None and ph.kind not in ("turn", "convoy"):
        raise InputError(f, f"{key}.until_heading_deg", "only a turn or convoy phase ends on a heading")
    if ph.until_heading_deg is not None and turn_rate(ph, 1.0) == 0.0:
        raise InputError(f, f"{key}.until_heading_deg", "a heading is reached only while turning")
    if ph.kind == "rendezvous" and ph.speed_m_s not in (None, 0.0):
        raise InputError(f, f"{key}.speed_m_s", "the leader waits at rest during a rendezvous")
    _positive(f, f"{key}.timeout_s", ph.timeout_s)
    if ph.at_m is not None:
        _positive(f, f"{key}.at_m", ph.at_m, strict=False)
    if ph.kind == "switch":
        if ph.formation is None:
            raise InputError(f, f"{key}.formation", "a switch phase needs the formation to switch to")
        if ph.transition == "ladder" and not ph.duration_s > 0:
            raise InputError(f, f"{key}.duration_s", "a ladder transition needs a duration > 0")
    elif ph.transition != "step":
        raise InputError(f, f"{key}.transition", "only a switch phase has a transition")
    if ph.kind == "stop" and ph.speed_m_s not in (None, 0.0):
        raise InputError(f, f"{key}.speed_m_s", "a stop phase has speed 0")
    if ph.formation is not None:
        from .formations import slots

        slots(ph.formation, len(sc.rovers) - 1, f, f"{key}.formation")


__all__ = [
    "ChannelSpec", "Comms", "Coordination", "ExternalModel", "Fault", "Formation", "Guidance",
    "PathSpec",
    "Phase", "Physics",
    "Rover", "Scenario", "Sensing", "Shaping", "load_scenario",
    "check_starts_clear", "follower_links", "scenario_from_dict", "turn_rate", "validate_follower_gains",
]
