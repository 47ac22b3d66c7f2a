"""Watching a run: MuJoCo's passive viewer, and offscreen PNG frames (MUJOCO_GL=egl).

Both are monitors of :meth:`rover_mj.sim.Simulation.run` (called every few steps with
the simulation); they only read the plant's model and data.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from .errors import InputError


def has_display() -> bool:
    """True when an X11 or Wayland display is available (the viewer needs one)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class PassiveViewer:
    """MuJoCo's passive viewer, synced about 30 times per simulated second, in real time."""

    def __init__(self, sim, fps: float = 30.0) -> None:
        if not has_display():
            raise InputError("<cli>", "--viewer", "no display (neither DISPLAY nor WAYLAND_DISPLAY "
                             "is set): MuJoCo's viewer needs one. Use --spawn (Rerun), --render DIR "
                             "(offscreen frames) or run under xvfb-run")
        import mujoco.viewer

        self.handle = mujoco.viewer.launch_passive(sim.plant.model, sim.plant.data)
        self.every = max(1, int(round(1.0 / (fps * sim.dt))))
        self.t0 = time.perf_counter()

    def __call__(self, sim) -> None:
        if not self.handle.is_running():
            return
        self.handle.sync()
        lag = sim.plant.t_s - (time.perf_counter() - self.t0)
        if lag > 0:
            time.sleep(lag)  # real time: never faster than the simulation

    def close(self) -> None:
        self.handle.close()


class FrameRenderer:
    """Offscreen frames of the overview camera as PNG files (frame_00000.png, ...)."""

    def __init__(self, sim, out_dir: str | Path, fps: float = 10.0, width: int = 640,
                 height: int = 480) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        import mujoco

        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        try:
            self.renderer = mujoco.Renderer(sim.plant.model, height, width)
        except Exception as exc:  # noqa: BLE001 - no GL context on this machine
            raise InputError("<cli>", "--render", f"offscreen rendering is unavailable "
                             f"(MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {exc}") from None
        self.every = max(1, int(round(1.0 / (fps * sim.dt))))
        self.count = 0

    def __call__(self, sim) -> None:
        from matplotlib.image import imsave

        self.renderer.update_scene(sim.plant.data, camera="overview")
        imsave(self.out / f"frame_{self.count:05d}.png", self.renderer.render())
        self.count += 1

    def close(self) -> None:
        self.renderer.close()
