"""Structure the project promises: who may import mujoco, README and CI agree."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "rover_mj"
#: modules that must never import mujoco (controllers, estimators, formations, timeline, ...)
PURE = ["laws", "formations.py", "mission.py", "channels.py", "terrain.py", "config.py",
        "errors.py", "scenario.py", "coordination.py", "fleet_loop.py"]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("entry", PURE)
def test_pure_modules_do_not_import_mujoco(entry):
    files = sorted((PKG / entry).rglob("*.py")) if (PKG / entry).is_dir() else [PKG / entry]
    assert files
    for f in files:
        assert "mujoco" not in _imports(f), f"{f.relative_to(ROOT)} imports mujoco"


def test_readme_quick_start_test_command_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    quick = readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", quick, re.S)
    commands = [b.strip() for b in blocks]
    assert len(commands) == 2 and all("\n" not in c for c in commands)
    assert "rover-mj run" in commands[0]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert commands[1] in ci


def test_no_machine_paths_in_the_repo():
    for f in list(PKG.rglob("*.py")) + list((ROOT / "experiments").rglob("*.toml")):
        text = f.read_text()
        assert "/work/" not in text and "/root/" not in text, f


@pytest.mark.parametrize("loop", ["sim.py", "fleet_loop.py", "batch.py"])
def test_the_loops_read_mujoco_only_through_the_plant(loop):
    """The closed loops never reach into MjData/MjModel: the plant is the one place."""
    text = (PKG / loop).read_text()
    assert not re.search(r"\.(data|model)\.\w", text), f"{loop} reads MjData/MjModel"
