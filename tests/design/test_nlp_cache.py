"""The disk cache of built NLP solvers (mcr_opt/design/nlp_cache.py) and its use by ResidualNLP."""

from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from mcr_opt.design import nlp_cache
from mcr_opt.design.formulations import settle
from mcr_opt.design.residual import ResidualNLP
from mcr_opt.problem_reader import load_problem

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    """Every test here caches in its own folder, never in the user's."""
    folder = tmp_path / "cache"
    monkeypatch.setenv("MCR_OPT_CACHE", str(folder))
    return folder


@pytest.fixture(scope="module")
def bile():
    return settle(load_problem(ROOT / "problems" / "bile_duct.toml"))


def _counting_builder():
    calls = []

    def build():
        calls.append(1)
        x = ca.SX.sym("x", 2)
        return ca.Function("f", [x], [ca.sin(x[0]) * x[1] + 0.1])

    return build, calls


def _files(folder):
    return sorted(p for p in folder.glob("*.casadi")) if folder.exists() else []


def _rosenbrock():
    x = ca.SX.sym("x", 2)
    return {"x": x, "f": (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2, "g": x[0] + x[1]}


QUIET = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}}
needs_cc = pytest.mark.skipif(nlp_cache.compiler() is None, reason="no C compiler")


@needs_cc
def test_small_solver_is_compiled_once_then_loaded_from_its_library(cache):
    key = {"kind": "test_solver"}
    before = dict(nlp_cache.STATS)
    first = nlp_cache.cached_solver(key, "rosen", _rosenbrock, QUIET)
    assert nlp_cache.STATS["compiled"] == before["compiled"] + 1
    libraries = sorted(cache.glob("*.so"))
    assert len(libraries) == 1 and libraries[0].with_suffix(".sha256").exists()
    second = nlp_cache.cached_solver(key, "rosen", _rosenbrock, QUIET)
    assert nlp_cache.STATS["loaded"] == before["loaded"] + 1
    assert nlp_cache.STATS["built"] == before["built"] + 1  # the second built nothing
    plain = ca.nlpsol("plain", "ipopt", _rosenbrock(), QUIET)
    args = dict(x0=[-1.2, 1.0], lbg=-np.inf, ubg=3.0)
    a, b, c = (float(s(**args)["f"]) for s in (first, second, plain))
    assert a == b  # the same library
    assert a == pytest.approx(c, abs=1e-12)  # compiled and interpreted agree
    assert second.stats()["return_status"] == "Solve_Succeeded"


@needs_cc
@pytest.mark.parametrize("damage", ["library", "checksum"])
def test_damaged_library_is_not_loaded(cache, damage):
    key = {"kind": "test_solver", "damage": damage}
    nlp_cache.cached_solver(key, "rosen", _rosenbrock, QUIET)
    library = next(cache.glob("*.so"))
    if damage == "library":
        library.write_bytes(library.read_bytes()[:100])
    else:
        library.with_suffix(".sha256").write_text("0" * 64 + "\n")
    loaded = nlp_cache.STATS["loaded"]
    solver = nlp_cache.cached_solver(key, "rosen", _rosenbrock, QUIET)  # the serialized one instead
    assert nlp_cache.STATS["loaded"] == loaded + 1
    assert float(solver(x0=[-1.2, 1.0], lbg=-np.inf, ubg=3.0)["f"]) == pytest.approx(0.0, abs=1e-10)


def test_no_library_when_compiling_is_off_or_the_nlp_is_large(cache, monkeypatch):
    monkeypatch.setenv("MCR_OPT_COMPILE", "off")
    assert nlp_cache.compiler() is None
    nlp_cache.cached_solver({"kind": "test_solver", "case": "off"}, "rosen", _rosenbrock, QUIET)
    monkeypatch.delenv("MCR_OPT_COMPILE")
    monkeypatch.setattr(nlp_cache, "MAX_COMPILED_SOURCE_BYTES", 10)
    compiled = nlp_cache.STATS["compiled"]
    solver = nlp_cache.cached_solver({"kind": "test_solver", "case": "large"}, "rosen", _rosenbrock, QUIET)
    assert nlp_cache.STATS["compiled"] == compiled
    assert not list(cache.glob("*.so"))
    assert float(solver(x0=[-1.2, 1.0], lbg=-np.inf, ubg=3.0)["f"]) == pytest.approx(0.0, abs=1e-10)


def test_second_build_loads_and_gives_identical_outputs(cache):
    build, calls = _counting_builder()
    key = {"kind": "test", "a": 1.5, "v": np.arange(3.0)}
    f1 = nlp_cache.cached_function(key, build)
    f2 = nlp_cache.cached_function(dict(key, v=np.arange(3.0)), build)  # equal, not identical
    assert len(calls) == 1
    assert len(_files(cache)) == 1
    x = np.array([0.3, -2.0])
    assert float(f1(x)) == float(f2(x))


def test_residual_nlp_loaded_from_cache_solves_bit_identically(bile, cache, monkeypatch):
    built = []
    real = ca.nlpsol
    monkeypatch.setattr(ca, "nlpsol", lambda *a, **k: built.append(1) or real(*a, **k))
    first = ResidualNLP(bile, stability_margin=0.05)
    loaded = nlp_cache.STATS["loaded"]
    second = ResidualNLP(bile, stability_margin=0.05)
    assert len(built) == 1  # the second did not build its solver
    assert nlp_cache.STATS["loaded"] == loaded + 1
    assert len(_files(cache)) == 1
    assert (second.n_x, second._lifted) == (first.n_x, first._lifted)
    np.testing.assert_array_equal(second.lbx, first.lbx)
    np.testing.assert_array_equal(second.ubx, first.ubx)
    x0 = first.start(np.random.default_rng(3).random(first.sample_dim))
    a, b = first.solve(x0), second.solve(x0)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2:] == b[2:]


@pytest.mark.parametrize("damage", ["garbage", "truncated", "flipped", "empty", "directory"])
def test_corrupt_file_is_rebuilt(cache, damage):
    build, calls = _counting_builder()
    key = {"kind": "test", "damage": damage}
    nlp_cache.cached_function(key, build)
    path = nlp_cache.cache_path(key)
    text = path.read_text()
    if damage == "garbage":
        path.write_bytes(b"\x00\xff not a cache file")
    elif damage == "truncated":
        path.write_text(text[:len(text) // 2])
    elif damage == "flipped":  # same length, one payload character changed: the checksum catches it
        i = len(text) - 10
        path.write_text(text[:i] + ("a" if text[i] != "a" else "b") + text[i + 1:])
    elif damage == "empty":
        path.write_text("")
    else:
        path.unlink()
        path.mkdir()
    f = nlp_cache.cached_function(key, build)
    assert len(calls) == 2
    assert float(f([0.3, -2.0])) == pytest.approx(np.sin(0.3) * -2.0 + 0.1)
    if damage != "directory":  # rewritten, and loaded from then on
        nlp_cache.cached_function(key, build)
        assert len(calls) == 2


def test_unwritable_cache_folder_only_means_no_cache(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("MCR_OPT_CACHE", str(blocker / "cache"))  # a folder under a file
    build, calls = _counting_builder()
    f = nlp_cache.cached_function({"kind": "test"}, build)
    nlp_cache.cached_function({"kind": "test"}, build)
    assert len(calls) == 2 and float(f([0.0, 1.0])) == pytest.approx(0.1)


def test_off_disables_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MCR_OPT_CACHE", "off")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    build, calls = _counting_builder()
    for _ in range(2):
        nlp_cache.cached_function({"kind": "test"}, build)
    assert len(calls) == 2
    assert nlp_cache.cache_path({"kind": "test"}) is None
    assert not (tmp_path / "xdg").exists() and not (tmp_path / "home").exists()


def test_default_folder(tmp_path, monkeypatch):
    monkeypatch.delenv("MCR_OPT_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert nlp_cache.cache_dir() == tmp_path / "xdg" / "mcr-opt"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert nlp_cache.cache_dir() == tmp_path / "home" / ".cache" / "mcr-opt"


def _residual_key(problem, monkeypatch, margin=None):
    """The key ResidualNLP would use, captured without building anything."""
    seen = []
    with monkeypatch.context() as m:
        m.setattr(nlp_cache, "cached_solver", lambda key, *rest: seen.append(key) or ca.Function())
        ResidualNLP(problem, margin)
    return nlp_cache.key_digest(seen[0])


def test_key_follows_the_inputs_not_the_seeds(bile, monkeypatch):
    def key(problem=bile, margin=None):
        return _residual_key(problem, monkeypatch, margin)

    base = key()
    # not: seeds, starts, workers, the formulation that uses it, the evaluation budget
    assert key(replace(bile, seed=7, starts=3, workers=5, max_evaluations=11, formulation="residual")) == base
    assert key(replace(bile, field_parametrization="rows")) == base  # stage 1 always uses steps
    # yes: everything the NLP is built from
    q = bile.path_joint_angles_rad.copy()
    q[2, 1] += 1e-9
    changed = [
        replace(bile, path_joint_angles_rad=q),
        replace(bile, robot=replace(bile.robot, moduli_Pa=(5e5, 5e5, 2e6))),
        replace(bile, robot=replace(bile.robot, link_length_m=bile.robot.link_length_m * 1.01)),
        replace(bile, max_field_T=0.025),
        replace(bile, increment_m=bile.increment_m / 2),
        replace(bile, design_steps="final"),
        replace(bile, base_rotation=np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])),
        replace(bile, ipopt_options={"max_iter": 100}),
        replace(bile, profile="planar"),
    ]
    keys = [key(p) for p in changed] + [key(margin=0.05), key(margin=0.1)]
    assert base not in keys
    assert len(set(keys)) == len(keys)


def test_key_includes_versions_and_code(monkeypatch):
    parts = {"kind": "test", "x": 1.0}
    base = nlp_cache.key_digest(parts)
    import mcr_opt

    with monkeypatch.context() as m:
        m.setattr(mcr_opt, "__version__", mcr_opt.__version__ + ".dev1")
        assert nlp_cache.key_digest(parts) != base
    with monkeypatch.context() as m:
        m.setattr(ca, "__version__", "0.0.0")
        assert nlp_cache.key_digest(parts) != base
    assert nlp_cache.key_digest({"x": 1.0, "kind": "test"}) == base  # order-free
    assert nlp_cache.key_digest({"kind": "test", "x": 1.0 + 1e-15}) != base  # exact


def test_source_digest_follows_the_code(tmp_path):
    import types

    mod = types.ModuleType("fake_builder")
    mod.__file__ = str(tmp_path / "fake_builder.py")
    Path(mod.__file__).write_text("x = 1\n")
    first = nlp_cache.source_digest(mod)
    assert nlp_cache.source_digest(mod) == first
    Path(mod.__file__).write_text("x = 2\n")
    assert nlp_cache.source_digest(mod) != first


def _race(folder, n):
    import os

    os.environ["MCR_OPT_CACHE"] = str(folder)
    build, _ = _counting_builder()
    return float(nlp_cache.cached_function({"kind": "race", "n": n}, build)([0.3, -2.0]))


def test_processes_racing_on_one_key_are_safe(cache):
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(4) as pool:
        values = pool.starmap(_race, [(cache, 1)] * 8)
    assert values == [pytest.approx(np.sin(0.3) * -2.0 + 0.1)] * 8
    assert len(_files(cache)) == 1
    assert [p.name for p in cache.iterdir() if p.suffix == ".tmp"] == []  # no temporary file left
    build, calls = _counting_builder()
    nlp_cache.cached_function({"kind": "race", "n": 1}, build)
    assert calls == []
