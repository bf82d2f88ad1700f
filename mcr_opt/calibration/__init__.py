"""Calibration (paper Sec. II-C, Eq. 4): pseudo-moduli from bending and twisting ramps.

``data`` reads RAMPS.csv and SPECIMENS.toml (docs/calibration.md), ``fit`` holds the physics and
the robust fits, ``material`` writes and reads MATERIAL.toml, ``figures`` draws Fig. 3-like
plots, ``synthetic`` generates example ramps from known moduli, ``command`` is the CLI.
"""
