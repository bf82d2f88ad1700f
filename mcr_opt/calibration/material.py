"""MATERIAL.toml (docs/calibration.md): writing the calibration, reading moduli for a problem file.

Layout (``format = "mcr-opt/material"``, ``version = 1``)::

    model = "large-deflection"         # the Eq. 4 form the moduli were fitted with
    max_angle_deg = 10.0               # the cut-off (absent: every reading used)
    [groups.reinforced]
    moduli_kPa = [Ex, Ey, Ez]          # Ey = Ex; nan where the mode had no data ...
    ci95_kPa = [[lo, hi], [lo, hi], [lo, hi]]
    missing = ["Ez"]                   # ... and named here
    [groups.reinforced.bending]        # likewise .twisting: the fit behind the modulus
    modulus_kPa, ci95_kPa, bootstrap_percentiles_2_5_97_5_kPa, n_blocks, rms_residual_deg, noise_scale_deg, n_readings, n_used,
    n_outliers, modulus_up_kPa, modulus_down_kPa, slope_up_deg_per_mT,
    slope_down_deg_per_mT, hysteresis_relative, specimens

Readers ignore keys they do not know (keys may be added, docs/file-formats.md).
"""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import InputError
from ..fileio import Section, atomic_write_text, read_toml, toml_value
from ..problem import MODULI_KPA
from .fit import Calibration, ModeFit

FORMAT = "mcr-opt/material"
VERSION = 1
MODULUS_NAMES = ("Ex", "Ey", "Ez")


def _kpa(x):
    return x * 1e-3


def _mode_lines(prefix: str, mf: ModeFit) -> list[str]:
    rows = {
        "modulus_kPa": _kpa(mf.modulus_Pa),
        "ci95_kPa": [_kpa(v) for v in mf.ci95_Pa],  # widened for few blocks, see docs
        "bootstrap_percentiles_2_5_97_5_kPa": [_kpa(v) for v in mf.percentiles_Pa],
        "n_blocks": mf.n_blocks,  # (specimen, repetition) blocks resampled
        "rms_residual_deg": mf.rms_residual_deg,  # over the readings used, glitches left out
        "noise_scale_deg": mf.scale_deg,  # robust (MAD) noise estimate behind the Huber loss
        "n_readings": mf.n_readings,
        "n_used": mf.n_used,  # under the cut-off
        "n_outliers": mf.n_outliers,  # flagged as glitches (> 5 noise scales off)
        "modulus_up_kPa": _kpa(mf.modulus_up_Pa),
        "modulus_down_kPa": _kpa(mf.modulus_down_Pa),
        "slope_up_deg_per_mT": mf.slope_up_deg_per_mT,  # small-field slope, mean over specimens
        "slope_down_deg_per_mT": mf.slope_down_deg_per_mT,
        "hysteresis_relative": mf.hysteresis_relative,  # (up - down) / mean
        "specimens": list(mf.specimens),
    }
    return [f"[{prefix}]"] + [f"{k} = {toml_value(v)}" for k, v in rows.items()] + [""]


def material_text(cal: Calibration, sources: dict[str, str] | None = None) -> str:
    """The MATERIAL.toml text of a calibration."""
    out = ["# Pseudo-moduli from mcr-opt calibrate (paper Eq. 4, K q / L = |m x B|).",
           f"format = {toml_value(FORMAT)}", f"version = {VERSION}",
           f"model = {toml_value(cal.model)}"]
    if cal.max_angle_deg is not None:
        out.append(f"max_angle_deg = {toml_value(float(cal.max_angle_deg))}")
    out += [f"bootstrap = {cal.bootstrap}", f"seed = {cal.seed}"]
    for key, value in (sources or {}).items():
        out.append(f"{key} = {toml_value(str(value))}")
    out.append("")
    for name, gr in cal.groups.items():
        out += [f"[groups.{toml_value(name)}]",
                f"moduli_kPa = {toml_value([_kpa(v) for v in gr.moduli_Pa])}",
                f"ci95_kPa = {toml_value([[_kpa(v) for v in row] for row in gr.ci95_Pa])}"]
        if gr.missing:
            out.append(f"missing = {toml_value(gr.missing)}")
        out.append("")
        for mf in (gr.bending, gr.twisting):
            if mf is not None:
                out += _mode_lines(f"groups.{toml_value(name)}.{mf.mode}", mf)
    return "\n".join(out)


def write_material(path, cal: Calibration, sources: dict[str, str] | None = None) -> None:
    """Write MATERIAL.toml atomically."""
    atomic_write_text(path, material_text(cal, sources))


def load_material_moduli(material_path, group: str, problem_path, key: str):
    """(Ex, Ey, Ez) in kPa of ``group`` in a MATERIAL.toml named by a problem file.

    A missing file is reported against the problem's key; a malformed one against its own
    key; a group that is absent or lacks a modulus (no bending or twisting data) is refused,
    naming it.
    """
    material_path = Path(material_path)
    if not material_path.is_file():
        raise InputError(problem_path, key, f"material file {material_path} not found")
    top = Section(material_path, read_toml(material_path))
    fmt = top.raw("format", None)
    if fmt != FORMAT:
        raise top.error("format", f"must be {FORMAT!r}, got {fmt!r}")
    version = top.number("version", required=True, integer=True)
    if not 1 <= version <= VERSION:
        raise top.error("version", f"must be 1..{VERSION}, got {version}")
    groups = top.sub("groups", required=True)
    if group not in groups.table:
        have = ", ".join(sorted(groups.table)) or "none"
        raise InputError(problem_path, key, f"{material_path} has no group {group!r} (groups: {have}); "
                         "set robot.material_group")
    gsec = groups.sub(group)
    raw = gsec.raw("moduli_kPa", required=True)
    if isinstance(raw, list) and len(raw) == 3:
        lacking = [n for n, v in zip(MODULUS_NAMES, raw) if isinstance(v, float) and math.isnan(v)]
        if lacking:
            raise gsec.error("moduli_kPa", f"group {group!r} lacks {', '.join(lacking)} (no "
                             f"{'twisting' if 'Ez' in lacking else 'bending'} data in the calibration)")
    # the problem file's range for moduli (0.1 kPa .. 100 GPa)
    moduli = gsec.array("moduli_kPa", (3,), min=MODULI_KPA[0], max=MODULI_KPA[1])
    return tuple(float(v) for v in moduli)
