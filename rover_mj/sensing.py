"""Sensing models: what each rover's laws see of its own state (docs/sensing.md).

Per rover, per axis, at each sample (every step, or at ``rate_hz`` with a zero-order hold):

    r_sensed = r + b_r + w_r + sigma_r z,    v_sensed = v + b_v + w_v + sigma_v z',

with b the constant biases, w the random-walk biases (w += sigma_w sqrt(T_s) z'' per
sample, T_s the sample period) and z standard normal draws from the fleet's own stream
(``rover_mj.channels.stream_seed(seed, 2)``): the same draws alone and in a batch. The plant
keeps the truth; the heading stays the true one (a compass). No mujoco here.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputWarning
from .laws._jit import njit_hot
from .scenario_types import Rover

#: parameter columns per rover: noise stds, biases, walk stds, sample period (in steps: an
#: integer, 1 = every step)
P_POS_STD, P_VEL_STD, P_POS_BIAS, P_VEL_BIAS, P_POS_WALK, P_VEL_WALK, P_PERIOD = 0, 1, 2, 4, 6, 7, 8
PARAM_COLS = 9
#: state columns per rover: random-walk biases (position, velocity), the held sample, the
#: step of the next sample
S_WALK_POS, S_WALK_VEL, S_HELD_POS, S_HELD_VEL, S_NEXT = 0, 2, 4, 6, 8
STATE_COLS = 9
#: normal draws per sensed rover and sample: 2 + 2 noise, 2 + 2 walk
DRAWS = 8


class SensingWarning(InputWarning):
    """A sensing model that runs but is known to hurt (the CLI prints it in one line)."""


def sensing_warnings(sc) -> list[str]:
    """The known limits a scenario's sensing models run into (docs/sensing.md, "Limits")."""
    lead = sc.rovers[0].sensing if sc.rovers else None
    out = []
    if (lead is not None and sc.rovers[0].omega_filter_s == 0.0
            and (lead.velocity_noise_std_m_s > 0 or lead.velocity_walk_m_s_per_sqrt_s > 0)):
        out.append(f"{sc.source}: rovers[0].sensing: the leader's velocity noise is differentiated "
                   "into omega_0_dot (over 200 rad/s^2 at 5 mm/s), which saturates the followers; "
                   "set rovers[0].omega_filter_s (docs/sensing.md, Limits)")
    convoy = sc.formation.shape == "convoy" or any(
        p.formation is not None and p.formation.shape == "convoy" for p in sc.phases)
    if lead is not None and convoy and (lead.position_noise_std_m > 0
                                        or lead.position_walk_m_per_sqrt_s > 0):
        out.append(f"{sc.source}: rovers[0].sensing: convoy followers record the leader's path "
                   "from its noisy broadcast positions; the path zigzags and the convoy's error is "
                   "measured along it (docs/sensing.md, Limits)")
    return out


def sample_steps(rate_hz: float, dt_s: float) -> int:
    """Steps between two samples at ``rate_hz`` (1 for 0 = every step); the validation
    makes sure it is a whole number (rover_mj.scenario)."""
    return 1 if rate_hz <= 0 else int(round(1.0 / (rate_hz * dt_s)))


def sensing_params(rovers: list[Rover], dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(on (N,) bool, params (N, PARAM_COLS)) of the rovers' sensing models."""
    on = np.zeros(len(rovers), dtype=bool)
    params = np.zeros((len(rovers), PARAM_COLS))
    for i, r in enumerate(rovers):
        s = r.sensing
        if s is None:
            continue
        row = params[i]
        row[P_POS_STD], row[P_VEL_STD] = s.position_noise_std_m, s.velocity_noise_std_m_s
        row[P_POS_BIAS:P_POS_BIAS + 2] = s.position_bias_m
        row[P_VEL_BIAS:P_VEL_BIAS + 2] = s.velocity_bias_m_s
        row[P_POS_WALK], row[P_VEL_WALK] = (s.position_walk_m_per_sqrt_s,
                                            s.velocity_walk_m_s_per_sqrt_s)
        period = sample_steps(s.rate_hz, dt_s)
        # on: noise, a bias, a walk, or a hold (a rate alone is a noise-free zero-order hold;
        # nothing but period 1 is the truth). (Tested before the period goes into the row.)
        on[i] = bool(np.any(row != 0.0)) or period > 1
        row[P_PERIOD] = period
    return on, params


@njit_hot
def sense_kernel(step: int, dt: float, xy: np.ndarray, v: np.ndarray, on: np.ndarray,
                 params: np.ndarray, state: np.ndarray, rand: np.ndarray, pos: np.ndarray,
                 fleet_of: np.ndarray, active: np.ndarray, xs: np.ndarray,
                 vs: np.ndarray) -> None:
    """The sensed positions ``xs`` and velocities ``vs`` (N, 2) of step ``step``.

    Args:
        xy, v: (N, 2) the truth; on: (N,) the rover has a sensing model.
        params, state: (N, PARAM_COLS) and (N, STATE_COLS) (this module's columns).
        rand: (K, B) standard normal draws per fleet; pos: (K,) the next unused one.
        fleet_of: (N,) each rover's fleet; active: (K,) fleets still running.
    """
    for i in range(xy.shape[0]):
        if not on[i]:
            for j in range(2):
                xs[i, j], vs[i, j] = xy[i, j], v[i, j]
            continue
        k = fleet_of[i]
        p, s = params[i], state[i]
        if active[k] and step >= s[S_NEXT]:  # a new sample; held in between
            root = math.sqrt(p[P_PERIOD] * dt)  # sqrt(T_s), T_s = the steps between samples x dt
            o = pos[k]
            pos[k] = o + DRAWS
            for j in range(2):
                # w += sigma_w sqrt(T_s) z: the random-walk biases
                s[S_WALK_POS + j] += p[P_POS_WALK] * root * rand[k, o + 4 + j]
                s[S_WALK_VEL + j] += p[P_VEL_WALK] * root * rand[k, o + 6 + j]
                # r_sensed = r + b + w + sigma z,  v_sensed likewise
                s[S_HELD_POS + j] = (xy[i, j] + p[P_POS_BIAS + j] + s[S_WALK_POS + j]
                                     + p[P_POS_STD] * rand[k, o + j])
                s[S_HELD_VEL + j] = (v[i, j] + p[P_VEL_BIAS + j] + s[S_WALK_VEL + j]
                                     + p[P_VEL_STD] * rand[k, o + 2 + j])
            s[S_NEXT] = step + p[P_PERIOD]
        for j in range(2):
            xs[i, j], vs[i, j] = s[S_HELD_POS + j], s[S_HELD_VEL + j]
