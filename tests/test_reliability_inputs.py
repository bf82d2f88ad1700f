"""Issue 12, inputs and outputs: no command writes over its input, an output folder is
written as a unit, no NaN in JSON, no runaway input (ranges, degenerate centerlines,
memory), IPOPT options checked at the door, problem.py below planning and calibration."""

import ast
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.errors import InputError, OutputError
from mcr_opt.fileio import OutputFolder, atomic_write_json, refuse_overwrite
from mcr_opt.design.formulations import settle
from mcr_opt.problem_reader import load_problem
from problem_text import braided_problem

ROOT = Path(__file__).resolve().parents[1]
TINY = braided_problem("t", [(0, 0, 0), (0, 30, 0)], increment_mm=5,
                       tail='[solver]\nformulation = "residual"\nstarts = 1\n')


def _err(capsys) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


def _solve(tmp_path, out, *extra, text=TINY):
    prob = tmp_path / "p.toml"
    prob.write_text(text)
    return main(["solve", str(prob), "-o", str(out), "--no-progress", "--starts", "1", *extra])


def _staging_left(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if p.name.endswith(".mcr-tmp") or p.name.endswith(".tmp")]


# ----------------------------------------------------------------------------- same path
def _centerline_csv(path: Path) -> Path:
    s = np.linspace(0, 60, 61)
    path.write_text("x_mm,y_mm,z_mm\n" + "".join(f"0,{0.002 * z * z:.6f},{z:.6f}\n" for z in s))
    return path


def _assert_refused(capsys, argv, output, inp, before: bytes):
    code = main(argv)
    err = _err(capsys)
    assert code == 2, err
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert str(output) in err[0] and str(inp) in err[0], err[0]
    assert Path(inp).read_bytes() == before


def test_plan_refuses_to_write_over_its_centerline(tmp_path, capsys):
    csv = _centerline_csv(tmp_path / "c.csv")
    before = csv.read_bytes()
    base = ["plan", str(csv), "--links", "5", "--link-length-mm", "10", "--moduli-kPa", "500", "500", "10000"]
    _assert_refused(capsys, base + ["-o", str(csv)], csv, csv, before)
    # the figure too, and through another spelling of the same path
    other = tmp_path / "sub" / ".." / "c.csv"
    (tmp_path / "sub").mkdir()
    _assert_refused(capsys, base + ["-o", str(tmp_path / "p.toml"), "--figure", str(other)], other, csv, before)
    assert not (tmp_path / "p.toml").exists()


def test_plan_refuses_its_problem_file_as_output(tmp_path, capsys):
    csv = _centerline_csv(tmp_path / "c.csv")
    prob = tmp_path / "p.toml"
    prob.write_text(TINY)
    before = prob.read_bytes()
    _assert_refused(capsys, ["plan", str(csv), "--problem", str(prob), "-o", str(prob)], prob, prob, before)


def test_calibrate_refuses_to_write_over_ramps_or_specimens(tmp_path, capsys):
    from mcr_opt.calibration.synthetic import write_example

    ramps, specs = write_example(tmp_path, seed=2)
    for victim in (ramps, specs):
        before = victim.read_bytes()
        _assert_refused(capsys, ["calibrate", str(ramps), "--specimens", str(specs), "-o", str(victim),
                                 "--no-figures", "--bootstrap", "0"], victim, victim, before)


def test_coil_fit_refuses_to_write_over_its_readings_even_by_hard_link(tmp_path, capsys):
    rng = np.random.default_rng(0)
    currents = rng.uniform(-5, 5, (12, 3))
    fields = currents * 2.0
    csv = tmp_path / "m.csv"
    csv.write_text("I_x_A,I_y_A,I_z_A,B_x_mT,B_y_mT,B_z_mT\n"
                   + "".join(",".join(f"{v:.6f}" for v in (*i, *b)) + "\n" for i, b in zip(currents, fields)))
    before = csv.read_bytes()
    _assert_refused(capsys, ["coil-fit", str(csv), "-o", str(csv)], csv, csv, before)
    link = tmp_path / "alias.csv"
    os.link(csv, link)
    _assert_refused(capsys, ["coil-fit", str(csv), "-o", str(link)], link, csv, before)
    assert main(["coil-fit", str(csv), "-o", str(tmp_path / "coil.toml")]) == 0


def test_refuse_overwrite_helper(tmp_path):
    a = tmp_path / "a.json"
    a.write_text("{}")
    (tmp_path / "l.json").symlink_to(a)
    for same in (a, tmp_path / "l.json", tmp_path / "." / "a.json"):
        with pytest.raises(InputError) as info:
            refuse_overwrite(same, None, tmp_path / "other.json", a, option="-o")
        assert str(same) in str(info.value) and str(a) in str(info.value) and "-o" in str(info.value)
    refuse_overwrite(tmp_path / "b.json", a, None)  # different files: fine
    refuse_overwrite(tmp_path / "new.json", tmp_path / "missing.json")  # neither exists: fine


# ----------------------------------------------------------------------------- output folder
def test_output_folder_replaced_as_a_unit(tmp_path):
    out = tmp_path / "out"
    folder = OutputFolder(out, owned=("*.txt",))
    assert not out.exists() and _staging_left(tmp_path) == []  # the probe leaves nothing
    with folder.staging() as tmp:
        (tmp / "a.txt").write_text("one")
        (tmp / "b.txt").write_text("one")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "b.txt"]
    with pytest.raises(RuntimeError):
        with OutputFolder(out, owned=("*.txt",)).staging() as tmp:
            (tmp / "a.txt").write_text("two")
            raise RuntimeError("killed between files")
    assert (out / "a.txt").read_text() == "one" and (out / "b.txt").read_text() == "one"
    with OutputFolder(out, owned=("*.txt",)).staging() as tmp:
        (tmp / "a.txt").write_text("three")  # a run that writes only a.txt: b.txt goes
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"] and (out / "a.txt").read_text() == "three"
    assert _staging_left(tmp_path) == []
    assert oct(out.stat().st_mode & 0o777) == oct(0o777 & ~_umask())


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_output_folder_refuses_foreign_files_and_files_in_the_way(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.md").write_text("mine")
    with pytest.raises(InputError, match="notes.md"):
        OutputFolder(out, owned=("solution.json",))
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        OutputFolder(tmp_path / "file")
    with pytest.raises(InputError, match="cannot"):
        OutputFolder(tmp_path / "file" / "out")  # the parent is a file: not writable
    assert (out / "notes.md").read_text() == "mine"


def test_output_folder_removes_staging_of_dead_processes_only(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = tmp_path / f".out.{dead}.abc.mcr-tmp"
    stale.mkdir()
    (stale / "solution.json").write_text("{}")
    alive = tmp_path / f".out.{os.getppid()}.abc.mcr-tmp"  # a live process's (our parent's)
    alive.mkdir()
    OutputFolder(tmp_path / "out")
    assert not stale.exists() and alive.exists()


def test_solve_killed_between_files_keeps_previous_solution(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    assert _solve(tmp_path, out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"solution.json", "report.txt", "shapes.png"} <= set(before)

    from mcr_opt.design import figures

    def killed(*args, **kwargs):
        raise RuntimeError("killed while drawing")

    monkeypatch.setattr(figures, "magnetization_figure", killed)
    capsys.readouterr()
    code = _solve(tmp_path, out, "--seed", "7")
    err = _err(capsys)
    assert code == 1 and len(err) == 1 and "killed while drawing" in err[0]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert _staging_left(tmp_path) == [] and _staging_left(out) == []


def test_solve_refuses_unwritable_or_foreign_folder_before_computing(tmp_path, capsys, monkeypatch):
    from mcr_opt.design import multistart

    def must_not_run(*args, **kwargs):
        raise AssertionError("the solve started before the output folder was checked")

    monkeypatch.setattr(multistart, "multistart", must_not_run)
    (tmp_path / "plain").write_text("x")
    targets = [tmp_path / "plain" / "out"]  # parent is a file
    if Path("/proc/self").is_dir():
        targets.append(Path("/proc/mcr-opt-test-out"))  # read-only for root too
    for target in targets:
        code = _solve(tmp_path, target, "--no-figures")
        err = _err(capsys)
        assert code == 2 and len(err) == 1 and str(target) in err[0], err
    foreign = tmp_path / "out"
    foreign.mkdir()
    (foreign / "sim.json").write_text("{}")
    code = _solve(tmp_path, foreign, "--no-figures")
    err = _err(capsys)
    assert code == 2 and len(err) == 1 and "sim.json" in err[0], err
    assert (foreign / "sim.json").read_text() == "{}"


# ----------------------------------------------------------------------------- NaN
def test_json_writer_refuses_nan_naming_the_key(tmp_path):
    target = tmp_path / "x.json"
    for doc, key in (({"steps": [{"field_T": [0.0, float("nan"), 0.0]}]}, "steps[0].field_T[1]"),
                     ({"a": {"b": np.array([[1.0, np.inf]])}}, "a.b[0][1]"),
                     ({"m": np.float64("-inf")}, "m")):
        with pytest.raises(OutputError) as info:
            atomic_write_json(target, doc)
        assert str(target) in str(info.value) and f": {key}:" in str(info.value), str(info.value)
        assert not target.exists() and list(tmp_path.iterdir()) == []
    atomic_write_json(target, {"ok": [1.0, np.float32(2.0), True, None]})
    assert json.loads(target.read_text()) == {"ok": [1.0, 2.0, True, None]}


def test_solve_with_a_nan_in_the_solution_exits_1_and_writes_nothing(tmp_path, capsys, monkeypatch):
    import mcr_opt.solution as solution_module

    real = solution_module.build_solution

    def poisoned(*args, **kwargs):
        doc = real(*args, **kwargs)
        doc["metrics"]["mean_spatial_error_mm"] = float("nan")
        return doc

    monkeypatch.setattr(solution_module, "build_solution", poisoned)
    out = tmp_path / "out"
    code = _solve(tmp_path, out, "--no-figures")
    err = _err(capsys)
    assert code == 1 and len(err) == 1, err
    assert "solution.json" in err[0] and "metrics.mean_spatial_error_mm" in err[0] and "nan" in err[0]
    assert not out.exists() and _staging_left(tmp_path) == []


def test_solution_written_is_strict_json(tmp_path):
    out = tmp_path / "out"
    assert _solve(tmp_path, out, "--no-figures") == 0

    def no_constants(name):
        raise ValueError(f"non-finite {name} in solution.json")

    json.loads((out / "solution.json").read_text(), parse_constant=no_constants)


# ----------------------------------------------------------------------------- ranges
RANGES = [
    ("link_length", "robot.link_length_mm", "link_length_mm = 10", "link_length_mm = 1e6"),
    ("link_length_small", "robot.link_length_mm", "link_length_mm = 10", "link_length_mm = 0.01"),
    ("diameter", "robot.diameter_mm", "diameter_mm = 2.0", "diameter_mm = 100"),
    ("magnetization", "robot.magnetization_kA_per_m", "magnetization_kA_per_m = 100",
     "magnetization_kA_per_m = 1e5"),
    ("moduli_huge", "robot.moduli_kPa", "moduli_kPa = [500, 500, 10000]", "moduli_kPa = [500, 500, 1e12]"),
    ("moduli_tiny", "robot.moduli_kPa", "moduli_kPa = [500, 500, 10000]", "moduli_kPa = [0.001, 500, 10000]"),
    ("field_1e6_T", "field.max_mT", "[path]", "[field]\nmax_mT = 1e9\n[path]"),
    ("max_change_zero", "field.max_change_mT_per_row", "[path]", "[field]\nmax_change_mT_per_row = 0\n[path]"),
    ("max_change_above_limit", "field.max_change_mT_per_row", "[path]",
     "[field]\nmax_mT = 10\nmax_change_mT_per_row = 20\n[path]"),
    ("parametrization", "field.parametrization", "[path]", '[field]\nparametrization = "spline"\n[path]'),
    ("origin", "base_frame.origin_mm", "[path]", "[base_frame]\norigin_mm = [0, 0, 1e8]\n[path]"),
    ("increment_tiny", "insertion.increment_mm", "increment_mm = 5", "increment_mm = 0.001"),
    ("increment_long", "insertion.increment_mm", "increment_mm = 5", "increment_mm = 20"),
    ("rate", "insertion.rate_hz", "increment_mm = 5", "increment_mm = 5\nrate_hz = 1000"),
    ("rate_slow", "insertion.rate_hz", "increment_mm = 5", "increment_mm = 5\nrate_hz = 0.001"),
    ("starts", "solver.starts", "starts = 1", "starts = 100000"),
    ("seed", "solver.seed", "starts = 1", "starts = 1\nseed = 1e20"),
    ("tolerance", "path.centerline_tolerance_deg", "[insertion]", "centerline_tolerance_deg = 1000\n[insertion]"),
    ("ipopt_unknown", "solver.options.max_iterations", "starts = 1", "starts = 1\noptions = {max_iterations = 5}"),
    ("ipopt_type", "solver.options.tol", "starts = 1", 'starts = 1\noptions = {tol = "small"}'),
    ("ipopt_int", "solver.options.max_iter", "starts = 1", "starts = 1\noptions = {max_iter = 2.5}"),
    ("ipopt_range", "solver.options.tol", "starts = 1", "starts = 1\noptions = {tol = -1}"),
    ("ipopt_setting", "solver.options.mu_strategy", "starts = 1",
     'starts = 1\noptions = {mu_strategy = "fast"}'),
    ("ipopt_bool", "solver.options.sb", "starts = 1", "starts = 1\noptions = {sb = true}"),
    ("robust_empty", "robust", "[solver]", "[robust]\n[solver]"),
]


@pytest.mark.parametrize("label,key,old,new", RANGES, ids=[r[0] for r in RANGES])
def test_out_of_range_problem_keys_exit_2_naming_the_key(tmp_path, capsys, label, key, old, new):
    assert old in TINY
    out = tmp_path / "out"
    prob = tmp_path / "p.toml"
    prob.write_text(TINY.replace(old, new, 1))
    code = main(["solve", str(prob), "-o", str(out), "--no-progress"])
    err = _err(capsys)
    assert code == 2, err
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert f"p.toml: {key}" in err[0], err[0]
    assert not out.exists()


def test_good_ipopt_options_pass_and_ipopt_prints_nothing(tmp_path, capfd):
    prob = tmp_path / "p.toml"
    prob.write_text(TINY.replace("starts = 1", 'starts = 1\noptions = {max_iter = 50, tol = 1e-8, '
                                               'mu_strategy = "monotone"}'))
    problem = load_problem(prob)
    assert problem.ipopt_options == {"max_iter": 50, "tol": 1e-8, "mu_strategy": "monotone"}
    prob.write_text(TINY.replace("starts = 1", 'starts = 1\noptions = {mu_strategy = "fast"}'))
    with pytest.raises(InputError):
        load_problem(prob)
    assert capfd.readouterr().out == ""  # IPOPT's complaint was captured, not printed


def test_field_keys_and_override(tmp_path, capsys):
    prob = tmp_path / "p.toml"
    prob.write_text(TINY.replace("[path]", '[field]\nmax_mT = 20\nparametrization = "rows"\n'
                                           "max_change_mT_per_row = 1.5\n[path]"))
    p = load_problem(prob)
    assert (p.field_parametrization, p.max_field_change_T) == ("rows", pytest.approx(1.5e-3))
    assert load_problem(prob, {"field_parametrization": "steps"}).field_parametrization == "steps"
    prob.write_text(TINY.replace("[path]", "[field]\nmax_mT = 1.0\n[path]"))
    p = load_problem(prob)  # the default change (2 mT) is clipped to a smaller coil limit
    assert (p.field_parametrization, p.max_field_change_T) == (None, pytest.approx(1e-3))
    assert not p.robust.declared  # no [robust]: designed against the default rig-error table
    assert settle(p).field_parametrization == "steps"  # the design's default, filled in at its door
    with pytest.raises(InputError, match="--field"):
        settle(load_problem(prob, {"field_parametrization": "spline"}), {"field_parametrization": "--field"})
    with pytest.raises(InputError, match="--starts"):
        load_problem(prob, {"starts": 10**9})
    with pytest.raises(SystemExit) as info:  # argparse's own refusal of a choice
        main(["solve", str(prob), "-o", str(tmp_path / "o"), "--field", "spline"])
    assert info.value.code == 2 and "--field" in capsys.readouterr().err


def test_robust_table_is_read_by_rig_errors(tmp_path):
    from mcr_opt.rig_conditions import RobustSpec

    prob = tmp_path / "p.toml"
    prob.write_text(TINY.replace("[solver]", "[robust]\nstray_field_mT = 0.5\n[solver]"))
    spec = load_problem(prob).robust
    assert isinstance(spec, RobustSpec) and len(spec.classes) == 1


def test_robust_nominal_on_purpose(tmp_path):
    """``[robust] nominal = true`` alone: a nominal design; beside an error size, or false, refused by key."""
    prob = tmp_path / "p.toml"
    prob.write_text(TINY.replace("[solver]", "[robust]\nnominal = true\n[solver]"))
    assert load_problem(prob).robust is None
    for body, key in (("nominal = true\nstray_field_mT = 0.5", "robust.stray_field_mT"),
                      ("nominal = false", "robust.nominal")):
        prob.write_text(TINY.replace("[solver]", f"[robust]\n{body}\n[solver]"))
        with pytest.raises(InputError) as err:
            load_problem(prob)
        assert err.value.key == key


def test_material_file_moduli_out_of_range(tmp_path, capsys):
    material = tmp_path / "m.toml"
    material.write_text('format = "mcr-opt/material"\nversion = 1\n[groups.reinforced]\n'
                        "moduli_kPa = [500, 500, 1e15]\n")
    text = TINY.replace("moduli_kPa = [500, 500, 10000]", 'material = "m.toml"')
    code = _solve(tmp_path, tmp_path / "out", text=text)
    err = _err(capsys)
    assert code == 2 and len(err) == 1 and "m.toml: groups.reinforced.moduli_kPa" in err[0], err


def test_other_inputs_out_of_range(tmp_path, capsys):
    from mcr_opt.calibration.synthetic import write_example

    csv = _centerline_csv(tmp_path / "c.csv")
    plan = ["plan", str(csv), "--links", "5", "--moduli-kPa", "500", "500", "10000", "-o", str(tmp_path / "p.toml")]
    for argv, needle in ((plan + ["--link-length-mm", "1e6"], "--link-length-mm"),
                         (plan + ["--link-length-mm", "10", "--diameter-mm", "500"], "--diameter-mm")):
        assert main(argv) == 2
        assert needle in _err(capsys)[0]
    far = tmp_path / "far.csv"
    far.write_text(csv.read_text().replace("0,0.000000,0.000000", "0,0,1e9"))
    assert main(["plan", str(far), "--links", "5", "--link-length-mm", "10", "--moduli-kPa", "500", "500",
                 "10000", "-o", str(tmp_path / "p.toml")]) == 2
    assert "far.csv: line 2, column z_mm" in _err(capsys)[0]

    ramps, specs = write_example(tmp_path, seed=2)
    specs.write_text(specs.read_text().replace("diameter_mm = 2.0", "diameter_mm = 2000.0", 1))
    assert main(["calibrate", str(ramps), "--specimens", str(specs), "-o", str(tmp_path / "m.toml")]) == 2
    err = _err(capsys)
    assert len(err) == 1 and "specimens.toml" in err[0] and "diameter_mm" in err[0], err

    m = tmp_path / "m.csv"
    m.write_text("I_x_A,I_y_A,I_z_A,B_x_mT,B_y_mT,B_z_mT\n" + "1,0,0,2,0,0\n0,1,0,0,2,0\n0,0,1,0,0,2\n"
                 "1,1,0,2,2,0\n0,1,1e6,0,2,2\n1,1,1,2,2,2\n")
    assert main(["coil-fit", str(m), "-o", str(tmp_path / "coil.toml")]) == 2
    assert "m.csv: line 6, I_z_A" in _err(capsys)[0]


# ----------------------------------------------------------------------------- memory
def _bounded(script: str, limit_mb: int = 1536, timeout: int = 120):
    """Run ``script`` in a subprocess under an address-space limit; return (rc, stderr)."""
    prelude = textwrap.dedent(f"""
        import resource, sys
        resource.setrlimit(resource.RLIMIT_AS, ({limit_mb} * 2**20, {limit_mb} * 2**20))
        sys.path.insert(0, {str(ROOT / 'tests')!r})
    """)
    proc = subprocess.run([sys.executable, "-c", prelude + textwrap.dedent(script)], capture_output=True,
                          text=True, timeout=timeout, cwd=str(ROOT))
    return proc.returncode, proc.stderr


@pytest.mark.parametrize("spread", [0.0, 1e-7, 1e-3])
def test_degenerate_centerline_exits_2_at_once_within_memory(tmp_path, spread):
    rng = np.random.default_rng(0)
    pts = np.array([0.0, 0.0, 5.0]) + spread * rng.normal(size=(40, 3))
    csv = tmp_path / "c.csv"
    csv.write_text("x_mm,y_mm,z_mm\n" + "".join(f"{x:.17g},{y:.17g},{z:.17g}\n" for x, y, z in pts))
    prob = tmp_path / "p.toml"
    prob.write_text(braided_problem("t", [(0, 0, 0)] * 5).replace(
        "joint_angles_deg = [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]", f'centerline = "{csv}"'))
    rc, err = _bounded(f"""
        from mcr_opt.cli import main
        sys.exit(main(["plan", {str(csv)!r}, "--links", "5", "--link-length-mm", "10",
                       "--moduli-kPa", "500", "500", "10000", "-o", {str(tmp_path / 'p_out.toml')!r}]))
    """)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "c.csv: rows" in lines[0], err
    rc, err = _bounded(f"""
        from mcr_opt.cli import main
        sys.exit(main(["solve", {str(prob)!r}, "-o", {str(tmp_path / 'out')!r}, "--no-progress"]))
    """)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "c.csv: rows" in lines[0], err
    assert not (tmp_path / "out").exists() and not (tmp_path / "p_out.toml").exists()


def test_curve_run_outs_on_a_collapsed_fit_stay_small():
    """The cause of the 24 GB: run-outs sampled at a collapsed fit's 1e-9 mm grid step."""
    rc, err = _bounded("""
        import numpy as np
        from mcr_opt.planning.cloud import order_cloud
        from mcr_opt.planning.curve import fit_curve
        pts = np.random.default_rng(0).normal(size=(12, 3)) * 1e-7
        order, u = order_cloud(pts)
        curve = fit_curve(pts[order], u, run_out_mm=0.2)
        curve.add_run_outs(30.0)
        assert len(curve.u) < 10000, len(curve.u)
        assert curve.run_out_mm >= 30.0
    """, limit_mb=1024)
    assert rc == 0, err


def test_clumped_cloud_is_ordered():
    """Many separate clumps (each its own k-NN component) are joined without a tree each
    (the subprocess's timeout guards against a quadratic join hanging the suite; speed
    itself is a benchmark's to measure)."""
    rc, err = _bounded("""
        import numpy as np
        from mcr_opt.planning.cloud import MAX_POINTS, order_cloud
        n = MAX_POINTS // 13
        centers = np.column_stack([np.zeros(n), np.zeros(n), np.linspace(0, 5000, n)])
        pts = np.repeat(centers, 13, axis=0) + np.random.default_rng(1).normal(size=(n * 13, 3)) * 1e-3
        order, u = order_cloud(pts)
        assert np.all(np.diff(pts[order][:, 2][::13]) > -1.0)  # along the line
    """, timeout=120)
    assert rc == 0, err


def test_too_many_points_and_too_large_files_are_refused(tmp_path, capsys, monkeypatch):
    from mcr_opt import fileio
    from mcr_opt.planning.cloud import MAX_POINTS

    csv = tmp_path / "big.csv"
    csv.write_text("x_mm,y_mm,z_mm\n" + "0,0,0\n" * (MAX_POINTS + 1))
    argv = ["plan", str(csv), "--links", "5", "--link-length-mm", "10", "--moduli-kPa", "500", "500", "10000",
            "-o", str(tmp_path / "p.toml")]
    assert main(argv) == 2
    assert "big.csv: rows" in _err(capsys)[0]
    monkeypatch.setattr(fileio, "MAX_INPUT_BYTES", 1000)
    assert main(argv) == 2
    err = _err(capsys)
    assert len(err) == 1 and "big.csv" in err[0] and "MB" in err[0]


# ----------------------------------------------------------------------------- layering
def test_problem_module_does_not_reach_up_to_planning_or_calibration():
    tree = ast.parse((ROOT / "mcr_opt" / "problem.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            imported.add(("." * node.level) + (node.module or ""))
        elif isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
    assert not any("planning" in m or "calibration" in m or "design" in m for m in imported), imported
    code = ("import sys, mcr_opt.problem as p\n"
            "p.parse_problem(sys.argv[1])\n"
            "bad = [m for m in sys.modules if m.startswith(('mcr_opt.planning', 'mcr_opt.calibration'))]\n"
            "assert not bad, bad\n")
    prob = ROOT / "problems" / "free_space_bend.toml"
    assert subprocess.run([sys.executable, "-c", code, str(prob)], cwd=str(ROOT)).returncode == 0


def test_parse_problem_without_resolvers_names_the_key(tmp_path):
    from mcr_opt.problem import parse_problem

    with pytest.raises(InputError, match="path.centerline"):
        parse_problem(ROOT / "problems" / "bile_duct.toml")
