"""``SIM.json`` (docs/file-formats.md, simulate): a replay's frames and metrics, read once."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .fileio import atomic_write_json, check_array, read_json
from .record import FrozenFields, thawed

FORMAT = "mcr-opt/simulation"
VERSION = 1


@dataclass(frozen=True)
class Simulation(FrozenFields):
    """A replay of a solution's schedule: one frame per row (``points_m`` origin first,
    world frame) and the metrics, read-only; :attr:`document` (what :meth:`save` writes)
    is the source document with the record's frames and metrics."""

    frames: tuple  # of read-only mappings, as in the file
    metrics: dict
    source_document: dict = field(repr=False, compare=False, default_factory=dict)
    file: str = ""

    @property
    def document(self) -> dict:
        """The simulation document of this record (a fresh, writable dict)."""
        return {**thawed(self.source_document), "frames": thawed(self.frames), "metrics": thawed(self.metrics)}

    @classmethod
    def from_document(cls, doc: dict, path) -> "Simulation":
        """Check a simulation document: every frame's ``insertion_m`` and ``points_m``."""
        frames = doc.get("frames")
        if not isinstance(frames, list) or not frames:
            raise InputError(path, "frames", "must be a non-empty list of frames")
        for i, frame in enumerate(frames):
            if not isinstance(frame, dict):
                raise InputError(path, f"frames[{i}]", "must be an object")
            check_array(frame.get("points_m"), path, f"frames[{i}].points_m", (None, 3))
            check_array(frame.get("insertion_m"), path, f"frames[{i}].insertion_m", ())
        metrics = doc.get("metrics", {})
        if not isinstance(metrics, dict):
            raise InputError(path, "metrics", "must be an object")
        return cls(tuple(frames), dict(metrics), doc, str(path))

    def points_m(self, row: int) -> np.ndarray:
        return np.asarray(self.frames[row]["points_m"], dtype=float).reshape(-1, 3)

    def save(self, path) -> None:
        """Write the document (atomically)."""
        atomic_write_json(path, self.document)


def load_simulation(path) -> Simulation:
    """Read a SIM.json written by ``mcr-opt simulate``; bad values raise InputError by key."""
    return Simulation.from_document(read_json(path, FORMAT, VERSION), path)
