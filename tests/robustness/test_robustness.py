"""Robustness report (issue 10): scenario and Monte-Carlo replays of a solution, CLI and API."""

import json
import math

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.rig_conditions import DEFAULT_ROBUST, default_robust_spec, robust_spec_from_sizes
from mcr_opt.robustness.evaluate import draw_conditions, run_conditions
from mcr_opt.robustness.report import short_report
from mcr_opt.replay.chain import design_from_solution
from mcr_opt.solution import load_solution
from problem_text import braided_problem


@pytest.fixture(scope="module")
def solution(tmp_path_factory):
    """A 2-link continuation design, solved once (under a second)."""
    d = tmp_path_factory.mktemp("robust_solve")
    problem = d / "small.toml"
    problem.write_text(braided_problem("small", [(0, 0, 0), (0, 40, 0)], increment_mm=2.5))
    out = d / "out"
    assert main(["solve", str(problem), "-o", str(out), "--starts", "1", "--max-evaluations", "10",
                 "--no-figures", "--no-progress"]) == 0
    return out / "solution.json"


def _strict_json(path):
    def refuse(token):
        raise AssertionError(f"{path}: non-finite {token}")

    return json.loads(path.read_text(), parse_constant=refuse)


def _robustness(solution, out, *extra):
    assert main(["robustness", str(solution), "-o", str(out), "--no-progress", *extra]) == 0
    return _strict_json(out / "robustness.json")


def test_nominal_scenario_is_simulate_metric_and_stray_field_changes_it(solution, tmp_path, capsys):
    doc = _robustness(solution, tmp_path / "rb", "--draws", "0", "--no-figures")
    assert main(["simulate", str(solution), "-o", str(tmp_path / "sim.json")]) == 0
    sim = json.loads((tmp_path / "sim.json").read_text())["metrics"]
    by_label = {s["label"]: s for s in doc["scenarios"]}
    nominal = by_label["nominal"]
    assert nominal["mean_spatial_error_mm"] == pytest.approx(sim["mean_spatial_error_mm"], abs=1e-9)
    assert nominal["step_mean_error_mm"] == pytest.approx(sim["step_mean_error_mm"], abs=1e-9)
    assert nominal["worst_step"] == 1 + int(np.argmax(sim["step_mean_error_mm"]))
    stray = [s for s in doc["scenarios"] if s["label"].startswith("stray")]
    assert len(stray) == 6  # three axes, both signs, at the default 0.5 mT
    assert max(abs(s["mean_spatial_error_mm"] - nominal["mean_spatial_error_mm"]) for s in stray) > 1e-3
    assert doc["spec"]["classes"]["stray_field_mT"] == DEFAULT_ROBUST["stray_field_mT"]
    assert doc["monte_carlo"] is None
    assert not (tmp_path / "rb" / "robustness.png").exists()
    assert "nominal" in (tmp_path / "rb" / "robustness.txt").read_text()


def test_monte_carlo_reproducible_by_seed_and_within_sizes(solution, tmp_path):
    a = _robustness(solution, tmp_path / "a", "--draws", "12", "--seed", "3", "--no-figures")["monte_carlo"]
    b = _robustness(solution, tmp_path / "b", "--draws", "12", "--seed", "3", "--no-figures",
                    "--workers", "1")["monte_carlo"]
    c = _robustness(solution, tmp_path / "c", "--draws", "12", "--seed", "4", "--no-figures")["monte_carlo"]
    assert a["mean_spatial_error_mm"] == b["mean_spatial_error_mm"]  # any number of workers
    assert a["conditions"] == b["conditions"]
    assert a["conditions"] != c["conditions"]
    assert len(a["mean_spatial_error_mm"]) == 12
    e = np.array(a["mean_spatial_error_mm"])
    assert a["median_mm"] == pytest.approx(np.median(e)) and a["worst_mm"] == pytest.approx(e.max())
    assert a["p95_mm"] == pytest.approx(np.percentile(e, 95))
    for cond in a["conditions"]:
        assert max(abs(x) for x in cond["field_offset_T"]) <= DEFAULT_ROBUST["stray_field_mT"] * 1e-3
        assert abs(cond["gain"] - 1) <= DEFAULT_ROBUST["gain"]
        assert max(abs(x) for x in cond["misalignment_rad"]) <= math.radians(DEFAULT_ROBUST["misalignment_deg"])
        assert abs(cond["stiffness_scale"] - 1) <= DEFAULT_ROBUST["stiffness"]
        assert cond["imperfection_rad"] == pytest.approx(math.radians(0.006))  # the default, in every draw
    assert len({cond["imperfection_seed"] for cond in a["conditions"]}) == 12
    # no imperfections when asked for none
    d = _robustness(solution, tmp_path / "d", "--draws", "3", "--imperfection-deg", "0", "--no-figures")
    assert all(cond["imperfection_rad"] == 0 for cond in d["monte_carlo"]["conditions"])
    assert all(s["declared"] for s in d["scenarios"])


def test_draws_are_a_prefix_of_more_draws_and_parallel_equals_serial(solution):
    spec = default_robust_spec()
    assert draw_conditions(spec, 5, 7, 0.006) == draw_conditions(spec, 9, 7, 0.006)[:5]
    design, schedule, path = design_from_solution(load_solution(solution))
    conds = draw_conditions(spec, 4, 1, 0.006)
    serial = run_conditions(design, schedule, path, conds, workers=1)
    pooled = run_conditions(design, schedule, path, conds, workers=2)
    assert [r.mean_error_mm for r in serial] == [r.mean_error_mm for r in pooled]


def test_outputs_complete_and_finite(solution, tmp_path):
    out = tmp_path / "rb"
    doc = _robustness(solution, out, "--draws", "10")
    assert doc["format"] == "mcr-opt/robustness" and doc["version"] == 1
    assert (out / "robustness.png").stat().st_size > 10000
    for s in doc["scenarios"]:
        for key in ("label", "condition", "mean_spatial_error_mm", "step_mean_error_mm", "worst_step",
                    "worst_step_error_mm", "stable_throughout", "max_twist_deg"):
            assert key in s
        assert len(s["step_mean_error_mm"]) == 2
    mc = doc["monte_carlo"]
    for key in ("median_mm", "p95_mm", "worst_mm", "fraction_stable", "mean_spatial_error_mm"):
        assert key in mc
    assert 0 <= mc["fraction_stable"] <= 1
    text = (out / "robustness.txt").read_text()
    assert "Monte-Carlo, 10 draws" in text and "95th percentile" in text
    assert len([line for line in text.splitlines() if line.startswith("stray")]) == 6
    # again without figures: no stale figure left beside the new numbers
    _robustness(solution, out, "--draws", "2", "--no-figures")
    assert sorted(p.name for p in out.iterdir()) == ["robustness.json", "robustness.txt"]


def test_spec_from_solution_then_problem_file(solution, tmp_path):
    doc = json.loads(solution.read_text())
    doc["design"] = {"solver": "ipopt", "robust": {"classes": {"gain": 0.1}, "objective": "worst", "worst_mm": 1.0}}
    own = tmp_path / "own.json"
    own.write_text(json.dumps(doc))
    rb = _robustness(own, tmp_path / "own", "--draws", "2", "--no-figures")
    assert [s["label"] for s in rb["scenarios"] if s["declared"]] == ["nominal", "gain +10 %", "gain -10 %"]
    assert "design.robust" in rb["spec"]["source"]
    # a list of scenarios (the form of docs/file-formats.md) without classes: exactly those, draws within them
    doc["design"]["robust"] = {"scenarios": [{"label": "hot coil", "gain": 1.08}]}
    own.write_text(json.dumps(doc))
    rb = _robustness(own, tmp_path / "listed", "--draws", "3", "--no-figures")
    assert [s["label"] for s in rb["scenarios"] if s["declared"]] == ["nominal", "hot coil"]
    assert all(abs(c["gain"] - 1) <= 0.08 + 1e-12 for c in rb["monte_carlo"]["conditions"])
    # the explicit flag wins over the solution's own spec
    problem = tmp_path / "robust.toml"
    problem.write_text(braided_problem("small", [(0, 0, 0), (0, 40, 0)], tail="[robust]\nstray_field_mT = 1.0\n"))
    rb = _robustness(own, tmp_path / "flag", "--draws", "0", "--no-figures", "--robust-from", str(problem))
    labels = [s["label"] for s in rb["scenarios"] if s["declared"]]
    assert labels[0] == "nominal" and len(labels) == 7 and all("1 mT" in x for x in labels[1:])
    assert rb["spec"]["source"] == str(problem)


def test_short_report_for_solve(solution):
    sol = load_solution(solution)
    design, schedule, path = design_from_solution(sol)
    d, text = short_report(design, schedule, path, draws=4, seed=0)
    metrics = json.loads(solution.read_text())["metrics"]
    assert d["nominal_mm"] == pytest.approx(metrics["mean_spatial_error_mm"], abs=1e-9)
    assert d["worst_scenario_mm"] >= d["nominal_mm"] - 1e-12
    assert d["monte_carlo"]["draws"] == 4 and isinstance(d["stable_in_all_scenarios"], bool)
    assert 2 <= len(text.splitlines()) <= 3 and "worst scenario" in text and "median" in text
    json.dumps(d, allow_nan=False)
    d0, text0 = short_report(design, schedule, path, robust_spec_from_sizes({"gain": 0.05}), draws=0)
    assert d0["monte_carlo"] is None and d0["scenarios"] == 4 and len(text0.splitlines()) == 2


def _bad_solution(solution, tmp_path, mutate):
    doc = json.loads(solution.read_text())
    mutate(doc)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    return p


@pytest.mark.parametrize("case", ["negative_draws", "negative_seed", "imperfection", "malformed", "no_schedule",
                                  "robust_gain", "robust_unknown", "robust_from_without_table", "out_is_file",
                                  "out_holds_other_files", "out_is_input"])
def test_bad_input_exits_2_with_one_line(solution, tmp_path, capsys, case):
    args, expect = [str(solution)], ""
    if case == "negative_draws":
        args, expect = args + ["--draws", "-1"], "--draws"
    elif case == "negative_seed":
        args, expect = args + ["--seed", "-2"], "--seed"
    elif case == "imperfection":
        args, expect = args + ["--imperfection-deg", "-0.1"], "--imperfection-deg"
    elif case == "malformed":
        bad = tmp_path / "bad.json"
        bad.write_text('{"format": "mcr-opt/solution", "version": 1, ')
        args, expect = [str(bad)], "malformed JSON"
    elif case == "no_schedule":
        args, expect = [str(_bad_solution(solution, tmp_path, lambda d: d.pop("schedule")))], "schedule"
    elif case == "robust_gain":
        bad = _bad_solution(solution, tmp_path, lambda d: d.update(design={"robust": {"classes": {"gain": -1}}}))
        args, expect = [str(bad)], "design.robust.classes.gain"
    elif case == "robust_unknown":
        bad = _bad_solution(solution, tmp_path, lambda d: d.update(design={"robust": {"classes": {"wind": 1}}}))
        args, expect = [str(bad)], "design.robust.classes.wind"
    elif case == "robust_from_without_table":
        problem = tmp_path / "plain.toml"
        problem.write_text(braided_problem("small", [(0, 0, 0), (0, 40, 0)]))
        args, expect = args + ["--robust-from", str(problem)], "plain.toml: robust"
    elif case == "out_is_file":
        (tmp_path / "rb").write_text("x")
        expect = "not a folder"
    elif case == "out_holds_other_files":  # e.g. the solve folder: replaced as a unit, so refused
        (tmp_path / "rb").mkdir()
        (tmp_path / "rb" / "solution.json").write_text("{}")
        expect = "holds solution.json"
    out = tmp_path / "rb"
    if case == "out_is_input":
        out, expect = solution, "input file"
    code = main(["robustness", *args, "-o", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and expect in err and "Traceback" not in err
    if case not in ("out_is_file", "out_holds_other_files", "out_is_input"):
        assert not (tmp_path / "rb").exists()
