"""Every lab driver against its exact command and reply list, no hardware (in the style of
pymeasure's ``expected_protocol``), then against the shipped pyvisa-sim models
(hardware/sim) through a real pyvisa session, and the simulated instruments' physics."""

from __future__ import annotations

import math
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.errors import InputError
from mcr_opt.rig import config  # noqa: F401 - registers the drivers
from mcr_opt.rig.drivers.kepco_bop import KepcoBop
from mcr_opt.rig.drivers.lakeshore_475 import LakeShore475
from mcr_opt.rig.drivers.lakeshore_f71 import LakeShoreF71
from mcr_opt.rig.drivers.relay_v1 import RelayV1
from mcr_opt.rig.drivers.tdk_genesys import TdkGenesys
from mcr_opt.rig.lab_sims import CoilCircuit, GenesysBusSim, GenesysUnitSim, KepcoBopSim
from mcr_opt.rig.protocols import PointsV1Tracker, ScpiSupply
from mcr_opt.rig.transport import BadReply, DeviceTimeout, RigFault, VisaLink

HARDWARE = Path(__file__).resolve().parents[2] / "hardware"


class ExpectedLink:
    """A link that takes exactly the expected ``(sent, reply)`` pairs, in order; ``reply``
    None for a line that is not answered. Anything else fails the test at once."""

    def __init__(self, pairs, name="dev"):
        self.pairs = list(pairs)
        self.name = name
        self.done = 0

    def _take(self, line, answered):
        assert self.done < len(self.pairs), f"unexpected extra line {line!r}"
        sent, reply = self.pairs[self.done]
        assert line == sent, f"line {self.done}: sent {line!r}, expected {sent!r}"
        assert (reply is not None) == answered, f"{line!r}: {'query' if answered else 'send'} not expected"
        self.done += 1
        if isinstance(reply, Exception):
            raise reply
        return reply

    def send(self, line):
        self._take(line, False)

    def query(self, line):
        return self._take(line, True)


@contextmanager
def expected_protocol(cls, pairs, options=None):
    """Yield a ``cls`` instrument on a link that expects exactly ``pairs``; on leaving,
    every pair must have been used."""
    link = ExpectedLink(pairs)
    yield cls(link, options or {})
    assert link.done == len(link.pairs), f"not sent: {link.pairs[link.done:]}"


OK = '0,"No error"'


# ----------------------------------------------------------------------------- kepco-bop
def test_kepco_start_row_and_shutdown_stream():
    with expected_protocol(KepcoBop, [
        ("*IDN?", "KEPCO,BOP 20-20,E1234,4.0"),
        ("FUNC:MODE CURR", None), ("SYST:ERR?", OK),
        ("VOLT 20.0000", None), ("SYST:ERR?", OK),  # the protection limit, after the mode change
        ("CURR 0.0000", None), ("SYST:ERR?", OK),
        ("OUTP ON", None), ("SYST:ERR?", OK),
        ("CURR -2.5000", None), ("SYST:ERR?", OK),
        ("MEAS:CURR?", "-2.4998"),
        ("OUTP OFF", None), ("SYST:ERR?", OK),
    ]) as bop:
        assert bop.identify() == "KEPCO,BOP 20-20,E1234,4.0"
        bop.configure(20.0)
        bop.zero()
        bop.output(True)
        bop.set_current(-2.5)
        assert bop.read_current() == pytest.approx(-2.4998)
        bop.output(False)


@pytest.mark.parametrize("reply", ['-222,"Data out of range"', "garbage", ""])
def test_kepco_error_queue_is_a_fault(reply):
    with expected_protocol(KepcoBop, [("CURR 5.0000", None), ("SYST:ERR?", reply)]) as bop:
        with pytest.raises(BadReply, match="CURR 5.0000"):
            bop.set_current(5.0)


def test_kepco_limits_per_sign():
    assert KepcoBop.check_options({}, 15.0, "rig.toml", "supplies.x") == (-15.0, 15.0)
    assert KepcoBop.check_options({"negative_limit_A": 10}, 15.0, "rig.toml", "supplies.x") == (-10.0, 15.0)
    with pytest.raises(InputError, match="supplies.x.options.positive_limit_A"):
        KepcoBop.check_options({"positive_limit_A": 16}, 15.0, "rig.toml", "supplies.x")


def test_kepco_meas_not_a_number():
    with expected_protocol(KepcoBop, [("MEAS:CURR?", "nan")]) as bop:
        with pytest.raises(BadReply, match="MEAS:CURR?"):
            bop.read_current()


# ----------------------------------------------------------------------------- tdk-genesys
STT = "MV(0.000),PV(20.000),MC(0.000),PC(0.000),SR(00),FR(00)"


def test_genesys_start_row_and_shutdown_stream():
    with expected_protocol(TdkGenesys, [
        ("ADR 6", "OK"), ("STT?", STT),
        ("FLD 0", "OK"), ("OVP 22.00", "OK"), ("PV 20.00", "OK"),  # foldback off, OVP before PV
        ("PC 0.0000", "OK"), ("OUT 1", "OK"),
        ("PC 2.5000", "OK"), ("MC?", "2.499"),
        ("OUT 0", "OK"),
    ], {"address": 6}) as gen:
        assert "address 6" in gen.identify()
        gen.configure(20.0)
        gen.zero()
        gen.output(True)
        gen.set_current(2.5)
        assert gen.read_current() == pytest.approx(2.499)
        gen.output(False)


def test_genesys_units_sharing_a_line_are_readdressed():
    link = ExpectedLink([("ADR 1", "OK"), ("PC 1.0000", "OK"), ("ADR 2", "OK"), ("PC 2.0000", "OK"),
                         ("MC?", "2.000"), ("ADR 1", "OK"), ("MC?", "1.000")])
    x, y = TdkGenesys(link, {"address": 1}), TdkGenesys(link, {"address": 2})
    x.set_current(1.0)
    y.set_current(2.0)
    assert y.read_current() == 2.0
    assert x.read_current() == 1.0
    assert link.done == len(link.pairs)


def test_genesys_refusals():
    with expected_protocol(TdkGenesys, [("ADR 3", "OK"), ("PC 30.0000", "E04")], {"address": 3}) as gen:
        with pytest.raises(BadReply, match="E04"):
            gen.set_current(30.0)
    with expected_protocol(TdkGenesys, [], {"address": 3}) as gen:  # nothing sent at all
        with pytest.raises(RigFault, match="magnitude"):
            gen.set_current(-1.0)
    with expected_protocol(TdkGenesys, [("ADR 3", "")], {"address": 3}) as gen:
        with pytest.raises(BadReply, match="ADR 3"):
            gen.identify()


def test_genesys_lost_answer_readdresses_next_time():
    link = ExpectedLink([("ADR 4", "OK"), ("MC?", DeviceTimeout("no reply")), ("ADR 4", "OK"), ("MC?", "0.000")])
    gen = TdkGenesys(link, {"address": 4})
    with pytest.raises(DeviceTimeout):
        gen.read_current()
    assert gen.read_current() == 0.0
    assert link.done == 4


# ----------------------------------------------------------------------------- relay, teslameters
def test_relay_stream_and_refusals():
    with expected_protocol(RelayV1, [("POL?", "+"), ("POL -", "OK"), ("POL?", "-")]) as relay:
        assert relay.read() == "+"
        relay.switch("-")
        assert relay.read() == "-"
    with expected_protocol(RelayV1, [("POL +", "ERR")]) as relay:
        with pytest.raises(BadReply):
            relay.switch("+")
    with expected_protocol(RelayV1, [("POL?", "0")]) as relay:
        with pytest.raises(BadReply):
            relay.read()


def test_lakeshore_f71_stream():
    with expected_protocol(LakeShoreF71, [("*IDN?", "LSCI,F71,1,1.0"), ("UNIT:FIEL TESL", None),
                                          ("FETC:DC? ALL", "1.0e-3,-2.5e-3,0.0")]) as f71:
        assert f71.start().startswith("LSCI")
        np.testing.assert_allclose(f71.read_mT(), [1.0, -2.5, 0.0])
    with expected_protocol(LakeShoreF71, [("FETC:DC? ALL", "1.0e-3,2e-3")]) as f71:
        with pytest.raises(BadReply, match="3 number"):
            f71.read_mT()


def test_lakeshore_475_stream():
    with expected_protocol(LakeShore475, [("*IDN?", "LSCI,MODEL475,1,1.0"), ("UNIT 2", None),
                                          ("RDGFIELD?", "+1.23450E-02")], {"axis": "y"}) as g:
        g.start()
        out = g.read_mT()
        assert math.isnan(out[0]) and math.isnan(out[2]) and out[1] == pytest.approx(12.345)
    with pytest.raises(InputError, match="teslameter.options.axis"):
        LakeShore475.check_options({"axis": "w"}, "rig.toml", "teslameter")


def test_generic_scpi_stream_unchanged():
    with expected_protocol(ScpiSupply, [("*IDN?", "X,Y"), ("CURR 0", None), ("OUTP ON", None),
                                        ("CURR -1.2500", None), ("MEAS:CURR?", "-1.2500"), ("OUTP OFF", None)]) as s:
        s.identify()
        s.zero()
        s.output(True)
        s.set_current(-1.25)
        assert s.read_current() == -1.25
        s.output(False)


# ----------------------------------------------------------------------------- pyvisa-sim models
@pytest.mark.parametrize("rig_yaml, resource, cls, options", [
    ("rig_kepco.yaml", "TCPIP::192.168.1.20::5025::SOCKET", KepcoBop, {}),
    ("rig_kepco.yaml", "ASRL9::INSTR", ScpiSupply, {}),
    ("rig_genesys.yaml", "ASRL2::INSTR", TdkGenesys, {"address": 2}),
])
def test_drivers_against_the_shipped_pyvisa_sim_models(rig_yaml, resource, cls, options):
    link = VisaLink("x", resource, 9600, 1.0, cls.termination, f"{HARDWARE / 'sim' / rig_yaml}@sim")
    try:
        supply = cls(link, options)
        assert supply.identify()
        supply.configure(20.0)
        supply.zero()
        supply.output(True)
        supply.set_current(3.25)
        assert supply.read_current() == pytest.approx(3.25)
        supply.set_current(0.0)
        assert supply.read_current() == 0.0
        supply.zero()  # accepted (the scpi model's "CURR 0" is a dialogue, hardware/sim/scpi_supply.yaml)
        supply.output(False)
    finally:
        link.close()


def test_relay_and_teslameters_against_the_shipped_models():
    backend = f"{HARDWARE / 'sim' / 'rig_genesys.yaml'}@sim"
    links = [VisaLink(n, r, 9600, 1.0, "\n", backend)
             for n, r in (("polarity.x", "ASRL5::INSTR"), ("f71", "USB0::0x1FB9::0x0405::F71-0001::INSTR"),
                          ("475", "GPIB0::12::INSTR"))]
    try:
        relay = RelayV1(links[0])
        assert relay.read() == "+"
        relay.switch("-")
        assert relay.read() == "-"
        f71 = LakeShoreF71(links[1])
        f71.start()
        np.testing.assert_array_equal(f71.read_mT(), [0.0, 0.0, 0.0])
        g = LakeShore475(links[2], {"axis": "z"})
        g.start()
        assert g.read_mT()[2] == 0.0
        tracker = VisaLink("tracker", "ASRL8::INSTR", 115200, 1.0, "\n", backend)
        links.append(tracker)
        points, reason = PointsV1Tracker(tracker).read_points()
        assert points.shape == (0, 3) and reason is None
    finally:
        for link in links:
            link.close()


# ----------------------------------------------------------------------------- simulated physics
class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_coil_circuit_follows_the_rl_ode():
    """The simulated coil against an independent numerical integration of
    L dI/dt = V - R I with V = +-V_c until the setpoint is reached."""
    from scipy.integrate import solve_ivp

    L, R, V = 0.5, 1.5, 20.0
    clock = Clock()
    coil = CoilCircuit(L, R, V, clock)
    coil.output(True, 15.0)
    coil.set(10.0)
    sol = solve_ivp(lambda t, i: [(V - R * i[0]) / L], (0, 0.4), [0.0], dense_output=True, rtol=1e-10, atol=1e-12)
    for t in (0.05, 0.1, 0.2):
        clock.t = t
        assert coil.current() == pytest.approx(min(sol.sol(t)[0], 10.0), rel=1e-6)
    clock.t = 1.0
    assert coil.current() == 10.0  # reached, then held
    coil.set(-5.0)  # towards zero and beyond, at -V_c
    down = solve_ivp(lambda t, i: [(-V - R * i[0]) / L], (0, 0.2), [10.0], dense_output=True, rtol=1e-10, atol=1e-12)
    clock.t = 1.1
    assert coil.current() == pytest.approx(down.sol(0.1)[0], rel=1e-6)


def test_kepco_sim_reads_what_the_coil_carries():
    clock = Clock()
    sim = KepcoBopSim("x", circuit=CoilCircuit(0.012, 1.5, 40.0, clock))
    for line in ("FUNC:MODE CURR", "VOLT 20", "OUTP ON", "CURR 5"):
        assert sim.respond(line) is None
    assert sim.respond("SYST:ERR?") == OK
    clock.t = 1.0
    assert float(sim.respond("MEAS:CURR?")) == 5.0
    sim.respond("CURR 50")  # beyond its rating: queued error, setpoint kept
    assert sim.respond("SYST:ERR?").startswith("-222")
    assert sim.current_A == 5.0


def test_genesys_bus_answers_only_the_addressed_unit():
    bus = GenesysBusSim("line", {1: GenesysUnitSim("x"), 2: GenesysUnitSim("y")})
    assert bus.respond("PC 1") is None  # nobody selected
    assert bus.respond("ADR 5") is None  # nobody there
    assert bus.respond("ADR 2") == "OK" and bus.respond("PC 1.5") == "OK"
    assert bus.units[2].current_A == 1.5 and bus.units[1].current_A == 0.0
    assert bus.respond("PV 31") == "E01"  # beyond its 30 V


# ----------------------------------------------------------------------------- links
class Echo:
    def respond(self, line):
        return f"re {line}"


class Interrupt(BaseException):
    pass


@pytest.mark.parametrize("kind", ["serial", "visa"])
def test_query_cut_short_by_a_signal_never_takes_its_late_reply_for_the_next(kind):
    """A signal lands while a reply is on its way (as in a stop mid-run): the next query,
    the shutdown's, must get its own reply, not the late one."""
    import signal

    from mcr_opt.rig.instrument_sims import PtyInstrument
    from mcr_opt.rig.transport import SerialLink

    inst = PtyInstrument("dev", Echo())
    inst.start()
    inst.inject("delay", match="SLOW?", delay_s=0.15)
    link = SerialLink("dev", inst.path, 9600, 1.0) if kind == "serial" else VisaLink("dev", inst.resource, 9600, 1.0)

    def stop(signum, frame):
        raise Interrupt()

    previous = signal.signal(signal.SIGALRM, stop)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.05)
        with pytest.raises(Interrupt):
            link.query("SLOW?")
        assert link.query("NEXT?") == "re NEXT?"
        assert link.query("AGAIN?") == "re AGAIN?"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        link.close()
        inst.stop()


@pytest.mark.parametrize("example", ["example_rig_kepco.toml", "example_rig_genesys.toml"])
def test_shipped_example_rigs_rehearse_on_pyvisa_sim(tmp_path, example):
    """The example rig files as shipped (backend "sim/...yaml@sim"): the whole run, every
    device a pyvisa-sim resource (here at 20 Hz, their paths made absolute)."""
    import json

    from mcr_opt.cli import main
    from test_rig_runner import ramp, write_solution

    text = (HARDWARE / example).read_text()
    text = text.replace('backend = "sim/', f'backend = "{HARDWARE}/sim/').replace(
        'file = "example_coil.toml"', f'file = "{HARDWARE}/example_coil.toml"').replace("rate_hz = 2", "rate_hz = 20")
    rig = tmp_path / "rig.toml"
    rig.write_text(text)
    sol = write_solution(tmp_path / "sol.json", ramp(4))
    assert main(["run", str(sol), "--rig", str(rig), "--log", str(tmp_path / "run.jsonl")]) == 0
    lines = [json.loads(line) for line in (tmp_path / "run.jsonl").read_text().splitlines()]
    assert lines[-1]["outcome"] == "completed" and set(lines[-1]["shutdown"].values()) == {"ok"}


def test_visa_serial_resource_is_not_shared():
    """Like the raw serial link, a VISA serial resource is held exclusively."""
    from mcr_opt.rig.instrument_sims import PtyInstrument
    from mcr_opt.rig.transport import DeviceLost, SerialLink

    inst = PtyInstrument("dev", Echo())
    inst.start()
    try:
        first = VisaLink("dev", inst.resource, 9600, 0.5)
        with pytest.raises(DeviceLost, match="exclusively lock"):
            VisaLink("dev", inst.resource, 9600, 0.5)
        with pytest.raises(DeviceLost, match="exclusively lock"):
            SerialLink("dev", inst.path, 9600, 0.5)
        assert first.query("STILL?") == "re STILL?"
        first.close()
        VisaLink("dev", inst.resource, 9600, 0.5).close()  # free again once closed
    finally:
        inst.stop()
