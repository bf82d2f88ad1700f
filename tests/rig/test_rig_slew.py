"""The slew bound against the closed form of the RL circuit, and the shutdown ramp:
within the bound at every step, bounded in time, outputs off only at zero current."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from mcr_opt.rig.drive import CoilDrive
from mcr_opt.rig.lab_sims import CoilCircuit
from mcr_opt.rig.runner import VirtualClock
from mcr_opt.rig.slew import Electrics

CASES = [  # L [H], R [ohm], V_c [V], from [A], dt [s]
    (0.012, 1.5, 20.0, 0.0, 0.5), (0.012, 1.5, 20.0, 12.0, 0.5), (0.5, 1.5, 20.0, 3.0, 0.05),
    (1.0, 0.5, 30.0, -8.0, 0.2), (2.0, 2.0, 10.0, 4.0, 1.0), (0.3, 0.0, 20.0, 5.0, 0.1),
]


def exact_rise(L, R, V, a, dt):
    """Where an RL coil at ``a`` (>= 0) gets in ``dt`` with the full +V_c applied."""
    if R == 0:
        return a + V / L * dt
    return V / R + (a - V / R) * math.exp(-dt * R / L)


def exact_fall(L, R, V, a, dt):
    """Where it gets from ``a`` > 0 with -V_c applied (towards zero, helped by R)."""
    if R == 0:
        return a - V / L * dt
    return -V / R + (a + V / R) * math.exp(-dt * R / L)


def one_axis(L, R, V):
    return Electrics(np.full(3, L), np.full(3, R), np.full(3, V))


@pytest.mark.parametrize("L, R, V, a, dt", CASES)
def test_bound_is_conservative_and_tight_against_the_closed_form(L, R, V, a, dt):
    e = one_axis(L, R, V)
    a = abs(a)
    # The largest step the bound allows from a: the fixed point of d = (V - R (a + d)) / L dt.
    x = R * dt / L
    d = (V - R * a) * (dt / L) / (1 + x)
    assert e.step_allowed(0, a, a + d, dt) and not e.step_allowed(0, a, a + d * 1.001 + 2e-4, dt)
    reach = exact_rise(L, R, V, a, dt)
    assert a + d <= reach + 1e-12  # never more than the coil can do in one period
    # ... and tight for a short period: the ratio tends to 1 like 1 - x/2.
    short = 1e-3 * L / R if R > 0 else dt / 1000  # R dt / L = 1e-3
    d_short = (V - R * a) * (short / L) / (1 + R * short / L)
    assert d_short / (exact_rise(L, R, V, a, short) - a) == pytest.approx(1.0, abs=1e-3)
    # Down: the bound's end point is never below where the coil really gets.
    if a > 0:
        b = e.towards_zero_A(0, a, dt)
        assert b >= max(exact_fall(L, R, V, a, dt), 0.0) - 1e-12 and b <= a
        assert b == 0.0 or a - b == pytest.approx((V + R * b) / L * dt)


@pytest.mark.parametrize("L, R, V, a, dt", CASES)
def test_simulated_coil_reaches_every_allowed_step_within_the_period(L, R, V, a, dt):
    """The RL coil of the simulator, at compliance V, gets to any step the bound allows."""
    e = one_axis(L, R, V)
    a = abs(a)
    target = a + e.max_change_A(0, a, a, dt) / (1 + R * dt / L) * 0.999  # an allowed step
    assert e.step_allowed(0, a, target, dt)
    t = [0.0]
    coil = CoilCircuit(L, R, V, clock=lambda: t[0])
    coil.output(True, 100)
    coil.set(a)
    t[0] = 100.0  # settled at a
    coil.set(target)
    t[0] += dt
    assert coil.current() == pytest.approx(target, abs=1e-9)


def test_current_beyond_what_the_compliance_holds_is_never_allowed():
    e = one_axis(0.012, 1.5, 20.0)
    assert e.max_change_A(0, 13.0, 13.4, 0.5) < 0  # 13.4 A * 1.5 ohm > 20 V
    assert not e.step_allowed(0, 13.4, 13.4, 0.5)


def test_ramp_to_zero_is_within_the_bound_and_bounded_in_time():
    e = Electrics(np.array([1.0, 0.5, 0.012]), np.array([1.5, 0.0, 1.5]), np.array([20.0, 10.0, 20.0]))
    start = np.array([12.0, -7.0, 3.0])
    dt = 0.05
    steps = e.ramp_to_zero(start, dt)
    assert np.all(steps[-1] == 0.0)
    assert len(steps) * dt <= e.ramp_time_bound_s(start, dt) + 1e-12
    previous = start
    for step in steps:
        assert np.all(np.sign(step) * np.sign(previous) >= 0)  # never crosses zero
        assert np.all(np.abs(step) <= np.abs(previous))
        for k in range(3):
            drop = abs(previous[k]) - abs(step[k])
            allowed = (e.compliance_V[k] + e.resistance_ohm[k] * abs(step[k])) / e.inductance_H[k] * dt
            assert drop <= allowed + 1e-9
        previous = step
    # 12 A in a 1 H coil at 20 V (R helps): at least 12 * 1 / (20 + 1.5 * 12) s, at most 12 / 20 s.
    assert 12 / 38 - dt <= len(steps) * dt <= 12 / 20 + dt


class FakeSupply:
    """Records setpoints; reads back the last one (an ideal coil)."""

    bipolar = True

    def __init__(self):
        self.lines = []
        self.setpoint = 0.0

    def set_current(self, amps):
        self.setpoint = amps
        self.lines.append(("set", amps))

    def zero(self):
        self.set_current(0.0)

    def output(self, on):
        self.lines.append(("output", on))

    def read_current(self):
        return self.setpoint

    def configure(self, volts):
        self.lines.append(("configure", volts))


def test_shutdown_ramps_then_switches_off_within_its_time_bound():
    e = Electrics(np.full(3, 1.0), np.full(3, 1.5), np.full(3, 20.0))
    rig = SimpleNamespace(electrics=e, rate_hz=2.0, readback_tolerance_A=None, max_current_A=np.full(3, 15.0),
                          reply_timeout_s=1.0, polarity=(None, None, None), teslameter=None)
    clock = VirtualClock()
    supplies = [FakeSupply() for _ in range(3)]
    drive = CoilDrive(rig, supplies, clock, clock.sleep)
    drive.start()
    drive.sent = np.array([10.0, -4.0, 0.0])
    for s, amps in zip(supplies, drive.sent):
        s.setpoint, s.lines = amps, []
    result = drive.shutdown()
    assert result == {"x": "ok", "y": "ok", "z": "ok"}
    assert clock.now <= e.ramp_time_bound_s([10.0, -4.0, 0.0], 0.05) + 1e-9  # the ramp; the zero read at once
    for s, first in zip(supplies, (10.0, -4.0, 0.0)):
        sets = [v for kind, v in s.lines if kind == "set"]
        assert s.lines[-1] == ("output", False) and sets[-1] == 0.0
        assert all(abs(b) <= abs(a) for a, b in zip([first] + sets, sets))
    assert len([v for kind, v in supplies[0].lines if kind == "set"]) > 5  # 10 A in 1 H: a real ramp
