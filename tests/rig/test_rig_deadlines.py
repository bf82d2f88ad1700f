"""The runner's deadlines on a virtual clock (the dry run's: time passes only when the
runner sleeps or a simulated reply takes it), so the deadline logic is tested exactly,
whatever the machine's load: rows start on absolute deadlines, a reply that delays a row
by less than a period is absorbed, and one that delays it by more stops the run before the
overdue row goes out, with the coils zeroed and off."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from mcr_opt.rig import transport
from mcr_opt.rig.config import read_rig, read_schedule
from mcr_opt.rig.runner import dry_run
from small_solutions import small_solution

RIG = Path(__file__).resolve().parents[2] / "hardware" / "example_rig.toml"


def run_with_a_slow_reply(tmp_path, monkeypatch, delay_periods: float, on_row: int = 3):
    """A dry run of the small solution whose x supply takes ``delay_periods`` periods of
    virtual time to take row ``on_row``'s set-point; returns (outcome, stream, period)."""
    rig = read_rig(RIG)
    rows = read_schedule(small_solution(tmp_path), rig)
    period = 1.0 / rig.rate_hz
    seen = {"n": 0}
    send = transport.DryLink.send

    def slow_send(self, line):
        if self.name == "x" and line.startswith("CURR ") and line != "CURR 0":  # a row's set-point
            if seen["n"] == on_row:
                self.clock.sleep(delay_periods * period)  # the supply took that long
            seen["n"] += 1
        return send(self, line)

    monkeypatch.setattr(transport.DryLink, "send", slow_send)
    out = io.StringIO()
    return dry_run(rig, rows, out), out.getvalue(), period


def row_start_times(stream: str) -> list[float]:
    """The virtual time of every row's x set-point (the start's ``CURR 0`` left out)."""
    times = []
    for line in stream.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[1] == "x" and parts[2] == "CURR" and parts[3] != "0":
            times.append(float(parts[0]))
    return times


def test_rows_start_on_absolute_deadlines(tmp_path, monkeypatch):
    outcome, stream, period = run_with_a_slow_reply(tmp_path, monkeypatch, 0.0)
    assert outcome.status == "completed"
    starts = row_start_times(stream)[:20]
    assert starts == pytest.approx([starts[0] + i * period for i in range(20)], abs=1e-9)


def test_a_reply_slower_than_a_period_stops_the_run_before_the_overdue_row(tmp_path, monkeypatch):
    """Row 3's x set-point takes 2.5 periods: row 4's deadline is then 1.5 periods past,
    more than one, so row 4 never goes out and the run stops."""
    outcome, stream, period = run_with_a_slow_reply(tmp_path, monkeypatch, 2.5)
    assert outcome.status == "fault" and outcome.exit_code == 1
    assert "row 4 is" in outcome.reason and "late (more than one period" in outcome.reason
    assert outcome.row_in_progress == 4 and outcome.rows_done == 4
    assert len(row_start_times(stream)) == 4  # rows 0-3 sent, row 4 not
    assert all(v == "ok" for v in outcome.shutdown.values())
    tail = stream.splitlines()[-8:]
    assert any("CURR 0" in line for line in tail) and any("OUTP OFF" in line for line in tail)


def test_a_reply_delay_within_a_period_is_absorbed(tmp_path, monkeypatch):
    """Row 3's x set-point takes 1.9 periods: row 4 goes out 0.9 periods late (within
    one), and the rows after it are back on their absolute deadlines: no drift."""
    outcome, stream, period = run_with_a_slow_reply(tmp_path, monkeypatch, 1.9)
    assert outcome.status == "completed" and outcome.rows_done == 20
    starts = row_start_times(stream)
    assert starts[4] == pytest.approx(starts[0] + 4.9 * period, abs=1e-9)
    assert starts[5:20] == pytest.approx([starts[0] + i * period for i in range(5, 20)], abs=1e-9)
