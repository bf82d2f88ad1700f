"""IPOPT options: our defaults, then the problem's ``[solver] options`` over them, unchanged."""

from __future__ import annotations

IPOPT_DEFAULTS = {"print_level": 0, "max_iter": 500, "tol": 1e-9, "acceptable_tol": 1e-6,
                  "sb": "yes", "mu_strategy": "adaptive"}


def ipopt_options(problem, **ours) -> dict:
    """``nlpsol`` options: {**IPOPT_DEFAULTS, **ours, **user}, merged, never updated in place."""
    # a trial point the model refuses (NaN: its replay left the branch) is IPOPT's cue to cut
    # the step, not news for the user: CasADi's per-evaluation warning stays quiet
    return {"ipopt": {**IPOPT_DEFAULTS, **ours, **problem.ipopt_options}, "print_time": False,
            "show_eval_warnings": False}
