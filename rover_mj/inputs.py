"""A run's inputs as self-contained files: what an archive attaches so that it rebuilds its
run on its own (``rover-mj rerun``, docs/log-format.md).

:func:`resolved_inputs` writes the scenario as loaded (``extends`` merged, defaults written
out) as one TOML file whose terrain map is the attached ``terrain.toml`` (the resolved map)
and whose external rover model files are attached beside it. Loading that scenario from a
folder holding these files gives the same Scenario, so the same run, bit for bit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import tomli_w

from .config import to_dict
from .scenario import Scenario
from .terrain import TerrainMap

#: the attachment names (paths relative to the resolved scenario file)
SCENARIO_FILE, TERRAIN_FILE, ORIGINAL_FILE = "scenario.toml", "terrain.toml", "scenario_original.toml"


def _drop_none(value: Any) -> Any:
    """TOML has no null: None fields are left out (the loader's default is None)."""
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none(v) for v in value]
    return value


def model_attachment(rover_name: str, file: str | Path) -> str:
    """The name under which an external rover's model ``file`` travels with the run's
    inputs (and is attached to its archive): ``rovers/<name><suffix>``."""
    return f"rovers/{rover_name}{Path(file).suffix}"


def resolved_inputs(sc: Scenario, terrain: TerrainMap) -> dict[str, bytes]:
    """{file name: bytes} of the run's inputs: ``scenario.toml`` (resolved), ``terrain.toml``
    (the terrain the run used, wherever it came from), each external rover's model file under ``rovers/``, and
    ``scenario_original.toml`` (the file as the user wrote it, for provenance only)."""
    data = to_dict(sc)
    data.pop("source", None)
    # the terrain the run used, always: it may come from the scenario's map file, from
    # code (experiments/wedge_random, a sweep's terrain_data) or be the uniform default
    data["terrain_map"] = TERRAIN_FILE
    files: dict[str, bytes] = {TERRAIN_FILE: tomli_w.dumps(_drop_none(terrain.to_dict())).encode()}
    for rover, table in zip(sc.rovers, data["rovers"], strict=True):
        ext = table.get("external")
        if isinstance(ext, dict) and ext.get("file"):
            src = Path(ext["file"])
            src = src if src.is_absolute() else sc.base_dir / src
            name = model_attachment(rover.name, src)
            if src.is_file():
                files[name] = src.read_bytes()
            ext["file"] = name
    files[SCENARIO_FILE] = tomli_w.dumps(_drop_none(data)).encode()
    src = Path(str(sc.source))
    if src.is_file():
        files[ORIGINAL_FILE] = src.read_bytes()
    return files


def write_inputs(files: dict[str, bytes], folder: Path) -> Path:
    """Write :func:`resolved_inputs`' files into ``folder``; returns the scenario's path."""
    from .atomic import write_bytes

    for name, data in files.items():
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes(path, data)
    return folder / SCENARIO_FILE
