"""Build terrain.toml for the paper mission: a reconstruction of the paper's Fig. 2.

The paper does not give its map, only what happens when (PAPER-NOTES, Sec. VII
table). This script places the zones so that those events happen at those times,
with pilot runs of the mission itself (deterministic, so the result is fixed):

* saturating patch: a band 2.4 m wide around follower 1's track, from where it is
  at t = 9.5 s (its signal then fires at ~10 s, after tau = 0.5 s) to where it is at
  t = 30 s (iterated: the slowdown changes the track); the leader and follower 2
  stay off it (the leader would saturate there at 1 m/s);
* difficult patch: under both followers' tracks from 31 to 39 s, >= 1.2 m clear of
  the leader's track;
* southern crater: at the centre of the first (clockwise, 10 m radius) turn;
* northern sand dune: at the centre of the 4 m convoy turn; eastern dune: right
  of the track after the ladder, where the line's followers would have driven;
* northern crater: at the centre of the 180 deg, 5 m radius convoy turn.

    python experiments/paper_mission/build_map.py      # rewrites terrain.toml
    python experiments/paper_mission/build_map.py --variant experiments/paper_mission_wheeled
        # the same rules, pilot runs of that folder's scenario.toml, writes its terrain.toml
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation
from rover_mj.terrain import terrain_from_dict

HERE = Path(__file__).resolve().parent
#: the folder whose scenario.toml is piloted and whose terrain.toml is written (--variant)
TARGET = HERE
EASY = {"name": "easy ground", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07}
SAT = {"kind": "saturating", "mu": 0.3, "beta_s_per_m": 0.28}
DIFF = {"kind": "difficult", "mu": 0.2, "beta_s_per_m": 0.14}
T_ENTRY, T_EXIT = 9.5, 30.0


def run(zones: list[dict]):
    sc = load_scenario(TARGET / "scenario.toml", {"terrain_map": ""})
    tm = terrain_from_dict({"name": "paper mission (Fig. 2 reconstruction)", "default": EASY,
                            "zones": zones})
    return Simulation(sc, terrain=tm).run(log_every=10)


def at(res, t: float) -> int:
    return int(np.searchsorted(res.t_s, t))


def resample(track: np.ndarray, ds: float) -> np.ndarray:
    """The polyline (K, 2) at points every ``ds`` metres of arc (both ends kept)."""
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(track, axis=0), axis=1))]
    s = np.r_[np.arange(0.0, arc[-1], ds), arc[-1]]
    return np.c_[np.interp(s, arc, track[:, 0]), np.interp(s, arc, track[:, 1])]


def band(track: np.ndarray, half_width: float) -> list[list[float]]:
    """A closed polygon around a polyline (K, 2), ``half_width`` on each side."""
    d = np.gradient(track, axis=0)
    d /= np.linalg.norm(d, axis=1)[:, None]
    n = np.c_[-d[:, 1], d[:, 0]]
    left, right = track + half_width * n, track - half_width * n
    ring = np.vstack([right, left[::-1]])
    ring = np.round(ring, 3)
    return np.vstack([ring, ring[:1]]).tolist()


def phase_start(res, index: int) -> float:
    return next(e.t_s for e in res.events if e.kind == "phase_start" and f"phase {index}:" in e.text)


def circle(name: str, kind: str, c: np.ndarray, r: float, **extra) -> dict:
    return {"name": name, "kind": kind, "shape": "circle", "center_m": np.round(c, 3).tolist(),
            "radius_m": r, **extra}


def main(argv: list[str] | None = None) -> None:
    import argparse

    global TARGET
    ap = argparse.ArgumentParser(description="Rebuild the paper mission's terrain.toml")
    ap.add_argument("--variant", type=Path, help="folder of a variant scenario.toml")
    TARGET = ap.parse_args(argv).variant or HERE
    res = run([])
    zones: list[dict] = []
    for _ in range(4):  # the band follows follower 1's track; iterate to a fixed point
        i0, i1 = at(res, T_ENTRY), at(res, T_EXIT)
        track = resample(res.xy_m[i0:i1 + 1, 1], 0.25)
        zones = [{"name": "saturating patch", **SAT, "shape": "polygon",
                  "vertices_m": band(track, 1.2)}]
        res = run(zones)
    rep = [e.t_s for e in res.events if e.kind == "saturation_reported" and e.rover == "follower1"
           and e.t_s > 8]
    clr = [e.t_s for e in res.events if e.kind == "saturation_cleared" and e.rover == "follower1"
           and e.t_s > 8]
    print(f"follower1 saturation reported at {rep}, cleared at {clr}")
    # difficult patch: right of the leader's straight track, 31-39 s
    i0, i1 = at(res, 31.0), at(res, 39.0)
    p0, p1 = res.xy_m[i0, 0], res.xy_m[i1, 0]
    s = (p1 - p0) / np.linalg.norm(p1 - p0)
    right = np.array([s[1], -s[0]])
    corners = [p0 + 1.3 * right, p1 + 1.3 * right, p1 + 6.5 * right, p0 + 6.5 * right]
    ring = np.round(np.array(corners + corners[:1]), 3)
    # the ring must be counter-clockwise or clockwise; terrain.py normalizes the orientation
    zones.append({"name": "difficult patch", **DIFF, "shape": "polygon", "vertices_m": ring.tolist()})
    # obstacles at the centres of the turns
    t_turn = phase_start(res, 1)
    k = at(res, t_turn)
    psi = res.heading_rad[k, 0]
    pos = res.xy_m[k, 0]
    rgt = np.array([math.sin(psi), -math.cos(psi)])
    zones.append(circle("southern crater", "obstacle", pos + 10.0 * rgt, 3.0, height_m=0.6))
    k = at(res, phase_start(res, 5))
    psi, pos = res.heading_rad[k, 0], res.xy_m[k, 0]
    lft = np.array([-math.sin(psi), math.cos(psi)])
    zones.append(circle("northern sand dune", "obstacle", pos + 4.0 * lft, 2.4, height_m=1.0))
    k = at(res, phase_start(res, 4) + 8.0)
    psi, pos = res.heading_rad[k, 0], res.xy_m[k, 0]
    rgt = np.array([math.sin(psi), -math.cos(psi)])
    fwd = np.array([math.cos(psi), math.sin(psi)])
    zones.append(circle("eastern sand dune", "obstacle", pos + 4.5 * rgt + 4.0 * fwd, 1.6,
                        height_m=1.0))
    k = at(res, phase_start(res, 7))
    psi, pos = res.heading_rad[k, 0], res.xy_m[k, 0]
    rgt = np.array([math.sin(psi), -math.cos(psi)])
    zones.append(circle("northern crater", "obstacle", pos + 5.0 * rgt, 3.0, height_m=0.6))
    write(zones)
    res = run(zones)
    check(res, zones)


def check(res, zones) -> None:
    for z in zones:
        if z["kind"] != "obstacle":
            continue
        c = np.array(z["center_m"])
        gap = np.linalg.norm(res.xy_m - c, axis=2).min(axis=0) - z["radius_m"]
        print(f"{z['name']}: closest centre distance minus radius per rover {np.round(gap, 2)}")


def write(zones: list[dict]) -> None:
    lines = ["# The paper mission's terrain: a reconstruction of Fig. 2 (Ganji, Joshi, Bayard 2006).",
             "# Written by paper_mission/build_map.py from pilot runs of scenario.toml beside this",
             "# file; see its docstring.",
             'name = "paper mission (Fig. 2 reconstruction)"', "", "[default]"]
    lines += [f"{k} = {_toml(v)}" for k, v in EASY.items()]
    for z in zones:
        lines += ["", "[[zones]]"] + [f"{k} = {_toml(v)}" for k, v in z.items()]
    (TARGET / "terrain.toml").write_text("\n".join(lines) + "\n")


def _toml(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else repr(v)


if __name__ == "__main__":
    main()
