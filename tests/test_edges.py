"""Degenerate runs (issue 18): a leader alone, a scenario with no phase, a run shorter than
one step. Each runs and reports what exists: the archive, the recording, five figures and
the results, exit status 0, no traceback."""

from __future__ import annotations

import json

import pytest

from rover_mj.cli import main
from rover_mj.sinks.archive import result_from_archive

SOLO = 'name = "solo"\n[[rovers]]\nname = "leader"\n' \
       '[[phases]]\nkind = "straight"\nduration_s = 3.0\nspeed_m_s = 0.5\n'
NO_PHASE = 'name = "nophase"\n[[rovers]]\nname = "leader"\n' \
           '[[rovers]]\nname = "f1"\nstart_xy_m = [2.5, 0.0]\n'
OUTPUTS = {"run.mcap", "run.rrd", "results.json", "results.md", "fig2_map.png",
           "fig3_commands.png", "fig4_formation_error.png", "fig5_force_speed.png",
           "fig6_estimates.png"}


@pytest.mark.parametrize("text, extra, steps", [
    (SOLO, [], 3000),  # a leader alone: 3 s
    (NO_PHASE, [], 0),  # no phase: a run of 0 s
    (SOLO, ["--duration", "1e-9"], 0),  # below one 1 ms step
])
def test_degenerate_runs_report_what_exists(tmp_path, text, extra, steps):
    sc = tmp_path / "scenario.toml"
    sc.write_text(text)
    out = tmp_path / "out"
    assert main(["run", str(sc), "--out", str(out), "--progress", "off", *extra]) == 0
    assert OUTPUTS <= {p.name for p in out.iterdir()}
    summary = json.loads((out / "results.json").read_text())
    assert summary["steps"] == steps
    assert summary["duration_s"] == pytest.approx(steps * 1e-3 - (1e-3 if steps else 0.0))
    _, _, res = result_from_archive(out / "run.mcap")
    assert res.names[0] == "leader"
