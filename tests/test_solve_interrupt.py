"""Stopping a multi-process solve: workers end promptly, none is orphaned, and
the previous solution in the output folder stays as it was."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from problem_text import braided_problem

# What this catches is a hang or an orphan, not speed: idle the stop takes about 0.2 s, on
# a 2-core machine running other jobs it has taken just over 1 s.
STOP_WITHIN_S = 5.0


def _children(pid: int) -> set[int]:
    out = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.add(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _default_signals() -> None:
    """In the child before exec: the stop signals at their defaults. A test runner started
    with SIGINT ignored (a shell's background job) would hand that on, and a solve rightly
    keeps a signal its caller chose to ignore, so the test sets what it tests itself."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, signal.SIG_DFL)


@pytest.mark.skipif(not Path("/proc").exists(), reason="needs /proc to see the workers")
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_stopped_solve_ends_its_workers_and_keeps_the_previous_solution(tmp_path, signum):
    problem = tmp_path / "p.toml"
    problem.write_text(braided_problem("stop", [(0, 0, 0), (0, 30, 0), (0, 50, 0)],
                                       tail='[solver]\nstarts = 16\nworkers = 2\n'))
    out = tmp_path / "out"
    out.mkdir()
    previous = out / "solution.json"
    previous.write_text('{"previous": true}\n')
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "mcr_opt.cli", "solve", str(problem), "-o", str(out),
                             "--no-progress", "--no-figures", "--no-robust"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=_default_signals)
    try:
        workers: set[int] = set()
        deadline = time.time() + 60
        while time.time() < deadline and len(workers) < 2:
            workers |= _children(proc.pid)
            time.sleep(0.1)
        assert len(workers) >= 2, "the solve never started its workers"
        time.sleep(1.0)  # inside their starts
        sent = time.time()
        proc.send_signal(signum)
        proc.wait(timeout=10)
        while any(_alive(w) for w in workers) and time.time() - sent < 5:
            time.sleep(0.02)
        assert not any(_alive(w) for w in workers), "a worker outlived the stopped solve"
        assert time.time() - sent < STOP_WITHIN_S
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read().decode()
    assert proc.returncode == 128 + signum, err
    assert len(err.strip().splitlines()) == 1, err
    assert previous.read_text() == '{"previous": true}\n'
    assert sorted(p.name for p in out.iterdir()) == ["solution.json"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging folder left
