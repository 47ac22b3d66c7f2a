"""Benchmark: ``rover-mj run`` end to end (the paper mission, every output written: archive,
.rrd, five figures, results), each time in a new process, with its wall time by phase.

Prints, per run, the process's wall time (interpreter start to exit) and the breakdown that
``rover-mj run`` records in results.json (``timing_s``: imports, setup, the run with the
sinks writing beside it, figures, results; ``sinks_busy_s``). Target (issue 13): <= 8 s.

    python benchmarks/bench_run.py [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    walls = []
    for i in range(args.runs + 1):  # the first loads the compiled code from disk once more
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "rover_mj", "run", "--out", str(out),
                            "--progress", "off"], check=True, capture_output=True)
            wall = time.perf_counter() - t0
            res = json.loads((out / "results.json").read_text())
        if i == 0:
            continue
        walls.append(wall)
        phases = ", ".join(f"{k} {v:.2f}" for k, v in res["timing_s"].items())
        print(f"run {i}: {wall:.2f} s wall; {phases}; sinks busy {res['sinks_busy_s']:.2f} s")
    print(f"best {min(walls):.2f} s, median {sorted(walls)[len(walls) // 2]:.2f} s (target 8 s)")


if __name__ == "__main__":
    main()
