"""The ``camera`` tracker: the rig's top-view camera as the closed loop's sensor (docs/camera.md).

In RIG.toml::

    [tracker]
    protocol = "camera"
    port = "frames/"              # a folder of frames, a device index ("0"), or a video/stream URL
    [tracker.options]
    camera = "camera.toml"        # written by mcr-opt camera-calibrate (relative to the rig file)
    max_frame_age_s = 1.0         # optional: an older frame is answered ERR (a stalled camera)

The camera has no serial line: its link (:class:`CameraLink`) opens the frame source and
answers the ``points-v1`` query in-process, tracking the newest frame
(:class:`mcr_opt.camera.track.FrameTracker`) and formatting the answer exactly as a
points-v1 tracker does; :class:`CameraTracker` is :class:`PointsV1Tracker` over it, so the
runner gets the same points (base frame, mm, every 1 mm of arc from the insertion point),
parsed by the same code, with the same ``ERR`` and fault rules. The capture time of the
frame behind each answer is kept as ``last_timestamp`` (seconds, the epoch).
"""

from __future__ import annotations

import time

from ..errors import InputError
from .protocols import PointsV1Tracker, register
from .instrument_sims import PointsTrackerSim
from .transport import DeviceLost, DeviceTimeout


class CameraLink:
    """A frame source and a calibrated tracker behind the ``query``/``send`` calls of a link."""

    def __init__(self, name: str, source: str, options: dict, timeout_s: float):
        from ..camera.model import read_camera
        from ..camera.sources import SourceError, open_source
        from ..camera.track import FrameTracker

        self.name = name
        self.timeout_s = timeout_s
        camera_file = options.get("camera")  # checked, and resolved, by CameraTracker.read_options
        self.max_age_s = options.get("max_frame_age_s")
        self.tracker = FrameTracker(read_camera(camera_file))
        self.tracker.warm_up()  # imports now, not in the middle of a run (a late first answer)
        try:
            self.source = open_source(source)
        except SourceError as exc:
            raise DeviceLost(f"{name}: {exc}") from None
        self._source_error = SourceError
        self.last_timestamp: float | None = None
        self.last_frame: str | None = None

    def send(self, line: str) -> None:
        pass  # the camera takes no commands

    def query(self, line: str) -> str:
        if line.strip() != "POINTS?":
            return "ERR unknown command"
        t0 = time.monotonic()
        try:
            image, stamp, frame = self.source.latest()
        except self._source_error as exc:
            return f"ERR {exc}"
        self.last_timestamp, self.last_frame = stamp, frame
        if self.max_age_s is not None and time.time() - stamp > float(self.max_age_s):
            return f"ERR frame {frame} is {time.time() - stamp:.1f} s old (max_frame_age_s {self.max_age_s})"
        result = self.tracker.track(image)
        if time.monotonic() - t0 > self.timeout_s:
            raise DeviceTimeout(f"{self.name}: tracking frame {frame} took longer than {self.timeout_s} s")
        if not result.ok:
            return f"ERR {frame}: {result.reason}"
        pts = result.points_mm
        return f"OK {len(pts)}" + "".join(f" {x:.4f},{y:.4f},{z:.4f}" for x, y, z in pts)

    def close(self) -> None:
        self.source.close()


@register
class CameraTracker(PointsV1Tracker):
    """``camera``: points-v1 answers from the top-view camera's frames."""

    protocol = "camera"
    option_keys = ("camera", "max_frame_age_s")
    responder = PointsTrackerSim  # --dry-run: no robot in view, "OK 0"

    @classmethod
    def read_options(cls, options: dict, file, key: str) -> dict:
        """At the door (reading the rig file): the camera file must be a readable
        CAMERA.toml (a relative path is relative to the rig file), the frame age a positive
        number. Returns the options with the camera file's path resolved."""
        from pathlib import Path

        from ..camera.model import read_camera
        from ..fileio import check_number

        camera = options.get("camera")
        if not isinstance(camera, str) or not camera.strip():
            raise InputError(file, f"{key}.camera", "is required: the CAMERA.toml from mcr-opt camera-calibrate")
        path = Path(camera) if Path(camera).is_absolute() else Path(file).parent / camera
        read_camera(path)  # InputError names the camera file and its key
        options["camera"] = str(path)
        if "max_frame_age_s" in options:
            options["max_frame_age_s"] = check_number(options["max_frame_age_s"], file, f"{key}.max_frame_age_s",
                                                      min=0, min_exclusive=True)
        return options

    @classmethod
    def open_link(cls, dev, timeout_s: float) -> CameraLink:
        return CameraLink(dev.name, dev.port, dev.options, timeout_s)

    @property
    def last_timestamp(self) -> float | None:
        return getattr(self.link, "last_timestamp", None)
