"""Helpers for tests/test_sweep.py: the tiny fixture sweep, spec files written in tmp_path."""

from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import numpy as np

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "sweep"
SPEC = FIXTURES / "spec.toml"
SCENARIO = FIXTURES / "scenario.toml"
PAPER = Path(__file__).resolve().parent.parent / "experiments" / "paper_mission" / "scenario.toml"


def write_spec(tmp_path: Path, body: str, scenario: Path = SCENARIO, name: str = "spec.toml") -> Path:
    """A spec file in ``tmp_path``: ``scenario = <fixture>`` then ``body``."""
    p = tmp_path / name
    p.write_text(f"scenario = {json.dumps(str(scenario))}\n" + textwrap.dedent(body))
    return p


def fixture_body(missions: int = 3, extra_random: str = "") -> str:
    """The fixture spec's text with another mission count (and more [random] lines)."""
    text = SPEC.read_text().replace('scenario = "scenario.toml"\n', "")
    text = text.replace("missions = 3", f"missions = {missions}")
    return text + extra_random


def metric_values(rows: list[dict], metrics: tuple[str, ...]) -> dict[str, np.ndarray]:
    """id -> the metric values of its row, as float64 (NaN kept, compared bit for bit)."""
    return {r["id"]: np.array([r[m] for m in metrics], dtype=np.float64) for r in rows}


def same_bits(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    """Same ids and bit-identical values (NaN == NaN)."""
    return a.keys() == b.keys() and all(
        a[k].tobytes() == b[k].tobytes() for k in a)


def finite(x: float) -> bool:
    return isinstance(x, float) and math.isfinite(x)
