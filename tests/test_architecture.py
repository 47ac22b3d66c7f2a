"""Structure the project promises: who may import mujoco, README and CI agree."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "rover_mj"
#: modules that must never import mujoco (controllers, estimators, formations, timeline, ...)
PURE = ["laws", "formations.py", "mission.py", "channels.py", "terrain.py", "config.py",
        "errors.py", "scenario.py", "scenario_types.py", "coordination.py", "fleet_loop.py",
        "fleet_laws.py", "plant_kernel.py", "cabi.py", "record.py", "sim.py",
        "rovers/point_mass_kernels.py", "rovers/wheeled_kernels.py"]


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


def _module_graph() -> dict[str, set[str]]:
    """rover_mj's modules and the rover_mj modules each imports (at the top or in a function)."""
    def name(p: Path) -> str:
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)

    mods = {name(p): p for p in PKG.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in mods.items():
        pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = pkg.split(".")[:len(pkg.split(".")) - node.level + 1] if node.level else []
                target = ".".join(base + ([node.module] if node.module else []))
                found = [target] + [f"{target}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                found = [a.name for a in node.names]
            else:
                continue
            deps |= {c for c in found if c in mods and c != mod}
        graph[mod] = deps
    return graph


def test_no_import_circles():
    """Each module on its floor: no chain of imports (lazy ones included) leads back."""
    graph = _module_graph()
    assert "rover_mj.fleet_loop" in graph and graph["rover_mj.sim"]
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(mod: str, path: list[str]) -> None:
        state[mod] = 1
        for dep in sorted(graph[mod]):
            assert state.get(dep) != 1, "import circle: " + " -> ".join(path + [mod, dep])
            if dep not in state:
                visit(dep, path + [mod])
        state[mod] = 2

    for mod in sorted(graph):
        if mod not in state:
            visit(mod, [])


def test_the_cli_holds_no_logic_the_library_imports_back():
    graph = _module_graph()
    assert not [m for m, deps in graph.items() if "rover_mj.cli" in deps and m != "rover_mj.__main__"]


def test_the_notes_the_code_cites_are_in_the_repo():
    """"PAPER-NOTES" and "WHEELED-NOTES" are docs/ pages; nothing points outside the repo."""
    assert (ROOT / "docs" / "paper-notes.md").is_file()
    assert (ROOT / "docs" / "wheeled-notes.md").is_file()
    for f in [*PKG.rglob("*.py"), *(ROOT / "docs").glob("*.md"), *(ROOT / "tests").glob("*.py"),
              ROOT / "README.md"]:
        assert "../" + "shared" not in f.read_text(), f


def _tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)


def test_ruff_is_clean():
    """The lint rules of pyproject.toml (unused noqa comments included: RUF100)."""
    done = _tool("ruff", "check", "rover_mj", "tests", "benchmarks", "experiments")
    assert done.returncode == 0, done.stdout + done.stderr


@pytest.mark.slow
def test_mypy_is_clean():
    """The library type-checks (pyproject.toml [tool.mypy])."""
    done = _tool("mypy")
    assert done.returncode == 0, done.stdout + done.stderr


def test_the_suites_order_still_names_what_it_meant():
    """tests/conftest.py runs the no_loop tests, then this oracle test, first (one worker
    works while the other compiles the loop): a rename must not leave the name behind, and
    the no_loop tests and the oracle must fit in the run of tests xdist hands the first of
    two workers at once (an eighth of the suite), or the second starts with them."""
    import conftest
    import test_batch

    module, name = conftest.ORACLE_FIRST.split("::")
    assert module == "tests/test_batch.py" and callable(getattr(test_batch, name))
    marked, total = conftest.COLLECTED
    if total > 700:  # (the whole suite collected; a file run alone may hold no no_loop test)
        assert 0 < marked and marked + 1 <= total // 2 // 4, (marked, total)


def test_compile_once_compiles_the_signature_a_call_uses(tmp_path, monkeypatch):
    """rover_mj.laws._jit.compile_once: one signature, the one the call then uses (a second
    would mean a second compile, outside the lock), and the lock file in the cache folder."""
    import numba
    import numpy as np

    from rover_mj.laws._jit import compile_once

    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))

    @numba.njit
    def f(a, t, flag):
        return a[0] + t[1][0, 0] + (1.0 if flag else 0.0)

    args = (np.ones(3), (np.zeros(2, np.int64), np.full((2, 2), 2.0)), True)
    compile_once(f, args)
    assert len(f.signatures) == 1 and (tmp_path / "compile.lock").exists()
    assert f(*args) == 4.0 and len(f.signatures) == 1
    compile_once(f, args)  # (compiled already: nothing to do)
    assert len(f.signatures) == 1
