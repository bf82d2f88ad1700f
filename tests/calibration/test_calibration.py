"""Calibration (paper Eq. 4): recovery of known moduli, intervals, hysteresis, models."""

import math

import numpy as np
import pytest

from mcr_opt.calibration import data, fit
from mcr_opt.calibration.synthetic import TABLE_I_KPA, make_example

RECOVERY_TOL = 0.02  # the bar: every fitted modulus within 2 % of the truth


def to_ramps(rows):
    """Ramps straight from generated rows (what read_ramps would return for them)."""
    spec = np.array([r[0] for r in rows], dtype=object)
    rep = np.array([r[2] for r in rows])
    B = np.array([r[3] for r in rows]) * 1e-3
    return data.Ramps("ramps.csv", spec, np.array([r[1] for r in rows], dtype=object), rep, B,
                      np.radians([r[4] for r in rows]), data._rising(spec, rep, B),
                      np.arange(len(rows)) + 2)


def truth_of(group, mode, moduli=TABLE_I_KPA):
    return moduli[group][0 if mode == "bending" else 2]


@pytest.fixture(scope="module")
def example():
    specimens, rows = make_example(seed=7)
    return specimens, to_ramps(rows)


def test_model_angle_solves_the_torque_balance():
    a = np.array([-40.0, -1.0, -1e-3, 0.0, 1e-3, 0.5, 8.0, 40.0])
    q = fit.model_angle(a, "large-deflection")
    np.testing.assert_allclose(q - a * np.cos(q), 0.0, atol=1e-13)
    assert np.all(np.abs(q) < math.pi / 2) and np.all(np.sign(q) == np.sign(a))
    assert q[4] == pytest.approx(1e-3, rel=1e-6)  # small angles: the paper's linear Eq. 4
    # dq/da against a finite difference
    h = 1e-7
    fd = (fit.model_angle(a + h, "large-deflection") - fit.model_angle(a - h, "large-deflection")) / (2 * h)
    np.testing.assert_allclose(fit.model_slope(a, q, "large-deflection"), fd, rtol=1e-5)


def test_specimen_terms_follow_the_contract():
    s = data.Specimen("s", "reinforced", 0.02, 2e-3, 1e-3, 1e5)
    I, m = fit.specimen_terms(s, "bending")
    assert I == pytest.approx(math.pi * 2e-3**4 / 64)
    assert m == pytest.approx(1e5 * math.pi * (4e-6 - 1e-6) / 4 * 0.02)
    assert fit.specimen_terms(s, "twisting")[0] == pytest.approx(2 * I)


def test_irls_matches_cvxpy(example):
    specimens, ramps = example
    for name in ("R-bend-1", "U-twist-2"):
        sel = ramps.specimen == name
        I, m = fit.specimen_terms(specimens[name], ramps.mode[sel][0])
        g = m * ramps.field_T[sel] * 0.02 / I
        for model in fit.MODELS:
            a = fit.huber_fit(g, ramps.angle_rad[sel], model, "cvxpy").compliance
            b = fit.huber_fit(g, ramps.angle_rad[sel], model, "irls").compliance
            assert b == pytest.approx(a, rel=1e-6), (name, model)


def test_large_deflection_recovers_every_modulus_within_2_percent(example):
    specimens, ramps = example
    cal = fit.calibrate(ramps, specimens, model="large-deflection", bootstrap=50, seed=1)
    assert set(cal.groups) == {"reinforced", "unreinforced"}
    for group, gr in cal.groups.items():
        truth = TABLE_I_KPA[group]
        np.testing.assert_allclose(np.array(gr.moduli_Pa) / 1e3, truth, rtol=RECOVERY_TOL)
        for mf in (gr.bending, gr.twisting):
            # every glitch (2 per ramp, 20-60 deg) is flagged, nothing else
            assert mf.n_outliers == 2 * 9
            assert mf.rms_residual_deg == pytest.approx(0.5, rel=0.1)
            lo, hi = mf.ci95_Pa
            assert lo < mf.modulus_Pa < hi and (hi - lo) / mf.modulus_Pa < 0.03


def test_linear_fit_is_biased_where_angles_are_large(example):
    """The paper's linear Eq. 4 reads a stiffer material as the cut-off grows; the
    large-deflection form does not."""
    specimens, ramps = example
    wide = fit.calibrate(ramps, specimens, model="linear", max_angle_deg=30, bootstrap=0)
    bias = wide.groups["unreinforced"].bending.modulus_Pa / 100e3 - 1
    assert bias > 0.05  # cos(30 deg) = 0.87 at the edge of the fit
    narrow = fit.calibrate(ramps, specimens, model="linear", max_angle_deg=10, bootstrap=0)
    assert abs(narrow.groups["unreinforced"].bending.modulus_Pa / 100e3 - 1) < bias / 2
    # linear data are recovered by the linear fit at any cut-off
    specimens_l, rows_l = make_example(seed=3, model="linear", groups=["reinforced"])
    lin = fit.calibrate(to_ramps(rows_l), specimens_l, model="linear", max_angle_deg=60, bootstrap=0)
    np.testing.assert_allclose(np.array(lin.groups["reinforced"].moduli_Pa) / 1e3, (500, 500, 10000),
                               rtol=RECOVERY_TOL)


def test_interval_covers_the_truth_in_most_seeded_trials():
    covered = []
    for trial in range(20):
        specimens, rows = make_example(seed=1000 + trial, groups=["unreinforced"], max_mT=10)
        rows = [r for r in rows if r[1] == "twisting"]
        # the fast IRLS main fit (test_irls_matches_cvxpy shows it is the same estimate)
        cal = fit.calibrate(to_ramps(rows), specimens, model="large-deflection", bootstrap=100,
                            seed=trial, solver="irls")
        lo, hi = cal.groups["unreinforced"].twisting.ci95_Pa
        covered.append(lo <= 100e3 <= hi)
    assert np.mean(covered) >= 0.8, covered


@pytest.mark.parametrize("hysteresis", [0.0, 0.10])
def test_hysteresis_shows_in_up_and_down_slopes(hysteresis):
    specimens, rows = make_example(seed=11, hysteresis=hysteresis, groups=["reinforced"])
    cal = fit.calibrate(to_ramps(rows), specimens, model="large-deflection", bootstrap=0)
    for mf in (cal.groups["reinforced"].bending, cal.groups["reinforced"].twisting):
        assert mf.hysteresis_relative == pytest.approx(hysteresis, abs=0.025), mf.mode
        assert mf.slope_up_deg_per_mT > 0 and mf.modulus_up_Pa > 0
        if hysteresis:
            assert mf.modulus_up_Pa < mf.modulus_down_Pa  # up-ramp readings are the compliant ones


def test_bootstrap_is_reproducible(example):
    specimens, ramps = example
    a = fit.calibrate(ramps, specimens, model="linear", bootstrap=30, seed=5, solver="irls")
    b = fit.calibrate(ramps, specimens, model="linear", bootstrap=30, seed=5, solver="irls")
    assert a.groups["reinforced"].ci95_Pa == b.groups["reinforced"].ci95_Pa
