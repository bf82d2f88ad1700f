"""The ``transcription`` formulation: its equalities against the replay's equilibria (an
independent solver of the same chain), IPOPT's derivative checker on its exact first
and second derivatives, and a solve whose replay follows the transcribed rows."""

import dataclasses

import numpy as np
import pytest

from design_problems import small
from mcr_opt.design.formulations import FORMULATIONS
from mcr_opt.design.transcription import TranscriptionFormulation, TranscriptionNLP

CLEAN = "No errors detected by derivative checker."


@pytest.fixture
def problem(tmp_path, monkeypatch):
    monkeypatch.setenv("MCR_OPT_CACHE", "off")
    return small(tmp_path, formulation="transcription")


def _start(form, seed=1):
    return form.stage1_theta(form.start(np.random.default_rng(seed).random(form.sample_dim)))


def test_registered():
    assert FORMULATIONS["transcription"] is TranscriptionFormulation


def test_equalities_vanish_at_the_replays_rows(problem):
    """At a design's replay the equilibrium and lifted-pivot equalities are zero (to the
    replay's own gradient tolerance), and the replay's rows are stable with the margin
    there exactly where the transcription's pivots are positive."""
    form = TranscriptionFormulation(problem)
    nlp = form.transcription
    theta = _start(form)
    x, ev = nlp.initial_guess(theta)
    assert ev.replay.stable_throughout and ev.replay.all_converged
    g = nlp_constraints(nlp, x, theta)
    n_eq = sum(60 * r - 10 for r in nlp.rows)
    assert np.max(np.abs(g[:n_eq])) < 1e-8
    # the pivots' sign against numpy's eigenvalues of the replay's Hessian (independent)
    for r, off in nlp.layout:
        pivots = np.concatenate([x[off + 60 * i + 15:off + 60 * i + 18] for i in range(r)])
        assert np.all(pivots > 0.01) == (ev.replay.frames[r - 1].min_hessian_eig > nlp.margin)
    # a perturbed row is not an equilibrium
    x_bad = x.copy()
    x_bad[nlp.layout[-1][1]] += 0.05  # the last row's first joint
    assert np.max(np.abs(nlp_constraints(nlp, x_bad, theta)[:n_eq])) > 1e-3


def nlp_constraints(nlp, x, theta):
    """g(x) of the built solver (its own constraint Function, as IPOPT evaluates it)."""
    gauge = theta[[nlp.gauge]] if nlp.gauge is not None else []
    return np.array(nlp.solver.get_function("nlp_g")(x, gauge)).reshape(-1)


def test_exact_derivatives_pass_ipopts_check(problem, capfd):
    """The Jacobians (CasADi's AD) against IPOPT's finite differences at the replay of a
    design that is not a solution. The step is 1e-6: the path residuals are differences
    of O(10) numbers, so at IPOPT's 1e-8 round-off dominates the small gradient entries."""
    form = TranscriptionFormulation(problem)
    theta = _start(form, seed=3)
    checked = dataclasses.replace(problem, ipopt_options={
        "print_level": 5, "max_iter": 0, "sb": "yes", "derivative_test": "first-order",
        "derivative_test_tol": 2e-3, "derivative_test_perturbation": 1e-6})
    nlp = TranscriptionNLP(checked, form.fields, form.profile)
    capfd.readouterr()
    nlp.solve(theta)
    out = capfd.readouterr().out
    assert "Starting derivative checker" in out, out[-2000:]
    assert CLEAN in out, out[-4000:]


def test_exact_hessian_matches_differences_of_the_lagrangian_gradient(problem):
    """The Hessian of the Lagrangian IPOPT is given against central differences of the
    Lagrangian's gradient, along random directions, with random multipliers. (IPOPT's
    own second-order checker differentiates every constraint separately: minutes.)"""
    form = TranscriptionFormulation(problem)
    nlp = form.transcription
    x, _ = nlp.initial_guess(_start(form, seed=3))
    rng = np.random.default_rng(0)
    lam = rng.normal(size=len(nlp.lbg))
    gauge = [0.1] if nlp.gauge is not None else []
    grad = nlp.solver.get_function("nlp_grad")
    hess = np.array(nlp.solver.get_function("nlp_hess_l")(x, gauge, 1.0, lam).full())
    hess = hess + hess.T - np.diag(np.diag(hess))  # one triangle is stored
    for _ in range(3):
        v = rng.normal(size=len(x))
        h = 1e-5
        diff = (np.array(grad(x + h * v, gauge, 1.0, lam)[2]).reshape(-1)
                - np.array(grad(x - h * v, gauge, 1.0, lam)[2]).reshape(-1)) / (2 * h)
        assert np.allclose(hess @ v, diff, rtol=1e-5, atol=1e-5 * np.max(np.abs(diff)))


def test_solve_converges_on_the_continuations_branch(problem):
    """IPOPT converges from a stage-1 start, and the replay of the design (the rig's
    continuation) reproduces the transcribed rows: the NLP stayed on its branch."""
    form = TranscriptionFormulation(problem)
    start = form.start(np.random.default_rng(0).random(form.sample_dim))
    result = form.solve(start)
    # the stopping rules are insertion's (acceptable after 3 iterates within 1e-2), so
    # a solve ends at Solved_To_Acceptable_Level or Solve_Succeeded: IPOPT's success flag
    assert result.converged, result.status
    assert result.info["branch_deviation_deg"] < 1e-3
    replay = form.transcription.model.evaluate(result.variables).replay
    assert replay.stable_throughout
    assert min(f.min_hessian_eig for f in replay.frames) >= form.transcription.margin - 1e-9
