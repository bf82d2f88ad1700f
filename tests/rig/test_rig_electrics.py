"""Coil electrics as they are (docs/rig.md, "Feasibility of every row"): coils of L/R =
0.5 s on supplies that cannot sink, a read-back that does not see the freewheeling
current, polarity relays switched only after 5 L/R at zero and a teslameter's zero, the
relay's time in the row's budget, dwell where the rig file allows it; and the
inserter's position read back before the next row. Hand computations, the simulated
coil against the closed form, and runs end to end on the simulated rig."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mcr_opt.errors import InputError
from mcr_opt.rig.config import Row
from mcr_opt.rig.lab_sims import SWITCH_FRACTION, CoilCircuit
from mcr_opt.rig.runner import VirtualClock
from mcr_opt.rig.instrument_sims import SimulatedRig
from mcr_opt.rig.slew import SWITCH_OVERHEAD_S, Electrics, plan_row_times
from test_rig_instruments import assert_coils_off
from test_rig_runner import assert_log_complete, assert_switched_off, ramp, read_log, run_cli, write_solution

# L/R = 0.5 s: 750 mH in 1.5 ohm, on 20 V; rating 15 A (1 % = 0.15 A)
SLOW = {"inductance_mH": 750.0, "resistance_ohm": 1.5, "compliance_V": 20.0}
TAU = 0.5


def slow(sinks: bool) -> Electrics:
    e = Electrics(np.full(3, 0.75), np.full(3, 1.5), np.full(3, 20.0))
    return e.resolved([sinks] * 3, [0.02] * 3, [15.0] * 3)


def rows_of(currents):
    return [Row(i, 0.001 * (i + 1), (0.0, 0.0, 0.0), tuple(c), 200, f"schedule[{i}]") for i, c in enumerate(currents)]


# ----------------------------------------------------------------------------- hand computations
def test_row_times_are_the_hand_computed_ones():
    e = slow(sinks=False)
    # a fall 4 -> 1 A without sink: the L/R decay, 0.5 ln 4 = 0.693 s
    assert e.change_time_s(0, 4.0, 1.0)[0] == pytest.approx(TAU * math.log(4.0))
    # to zero: down to 1 % of the rating, 0.5 ln(4 / 0.15)
    assert e.change_time_s(0, 4.0, 0.0)[0] == pytest.approx(TAU * math.log(4.0 / 0.15))
    # a rise 0 -> 2 A at 20 V: L 2 / (20 - 1.5 * 2) = 0.0882 s (the slower end's rate)
    assert e.change_time_s(0, 0.0, 2.0)[0] == pytest.approx(0.75 * 2 / 17.0, rel=1e-4)
    # a sign change through the relay: 5 L/R + relay + round trips + the rise
    assert e.change_time_s(0, 2.0, -2.0, flip=True)[0] == pytest.approx(2.5 + 0.02 + SWITCH_OVERHEAD_S + 0.75 * 2 / 17,
                                                                        rel=1e-4)
    # ... less the time already spent at zero setpoint
    assert e.change_time_s(0, 0.0, -2.0, flip=True, zero_for_s=2.0)[0] == pytest.approx(
        0.5 + 0.02 + SWITCH_OVERHEAD_S + 0.75 * 2 / 17, rel=1e-4)
    # a supply that sinks: the slew bound, L |b - a| / (V - R max)
    assert slow(True).change_time_s(0, 4.0, 1.0)[0] == pytest.approx(0.75 * (3 - 1e-4) / (20 - 6))


def test_schedule_refused_up_front_naming_the_row_and_the_time():
    e = slow(sinks=False)
    rows = rows_of([(4.0, 0, 0), (4.0, 0, 0), (1.0, 0, 0), (1.0, 0, 0)])
    with pytest.raises(InputError) as info:
        plan_row_times(rows, e, 2.0, (False,) * 3, False, "sol.json", "rig.toml")
    text = str(info.value)
    assert "schedule[2].field_T" in text and "row 2, axis x" in text and "needs 0.6931 s" in text, text
    # with dwell: row 2 holds two periods, the others one
    timing = plan_row_times(rows, e, 2.0, (False,) * 3, True, "sol.json", "rig.toml")
    assert timing.duration_s == (0.5, 0.5, 1.0, 0.5) and timing.start_s == (0.0, 0.5, 1.0, 2.0)
    assert timing.dwell[0]["row"] == 2 and timing.dwell[0]["dwell_s"] == 0.5


def test_time_at_zero_counts_toward_the_relay_wait():
    """+2 A, zero for two rows, then -2 A. The fall to zero (below 1 % of 15 A) decays
    0.5 ln(2 / 0.15) = 1.30 s: row 1 holds 3 periods; row 3 starts 2 s after the zero
    went out, so its switch waits 2.5 - 2 = 0.5 s more."""
    e = slow(sinks=False)
    rows = rows_of([(2.0, 0, 0), (0.0, 0, 0), (0.0, 0, 0), (-2.0, 0, 0)])
    timing = plan_row_times(rows, e, 2.0, (True,) * 3, True, "sol.json", "rig.toml")
    assert timing.duration_s[:3] == (0.5, 1.5, 0.5)
    need = 0.5 + 0.02 + SWITCH_OVERHEAD_S + 0.75 * 2 / 17
    assert timing.dwell[-1]["row"] == 3 and timing.dwell[-1]["needs_s"] == pytest.approx(need, abs=1e-5)
    assert timing.duration_s[3] == math.ceil(need / 0.5) * 0.5


# ----------------------------------------------------------------------------- the simulated coil
def test_coil_that_cannot_sink_decays_with_L_over_R_unseen_by_its_shunt():
    clock = VirtualClock()
    coil = CoilCircuit(0.75, 1.5, 40.0, clock=clock, can_sink=False, shunt_sees_freewheel=False)
    coil.compliance_V = 20.0
    coil.output(True, 15.0)
    coil.set(2.0)
    clock.sleep(1.0)  # far beyond the rise
    assert coil.current() == 2.0 and coil.shunt_A() == 2.0
    coil.set(0.0)
    for t in (0.1, 0.5, 1.0, 2.5):
        clock.now = 1.0 + t
        assert coil.current() == pytest.approx(2.0 * math.exp(-t / TAU), rel=1e-9)  # the closed form
        assert coil.shunt_A() == 0.0  # the read-back sees nothing of it
    # a partial fall stops at the new setpoint, where the supply takes over
    coil.set(1.0)
    clock.sleep(1.0)
    coil.set(3.0)
    clock.sleep(1.0)
    coil.set(1.0)
    clock.sleep(TAU * math.log(3.0) * 0.5)
    assert coil.current() == pytest.approx(3.0 * math.exp(-math.log(3.0) * 0.5)) and coil.shunt_A() == 0.0
    clock.sleep(TAU * math.log(3.0))
    assert coil.current() == 1.0 and coil.shunt_A() == 1.0


# ----------------------------------------------------------------------------- end to end
FLIP = [(0.001, (0.004, 0.0, 0.0)), (0.002, (0.004, 0.0, 0.0)), (0.003, (-0.004, 0.0, 0.0)), (0.004, (-0.004, 0.0, 0.0))]


def test_slow_coils_refused_up_front_or_run_with_their_dwell(tmp_path, capsys):
    """L/R = 0.5 s Genesys axes (no sink, a shunt blind to the freewheeling current), x
    +2 A -> -2 A at row 2, 2 Hz, an F71 teslameter. Without dwell: refused, exit 2, the row
    and the time named, nothing sent. With dwell: the relay switches only with the real
    current below 1 % of the rating, the row is held as long as it needs, and the run
    ends at zero."""
    sol = write_solution(tmp_path / "sol.json", FLIP)
    with SimulatedRig(supply="tdk-genesys", electrics=SLOW, teslameter="lakeshore-f71") as sim:
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=2.0, reply_timeout_s=1.0))
        log = tmp_path / "run.jsonl"
        assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 2
        err = capsys.readouterr().err
        assert "schedule[2].field_T" in err and "row 2, axis x" in err and "needs 2.6" in err, err
        assert all(not inst.commands() for inst in sim.instruments.values()) and not log.exists()

        rig.write_text(sim.rig_toml(rate_hz=2.0, reply_timeout_s=1.0, timing_keys={"allow_dwell": True}))
        assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 0
        relay = sim.relays["x"].responder
        assert [s[1] for s in relay.switches] == ["-"]
        assert relay.switches[0][2] < SWITCH_FRACTION * sim.rating_A  # the real current at the switch
        assert_coils_off(sim)  # every circuit below 1 %, no output off under current
    entries = read_log(log)
    rows = [e for e in entries if e["event"] == "row"]
    assert rows[2]["dwell_s"] == 2.5 and rows[2]["polarity"][0]["to"] == "-"
    assert abs(rows[2]["polarity"][0]["field_current_A"]) < 0.15  # the teslameter saw x at zero
    assert rows[3]["t_s"] - rows[2]["t_s"] >= 3.0 - 0.05
    assert assert_log_complete(entries, 4)["outcome"] == "completed"


def test_a_fault_with_slow_coils_ends_at_zero(tmp_path):
    """The inserter lost during row 1 with 2 A in an L/R = 0.5 s coil on a supply that
    cannot sink: the shutdown zeroes it and waits 5 L/R (its read-back says 0 at once)
    before the output goes off; every coil ends below 1 % of the rating."""
    sol = write_solution(tmp_path / "sol.json", FLIP)
    with SimulatedRig(supply="tdk-genesys", electrics=SLOW) as sim:
        sim.inserter.inject("vanish", match="G0", after=2)  # the probe's and row 0's moves answered
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=2.0, reply_timeout_s=0.5, timing_keys={"allow_dwell": True}))
        log = tmp_path / "run.jsonl"
        assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 1
        assert_coils_off(sim)
        x = sim.supplies["x"]
        assert x.times("OUT 0")[-1] - x.times("PC 0.0000")[-1] >= 5 * TAU - 0.01
    end = read_log(log)[-1]
    assert end["outcome"] == "fault" and end["row_in_progress"] == 1


def test_the_relay_waits_for_the_teslameters_zero(tmp_path):
    """A field that stays on x after its 5 L/R at zero (the meter sees 1 mT = 0.5 A in
    coil x): the relay is not switched and the run stops, at zero."""
    sol = write_solution(tmp_path / "sol.json", FLIP)
    moves = {"n": 0}

    def arm(name, t, line):
        if name == "inserter" and line.startswith("G0"):
            moves["n"] += 1
            if moves["n"] == 3:  # after row 1's move: the field of row 2's switch
                sim.teslameter.responder.inject_fault("x", 1.0)

    fast = dict(SLOW, inductance_mH=75.0)  # L/R = 50 ms: a quick run
    with SimulatedRig(supply="tdk-genesys", electrics=fast, teslameter="lakeshore-f71", on_command=arm) as sim:
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=2.0, reply_timeout_s=0.5, tolerance_mT=2.0))
        log = tmp_path / "run.jsonl"
        assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 1
        assert sim.relays["x"].responder.switches == []
        assert_coils_off(sim)
    end = read_log(log)[-1]
    assert "teslameter still sees" in end["reason"] and "not switched" in end["reason"], end["reason"]
    assert end["row_in_progress"] == 2


def test_a_move_that_did_not_complete_is_a_fault(tmp_path):
    """The inserter acknowledges every move, but stalls at 700 steps: row 4 reads the
    position back (700, 800 were sent) and stops before its field goes out."""
    sol = write_solution(tmp_path / "sol.json", ramp(8))
    with SimulatedRig(inserter_stall_at_steps=700) as sim:
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=10.0, reply_timeout_s=0.3))
        log = tmp_path / "run.jsonl"
        assert run_cli(sol, "--rig", rig, "--log", log, sim=sim) == 1
        assert_switched_off(sim)
        assert sum(c.startswith("CURR ") for c in sim.supplies["x"].commands()) == 1 + 4 + 1  # not row 4's
    entries = read_log(log)
    end = assert_log_complete(entries, 4)
    assert "inserter: reports 700 steps, 800 were sent" in end["reason"] and end["row_in_progress"] == 4
    assert [e["inserter_steps"] for e in entries if e["event"] == "row"] == [0, 200, 400, 600]


def test_a_slow_move_is_waited_for(tmp_path):
    sol = write_solution(tmp_path / "sol.json", ramp(4))
    with SimulatedRig() as sim:
        sim.inserter.responder.speed_steps_s = 800.0  # 200 steps: 250 ms after the OK, beyond the period
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=5.0, reply_timeout_s=0.5))
        assert run_cli(sol, "--rig", rig, "--log", tmp_path / "run.jsonl", sim=sim) == 0
        assert sim.inserter.commands().count("M114") > 1 + 4 + 1  # polled until each move was done


# ----------------------------------------------------------------------------- the teslameter's pose
RIG = """
[coil]
mT_per_A = [[2.0,0,0],[0,2.0,0],[0,0,2.0]]
max_current_A = 15
max_field_mT = 30
[supplies.x]
port = "loop://"
[supplies.y]
port = "loop://"
[supplies.z]
port = "loop://"
[inserter]
port = "loop://"
steps_per_mm = 200
[teslameter]
port = "loop://"
position_mm = [10, 0, 5]
tolerance_mT = 1.0
{extra}
"""


def test_prediction_at_the_probes_pose(tmp_path):
    """A probe turned 90 degrees about z (its x along the coil's y) with its own field map
    (3 mT/A on x there): 1 A in coil x reads (0, -3, 0) in the probe's axes."""
    from mcr_opt.rig.config import read_rig
    from mcr_opt.rig.teslameter import FieldCheck

    (tmp_path / "probe.toml").write_text("[coil]\nmT_per_A = [[3.0,0,0],[0,2.0,0],[0,0,2.0]]\n")
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(RIG.format(extra='probe_axes = [[0,1,0],[-1,0,0],[0,0,1]]\nfield_map = "probe.toml"'))
    t = read_rig(rig_file).teslameter
    check = FieldCheck(None, t.field_model, t.tolerance_mT, t.position_mm, probe_axes=t.probe_axes)
    np.testing.assert_allclose(check.predicted_mT([1.0, 0.0, 0.0]), [0.0, -3.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(check.predicted_mT([0.0, 1.0, 0.0]), [2.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("extra, ok", [
    ('protocol = "lakeshore-475"', False),  # its one axis along the coil's z: x and y unseen
    ('protocol = "lakeshore-475"\nprobe_axes = [[0.70710678,-0.70710678,0],[0.40824829,0.40824829,-0.81649658],'
     '[0.57735027,0.57735027,0.57735027]]', True),
    ('probe_axes = [[1,0,0],[0,1,0],[0,0,-1]]', False),  # not right-handed
])
def test_a_one_axis_probe_must_see_every_coil(tmp_path, capsys, extra, ok):
    from mcr_opt.cli import main

    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(RIG.format(extra=extra))
    sol = write_solution(tmp_path / "sol.json", ramp(2))
    code = main(["run", str(sol), "--rig", str(rig_file), "--dry-run"])
    err = capsys.readouterr().err
    if ok:
        assert code == 0, err
    else:
        assert code == 2 and "teslameter.probe_axes" in err and len(err.strip().splitlines()) == 1, err
