"""The README's headline results, pinned: bile_duct and pancreatic_duct solved with the
shipped problem files at default settings (the robust design, 8 starts, seed 0).

The reference (tests/reference/headline.json) was written by ``python
tests/reference/make_headline.py`` from the same command; a change that moves a headline
figure by more than ``TOLERANCE_MM``, or breaks a bound the README promises, fails here.
The solves are deterministic for a seed (starts are ordered by index before the choice),
so the tolerance only absorbs floating-point differences between machines and BLAS builds.
"""

import json
from pathlib import Path

import pytest

from mcr_opt.cli import main

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = json.loads((ROOT / "tests" / "reference" / "headline.json").read_text())
TOLERANCE_MM = 0.10  # nominal and worst-scenario mean errors against the reference
NOMINAL_BOUND_MM = 1.0  # the README's promise for the two ducts
WORST_SCENARIO_BOUND_MM = 2.0


@pytest.mark.parametrize("name", ["bile_duct", "pancreatic_duct"])
def test_headline_design_matches_its_reference(tmp_path, capsys, name):
    out = tmp_path / name
    assert main(["solve", str(ROOT / "problems" / f"{name}.toml"), "-o", str(out), "--no-figures",
                 "--no-progress"]) == 0
    capsys.readouterr()
    sol = json.loads((out / "solution.json").read_text())
    ref = REFERENCE[name]
    m, robust = sol["metrics"], sol["design"]["robust"]
    assert sol["design"]["solver"] == "ipopt" and sol["design"]["field_parametrization"] == "steps"
    assert m["stable_throughout"] and robust["stable_in_all"]
    assert m["max_twist_deg"] <= 5.0
    assert m["mean_spatial_error_mm"] <= NOMINAL_BOUND_MM
    assert robust["worst_mm"] <= WORST_SCENARIO_BOUND_MM
    assert m["mean_spatial_error_mm"] == pytest.approx(ref["mean_spatial_error_mm"], abs=TOLERANCE_MM)
    assert robust["worst_mm"] == pytest.approx(ref["worst_mm"], abs=TOLERANCE_MM)
