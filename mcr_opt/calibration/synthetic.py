"""Synthetic characterization ramps from known moduli (paper Sec. II-C, documented as such).

The angles come from the same physics the fit uses (``fit.model_angle``), by default in
its large-deflection form, so a linear fit of these data shows its real small-angle
bias. On top: Gaussian tracking noise, a few glitches tens of degrees off (a tracker that
jumped to the wrong feature), and a little hysteresis (up-ramp readings a fraction
``hysteresis/2`` more compliant than the truth, down-ramp ones as much less).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..fileio import atomic_write_text, toml_value
from .data import COLUMNS, Specimen
from .fit import model_angle, specimen_terms

TABLE_I_KPA = {"unreinforced": (100.0, 100.0, 100.0), "reinforced": (500.0, 500.0, 10000.0)}
CORE_MM = {"unreinforced": 0.0, "reinforced": 1.0}


def ramp_fields_mT(max_mT: float = 25.0) -> np.ndarray:
    """One repetition's fields in time order: -max .. +max (up), then back down.

    Sampled finely near zero (0.025 mT within 0.5 mT, 0.25 mT to 3 mT, then 1 mT): the
    soft specimens do all their bending below 1 mT (unreinforced bending is at 80 degrees
    by 0.5 mT), and a uniform 1 mT ramp would leave only the zero reading under a
    small-angle cut-off.
    """
    half = np.concatenate([np.arange(0.0, 0.5, 0.025), np.arange(0.5, 3.0, 0.25),
                           np.arange(3.0, max_mT + 1e-9, 1.0)])
    half = half[half <= max_mT]
    up = np.concatenate([-half[:0:-1], half])
    return np.concatenate([up, up[-2::-1]])


def make_example(seed: int = 0, moduli_kPa=None, *, model: str = "large-deflection",
                 noise_deg: float = 0.5, glitches_per_ramp: int = 2, glitch_deg=(20.0, 60.0),
                 hysteresis: float = 0.01, n_specimens: int = 3, n_repetitions: int = 3,
                 length_mm: float = 20.0, diameter_mm: float = 2.0, core_mm=None,
                 magnetization_kA_per_m: float = 100.0, max_mT: float = 25.0, groups=None):
    """Specimens and readings for each group and mode: ``(specimens, rows)``.

    ``specimens`` maps names to Specimen; ``rows`` are tuples in RAMPS.csv column order (docs/calibration.md)
    (field in mT, angle in degrees). ``glitches_per_ramp`` readings of each repetition
    are moved by a random signed offset in ``glitch_deg``.
    """
    rng = np.random.default_rng(seed)
    moduli_kPa = dict(TABLE_I_KPA if moduli_kPa is None else moduli_kPa)
    core_mm = dict(CORE_MM if core_mm is None else core_mm)
    fields = ramp_fields_mT(max_mT)
    rising = np.concatenate([[True], np.diff(fields) > 0])
    specimens, rows = {}, []
    for group in (groups or moduli_kPa):
        for mode, modulus_kPa in (("bending", moduli_kPa[group][0]), ("twisting", moduli_kPa[group][2])):
            for k in range(1, n_specimens + 1):
                name = f"{group[0].upper()}-{'bend' if mode == 'bending' else 'twist'}-{k}"
                spec = Specimen(name, group, length_mm * 1e-3, diameter_mm * 1e-3,
                                core_mm.get(group, 0.0) * 1e-3, magnetization_kA_per_m * 1e3)
                specimens[name] = spec
                I, m = specimen_terms(spec, mode)
                g = m * fields * 1e-3 * spec.length_m / I
                compliance = np.where(rising, 1 + hysteresis / 2, 1 - hysteresis / 2) / (modulus_kPa * 1e3)
                for rep in range(1, n_repetitions + 1):
                    angle = np.degrees(model_angle(compliance * g, model))
                    angle = angle + rng.normal(0.0, noise_deg, len(angle))
                    hit = rng.choice(len(angle), glitches_per_ramp, replace=False)
                    angle[hit] += rng.choice([-1.0, 1.0], len(hit)) * rng.uniform(*glitch_deg, len(hit))
                    angle = np.clip(angle, -180.0, 180.0)
                    rows += [(name, mode, rep, float(b), float(a)) for b, a in zip(fields, angle)]
    return specimens, rows


def specimens_toml(specimens: dict[str, Specimen], header: str = "") -> str:
    """SPECIMENS.toml text (lab units) for the given specimens."""
    out = [header] if header else []
    for name, s in specimens.items():
        out += [f"[{name}]", f"group = {toml_value(s.group)}",
                f"length_mm = {toml_value(round(s.length_m * 1e3, 6))}",
                f"diameter_mm = {toml_value(round(s.diameter_m * 1e3, 6))}",
                f"core_diameter_mm = {toml_value(round(s.core_diameter_m * 1e3, 6))}",
                f"magnetization_kA_per_m = {toml_value(round(s.magnetization_A_per_m * 1e-3, 6))}", ""]
    return "\n".join(out)


def ramps_csv(rows) -> str:
    """RAMPS.csv text: the header of docs/calibration.md, then one reading a line."""
    lines = [",".join(COLUMNS)]
    lines += [f"{s},{mode},{rep},{b:.4f},{a:.3f}" for s, mode, rep, b, a in rows]
    return "\n".join(lines) + "\n"


def write_example(folder, seed: int = 0, **kwargs) -> tuple[Path, Path]:
    """Write ``ramps.csv`` and ``specimens.toml`` into ``folder``; returns their paths."""
    folder = Path(folder)
    specimens, rows = make_example(seed, **kwargs)
    header = ("# SYNTHETIC specimens for the example calibration (mcr_opt.calibration.synthetic):\n"
              "# 20 mm x 2 mm, braid core 1 mm (reinforced) or none, M = 100 kA/m, as in paper Sec. II-C.\n")
    ramps, spec = folder / "ramps.csv", folder / "specimens.toml"
    atomic_write_text(ramps, ramps_csv(rows))
    atomic_write_text(spec, specimens_toml(specimens, header))
    return ramps, spec


def linear_bias(max_angle_deg: float) -> float:
    """Rough relative modulus bias of the linear fit on large-deflection data, angles up to
    ``max_angle_deg`` sampled uniformly in field (for the documentation)."""
    a = np.linspace(0, 1, 2001)
    q = model_angle(a, "large-deflection")
    keep = q <= math.radians(max_angle_deg)
    c = np.sum(q[keep] * a[keep]) / np.sum(a[keep] ** 2)  # least-squares slope, truth 1
    return float(1.0 / c - 1.0)
