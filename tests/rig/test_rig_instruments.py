"""Whole runs on the simulated rig with each supply driver, addressed as VISA resources
(pyvisa-py on pseudo-terminals; the supplies drive RL coils, docs/rig.md): polarity
relays switched only at zero current, also when a signal stops the run mid-ramp; a
schedule beyond a coil's slew limit refused before any port opens; read-back and
teslameter faults stop the run with the coils off."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mcr_opt.errors import InputError
from mcr_opt.rig.config import read_rig
from mcr_opt.rig.lab_sims import SWITCH_FRACTION
from mcr_opt.rig.runner import _STOP_SIGNAL_NAMES
from mcr_opt.rig.instrument_sims import SimulatedRig
from test_rig_runner import (FAST_HZ, TIMEOUT_S, assert_log_complete, read_log, rig_sim_rehearsal, run_cli,
                             write_solution)


def turning(n, step_rad=0.6, amplitude_T=0.02):
    """n rows, 1 mm each, the field turning in the x-z plane: x and z change sign."""
    return [((r + 1) * 0.001, (amplitude_T * np.cos(step_rad * r), 0.0, amplitude_T * np.sin(step_rad * r)))
            for r in range(n)]


def assert_coils_off(sim):
    """Every axis carries (almost) no current, every output is off, and no output went off
    and no relay switched with current flowing."""
    rating = sim.rating_A
    for axis, inst in sim.supplies.items():
        assert not inst.responder.output_on, axis
        assert inst.responder.current_A == 0.0, axis
    for axis, circuit in sim.circuits.items():
        if sim.supply_kind != "scpi":
            assert abs(circuit.current()) < SWITCH_FRACTION * rating, axis
        assert circuit.off_under_current == [], axis
    for axis, relay in sim.relays.items():
        assert relay.responder.under_load == [], (axis, relay.responder.switches)


@pytest.mark.parametrize("supply", ["scpi", "kepco-bop", "tdk-genesys"])
def test_run_with_each_driver_as_visa_resources(tmp_path, supply):
    rows = turning(12)
    sol = write_solution(tmp_path / "sol.json", rows)
    with SimulatedRig(supply=supply) as sim:
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=FAST_HZ, reply_timeout_s=TIMEOUT_S, visa=True))
        assert "resource = \"ASRL/dev/pts/" in rig.read_text() and "port =" not in rig.read_text()
        log = tmp_path / "run.jsonl"
        assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 0
        entries = read_log(log)
        assert assert_log_complete(entries, 12)["outcome"] == "completed"
        assert_coils_off(sim)
        row_lines = [e for e in entries if e["event"] == "row"]
        if supply != "scpi":  # every row read back, settled, against what was sent a period earlier
            for before, after in zip(row_lines, row_lines[1:]):
                np.testing.assert_allclose(after["settled_A"], before["currents_A"], atol=0.02 * 15)
        if supply == "tdk-genesys":
            currents = np.array([e["currents_A"] for e in row_lines])
            for k, axis in enumerate("xyz"):
                signs = np.sign(np.round(currents[:, k], 4))
                signs = signs[signs != 0]
                changes = int(np.sum(signs[1:] != signs[:-1])) + int(len(signs) and signs[0] < 0)
                relay = sim.relays[axis].responder
                assert len(relay.switches) == changes, axis
                logged = [p for e in row_lines for p in e.get("polarity", []) if p["axis"] == axis]
                assert len(logged) == changes
                assert all(p["readback_A"] < SWITCH_FRACTION * p["rating_A"] for p in logged)
            assert sum(len(r.responder.switches) for r in sim.relays.values()) >= 2


def test_dry_run_walks_the_lab_drivers(tmp_path, capsys):
    sol = write_solution(tmp_path / "sol.json", turning(6))
    for supply in ("kepco-bop", "tdk-genesys"):
        with SimulatedRig(supply=supply, teslameter="lakeshore-f71") as sim:
            rig = tmp_path / "rig.toml"
            rig.write_text(sim.rig_toml(rate_hz=FAST_HZ, visa=True))
            assert run_cli(sol, "--rig", rig, "--dry-run") == 0
            out = capsys.readouterr().out
            assert all(not inst.commands() for inst in sim.instruments.values())
            assert "FETC:DC? ALL" in out
            assert ("FUNC:MODE CURR" in out) if supply == "kepco-bop" else ("POL -" in out and "FLD 0" in out)


def test_slew_limit_refused_before_any_port_opens(tmp_path, capsys):
    # 0.5 H coils at 20 Hz: (20 V - 1.5 ohm * 2.6 A) / 0.5 H * 0.05 s = 1.61 A a period up to 2.6 A.
    electrics = {"inductance_mH": 500.0, "resistance_ohm": 1.5, "compliance_V": 20.0}
    rows = [(0.001 * (r + 1), (0.0, 0.0004 * (r + 1), 0.0)) for r in range(4)]  # y: 0.2 A a row: fine
    rows[3] = (0.004, (0.0, 0.0052, 0.0))  # y jumps 0.6 -> 2.6 A in one period
    sol = write_solution(tmp_path / "sol.json", rows)
    with SimulatedRig(supply="kepco-bop", electrics=electrics) as sim:
        text = sim.rig_toml(rate_hz=20.0, visa=True).replace("ASRL/dev/", "ASRL/nonexistent/dev/")
        rig = tmp_path / "rig.toml"
        rig.write_text(text)
        log = tmp_path / "run.jsonl"
        assert run_cli(sol, "--rig", rig, "--log", log) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "schedule[3].field_T" in err[0] and "row 3, axis y" in err[0], err
        assert not log.exists()
        # Within the bound it runs (so the refusal above was the slew check, not the ports).
        rows[3] = (0.004, (0.0, 0.0016, 0.0))
        write_solution(tmp_path / "sol.json", rows)
        rig.write_text(sim.rig_toml(rate_hz=FAST_HZ, visa=True))
        assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 0
        assert_coils_off(sim)


def test_slew_limit_holds_across_the_retraction(tmp_path, capsys):
    """--retract: the slew bound runs on across the insertion's end; a retraction row that
    breaks it is named by its own key, and nothing is sent."""
    electrics = {"inductance_mH": 500.0, "resistance_ohm": 1.5, "compliance_V": 20.0}
    rows = [(0.001 * (r + 1), (0.0, 0.0004 * (r + 1), 0.0)) for r in range(3)]  # y up to 0.6 A
    sol = write_solution(tmp_path / "sol.json", rows)
    doc = json.loads(sol.read_text())
    doc["retraction"] = {"version": 1, "schedule": [{"insertion_m": 0.002, "field_T": [0.0, 0.0008, 0.0]},
                                                    {"insertion_m": 0.001, "field_T": [0.0, 0.0052, 0.0]}]}
    sol.write_text(json.dumps(doc))  # y jumps 0.4 -> 2.6 A in the retraction's second row
    with SimulatedRig(supply="kepco-bop", electrics=electrics) as sim:
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=20.0, visa=True).replace("ASRL/dev/", "ASRL/nonexistent/dev/"))
        log = tmp_path / "run.jsonl"
        assert run_cli(sol, "--rig", rig, "--log", log, "--retract") == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "retraction.schedule[1].field_T" in err[0] and "row 4, axis y" in err[0], err
        assert not log.exists()


@pytest.mark.parametrize("supply, meter, axis", [("kepco-bop", "lakeshore-f71", "y"), ("kepco-bop", "lakeshore-475", "z"),
                                                  ("kepco-bop", "lakeshore-475", "x"), ("kepco-bop", "lakeshore-475", "y"),
                                                  ("scpi", "lakeshore-f71", "x"), ("tdk-genesys", "lakeshore-f71", "y")])
def test_teslameter_coil_fault_stops_within_two_rows(tmp_path, supply, meter, axis):
    """A coil fault on any axis stops the run, the one-axis 475 included: its probe is
    turned (probe_axes) so that each coil axis has a share of its one reading. (On the
    Genesys, y carries no current: the relays' zero checks of x and z do not see it.)"""
    sol = write_solution(tmp_path / "sol.json", turning(20))
    moves = {"n": 0}

    def arm(name, t, line):  # from row 6's reading on: after the probe's and rows 0-5's moves
        if name == "inserter" and line.startswith("G0"):
            moves["n"] += 1
            if moves["n"] == 7:
                sim.teslameter.responder.inject_fault(axis, mT)

    with SimulatedRig(supply=supply, teslameter=meter, on_command=arm) as sim:
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=FAST_HZ, reply_timeout_s=TIMEOUT_S, tolerance_mT=1.0))
        # the fault, coil frame, that the probe's measured axes see as 1.5 mT
        seen = np.abs(sim.probe_axes[:, "xyz".index(axis)])
        mT = 1.5 / (seen[2] if meter == "lakeshore-475" else 1.0)
        log = tmp_path / "run.jsonl"
        assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 1
        entries = read_log(log)
        end = entries[-1]
        probe_axis = axis if meter == "lakeshore-f71" else "z"  # the 475 measures its probe's z
        assert "teslameter" in end["reason"] and "1.500 mT" in end["reason"]
        assert f"on probe {probe_axis}" in end["reason"], end["reason"]
        assert end["row_in_progress"] == 7 and end["rows_done"] == 7  # row 6 off once, row 7 twice: stop
        rows = [e for e in entries if e["event"] == "row"]
        # Before the fault only the read-back's resolution (the Genesys answers in mA: 1 uT at 2 mT/A).
        assert all(e["field_diff_mT"] < 0.01 for e in rows[:6])
        assert rows[6]["field_diff_mT"] == pytest.approx(1.5, abs=0.01)
        assert_log_complete(entries, 7)
        assert_coils_off(sim)


def test_readback_that_stays_off_is_a_fault(tmp_path):
    sol = write_solution(tmp_path / "sol.json", turning(10))
    with SimulatedRig(supply="kepco-bop") as sim:
        sim.circuits["x"].max_V = 0.3  # a supply stuck at 0.3 V: at most 0.2 A into 1.5 ohm
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=FAST_HZ, reply_timeout_s=TIMEOUT_S))
        log = tmp_path / "run.jsonl"
        assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 1
        end = read_log(log)[-1]
        assert "BadReply: x: reads" in end["reason"] and "two rows in a row" in end["reason"]
        assert end["rows_done"] == 2  # row 0's current read off at rows 1 and 2
        for inst in sim.supplies.values():
            assert not inst.responder.output_on


# ----------------------------------------------------------------------------- signals mid-ramp
# Every named stop signal of the runner on this platform, and the ends of the real-time range.
SIGNALS = [n for n in _STOP_SIGNAL_NAMES if hasattr(signal, n)] + ["SIGRTMIN", "SIGRTMAX"]


@pytest.mark.parametrize("name", SIGNALS)
def test_genesys_signal_mid_ramp_ends_at_zero_without_switching_under_current(tmp_path, name):
    """75 mH coils at 5 Hz on supplies that cannot sink: a sign change of x (+-1.5 A) waits
    5 L/R = 0.25 s at zero before the relay may switch (the rows held longer: allow_dwell);
    the signal arrives right after the zero went out, while the drive waits."""
    signum = getattr(signal, name)
    rows = [(0.001 * (r + 1), (0.003 * (-1) ** r, 0.0, 0.001)) for r in range(20)]
    sol = write_solution(tmp_path / "sol.json", rows)
    electrics = {"inductance_mH": 75.0, "resistance_ohm": 1.5, "compliance_V": 20.0}
    with SimulatedRig(supply="tdk-genesys", electrics=electrics) as sim:
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=5.0, reply_timeout_s=1.0, visa=True, timing_keys={"allow_dwell": True}))
        log = tmp_path / "run.jsonl"
        proc = subprocess.Popen([sys.executable, "-m", "mcr_opt", "run", str(sol), "--rig", str(rig), "--log",
                                 str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            deadline = time.monotonic() + 30
            x = sim.supplies["x"]
            # The start sends one PC 0.0000; the second is the first flip's zero (row 1).
            while x.commands().count("PC 0.0000") < 2 and time.monotonic() < deadline:
                time.sleep(0.0005)
            proc.send_signal(signum)
            out, err = proc.communicate(timeout=20)
            sim.settle()
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 128 + signum, err
        end = read_log(log)[-1]
        assert end["outcome"] == "stopped" and end["shutdown"] == {"x": "ok", "y": "ok", "z": "ok", "inserter": "ok"}
        # Stopped inside the row whose sign change was under way (or, on a starved machine, the next).
        assert end["row_in_progress"] in (1, 2)
        assert_coils_off(sim)
        assert x.commands()[-1] == "OUT 0"


# ----------------------------------------------------------------------------- rig file
BASE = """
[coil]
mT_per_A = [[2.0,0,0],[0,2.0,0],[0,0,2.0]]
max_current_A = 15
max_field_mT = 30
{electrics}
[supplies.x]
{x}
[supplies.y]
port = "loop://"
[supplies.z]
port = "loop://"
{extra}
[inserter]
port = "loop://"
steps_per_mm = 200
"""
ELECTRICS = "[coil.electrics]\ninductance_mH = 12\nresistance_ohm = 1.5\ncompliance_V = 20\n"
GENESYS_X = 'resource = "ASRL/dev/ttyUSB0::INSTR"\nprotocol = "tdk-genesys"\naddress = 1'


@pytest.mark.parametrize("electrics, x, extra, key", [
    ("", 'port = "loop://"\nresource = "ASRL1::INSTR"', "", "supplies.x.resource"),
    ("", 'resource = "COM3"', "", "supplies.x.resource"),
    ("", 'resource = "ASRL/dev/ttyUSB0::INSTR"\nprotocol = "kepco-bop"', "", "coil.electrics"),
    (ELECTRICS, 'resource = "ASRL/dev/ttyUSB0::INSTR"\nprotocol = "tdk-genesys"', "", "supplies.x.address"),
    (ELECTRICS, GENESYS_X.replace("address = 1", "address = 31"), "", "supplies.x.address"),
    (ELECTRICS, GENESYS_X, "", "polarity.x"),
    (ELECTRICS, 'port = "loop://"', '[polarity.x]\nport = "loop://"', "polarity.x"),
    (ELECTRICS, 'port = "loop://"\nprotocol = "kepco-bop"\noptions = {negative_limit_A = 20}', "",
     "supplies.x.options.negative_limit_A"),
    (ELECTRICS.replace("= 12", "= 0"), 'port = "loop://"', "", "coil.electrics.inductance_mH"),
    ("", 'port = "loop://"', '[teslameter]\nport = "loop://"\nposition_mm = [0, 0, 0]', "teslameter.tolerance_mT"),
    ("", 'port = "loop://"', '[visa]\nbackend = "@ni"', "visa.backend"),
    ("", 'port = "loop://"', '[visa]\nbackend = "missing.yaml@sim"', "visa.backend"),
])
def test_rig_file_errors_name_the_key(tmp_path, electrics, x, extra, key):
    path = tmp_path / "rig.toml"
    path.write_text(BASE.format(electrics=electrics, x=x, extra=extra))
    with pytest.raises(InputError) as err:
        read_rig(path)
    assert err.value.key == key, str(err.value)


def test_log_names_where_each_device_is(tmp_path):
    sol = write_solution(tmp_path / "sol.json", turning(2))
    with SimulatedRig(supply="tdk-genesys", teslameter="lakeshore-475") as sim:
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=FAST_HZ, visa=True))
        log = tmp_path / "run.jsonl"
        assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 0
        start = read_log(log)[0]
        assert start["ports"]["polarity.z"] == sim.relays["z"].resource
        assert start["ports"]["teslameter"] == sim.teslameter.resource
        ready = read_log(log)[1]
        assert ready["idn"]["teslameter"].startswith("LSCI,MODEL475") and ready["idn"]["polarity.x"] == "polarity +"
        json.dumps(start)


# ----------------------------------------------------------------------------- coil-fit --measure
def test_coil_fit_measures_with_the_rig_and_finds_the_true_coil(tmp_path, capsys):
    from mcr_opt.cli import main
    from mcr_opt.rig.coil import read_coil_file

    true_M = np.array([[2.05, 0.04, -0.03], [0.02, 1.96, 0.05], [-0.01, 0.03, 2.1]])
    true_offset = np.array([0.02, -0.03, 0.05])
    with SimulatedRig(supply="kepco-bop", teslameter="lakeshore-f71", true_coil=(true_M, true_offset)) as sim:
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=FAST_HZ, reply_timeout_s=TIMEOUT_S, visa=True))
        out = tmp_path / "coil.toml"
        assert main(["coil-fit", "--rig", str(rig), "--measure", "--settle-s", "0.02", "-o", str(out)]) == 0
        sim.settle()
        assert_coils_off(sim)
        fitted = read_coil_file(out)
        # The 0.1 mA command resolution and the 7-digit teslameter reply bound the error.
        np.testing.assert_allclose(fitted.mT_per_A, true_M, atol=1e-4)
        np.testing.assert_allclose(fitted.offset_mT, true_offset, atol=1e-4)
        readings = (tmp_path / "coil_measurements.csv").read_text().splitlines()
        assert readings[0] == "I_x_A,I_y_A,I_z_A,B_x_mT,B_y_mT,B_z_mT" and len(readings) == 19
    # The 475 measures one axis: refused after its first reading, coils off.
    with SimulatedRig(supply="kepco-bop", teslameter="lakeshore-475") as sim:
        rig.write_text(sim.rig_toml(rate_hz=FAST_HZ, reply_timeout_s=TIMEOUT_S))
        capsys.readouterr()
        assert main(["coil-fit", "--rig", str(rig), "--measure", "--settle-s", "0.02",
                     "-o", str(tmp_path / "coil2.toml")]) == 1
        assert "three field components" in capsys.readouterr().err
        sim.settle()
        assert_coils_off(sim)
        assert not (tmp_path / "coil2.toml").exists()


def test_coil_fit_measure_refuses_a_pattern_beyond_the_limits_before_any_port(tmp_path, capsys):
    from mcr_opt.cli import main

    with SimulatedRig(supply="kepco-bop", teslameter="lakeshore-f71") as sim:
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=FAST_HZ, visa=True))
        assert main(["coil-fit", "--rig", str(rig), "--measure", "--level-A", "16", "-o",
                     str(tmp_path / "c.toml")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--level-A" in err[0] and "max_current_A" in err[0]
        assert all(not inst.commands() for inst in sim.instruments.values())


def test_rig_sim_command_with_lab_instruments(tmp_path):
    """`mcr-opt rig-sim --supply tdk-genesys --teslameter lakeshore-f71 --visa` in a
    subprocess: a usable rig file of VISA resources; on exit the relays' report."""
    header, out = rig_sim_rehearsal(tmp_path, turning(6), "--supply", "tdk-genesys", "--teslameter", "lakeshore-f71",
                                    "--visa", "--allow-dwell", header_lines=9)
    assert "::INSTR" in header[0]
    # the Genesys cannot sink: after 5 L/R at zero the coil keeps a residue below 1 % (e^-5 of where it was)
    line = next(l for l in out.splitlines() if l.startswith("polarity.x:"))
    assert line.startswith("polarity.x: 1 switches") and line.endswith("(0 at or above 1 % of 15 A)"), out
    assert "x: " in out and "output off" in out
