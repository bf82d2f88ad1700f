"""``mcr-opt calibrate RAMPS.csv --specimens SPECIMENS.toml -o MATERIAL.toml`` (docs/calibration.md).

Fits one pseudo-modulus per group and mode (paper Eq. 4) and writes MATERIAL.toml plus
two figures, ``<out stem>_fit.png`` and ``<out stem>_residuals.png``, next to the output
(or in ``--figures DIR``). Everything is read and checked before anything is written.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

from ..errors import InputError
from ..fileio import refuse_overwrite
from .data import read_ramps, read_specimens
from .fit import DEFAULT_MAX_ANGLE_DEG, MODELS, calibrate
from .figures import save_fit_figure, save_residual_figure
from .material import write_material


def add_arguments(parser) -> None:
    parser.add_argument("ramps", metavar="RAMPS.csv", help="readings: specimen,mode,repetition,field_mT,angle_deg")
    parser.add_argument("--specimens", metavar="SPECIMENS.toml", required=True,
                        help="one table per specimen: length_mm, diameter_mm, core_diameter_mm, "
                             "magnetization_kA_per_m, group")
    parser.add_argument("-o", "--output", metavar="MATERIAL.toml", required=True, help="material file to write")
    parser.add_argument("--model", choices=MODELS, default="linear",
                        help="Eq. 4 form: linear (the paper's, small angles; default) or large-deflection "
                             "(|m x B| = m B cos q, every angle)")
    parser.add_argument("--max-angle-deg", type=float, default=None,
                        help="use only readings with |angle| up to this (default: "
                             f"{DEFAULT_MAX_ANGLE_DEG['linear']:g} for linear, none for large-deflection)")
    parser.add_argument("--bootstrap", type=int, default=200, metavar="N",
                        help="bootstrap resamples of (specimen, repetition) for the 95%% intervals (0: none)")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    parser.add_argument("--figures", metavar="DIR", default=None,
                        help="folder for <out stem>_fit.png and _residuals.png (default: next to the output)")
    parser.add_argument("--no-figures", action="store_true", help="write no figures")


def run(args) -> int:
    max_angle = args.max_angle_deg
    if max_angle is not None and not (math.isfinite(max_angle) and 0 < max_angle <= 180):
        raise InputError("--max-angle-deg", None, f"must be in (0, 180], got {max_angle}")
    if max_angle is None:
        max_angle = DEFAULT_MAX_ANGLE_DEG[args.model]
    if args.bootstrap < 0 or args.bootstrap > 100000:
        raise InputError("--bootstrap", None, f"must be 0..100000, got {args.bootstrap}")
    if args.seed < 0:
        raise InputError("--seed", None, f"must be >= 0, got {args.seed}")

    out = Path(args.output)
    figures = [] if args.no_figures else [
        (Path(args.figures) if args.figures else out.parent) / f"{out.stem}{tail}"
        for tail in ("_fit.png", "_residuals.png")]
    # no output may replace an input (checked before the fit, which takes seconds)
    refuse_overwrite(out, args.ramps, args.specimens, option="-o")
    for fig in figures:
        refuse_overwrite(fig, args.ramps, args.specimens, out, option="--figures")

    specimens = read_specimens(args.specimens)
    ramps = read_ramps(args.ramps, specimens, specimens_file=args.specimens)
    cal = calibrate(ramps, specimens, model=args.model, max_angle_deg=max_angle,
                    bootstrap=args.bootstrap, seed=args.seed)

    if figures:
        save_fit_figure(cal, figures[0])
        save_residual_figure(cal, figures[1])
    base = out.parent.resolve()
    write_material(out, cal, {"ramps": _relative(args.ramps, base), "specimens": _relative(args.specimens, base)})

    print(summary(cal))
    for name, gr in cal.groups.items():
        if gr.missing:
            print(f"mcr-opt calibrate: warning: group {name!r} lacks {', '.join(gr.missing)}; "
                  "a problem file cannot use it", file=sys.stderr)
    print(f"wrote {out}")
    return 0


def summary(cal) -> str:
    """A plain-text table of the fitted moduli, intervals and fit quality."""
    cut = "none" if cal.max_angle_deg is None else f"{cal.max_angle_deg:g} deg"
    lines = [f"model {cal.model}, cut-off {cut}, bootstrap {cal.bootstrap}",
             f"{'group':<14}{'mode':<10}{'E [kPa]':>11}{'95% CI [kPa]':>24}{'rms [deg]':>10}"
             f"{'used':>7}{'glitch':>7}{'hyst.':>8}"]
    for name, gr in cal.groups.items():
        for mf in (gr.bending, gr.twisting):
            if mf is None:
                continue
            ci = f"[{mf.ci95_Pa[0] / 1e3:.5g}, {mf.ci95_Pa[1] / 1e3:.5g}]"
            lines.append(f"{name:<14}{mf.mode:<10}{mf.modulus_Pa / 1e3:>11.5g}{ci:>24}"
                         f"{mf.rms_residual_deg:>10.3f}{mf.n_used:>7}{mf.n_outliers:>7}"
                         f"{100 * mf.hysteresis_relative:>7.1f}%")
    return "\n".join(lines)


def _relative(path, base: Path) -> str:
    try:
        return os.path.relpath(Path(path).resolve(), base)
    except ValueError:  # another drive (Windows)
        return str(Path(path).resolve())
