"""Rebuild a run from its MCAP archive alone: the scenario, the terrain and the logged rows.

``result_from_archive(path)`` returns (Scenario, TerrainMap, Result) with the
Result's arrays filled from the archived topics (at the archive's rows), so the
same Rerun layout can be built from an archive (``rover-mj view``).
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np

from ..record import Event, Result
from ..scenario import scenario_from_dict
from ..terrain import terrain_from_dict
from .mcap_sink import read_archive

T = TypeVar("T")


def _readable(read: Callable[[str | Path], T], path: str | Path) -> T:
    """``read(path)``, a file the mcap reader cannot read (truncated, a killed run's .part,
    not MCAP) refused in one line."""
    from ..errors import InputError

    try:
        return read(path)
    except Exception as exc:  # noqa: BLE001 - the mcap reader raises several kinds
        raise InputError(str(path), "", f"not a readable MCAP archive ({type(exc).__name__}: "
                         f"{exc}); a killed run's archive: rover-mj recover it first") from None


def result_from_archive(path: str | Path):
    """(Scenario, TerrainMap, Result) from an MCAP archive written by McapSink."""
    arch = _readable(read_archive, path)
    scen = arch.scenario_dict()
    scen["terrain_map"] = ""  # the terrain comes from the archive itself
    from ..inputs import model_attachment, write_inputs

    with tempfile.TemporaryDirectory() as tmp:
        # an external rover's model comes from the archive too (attached as
        # inputs.model_attachment names it): the file it named may be relative, moved or gone
        for r in scen.get("rovers", []):
            ext = r.get("external") if isinstance(r, dict) else None
            if isinstance(ext, dict) and ext.get("file"):
                name = model_attachment(str(r.get("name")), str(ext["file"]))
                if name in arch.attachments:
                    write_inputs({name: arch.attachments[name]}, Path(tmp))
                    ext["file"] = str(Path(tmp) / name)
        # checked against the run it records: a --duration run's faults may lie beyond the
        # scenario's own length
        duration = arch.metadata.get("run_duration_s")
        sc = scenario_from_dict(scen, source=str(path), run_s=float(duration) if duration else None)
    terrain = terrain_from_dict(arch.terrain_dict(), source=str(path))
    names = tuple(r["name"] for r in scen["rovers"])
    n, nf = len(names), len(names) - 1
    # (a run of no step, e.g. a scenario without phases, has none of these topics)
    st = [arch.topics.get(f"/rovers/{name}/state", []) for name in names]
    ctl = [arch.topics.get(f"/rovers/{name}/control", []) for name in names]
    trk = [arch.topics.get(f"/rovers/{name}/tracking", []) for name in names[1:]]
    cmd = arch.topics.get("/leader/command", [])
    fe = arch.topics.get("/fleet/formation_error", [])
    rows = len(cmd)
    zone_names = terrain.zone_names()
    res = Result.empty(names, rows, zone_names)
    res.t_s[:] = np.array([t for t, _ in cmd]) / 1e9
    for k in range(n):
        for i, (_, m) in enumerate(st[k]):
            res.xy_m[i, k] = (m.x, m.y)
            res.v_m_s[i, k] = (m.vx, m.vy)
            # what the laws saw (archives written before sensing models: the truth)
            sensed = hasattr(m, "x_sensed")
            res.xy_sensed_m[i, k] = (m.x_sensed, m.y_sensed) if sensed else (m.x, m.y)
            res.v_sensed_m_s[i, k] = (m.vx_sensed, m.vy_sensed) if sensed else (m.vx, m.vy)
            res.heading_rad[i, k] = m.heading
            res.z_m[i, k] = getattr(m, "z", 0.0)  # (archives written before elevation: flat)
            res.mu[i, k], res.beta_s_per_m[i, k] = m.mu, m.beta
            res.zone[i, k] = zone_names.index(m.zone) if m.zone in zone_names else 0
        for i, (_, m) in enumerate(ctl[k]):
            res.f_desired_n[i, k] = (m.fx_desired, m.fy_desired)
            res.f_applied_n[i, k] = (m.fx, m.fy)
            res.saturated[i, k], res.signal[i, k] = m.saturated, m.signal
    for f in range(nf):
        for i, (_, m) in enumerate(trk[f]):
            res.e_m[i, f] = (m.ex, m.ey)
            res.e_dot_m_s[i, f] = (m.ex_dot, m.ey_dot)
            res.theta[i, f] = [[m.mu_hat_x, m.mu_hat_y], [m.mu0_hat_x, m.mu0_hat_y],
                               [m.beta_hat_x, m.beta_hat_y], [m.beta0_hat_x, m.beta0_hat_y]]
            res.estimating[i, f], res.in_formation[i, f] = m.estimating, m.in_formation
            res.lyapunov[i, f], res.lyapunov_rate[i, f] = m.lyapunov, m.lyapunov_rate
            res.q_n_m[i, f], res.q_s_m[i, f] = m.q_n, m.q_s
            res.slope_hat[i, f] = (getattr(m, "slope_hat_x", 0.0), getattr(m, "slope_hat_y", 0.0))
    for i, (_, m) in enumerate(cmd):
        res.v_cmd_m_s[i], res.omega_cmd_rad_s[i] = m.v_desired, m.omega_desired
        res.psi_cmd_rad[i] = m.heading_desired
        res.v_mission_m_s[i], res.omega_mission_rad_s[i] = m.v_mission, m.omega_mission
        res.speed_factor[i], res.phase[i] = m.speed_factor, m.phase_index
        res.omega_0_rad_s[i] = m.omega_0
        # (archives written before routes have neither)
        res.route_s_m[i], res.cross_track_m[i] = (getattr(m, "route_s", 0.0),
                                                  getattr(m, "cross_track", 0.0))
    res.formation_error[:] = [m.value for _, m in fe]
    res.formation_error_perceived[:] = [m.perceived for _, m in fe]
    res.events = [Event(t / 1e9, m.kind, m.rover, m.value, m.text)
                  for t, m in arch.topics.get("/fleet/events", [])]
    return sc, terrain, res


def archived_inputs(path: str | Path) -> tuple[dict[str, bytes], float | None, float]:
    """The input files an archive attached (rover_mj.inputs.resolved_inputs), the run's
    duration (s; None: the scenario's own) and its archive rate (Hz): what ``rover-mj rerun``
    needs to run it again, from the archive alone."""
    from ..errors import InputError
    from ..inputs import ORIGINAL_FILE, SCENARIO_FILE
    from .mcap_sink import read_inputs

    meta, att = _readable(read_inputs, path)
    if "run_duration_s" not in meta or SCENARIO_FILE not in att:
        raise InputError(str(path), "attachments", "this archive does not carry its resolved "
                         "inputs (written by an older rover_mj): it cannot be rerun on its own")
    files = {k: v for k, v in att.items() if k != "model.xml" and k != ORIGINAL_FILE}
    duration = float(meta["run_duration_s"]) if meta["run_duration_s"] else None
    return files, duration, float(meta.get("run_log_rate_hz", "100.0"))
