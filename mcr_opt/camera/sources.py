"""Where frames come from: a folder of image files, a video file or stream, a camera device.

``open_source(spec)``: a whole number is a device index (``cv2.VideoCapture(n)``); an
existing folder is a folder of frames (image files in name order; hidden files, as a
writer's temporary files are, are ignored); anything else is a video file or stream URL
(``rtsp://``, ``http://``, a GStreamer pipeline: whatever OpenCV's VideoCapture opens).

``latest()`` is what a tracker reads: the newest frame (a folder's last file in name
order; a stream's next frame). ``frames()`` is what ``measure`` reads: every frame in order.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from ..errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


class SourceError(Exception):
    """The source is gone or gave no frame."""


class FolderSource:
    def __init__(self, folder):
        self.folder = Path(folder)
        self.label = str(self.folder)

    def names(self) -> list[Path]:
        try:
            entries = os.listdir(self.folder)
        except OSError as exc:
            raise SourceError(f"{self.folder}: {exc.strerror or exc}") from None
        return [self.folder / n for n in sorted(entries)
                if not n.startswith(".") and Path(n).suffix.lower() in IMAGE_SUFFIXES]

    @staticmethod
    def _read(path: Path):
        import cv2

        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SourceError(f"{path}: not an image OpenCV can read")
        return img

    def latest(self):
        """(image, timestamp_s, name) of the last frame in name order; SourceError if none."""
        names = self.names()
        if not names:
            raise SourceError(f"{self.folder}: no frame yet")
        path = names[-1]
        try:
            stamp = path.stat().st_mtime
        except OSError as exc:
            raise SourceError(f"{path}: {exc.strerror or exc}") from None
        return self._read(path), stamp, path.name

    def frames(self):
        for path in self.names():
            yield self._read(path), path.name

    def close(self) -> None:
        pass


class CaptureSource:
    """A camera device or a video file/stream through OpenCV's VideoCapture."""

    def __init__(self, spec):
        import cv2

        self.label = str(spec)
        self.cap = cv2.VideoCapture(spec)
        if not self.cap.isOpened():
            raise SourceError(f"cannot open {spec!r} as a camera or video")
        self.count = 0

    def latest(self):
        ok, img = self.cap.read()
        if not ok or img is None:
            raise SourceError(f"{self.label}: no frame (stream ended or camera lost)")
        self.count += 1
        return img, time.time(), f"{self.label}#{self.count - 1}"

    def frames(self):
        while True:
            ok, img = self.cap.read()
            if not ok or img is None:
                return
            self.count += 1
            yield img, f"frame {self.count - 1}"

    def close(self) -> None:
        self.cap.release()


def open_source(spec: str):
    """A FolderSource or CaptureSource for ``spec`` (see the module's docstring)."""
    text = str(spec).strip()
    if text.isdigit():
        return CaptureSource(int(text))
    if Path(text).is_dir():
        return FolderSource(text)
    return CaptureSource(text)


def open_input(spec, key: str = "FRAMES_OR_VIDEO"):
    """open_source for a command's input: a missing path or unreadable video is InputError."""
    path = Path(spec)
    if not str(spec).strip().isdigit() and "://" not in str(spec) and not path.exists():
        raise InputError(path, None, "not found (a folder of frames or a video file)")
    try:
        return open_source(str(spec))
    except SourceError as exc:
        raise InputError(spec, None, str(exc)) from None
