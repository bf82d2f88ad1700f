"""The top-view camera of a simulated rig (``mcr-opt rig-sim --camera``, docs/camera.md).

:class:`CameraSim` renders the simulated plant's robot (:class:`mcr_opt.rig.instrument_sims.Plant`)
into a folder of frames with :class:`~mcr_opt.camera.render.Renderer`: one frame when it
starts (nothing inserted) and one after every move of the inserter, written before the
inserter answers (so the runner's next tracker read sees the robot as the move left it),
each atomically (a hidden temporary name, then a rename). Its camera file comes from a
calibration on rendered checkerboard views, as a lab would make it, so a rehearsal runs the
whole chain: calibration, rendering, tracking, the closed loop.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .render import Degradations, Renderer, calibration_set, replay_centerline_mm

# A rig's light is fixed: mild, steady degradations (a little blur and noise, uneven light,
# a few reflections on the phantom), fresh noise in every frame.
RIG_DEGRADATIONS = Degradations(blur_px=1.0, noise=3.0, exposure=225.0, light_min=0.7, glare_spots=3,
                                glare_on_robot=0, bubbles=0)


class CameraSim:
    def __init__(self, folder, camera_file, path_mm=None, degradations: Degradations = RIG_DEGRADATIONS,
                 seed: int = 0, renderer: Renderer | None = None):
        self.folder = Path(folder)
        self.camera_file = Path(camera_file)
        self.path_mm = None if path_mm is None else np.asarray(path_mm, float)
        self.degradations = degradations
        self.seed = int(seed)
        self.renderer = renderer or Renderer()
        self.count = 0
        self.plant = None

    def prepare(self) -> None:
        """Calibrate the simulated camera (writes the camera file) and empty the frame folder
        of earlier frames."""
        from .calibrate import calibrate

        images, plane, ins = calibration_set(self.renderer)
        model = calibrate(images, [f"view{k}" for k in range(len(images))], 9, 6, 4.0, plane, ins)
        model.write(self.camera_file)
        self.folder.mkdir(parents=True, exist_ok=True)
        for old in self.folder.glob("frame_*.png"):
            old.unlink()

    def attach(self, plant) -> None:
        self.plant = plant
        plant.on_frame = self.render
        self.render(plant)

    def render(self, plant) -> None:
        import cv2

        frame = plant.frame if plant is not None and plant.insertion_m > 0 else None
        centre = np.zeros((0, 3)) if frame is None else replay_centerline_mm(frame, plant.design)
        img = self.renderer.frame(centre, path_mm=self.path_mm, degradations=self.degradations,
                                  seed=self.seed * 100003 + self.count, colour=False)
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:
            raise RuntimeError("PNG encoding failed")
        target = self.folder / f"frame_{self.count:06d}.png"
        tmp = self.folder / f".{target.name}.tmp"
        tmp.write_bytes(buf.tobytes())
        os.replace(tmp, target)
        self.count += 1

    def rig_lines(self, tracker_keys: dict | None = None) -> list[str]:
        """The rig file's ``[tracker]`` table for this camera; ``tracker_keys``: more keys of
        that table (the policy of docs/closed_loop.md)."""
        from ..fileio import toml_value

        return ["[tracker]", f"port = {toml_value(str(self.folder.resolve()))}", 'protocol = "camera"',
                *[f"{k} = {toml_value(v)}" for k, v in (tracker_keys or {}).items()],
                "", "[tracker.options]", f"camera = {toml_value(str(self.camera_file.resolve()))}"]
