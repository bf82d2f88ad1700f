"""Every way a run can end leaves the coils at zero (issue 12): signals, a terminal that
goes away, a suspended run, a run log that cannot be written, a log path that is an
input, an insertion the robot cannot take. Checked from the instruments' side: each
supply saw CURR 0 then OUTP OFF, the inserter M0."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import termios
import time

import pytest

from mcr_opt.cli import main
from mcr_opt.rig import runner as runner_module
from test_rig_runner import (FAST_HZ, LATENCY_SLACK_S, TIMEOUT_S, assert_log_complete, assert_switched_off,
                             ramp, read_log, run_cli, sim, switch_off_time, write_rig, write_solution)

__all__ = ["sim"]  # the fixture, re-exported from test_rig_runner


def start_run(sim, tmp_path, n_rows=60, rate_hz=FAST_HZ, **popen):
    sol = write_solution(tmp_path / "sol.json", ramp(n_rows))
    log = tmp_path / "run.jsonl"
    rig = write_rig(sim, tmp_path, rate_hz=rate_hz)
    popen.setdefault("stdout", subprocess.PIPE)
    popen.setdefault("stderr", subprocess.PIPE)
    proc = subprocess.Popen([sys.executable, "-m", "mcr_opt", "run", str(sol), "--rig", str(rig),
                             "--log", str(log)], **popen)
    return proc, log


def wait_rows(sim, rows, timeout_s=20):
    deadline = time.monotonic() + timeout_s
    while len(sim.inserter.times("G0")) < rows + 1 and time.monotonic() < deadline:  # + the probe
        time.sleep(0.005)


@pytest.mark.parametrize("name", ["SIGHUP", "SIGQUIT", "SIGTERM", "SIGINT", "SIGTSTP", "SIGTTIN",
                                  "SIGTTOU", "SIGUSR1", "SIGUSR2", "SIGALRM", "SIGPIPE"])
def test_every_stop_signal_zeroes_the_coils(sim, tmp_path, name):
    signum = getattr(signal, name)
    proc, log = start_run(sim, tmp_path)
    try:
        wait_rows(sim, 5)
        sent_at = time.monotonic()
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=10)
        sim.settle()
    finally:
        if proc.poll() is None:
            proc.kill()
    # A suspend request is a stop too: the process exits instead of holding the currents.
    assert proc.returncode == 128 + signum, err
    err = err.decode()
    assert len(err.strip().splitlines()) == 1 and "stopped" in err and "coils zeroed and off" in err
    entries = read_log(log)
    end = entries[-1]
    assert end["outcome"] == "stopped" and end["reason"] == f"stopped by {name}"
    assert_log_complete(entries, end["rows_done"])
    assert 4 <= end["rows_done"] < 60
    assert_switched_off(sim)
    assert switch_off_time(sim) - sent_at < 1 / FAST_HZ + TIMEOUT_S + LATENCY_SLACK_S


def test_terminal_hang_up_zeroes_the_coils(sim, tmp_path):
    """The run's controlling terminal goes away (an SSH drop): the kernel sends SIGHUP
    and every later write to the terminal fails with EIO. The coils still end at zero and
    the log has its end line."""
    master, slave = os.openpty()

    def become_session_leader():  # in the child: the pty is its controlling terminal
        fcntl.ioctl(0, termios.TIOCSCTTY, 0)

    proc, log = start_run(sim, tmp_path, stdin=slave, stdout=slave, stderr=slave, start_new_session=True,
                          preexec_fn=become_session_leader)
    os.close(slave)
    try:
        wait_rows(sim, 5)
        sent_at = time.monotonic()
        os.close(master)  # hang up
        proc.wait(timeout=10)
        sim.settle()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGHUP
    entries = read_log(log)
    assert entries[-1]["reason"] == "stopped by SIGHUP"
    assert_log_complete(entries, entries[-1]["rows_done"])
    assert_switched_off(sim)
    assert switch_off_time(sim) - sent_at < 1 / FAST_HZ + TIMEOUT_S + LATENCY_SLACK_S


def test_suspended_run_stops_instead_of_bursting(sim, tmp_path):
    """SIGSTOP (uncatchable) for 4 periods, then SIGCONT: the overdue rows are not sent as
    a burst; the run stops safely on resuming."""
    rate = 10.0
    proc, log = start_run(sim, tmp_path, rate_hz=rate)
    try:
        wait_rows(sim, 4)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(0.1)  # let what was on the wire arrive
        resumed_at = time.monotonic() + 0.4
        time.sleep(0.4)
        proc.send_signal(signal.SIGCONT)
        out, err = proc.communicate(timeout=10)
        sim.settle()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err
    end = read_log(log)[-1]
    assert end["outcome"] == "fault"
    # Stopped between rows, the next row finds itself late; stopped inside a reply wait,
    # the inserter's reply is overdue: either way a fault, never a burst.
    assert "late (more than one period" in end["reason"] or "DeviceTimeout" in end["reason"], end["reason"]
    assert_log_complete(read_log(log), end["rows_done"])
    assert_switched_off(sim)
    # After the resume: at most the rest of the row the stop interrupted (3 currents and
    # one move), then the shutdown.
    for axis, inst in sim.supplies.items():
        after = [c for t, c in inst.received if t > resumed_at]
        assert after[-2:] == ["CURR 0", "OUTP OFF"]
        assert len([c for c in after[:-2] if c.startswith("CURR")]) <= 1, (axis, after)
    moves = [c for t, c in sim.inserter.received if t > resumed_at and c.startswith("G0")]
    assert len(moves) <= 1
    assert switch_off_time(sim) - resumed_at < 1 / rate + TIMEOUT_S + LATENCY_SLACK_S


# ----------------------------------------------------------------------------- the log
def test_log_on_a_full_disk_stops_before_any_current(sim, tmp_path, capsys):
    sol = write_solution(tmp_path / "sol.json", ramp(5))
    assert run_cli(sol, "--rig", write_rig(sim, tmp_path), "--log", "/dev/full", sim=sim) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0], err
    assert "no port was opened" in err[0] and "log /dev/full incomplete" in err[0]
    assert all(not inst.commands() for inst in sim.instruments.values())


def test_log_write_failing_mid_run_stops_safely(sim, tmp_path, capsys, monkeypatch):
    """The disk fills after three rows: the run stops at once, zeroes the coils, and its
    one line says so (the log cannot: its end line fails too)."""
    real_write = runner_module.RunLog.write
    calls = {"rows": 0}

    def failing_write(self, event, **fields):
        if event == "row":
            calls["rows"] += 1
        if calls["rows"] > 3:
            with open("/dev/full", "w") as full:  # a real ENOSPC from the kernel
                full.write("x")
                full.flush()
        return real_write(self, event, **fields)

    monkeypatch.setattr(runner_module.RunLog, "write", failing_write)
    sol = write_solution(tmp_path / "sol.json", ramp(12))
    log = tmp_path / "run.jsonl"
    assert run_cli(sol, "--rig", write_rig(sim, tmp_path), "--log", log, sim=sim) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "fault at row 3 after 3 rows" in err[0] and "No space left on device" in err[0]
    assert "coils zeroed and off" in err[0] and "incomplete" in err[0]
    assert_switched_off(sim)
    rows = [e for e in read_log(log) if e["event"] == "row"]
    assert [e["row"] for e in rows] == [0, 1, 2]  # complete up to the fault


def test_log_that_fails_with_a_real_io_error(sim, tmp_path, capsys, monkeypatch):
    """The file object itself fails (as on a lost NFS mount): same safe stop."""
    opened = []
    real_init = runner_module.RunLog.__init__

    def init(self, path):
        real_init(self, path)
        opened.append(self)

    monkeypatch.setattr(runner_module.RunLog, "__init__", init)
    sol = write_solution(tmp_path / "sol.json", ramp(30))
    log = tmp_path / "run.jsonl"
    code = {}

    def close_soon():
        time.sleep(0.3)
        opened[0]._fh.close()  # every later write raises ValueError, flush OSError

    import threading
    t = threading.Thread(target=close_soon)
    t.start()
    code = run_cli(sol, "--rig", write_rig(sim, tmp_path), "--log", log, sim=sim)
    t.join()
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "LogFailed" in err[0] and "coils zeroed and off" in err[0], err
    assert_switched_off(sim)


@pytest.mark.parametrize("which", ["solution", "rig"])
def test_log_path_that_is_an_input_is_refused(sim, tmp_path, capsys, which):
    sol = write_solution(tmp_path / "sol.json", ramp(3))
    rig = write_rig(sim, tmp_path)
    before = {p: p.read_bytes() for p in (sol, rig)}
    target = sol if which == "solution" else rig
    assert run_cli(sol, "--rig", rig, "--log", target, sim=sim) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(target) in err[0] and "--log" in err[0], err
    assert all(not inst.commands() for inst in sim.instruments.values())
    assert {p: p.read_bytes() for p in (sol, rig)} == before


def test_log_path_through_a_symlink_to_an_input_is_refused(sim, tmp_path, capsys):
    sol = write_solution(tmp_path / "sol.json", ramp(3))
    link = tmp_path / "looks-new.jsonl"
    link.symlink_to(sol)
    assert run_cli(sol, "--rig", write_rig(sim, tmp_path), "--log", link, sim=sim) == 2
    err = capsys.readouterr().err
    assert str(link) in err and str(sol) in err


# ----------------------------------------------------------------------------- rig-sim
def test_rig_sim_never_writes_a_rig_file_that_run_refuses(tmp_path, capsys):
    out = tmp_path / "sim.toml"
    assert main(["rig-sim", "--out", str(out), "--rate-hz", "5000", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rate_hz" in err[0] and "refuses" in err[0], err
    assert not out.exists() and not list(tmp_path.iterdir())
    # A valid one is written, and it is what `run` reads.
    assert main(["rig-sim", "--out", str(out), "--duration", "0.1"]) == 0
    from mcr_opt.rig.config import read_rig

    read_rig(out)


def test_stop_signals_cover_every_terminating_signal():
    sigs = set(runner_module.stop_signals())
    for name in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGTSTP", "SIGTTIN", "SIGTTOU", "SIGPIPE",
                 "SIGUSR1", "SIGUSR2", "SIGALRM", "SIGXFSZ", "SIGXCPU"):
        assert getattr(signal, name) in sigs, name
    assert signal.SIGRTMIN in sigs and signal.SIGRTMAX in sigs
    assert signal.SIGKILL not in sigs and signal.SIGSTOP not in sigs and signal.SIGCHLD not in sigs
