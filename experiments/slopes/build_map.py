"""Write ``terrain.toml``: the paper mission's map (../paper_mission/terrain.toml) with hills.

    python experiments/slopes/build_map.py

The hills are Gaussian bumps h = A exp(-|p - c|^2 / (2 s^2)) on the route, sampled on a
1 m grid (the map's ``[elevation]``, bilinear between nodes). A bump's steepest grade is
atan(0.607 A / s) at r = s from its top. Each sits on some rovers' lanes and not on
others', so the rovers of the formation are on different grades: what the slope
estimator learns (docs/slopes.md). The start area (the rendezvous) stays level: the
nearest bump is 4 s away from it, where its height is below 1 mm.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
#: (name, centre (m), height A (m), width s (m)): on the leader's lane of the 33 deg
#: straight past the patches (the followers, 2.5 and 5 m to its right, take its flank),
#: on the convoy's climb north (each rover over its top in turn), and on the column's lane
#: going south before the step switch
HILLS = (("north-east bump", (21.2, 18.6), 0.45, 2.0),
         ("convoy hill", (25.8, 27.0), 1.10, 2.5),
         ("southern ridge", (35.8, 31.5), 0.80, 2.5))
#: the grid: origin and size (m), 1 m cells, covering the mission with a level margin
ORIGIN_M, SIZE_M, CELL_M = (-10.0, -10.0), (60, 55), 1.0


def heights() -> np.ndarray:
    """(ny + 1, nx + 1) node heights (m), row i at y0 + i, column j at x0 + j."""
    x = ORIGIN_M[0] + CELL_M * np.arange(SIZE_M[0] + 1)
    y = ORIGIN_M[1] + CELL_M * np.arange(SIZE_M[1] + 1)
    xx, yy = np.meshgrid(x, y)
    h = np.zeros_like(xx)
    for _, (cx, cy), a, s in HILLS:
        h += a * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2.0 * s * s))
    return np.round(h, 4)


def main() -> Path:
    paper = (HERE.parent / "paper_mission" / "terrain.toml").read_text()
    head = ("# The paper mission's terrain with hills on its route (issue 17). Written by\n"
            "# build_map.py: the zones are ../paper_mission/terrain.toml's, the [elevation]\n"
            "# grid is the bumps of build_map.HILLS.\n")
    h = heights()
    rows = ",\n".join("  [" + ", ".join(f"{v:g}" for v in row) + "]" for row in h)
    grades = [f"#   {n}: top {a:g} m, steepest grade {math.degrees(math.atan(0.607 * a / s)):.1f} deg"
              for n, _, a, s in HILLS]
    elevation = ("\n# hills (build_map.HILLS):\n" + "\n".join(grades) + "\n[elevation]\n"
                 f"cell_m = {CELL_M:g}\norigin_m = [{ORIGIN_M[0]:g}, {ORIGIN_M[1]:g}]\n"
                 f"grid_m = [\n{rows}]\n")
    out = HERE / "terrain.toml"
    out.write_text(head + paper.split("\n", 2)[2] + elevation)
    return out


if __name__ == "__main__":
    print(main())
