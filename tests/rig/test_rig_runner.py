"""The rig runner end to end: the real `mcr-opt run` through real pyserial on
pseudo-terminals against simulated instruments (mcr_opt.rig.instrument_sims); nothing of the
runner is mocked. Most runs are at 20 Hz to keep the suite short; 2 Hz only where the
timing is the point."""

from __future__ import annotations

import json
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.rig.instrument_sims import SimulatedRig
from mcr_opt.rig.transport import SerialLink

FAST_HZ = 10.0  # a row may be one period late before the run stops: 0.1 s holds on a loaded machine
TIMEOUT_S = 0.3
# Slack for a loaded CI machine on top of the runner's documented bound (one period + timeout).
LATENCY_SLACK_S = 0.25


@pytest.fixture
def sim():
    with SimulatedRig() as rig:
        yield rig


def write_solution(path: Path, rows, n_links=None, increment_m=0.001) -> Path:
    """A solution file with just the keys the rig reads (plus one it must ignore): the
    robot (10 mm links, enough of them for the schedule unless given) and the increment."""
    schedule = [{"insertion_m": ins, "field_T": list(b)} for ins, b in rows]
    if n_links is None:
        n_links = max(1, int(np.ceil(max(ins for ins, _ in rows if np.isfinite(ins)) / 0.01 - 1e-9)))
    path.write_text(json.dumps({"format": "mcr-opt/solution", "version": 1, "problem": "test",
                                "robot": {"n_links": n_links, "link_length_m": 0.01},
                                "insertion": {"increment_m": increment_m, "rate_hz": 2.0},
                                "schedule": schedule}))
    return path


def ramp(n, step_m=0.001):
    """n rows advancing step_m each, field rotating in the x-z plane (<= 20 mT)."""
    return [((r + 1) * step_m, (0.02 * np.cos(0.3 * r), 0.0, 0.02 * np.sin(0.3 * r))) for r in range(n)]


def write_rig(sim, tmp_path, **kw) -> Path:
    kw.setdefault("rate_hz", FAST_HZ)
    kw.setdefault("reply_timeout_s", TIMEOUT_S)
    path = tmp_path / "rig.toml"
    path.write_text(sim.rig_toml(**kw))
    return path


def run_cli(*argv, sim=None) -> int:
    """`mcr-opt run ARGV`, in this process; then let the simulated rig read what was sent."""
    code = main(["run", *map(str, argv)])
    if sim is not None:
        sim.settle()
    return code


def read_log(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def assert_switched_off(sim, lost=()):
    """Every supply still there ends with CURR 0 then OUTP OFF (and holds 0 A, off);
    the inserter's last command is M0."""
    for axis, inst in sim.supplies.items():
        if axis in lost:
            continue
        assert inst.commands()[-2:] == ["CURR 0", "OUTP OFF"], (axis, inst.commands()[-4:])
        assert inst.responder.current_A == 0.0 and not inst.responder.output_on
    if "inserter" not in lost:
        assert sim.inserter.commands()[-1] == "M0"


def assert_log_complete(log, rows_done):
    """Start, ready, rows 0..rows_done-1 in order, and an end line saying why."""
    rows = [e for e in log if e["event"] == "row"]
    assert [e["row"] for e in rows] == list(range(rows_done))
    assert log[0]["event"] == "start" and log[-1]["event"] == "end"
    assert log[-1]["rows_done"] == rows_done
    return log[-1]


def switch_off_time(sim, lost=()):
    """When the last supply received its OUTP OFF."""
    return max(inst.times("OUTP OFF")[-1] for axis, inst in sim.supplies.items() if axis not in lost)


# ----------------------------------------------------------------------------- streams
def test_exact_command_stream(sim, tmp_path):
    # Advance, hold (a field ramp at constant insertion), advance half a millimetre.
    sol = write_solution(tmp_path / "sol.json", [(0.001, (0.01, 0.0, -0.005)),
                                                 (0.001, (0.0, 0.004, 0.0)),
                                                 (0.0015, (0.0, 0.0, 0.03))])
    log = tmp_path / "run.jsonl"
    assert run_cli(sol, "--rig", write_rig(sim, tmp_path), "--log", log, sim=sim) == 0
    start, end = ["*IDN?", "CURR 0", "OUTP ON"], ["CURR 0", "OUTP OFF"]
    assert sim.supplies["x"].commands() == start + ["CURR 5.0000", "CURR 0.0000", "CURR 0.0000"] + end
    assert sim.supplies["y"].commands() == start + ["CURR 0.0000", "CURR 2.0000", "CURR 0.0000"] + end
    assert sim.supplies["z"].commands() == start + ["CURR -2.5000", "CURR 0.0000", "CURR 15.0000"] + end
    # M114: the position read back after the probe, before each row and after the last
    assert sim.inserter.commands() == ["G0 A0", "M114", "M114", "G0 A200", "M114", "G0 A0", "M114", "G0 A100",
                                       "M114", "M0"]
    assert sim.inserter.responder.position_steps == 300
    assert_switched_off(sim)
    entries = read_log(log)
    assert assert_log_complete(entries, 3)["outcome"] == "completed"
    assert entries[1]["event"] == "ready" and entries[1]["idn"]["x"].startswith("mcr-opt,simulated")
    row = entries[2]
    assert row["currents_A"] == [5.0, 0.0, -2.5] and row["steps"] == 200
    assert row["field_T"] == [0.01, 0.0, -0.005] and row["insertion_m"] == 0.001
    assert {"time", "t_s"} <= set(row)


def test_currents_from_non_diagonal_coil_with_offset(sim, tmp_path):
    matrix = np.array([[2.1, 0.3, -0.1], [-0.2, 1.8, 0.25], [0.15, -0.05, 2.4]])
    offset = np.array([0.3, -0.2, 0.1])
    fields_T = [(0.012, -0.004, 0.02), (-0.01, 0.015, -0.005), (0.0, 0.0, 0.0)]
    sol = write_solution(tmp_path / "sol.json", [(0.001 * (r + 1), b) for r, b in enumerate(fields_T)])
    rig = write_rig(sim, tmp_path, mT_per_A=matrix, offset_mT=offset)
    assert run_cli(sol, "--rig", rig, "--log", tmp_path / "run.jsonl", sim=sim) == 0
    # Row currents as the supplies received them (after *IDN?, CURR 0, OUTP ON).
    sent = np.array([[float(c.split()[1]) for c in sim.supplies[a].commands()[3:6]] for a in "xyz"]).T
    for b_T, amps in zip(fields_T, sent):
        want = np.linalg.solve(matrix, np.array(b_T) * 1e3 - offset)
        np.testing.assert_allclose(amps, want, atol=5e-5)  # the 0.1 mA of the command format
        np.testing.assert_allclose(matrix @ amps + offset, np.array(b_T) * 1e3, atol=1e-3)  # 1 uT
    assert_switched_off(sim)


def test_dry_run_prints_the_real_stream_and_opens_no_port(sim, tmp_path, capsys):
    sol = write_solution(tmp_path / "sol.json", ramp(4))
    rig = write_rig(sim, tmp_path)
    assert run_cli(sol, "--rig", rig, "--dry-run", sim=sim) == 0
    printed = [line.split(None, 2) for line in capsys.readouterr().out.splitlines() if not line.startswith("#")]
    assert all(not inst.commands() for inst in sim.instruments.values())  # nothing sent
    assert not list(tmp_path.glob("*.jsonl"))  # and no log
    # Same rig with ports that do not exist: still fine, so no port was opened.
    missing = tmp_path / "missing.toml"
    missing.write_text(rig.read_text().replace("/dev/", "/nonexistent/dev/"))
    assert run_cli(sol, "--rig", missing, "--dry-run", sim=sim) == 0
    capsys.readouterr()
    # The dry run's stream is exactly what a real run then sends, device by device.
    assert run_cli(sol, "--rig", rig, "--log", tmp_path / "run.jsonl", sim=sim) == 0
    for name, inst in sim.instruments.items():
        assert [cmd for t, dev, cmd in printed if dev == name] == inst.commands(), name
    times = sorted({float(t) for t, dev, cmd in printed})
    assert times == pytest.approx([r / FAST_HZ for r in range(5)])  # 4 rows + the final hold


@pytest.mark.parametrize("case", ["field", "current", "nan", "negative_insertion", "beyond_robot",
                                  "backwards", "big_increment", "infinite_insertion", "no_robot"])
def test_limits_refused_with_exit_2_and_nothing_sent(sim, tmp_path, capsys, case):
    rows = ramp(3)
    rig_kw = {}
    sol_kw = {}
    if case == "field":
        rows[1] = (0.002, (0.0, 0.0301, 0.0))  # beyond 30 mT on y
        key = "schedule[1].field_T[1]"
    elif case == "current":
        rows[2] = (0.003, (0.0, 0.0, 0.025))  # 25 mT at 1.5 mT/A is 16.7 A > 15 A
        rig_kw["mT_per_A"] = np.eye(3) * 1.5
        key = "schedule[2].field_T"
    elif case == "nan":
        rows[0] = (0.001, (float("nan"), 0.0, 0.0))
        key = "schedule[0].field_T"
    elif case == "negative_insertion":
        rows[2] = (-0.001, (0.0, 0.0, 0.0))
        key = "schedule[2].insertion_m"
    elif case == "beyond_robot":  # 1000 m to a 10 mm robot: today's stepper would try
        rows[2] = (1000.0, (0.0, 0.0, 0.0))
        sol_kw = {"n_links": 1, "increment_m": 1e6}
        key = "schedule[2].insertion_m"
    elif case == "backwards":
        rows[2] = (0.0015, (0.0, 0.0, 0.0))
        key = "schedule[2].insertion_m"
    elif case == "big_increment":  # 3 mm in one row of a 1 mm problem
        rows[2] = (0.005, (0.0, 0.0, 0.0))
        key = "schedule[2].insertion_m"
    elif case == "infinite_insertion":
        rows[1] = (float("inf"), (0.0, 0.0, 0.0))
        key = "schedule[1].insertion_m"
        sol_kw = {"n_links": 5}
    else:
        key = "robot"
    sol = write_solution(tmp_path / "sol.json", rows, **sol_kw)
    if case == "infinite_insertion":  # json.dumps writes Infinity, which read_json takes
        assert "Infinity" in sol.read_text()
    if case == "no_robot":
        doc = json.loads(sol.read_text())
        del doc["robot"]
        sol.write_text(json.dumps(doc))
    log = tmp_path / "run.jsonl"
    assert run_cli(sol, "--rig", write_rig(sim, tmp_path, **rig_kw), "--log", log, sim=sim) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(sol) in err[0] and key in err[0], err
    assert all(not inst.commands() for inst in sim.instruments.values())
    assert not log.exists()


def test_readback_logged_and_checked(sim, tmp_path):
    sol = write_solution(tmp_path / "sol.json", ramp(3))
    rig = write_rig(sim, tmp_path, readback=True, readback_tolerance_A=0.01)
    log = tmp_path / "run.jsonl"
    assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 0
    cmds = sim.supplies["y"].commands()
    assert cmds[3:5] == ["CURR 0.0000", "MEAS:CURR?"]
    rows = [e for e in read_log(log) if e["event"] == "row"]
    for e in rows:
        assert e["readback_A"] == pytest.approx(e["currents_A"], abs=1e-4)
    assert_switched_off(sim)


def test_2hz_absolute_deadlines_do_not_drift(sim, tmp_path):
    """4 rows at 2 Hz; the inserter answers row 1 300 ms late, yet rows 2 and 3 stay
    on t0 + r/2 (a relative sleep would shift them by 300 ms)."""
    sol = write_solution(tmp_path / "sol.json", ramp(4))
    sim.inserter.inject("delay", match="G0", after=2, delay_s=0.3)  # probe, row 0, then row 1
    rig = write_rig(sim, tmp_path, rate_hz=2.0, reply_timeout_s=1.0)
    assert run_cli(sol, "--rig", rig, "--log", tmp_path / "run.jsonl", sim=sim) == 0
    t = np.array(sim.supplies["x"].times("CURR")[1:5])  # row currents, after the start's CURR 0
    # 50 ms tolerance for a loaded machine, still far from the 300 ms a drift would show.
    np.testing.assert_allclose(t - t[0], [0.0, 0.5, 1.0, 1.5], atol=0.05)
    # The final hold is one period too: switched off 4 periods after row 0.
    assert switch_off_time(sim) - t[0] == pytest.approx(2.0, abs=0.1)


# ----------------------------------------------------------------------------- faults
def fault_run(sim, tmp_path, n_rows=12):
    sol = write_solution(tmp_path / "sol.json", ramp(n_rows))
    log = tmp_path / "run.jsonl"
    code = run_cli(sol, "--rig", write_rig(sim, tmp_path), "--log", log, sim=sim)
    return code, read_log(log)


def test_supply_vanishing_mid_run(sim, tmp_path, capsys):
    # y vanishes as row 3's current reaches it (its 5th CURR: CURR 0 at start, rows 0..3).
    sim.supplies["y"].inject("vanish", match="CURR", after=4)
    code, log = fault_run(sim, tmp_path)
    assert code == 1
    # Row 3 completed on x, z and the inserter; the loss shows at row 4's first write to y.
    end = assert_log_complete(log, 4)
    assert end["outcome"] == "fault" and end["row_in_progress"] == 4
    assert "DeviceLost" in end["reason"] and "y" in end["reason"]
    assert end["shutdown"]["x"] == "ok" and end["shutdown"]["z"] == "ok" and end["shutdown"]["y"] != "ok"
    assert_switched_off(sim, lost=("y",))
    latency = switch_off_time(sim, lost=("y",)) - sim.supplies["y"].vanished_at
    assert latency < 1 / FAST_HZ + TIMEOUT_S + LATENCY_SLACK_S
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fault at row 4" in err[0]


def test_inserter_that_stops_answering(sim, tmp_path):
    sim.inserter.inject("silent", match="G0", after=3)  # probe, rows 0-1 answered; row 2 not
    code, log = fault_run(sim, tmp_path)
    assert code == 1
    end = assert_log_complete(log, 2)
    assert "DeviceTimeout" in end["reason"] and end["row_in_progress"] == 2
    assert_switched_off(sim)
    silent_since = sim.inserter.times("G0")[3]
    latency = switch_off_time(sim) - silent_since
    assert TIMEOUT_S - 0.01 < latency < 1 / FAST_HZ + TIMEOUT_S + LATENCY_SLACK_S


def test_garbled_inserter_reply(sim, tmp_path):
    sim.inserter.inject("garble", match="G0", after=2)  # row 1's OK arrives as noise
    code, log = fault_run(sim, tmp_path)
    assert code == 1
    end = assert_log_complete(log, 1)
    assert "BadReply" in end["reason"] and "expected 'OK'" in end["reason"]
    assert_switched_off(sim)


def test_garbled_readback(sim, tmp_path):
    sim.supplies["z"].inject("garble", match="MEAS:CURR?", after=2)
    sol = write_solution(tmp_path / "sol.json", ramp(6))
    log = tmp_path / "run.jsonl"
    assert run_cli(sol, "--rig", write_rig(sim, tmp_path, readback=True), "--log", log, sim=sim) == 1
    end = assert_log_complete(read_log(log), 2)
    assert "BadReply" in end["reason"] and "MEAS:CURR?" in end["reason"]
    assert_switched_off(sim)


def test_garbled_idn_stops_before_any_current(sim, tmp_path):
    sim.supplies["z"].inject("garble", match="*IDN?")
    code, log = fault_run(sim, tmp_path)
    assert code == 1
    assert_log_complete(log, 0)
    # The supplies were never switched on, but still get the full shutdown.
    for inst in sim.supplies.values():
        assert "OUTP ON" not in inst.commands()
    assert_switched_off(sim)
    assert sim.inserter.commands() == ["M0"]  # never probed: the supplies come first


def test_port_held_by_another_program_is_not_shared(sim, tmp_path):
    sol = write_solution(tmp_path / "sol.json", ramp(3))
    other = SerialLink("other", sim.inserter.path, 115200, 0.1)
    try:
        assert run_cli(sol, "--rig", write_rig(sim, tmp_path), "--log", tmp_path / "run.jsonl", sim=sim) == 1
    finally:
        other.close()
    assert "Could not exclusively lock" in read_log(tmp_path / "run.jsonl")[-1]["reason"]
    assert_switched_off(sim, lost=("inserter",))


def test_link_works_on_any_pyserial_url():
    link = SerialLink("loop", "loop://", 9600, 0.2)
    try:
        assert link.query("MEAS:CURR?") == "MEAS:CURR?"  # loop:// echoes: one clean line
        link.send("CURR 1")
        assert link.query("*IDN?") == "*IDN?"  # the stale "CURR 1" was flushed first
    finally:
        link.close()


def test_port_that_cannot_be_opened(sim, tmp_path):
    rig = write_rig(sim, tmp_path)
    rig.write_text(rig.read_text().replace(sim.supplies["z"].path, "/nonexistent/ttyUSB9"))
    sol = write_solution(tmp_path / "sol.json", ramp(3))
    log = tmp_path / "run.jsonl"
    assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 1
    end = read_log(log)[-1]
    assert "cannot open /nonexistent/ttyUSB9" in end["reason"]
    assert end["shutdown"] == {"x": "ok", "y": "ok", "z": "not opened", "inserter": "not opened"}
    for axis in "xy":
        assert sim.supplies[axis].commands() == ["CURR 0", "OUTP OFF"]


# SIGTERM and SIGINT to a running subprocess: tests/rig/test_rig_safety.py, with every other
# signal that stops a run.


def test_normal_2hz_period(sim, tmp_path):
    """A short 2 Hz run: the median period is 500 ms (the 50-row figure is in
    benchmarks/rig_timing.py, not here)."""
    sol = write_solution(tmp_path / "sol.json", ramp(4))
    rig = write_rig(sim, tmp_path, rate_hz=2.0, reply_timeout_s=1.0)
    assert run_cli(sol, "--rig", rig, "--log", tmp_path / "run.jsonl", sim=sim) == 0
    periods = np.diff(sim.supplies["x"].times("CURR")[1:5])
    assert statistics.median(periods) == pytest.approx(0.5, abs=0.02)
    assert_switched_off(sim)


def test_default_log_path_is_in_the_current_folder(sim, tmp_path, monkeypatch):
    """Not in the solve's folder: the next `solve -o` there would be refused (a foreign file)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out").mkdir()
    sol = write_solution(tmp_path / "out" / "solution.json", ramp(2))
    assert run_cli(sol, "--rig", write_rig(sim, tmp_path), sim=sim) == 0
    assert_log_complete(read_log(tmp_path / "out.run.jsonl"), 2)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["solution.json"]


def read_header(proc, n: int, timeout_s: float = 60.0) -> list[str]:
    """The first ``n`` lines ``proc`` prints, each read with a deadline: a rig-sim that hangs
    or dies before its header is a clear failure, never a test that waits forever."""
    import queue
    import threading

    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(proc.stdout.readline()) for _ in range(n)], daemon=True).start()
    got: list[str] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n:
        try:
            line = lines.get(timeout=max(0.05, deadline - time.monotonic()))
        except queue.Empty:
            raise AssertionError(f"rig-sim printed {len(got)} of its {n} header lines in {timeout_s:g} s: {got}") from None
        if line == "":
            raise AssertionError(f"rig-sim ended (exit {proc.wait(5)}) after {len(got)} header lines: "
                                 f"{got}; stderr: {proc.stderr.read()[-400:]}")
        got.append(line)
    return got


def rig_sim_rehearsal(tmp_path, rows, *options, header_lines=5):
    """`mcr-opt rig-sim OPTIONS` in a subprocess, rehearsed against with `mcr-opt run` over
    ``rows``, then stopped by SIGTERM; returns its header lines and the rest of its output."""
    rig = tmp_path / "sim.toml"
    proc = subprocess.Popen([sys.executable, "-m", "mcr_opt", "rig-sim", "--out", str(rig),
                             "--rate-hz", "20", "--duration", "30", *options],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        header = read_header(proc, header_lines)
        assert header[0].startswith("x") and header[-1].startswith("rig file:"), header
        sol = write_solution(tmp_path / "sol.json", rows)
        assert run_cli(sol, "--rig", rig, "--log", tmp_path / "run.jsonl") == 0
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    return header, out


@pytest.mark.parametrize("script, words", [("print('x'); raise SystemExit(3)", r"ended \(exit 3\) after 1 header lines"),
                                           ("print('x', flush=True); import time; time.sleep(30)", "printed 1 of its")])
def test_a_rig_sim_that_dies_or_hangs_fails_the_read_at_once(script, words):
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with pytest.raises(AssertionError, match=words):
            read_header(proc, 5, timeout_s=2.0)
    finally:
        proc.kill()
        proc.wait()


def test_rig_sim_command_writes_a_usable_rig(tmp_path):
    """`mcr-opt rig-sim` in a subprocess, rehearsed against with `mcr-opt run`."""
    _, out = rig_sim_rehearsal(tmp_path, ramp(3))
    assert "x: 8 commands, CURR 0 A, output off" in out
    assert "inserter: 10 commands, position 600 steps, stopped" in out  # 5 moves, 5 M114


# ----------------------------------------------------------------------------- retraction
BACK = [(0.002, (0.0, 0.0, 0.01)), (0.001, (0.004, 0.0, 0.0)), (0.0, (0.0, 0.0, 0.0))]


def with_retraction(sol: Path, rows, version=1) -> Path:
    doc = json.loads(sol.read_text())
    doc["retraction"] = {"version": version, "schedule": [{"insertion_m": s, "field_T": list(b)} for s, b in rows]}
    sol.write_text(json.dumps(doc))
    return sol


def test_retraction_streams_after_the_schedule(sim, tmp_path):
    """--retract: the schedule, then the designed retraction, each row field first and
    then a signed move; the inserter ends where it started, the coils at zero and off."""
    sol = with_retraction(write_solution(tmp_path / "sol.json", ramp(3)), BACK)
    log = tmp_path / "run.jsonl"
    assert run_cli(sol, "--rig", write_rig(sim, tmp_path), "--log", log, "--retract", sim=sim) == 0
    moves = [c for c in sim.inserter.commands() if c != "M114"]  # M114: the position read back
    assert moves == ["G0 A0"] + ["G0 A200"] * 3 + ["G0 A-200"] * 3 + ["M0"]
    assert sim.inserter.responder.position_steps == 0
    fields = [b for _, b in ramp(3)] + [b for _, b in BACK]
    sent = np.array([[float(c.split()[1]) for c in sim.supplies[a].commands()[3:9]] for a in "xyz"]).T
    np.testing.assert_allclose(sent, np.array(fields) * 1e3 / 2.0, atol=1e-4)  # the sim rig's 2 mT/A
    assert_switched_off(sim)
    entries = read_log(log)
    assert assert_log_complete(entries, 6)["outcome"] == "completed"
    assert entries[0]["retract"] is True
    assert [e["steps"] for e in entries if e["event"] == "row"] == [200] * 3 + [-200] * 3
    # without --retract the same file runs its schedule only
    sim2_log = tmp_path / "run2.jsonl"
    assert run_cli(sol, "--rig", write_rig(sim, tmp_path), "--log", sim2_log, sim=sim) == 0
    assert sum(e["event"] == "row" for e in read_log(sim2_log)) == 3


@pytest.mark.parametrize("case", ["absent", "version", "goes_out", "big_withdrawal", "field", "closed_loop"])
def test_bad_retraction_refused_with_exit_2_and_nothing_sent(sim, tmp_path, capsys, case):
    sol = write_solution(tmp_path / "sol.json", ramp(3))
    back, extra, key = list(BACK), [], None
    if case == "absent":
        key = "retraction"
    elif case == "version":
        with_retraction(sol, back, version=2)
        key = "retraction.version"
    elif case == "goes_out":
        back[1] = (0.0025, (0.0, 0.0, 0.0))
        key = "retraction.schedule[1].insertion_m"
    elif case == "big_withdrawal":  # 2 mm in one row of a 1 mm problem
        back[0] = (0.001, (0.0, 0.0, 0.0))
        key = "retraction.schedule[0].insertion_m"
    elif case == "field":
        back[2] = (0.0, (0.0, -0.031, 0.0))
        key = "retraction.schedule[2].field_T[1]"
    else:
        extra, key = ["--closed-loop"], "--retract"
    if case not in ("absent", "version"):
        with_retraction(sol, back)
    log = tmp_path / "run.jsonl"
    assert run_cli(sol, "--rig", write_rig(sim, tmp_path), "--log", log, "--retract", *extra, sim=sim) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0], err
    if case != "closed_loop":
        assert str(sol) in err[0]
    assert all(not inst.commands() for inst in sim.instruments.values())
    assert not log.exists()
