"""Fault injection over real UDP with real processes (mocks in their own processes, the
station as `gcs fly`): for each fault, what the station must do, checked on its summary
and its .tlog (every SET_ATTITUDE_TARGET protected).

The cases and checks are those of the fault matrix (tools/fault_matrix.py, which writes
docs/reliability.md); some are combined here to keep the suite short.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import fault_matrix as fm  # noqa: E402

from gcs.mock.faults import FaultInjector, FaultSpec, FaultSpecError  # noqa: E402

# Flights (a station and five mock processes) run one at a time, on one xdist worker: two
# at once overload a 2-core machine and the timing the tests measure is lost.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("flights-3")]

_BY_NAME = {c.name: c for c in fm.FAULTS}
_COMBINED = [
    fm.Case(
        "loss + bursts + delay + jitter",
        "20 % loss, 0.5 s bursts every 2 s, 50 ms + 0..100 ms",
        {"loss": 0.2, "latency_ms": 50.0, "faults": "burst_every_s=2,burst_s=0.5,jitter_ms=100"},
        "completes",
        fm._completed(fm.DEGRADED_TATD),
    ),
    fm.Case(
        "dup + reorder + corrupt",
        "30 % dup, 20 % reorder, 5 % corrupt",
        {"faults": "dup=0.3,reorder=0.2,corrupt=0.05"},
        "completes",
        fm._completed(fm.DEGRADED_TATD),
    ),
]


@pytest.mark.parametrize(
    "case", [*_COMBINED, *(_BY_NAME[n] for n in ("short freeze", "freeze", "reboot"))], ids=lambda c: c.name
)
def test_station_under_fault(case, tmp_path):
    """Keep flying (degraded TATD) under link faults; fail safe as the mission says
    (on_link_loss hold: the team holds and lands, exit 3) when a vehicle goes silent
    past the link timeout or reboots in flight."""
    _c, f, why = fm.run_case(case, tmp_path)
    assert why is None, f"{why}\n{f.output[-3000:]}"
    assert "Traceback" not in f.output
    assert not f.violations and f.commands > 0


def test_fault_spec_parses_and_refuses_nonsense():
    s = FaultSpec.parse("jitter_ms=100, dup=0.1,freeze_at_s=3,freeze_s=2")
    assert s.jitter_ms == 100 and s.dup == 0.1 and s.freeze_s == 2
    assert FaultSpec.parse(str(s)) == s
    assert not FaultSpec.parse("").any
    for bad in ("jitter=5", "dup=2", "jitter_ms=-1", "freeze_at_s=1", "burst_s=1,burst_every_s=1", "dup=x"):
        with pytest.raises(FaultSpecError):
            FaultSpec.parse(bad)


def test_injector_timed_faults_count_from_offboard():
    import numpy as np

    inj = FaultInjector(
        FaultSpec.parse("freeze_at_s=1,freeze_s=0.5,reboot_at_s=2,burst_every_s=1,burst_s=0.1"),
        np.random.default_rng(0),
    )
    assert not inj.frozen(100.0) and not inj.reboot_due(100.0)  # no clock before offboard
    inj.start_clock(10.0)
    assert inj.in_burst(10.05) and not inj.in_burst(10.5)
    assert inj.frozen(11.2) and not inj.frozen(11.6)
    assert inj.outgoing(b"x" * 20, 11.2, 11.2) == []
    assert not inj.reboot_due(11.9) and inj.reboot_due(12.0) and not inj.reboot_due(12.1)
