"""The scenario's types: typed dataclasses with units in the field names, paper symbols in
the comments, and the few pure functions of them the loop and the loader share.

Loading and validation stand apart (rover_mj.scenario), so the modules that only need the
types (formations, mission) import this one and no import circle forms.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, cast


@dataclass(frozen=True)
class Physics:
    """World settings."""

    dt_s: float = 0.001  # physics and control time step (s); see docs/physics.md for the choice
    g_m_s2: float = 3.7  # gravity g (m/s^2); Mars


@dataclass(frozen=True)
class ExternalModel:
    """A user's own two-wheel differential-drive MJCF (``model = "external_diff_drive"``).

    The names default to MuJoCo's ``model/car/car.xml``. The file is used as it is: mass,
    wheel radius, track and CoM come from it (see docs/rover-models.md).
    """

    file: str = ""  # path of the MJCF file (relative paths: to the scenario file)
    body: str = "car"  # chassis body: the root of the rover, with a free joint; +X is forward
    right_joint: str = "right"  # hinge of the right drive wheel
    left_joint: str = "left"  # hinge of the left drive wheel
    actuators: tuple[str, str] = ("forward", "turn")  # the two motors that drive the wheels


@dataclass(frozen=True)
class Sensing:
    """What a rover's laws see of its own state (docs/sensing.md): the truth plus a bias,
    a random-walk bias and white noise, sampled at ``rate_hz`` and held in between. The
    plant keeps the truth; the archive logs both. A leader broadcasts what it senses."""

    position_noise_std_m: float = 0.0  # white noise on each position axis, std (m)
    velocity_noise_std_m_s: float = 0.0  # ... on each velocity axis (m/s)
    position_bias_m: tuple[float, float] = (0.0, 0.0)  # constant position bias (m)
    velocity_bias_m_s: tuple[float, float] = (0.0, 0.0)  # constant velocity bias (m/s)
    position_walk_m_per_sqrt_s: float = 0.0  # random-walk bias on position (m/sqrt(s))
    velocity_walk_m_s_per_sqrt_s: float = 0.0  # ... on velocity (m/s/sqrt(s))
    rate_hz: float = 0.0  # sample rate (Hz), zero-order hold between samples; 0 = every step


@dataclass(frozen=True)
class Rover:
    """One rover. The first rover of a scenario is the leader (n = 0)."""

    name: str  # unique name (the paper mission: leader, follower1, follower2)
    model: str = "point_mass"  # rover model: a file in models/rovers/ with its adapter
    mass_kg: float = 30.0  # m_n (kg)
    f_max_n: float = 45.0  # F_n^max (N): limit on the control force's norm (Eqs. 9-10)
    radius_m: float = 0.3  # hull radius (m): contact with obstacles, drawing
    start_xy_m: tuple[float, float] = (0.0, 0.0)  # initial position (m), at rest
    start_heading_deg: float = 90.0  # initial heading psi (deg from +X, CCW); north = 90
    saturation_delay_s: float = 0.5  # tau_n (s): saturation held this long is reported
    # wheeled rovers only (model = "diff_drive"); the point mass ignores them
    wheel_radius_m: float = 0.1  # r (m): drive wheel radius; wheel torque limit F_max r / 2
    track_m: float = 0.5  # 2 b (m): distance between the two drive wheels
    com_offset_m: float = 0.05  # c (m): centre of mass ahead of the axle (> 0: stable forward)
    lookahead_m: float = 0.3  # d (m): the controlled point p = P + d s ahead of the axle
    external: ExternalModel = field(default_factory=ExternalModel)  # model = "external_diff_drive"
    # leader only: PI velocity controller (Eq. 29); reading of the paper's gains in docs/
    k_p_s1: float = 32.0  # k_P (1/s)
    k_i_s2: float = 64.0  # k_I (1/s^2)
    omega_filter_s: float = 0.0  # tau (s): low-pass on the sensed omega_0 (noisy sensing); 0 = off
    # followers only: direct adaptive law (Eq. 38) and estimators (Eqs. 45-48)
    k_s2: float = 16.0  # k_n (1/s^2), > 0
    c_s1: float = 16.0  # c_n (1/s), > 0
    p_s1: float = 1.0  # p_n (1/s), 0 < p_n < c_n (Eq. 49)
    mu_hat0: float = 0.1  # initial value of the four Coulomb estimates (-)
    beta_hat0_s_per_m: float = 0.07  # initial value of the four viscous estimates (s/m)
    estimate: bool = True  # False: estimates stay at their initial values (a PD follower)
    # followers only: a robust modification of the estimators (docs/robust-adaptation.md)
    adaptation: Literal["none", "projection", "sigma", "dead_zone"] = "none"  # none: Eqs. 45-48
    mu_hat_max: float = 1.0  # projection: the Coulomb estimates are kept in [0, mu_hat_max] (-)
    beta_hat_max_s_per_m: float = 1.0  # projection: the viscous ones in [0, this] (s/m)
    sigma_s1: float = 0.05  # sigma-modification: leakage towards the initial estimates (1/s)
    dead_zone_m: float = 0.02  # dead zone: the estimates hold while |e_n| <= this (m)
    # followers only: the slope estimator (docs/slopes.md): per axis an estimate of the slope
    # acceleration between the leader and it, Delta_hat_dot = gamma (e_dot + p e)
    estimate_slope: bool = False  # False: the law is exactly Eqs. 38, 45-48
    slope_gain_s2: float = 20.0  # gamma (1/s^2), > 0
    sensing: Sensing | None = None  # noisy, biased sensing of its own state (None: the truth)
    # followers only: this follower's own links, in place of [comms]' (None: the fleet's)
    downlink: ChannelSpec | None = None  # leader -> this follower
    uplink: ChannelSpec | None = None  # this follower -> leader


@dataclass(frozen=True)
class Formation:
    """A rigid formation (Eqs. 21-25): each follower's slot (Q_N, Q_S) in the leader's path frame."""

    shape: Literal["line", "column", "wedge", "general", "convoy"] = "line"
    spacing_m: float = 2.5  # distance between neighbouring slots (m); convoy: path (arc) distance
    side: Literal["right", "left"] = "right"  # line: followers to the leader's right (Q_N > 0)
    wedge_half_angle_deg: float = 45.0  # wedge: angle of each arm from the leader's back (deg)
    q_n_m: tuple[float, ...] = ()  # general: Q_N per follower (m); > 0 right of the leader
    q_s_m: tuple[float, ...] = ()  # general: Q_S per follower (m); > 0 behind the leader


@dataclass(frozen=True)
class Phase:
    """One step of the mission timeline (leader commands before shaping).

    Kinds: ``rendezvous`` (the leader waits at rest until every follower reports in
    formation, at most ``timeout_s``), ``straight``, ``turn`` (by rate or radius),
    ``switch`` (to ``formation``, a rigid step or a ``ladder`` transition over
    ``duration_s``, keeping the current motion), ``convoy`` (tailgating along the
    leader's path, straight or turning), ``stop``.
    """

    kind: Literal["rendezvous", "straight", "turn", "switch", "convoy", "stop"]
    duration_s: float = 0.0  # length of the phase (s); a final "stop" may have 0 (to the end)
    speed_m_s: float | None = None  # v_0d (m/s); None keeps the previous phase's speed
    turn_rate_rad_s: float | None = None  # turn: omega_0d (rad/s), < 0 clockwise
    turn_radius_m: float | None = None  # turn: radius (m) instead of a rate ...
    turn_direction: Literal["left", "right"] = "left"  # ... turning this way
    until_heading_deg: float | None = None  # turn/convoy: end when psi_0d reaches this heading
    formation: Formation | None = None  # the formation from this phase on (step change)
    transition: Literal["step", "ladder"] = "step"  # switch: how the followers change slots
    timeout_s: float = 60.0  # rendezvous: give up (and say why) after this long (s)
    # route missions (docs/routes.md): where on the route a phase ends or starts
    distance_m: float | None = None  # end after this length along the route (m)
    at_m: float | None = None  # start at this arc length from the route's start (m)
    goto_xy_m: tuple[float, float] | None = None  # straight/convoy: to this waypoint (m) ...
    tolerance_m: float | None = None  # ... ending once the leader is this close (m; 0.1)


@dataclass(frozen=True)
class PathSpec:
    """A route as one table (``[path]``): waypoints joined by lines, each corner rounded by a
    tangent arc (docs/routes.md). The phases then say where on it things happen (``at_m``)."""

    waypoints_m: tuple[tuple[float, float], ...] = ()  # (x, y) of each waypoint (m), >= 2
    corner_radius_m: float = 0.0  # radius of every corner's arc (m) ...
    corner_radii_m: tuple[float, ...] = ()  # ... or one per interior waypoint (m)


@dataclass(frozen=True)
class Guidance:
    """How the leader follows a route (docs/routes.md): line-of-sight on the cross-track error."""

    lookahead_m: float = 2.0  # Delta (m): psi_0d = psi_route - atan(e / Delta)
    curvature_ramp_m: float = 1.0  # each curvature jump is blended over this arc length (m)


@dataclass(frozen=True)
class Fault:
    """A timed fault (``[[faults]]``, docs/faults.md), logged as a ``fault`` event."""

    t_s: float  # when it happens (s of simulated time)
    rover: str  # the rover's name
    # f_max: the actuator degrades to `fraction` of its F_max; actuator_dead: the actuator
    # `axis` delivers nothing from t_s on; rover_lost: the rover stops and stops reporting
    # (the fleet does what coordination.on_rover_lost says)
    kind: Literal["f_max", "actuator_dead", "rover_lost"] = "f_max"
    fraction: float = 1.0  # f_max: of the rover's F_max at the start, in (0, 1]
    axis: str = ""  # actuator_dead: "x" or "y" (point mass), "right" or "left" (a wheel)


@dataclass(frozen=True)
class ChannelSpec:
    """Properties of one communication link (Fig. 1)."""

    delay_s: float = 0.0  # fixed latency (s)
    drop_probability: float = 0.0  # chance each message is lost, independent draws
    blackouts_s: tuple[tuple[float, float], ...] = ()  # [start, end) windows: every message lost (s)
    # burst loss, a Gilbert-Elliott channel (docs/coordination.md): per message the link goes
    # good -> bad with burst_enter_probability and bad -> good with burst_exit_probability;
    # in the bad state a message is lost with burst_drop_probability (drop_probability: good)
    burst_enter_probability: float = 0.0
    burst_exit_probability: float = 1.0
    burst_drop_probability: float = 1.0
    # random delay (docs/coordination.md): each message waits delay_s + U jitter_s, U uniform
    # in [0, 1), so messages may arrive out of order; a receiver keeps the newest it has
    jitter_s: float = 0.0


@dataclass(frozen=True)
class Comms:
    """Leader <-> follower communication (Sec. VI.B)."""

    leader_to_followers: ChannelSpec = field(default_factory=ChannelSpec)  # continuous state
    followers_to_leader: ChannelSpec = field(default_factory=ChannelSpec)  # event signals
    resend_s: float = 0.25  # followers resend their flags this often (s), and on change
    expiry_s: float = 1.0  # the leader drops a flag not refreshed for this long (s)
    # a follower whose leader state is older than expiry_s: "hold" uses it as it is (the
    # paper's link model); "extrapolate" extrapolates it to now, and past expiry_s brakes to
    # a stop in place, with an event, until the leader is heard again (docs/coordination.md)
    on_stale: Literal["hold", "extrapolate"] = "hold"
    # the leader, once a follower's last report is older than expiry_s: "continue" (the
    # paper: its flags are dropped), or "wait": the fleet slows to a stop until it is heard
    on_report_expired: Literal["continue", "wait"] = "continue"


def follower_links(comms: Comms, rovers: tuple) -> list[tuple[ChannelSpec, ChannelSpec]]:
    """Each follower's (down-link, up-link): its own ``downlink``/``uplink`` where set, else
    the fleet's ``[comms]`` links (docs/coordination.md)."""
    return [(r.downlink or comms.leader_to_followers, r.uplink or comms.followers_to_leader)
            for r in rovers[1:]]


@dataclass(frozen=True)
class Coordination:
    """Saturation signals, speed regulator, rendezvous (Sec. VI); see docs/coordination.md."""

    speed_adaptation: bool = True  # False: the leader ignores saturation signals (ablation)
    freeze_estimates: bool = True  # halt a follower's estimates while it is saturated (Sec. VI.A)
    # ... and resume them only once it has been unsaturated for this long (s); 0 = the
    # paper's exact rule (resume on the first unsaturated step); docs/coordination.md
    estimate_resume_s: float = 0.25
    hold_s: float = 0.5  # a signal clears after this long free of drive-limited saturation (s)
    restore_per_s: float = 0.5  # rate at which the speed factor returns towards 1 (1/s)
    in_formation_tol_m: float = 0.05  # in formation: |e_n| below this (m) ...
    in_formation_tol_m_s: float = 0.05  # ... and |e_n_dot| below this (m/s) ...
    in_formation_hold_s: float = 0.5  # ... for this long (s)
    stall_s: float = 10.0  # rendezvous: a follower whose error has not shrunk for this long is reported
    # a follower lost (a rover_lost fault, docs/faults.md): "stop": the fleet stops where it
    # is, in formation; "continue": the formation closes up without it (a ladder of
    # close_up_s to the slots of one follower fewer) and the speed rule ignores it
    on_rover_lost: Literal["stop", "continue"] = "stop"
    close_up_s: float = 10.0  # (s) the close-up's ladder transition (Sec. VII)


@dataclass(frozen=True)
class Shaping:
    """How mission commands reach the leader's PI (see PAPER-NOTES, 'commands are shaped')."""

    accel_m_s2: float = 0.5  # speed command ramp rate (m/s^2)
    turn_ramp_s: float = 1.0  # time to ramp the turn rate between two values (s), smooth (C1)


@dataclass(frozen=True)
class Scenario:
    """A whole run: fleet, terrain, timeline."""

    name: str = "scenario"  # used for output folder names
    terrain_map: str = ""  # terrain map file, relative to the scenario file; "" = uniform
    uniform_mu: float = 0.1  # mu of the uniform terrain used when terrain_map is ""
    uniform_beta_s_per_m: float = 0.07  # beta (s/m) of that uniform terrain
    seed: int = 0  # seed of every random draw of the run
    duration_s: float = 0.0  # simulated time (s); 0 = the sum of the phases
    physics: Physics = field(default_factory=Physics)
    shaping: Shaping = field(default_factory=Shaping)
    formation: Formation = field(default_factory=Formation)  # the formation at the start
    comms: Comms = field(default_factory=Comms)
    coordination: Coordination = field(default_factory=Coordination)
    rovers: tuple[Rover, ...] = ()
    phases: tuple[Phase, ...] = ()
    path: PathSpec | None = None  # a route as one table of waypoints (docs/routes.md)
    guidance: Guidance = field(default_factory=Guidance)  # route missions: path following
    faults: tuple[Fault, ...] = ()  # timed faults (docs/faults.md)
    source: str = field(default="<dict>", compare=False)  # file it came from (set by the loader)

    @property
    def base_dir(self) -> Path:
        """Folder relative paths of this scenario are resolved against."""
        return Path(self.source).parent if self.source not in ("<dict>", "") else Path.cwd()

    def terrain_path(self) -> Path | None:
        """Resolved path of the terrain map, or None for uniform terrain."""
        if not self.terrain_map:
            return None
        p = Path(self.terrain_map)
        return p if p.is_absolute() else self.base_dir / p

    def total_duration_s(self) -> float:
        """``duration_s``, else the sum of the phases' durations and rendezvous timeouts (s);
        a run's length, with the turns that end on a heading and route missions:
        rover_mj.route.run_time_s."""
        if self.duration_s > 0:
            return self.duration_s
        return sum(p.timeout_s if p.kind == "rendezvous" else p.duration_s for p in self.phases)


def turn_rate(ph: Phase, speed_m_s: float) -> float:
    """omega_0d (rad/s) of a phase, from its rate or radius and the leader speed."""
    if ph.kind not in ("turn", "convoy") or (ph.turn_rate_rad_s is None and ph.turn_radius_m is None):
        return 0.0
    if ph.turn_rate_rad_s is not None:
        return ph.turn_rate_rad_s
    sign = 1.0 if ph.turn_direction == "left" else -1.0
    return sign * speed_m_s / cast(float, ph.turn_radius_m)  # omega = v / R


def phase_motion(sc: Scenario) -> list[tuple[float, float]]:
    """Mission (v_0d, omega_0d) of each phase: speeds carry over, a switch keeps the motion."""
    out, speed, rate = [], 0.0, 0.0
    for ph in sc.phases:
        if ph.kind in ("rendezvous", "stop"):
            speed, rate = 0.0, 0.0
        else:
            if ph.speed_m_s is not None:
                speed = ph.speed_m_s
            if ph.kind != "switch":
                rate = turn_rate(ph, speed)
        out.append((speed, rate))
    return out
