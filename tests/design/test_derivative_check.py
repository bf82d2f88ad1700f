"""IPOPT's own derivative checker on the design NLPs: every Jacobian (and, where the NLP
has exact second derivatives, every Hessian) IPOPT is given agrees with its finite
differences at a design that is not a solution."""

import dataclasses

import numpy as np
import pytest

from mcr_opt.design.formulations import settle
from mcr_opt.design.insertion import InsertionFormulation, InsertionNLP
from mcr_opt.design.residual import ResidualNLP
from mcr_opt.problem_reader import load_problem
from problem_text import braided_problem

CLEAN = "No errors detected by derivative checker."


def _problem(tmp_path, options: dict, links=((0, 0, 0), (0, 35, 0), (0, 50, 0))):
    path = tmp_path / "check.toml"
    path.write_text(braided_problem("check", list(links), increment_mm=5,
                                    tail='[solver]\nformulation = "insertion"\n'))
    problem = settle(load_problem(path))
    return dataclasses.replace(problem, ipopt_options={"print_level": 5, "max_iter": 0, "sb": "yes", **options})


def _start(nlp_sample_dim, seed=4):
    return np.random.default_rng(seed).random(nlp_sample_dim)


def test_stage1_first_and_second_derivatives_pass_ipopts_check(tmp_path, capfd, monkeypatch):
    """The residual NLP with its lifted-pivot stability constraints: exact AD first and
    second derivatives, so IPOPT's second-order check applies."""
    monkeypatch.setenv("MCR_OPT_CACHE", "off")
    # forward differences of O(1) values: step 1e-7 balances truncation (~1e-5 relative
    # on the Hessian) and round-off (~1e-8); IPOPT's default 1e-8 reports round-off
    problem = _problem(tmp_path, {"derivative_test": "second-order", "derivative_test_tol": 1e-4,
                                  "derivative_test_perturbation": 1e-7}, links=((0, 0, 0), (0, 40, 0)))
    nlp = ResidualNLP(problem, 0.05)
    capfd.readouterr()
    nlp.solve(nlp.start(_start(nlp.sample_dim)))
    out = capfd.readouterr().out
    assert "Starting derivative checker" in out, out[-2000:]
    assert CLEAN in out, out[-4000:]


def test_insertion_nlp_jacobian_passes_ipopts_check(tmp_path, capfd):
    """The insertion NLP's model Jacobian (implicit-function sensitivities of the
    continuation, the eigenvalue gradients at every row, the per-link jumps) against
    IPOPT's forward differences. Its Hessian is Gauss-Newton by design, so the check is
    first order. The model's equilibria are solved to 1e-10 torque, so the difference
    step is 1e-6, not IPOPT's 1e-8."""
    problem = _problem(tmp_path, {})
    form = InsertionFormulation(problem)
    theta0 = form.stage1_theta(form.start(_start(form.sample_dim)))
    checked = dataclasses.replace(problem, ipopt_options={"print_level": 5, "max_iter": 0, "sb": "yes",
                                                          "derivative_test": "first-order",
                                                          "derivative_test_perturbation": 1e-6,
                                                          "derivative_test_tol": 2e-3})
    nlp = InsertionNLP(checked, form.fields, form.profile)
    capfd.readouterr()
    nlp.solve(theta0)
    out = capfd.readouterr().out
    assert "Starting derivative checker" in out, out[-2000:]
    assert CLEAN in out, out[-4000:]
