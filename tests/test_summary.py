"""summary.json and flight.npz are written from a plain report (gcs.station.report),
with no station behind it: the file's format (its sections and their fields, what
`gcs replay` checks) and the figures, against metrics computed here."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs import metrics
from gcs.cli.replay import check_summary
from gcs.mission import load_mission
from gcs.station.controller import ReplanEvent
from gcs.station.loghealth import TlogReport
from gcs.station.record import FlightRecord
from gcs.station.report import ClockReport, FlightReport, VehicleReport
from gcs.station.summary import figures, short_summary, write_summary

ROOT = Path(__file__).resolve().parents[1]

TOP_LEVEL = {
    "command_ticks",
    "error",
    "events",
    "figures",
    "files",
    "measurement",
    "mission",
    "mission_file",
    "mission_start_unix",
    "outcome",
    "parameters",
    "position_source",
    "replan_compute_ms_max",
    "replans",
    "senders",
    "signing",
    "tlog",
    "tlog_status",
    "unknown_sysids",
    "vehicles",
    "written_utc",
}
"""summary.json's sections (tests, `gcs replay` and `gcs identify` read them)."""


def _report(out: Path, flown: int | None = None, delays: tuple[float, ...] = (0.002, 0.004)) -> FlightReport:
    """A report of a waypoints.yaml flight of 8 s at 50 Hz, every vehicle 1 cm east of its
    slot, the first ``flown`` ticks flown (all by default)."""
    mission = load_mission(ROOT / "missions" / "waypoints.yaml")
    n, K, h = mission.n, 400, 0.02
    t = np.arange(K + 1) * h
    ref = np.zeros((K + 1, n, 10))
    ref[:, :, 0] = t[:, None] * 0.25 + np.arange(n)[None, :]
    ref[:, :, 6] = 1.8
    rec = FlightRecord(t, np.full_like(ref, np.nan), np.full((K, n, 4), np.nan), np.zeros((K, n), bool), ref)
    for k in range(K if flown is None else flown):
        x = ref[k].copy()
        x[:, 0] += 0.01
        rec.store(k, x, np.zeros((n, 4)), [False] * n)
    clock = ClockReport(-12.5, 0.0003, 0.00015, 40, 1, 0, 0, 0, 400, 0, np.array(delays))
    vehicles = tuple(
        VehicleReport(
            i + 1, i + 1, "mock", 420, i == 1, 0, (0.01234567, 0.0, 0.0), (-0.01551, 0.0, 0.0), 0.12345, (), clock
        )
        for i in range(n)
    )
    return FlightReport(
        mission=mission,
        out_dir=out,
        position_source="local",
        strategy="semi-open",
        Ts=0.2,
        delay_aware=True,
        mono_minus_unix_s=-1.7e9,
        mission_start_unix=1.7e9,
        record=rec,
        replans=(ReplanEvent(10, 12, 0.0011, False), ReplanEvent(20, 22, 0.0025, True)),
        vehicles=vehicles,
        tick_lateness_s=np.full(K, 0.001),
        sent_lateness_s=np.full(K, 0.002),
        events=[{"t_s": -1.0, "unix": 1.7e9 - 1, "flight_s": 3.0, "phase": "connect", "kind": "plan", "vehicle": None}],
        unknown_sysids=[(99, 3)],
        signing={"enabled": False},
        senders={"udpin:127.0.0.1:1": {"bound": {}}},
        tlog=TlogReport(1000, 64000, 2, 1, 1, False, "ENOSPC"),
    )


def test_the_summary_is_written_from_a_plain_report(tmp_path: Path) -> None:
    """No station: every section is there, the file is what was returned (strict JSON),
    `gcs replay` accepts it, and flight.npz holds the record."""
    report = _report(tmp_path)
    summary = write_summary(report, "completed", None)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert set(on_disk) == TOP_LEVEL
    assert on_disk == json.loads(json.dumps(summary))
    assert on_disk["files"] == {"flight.npz": "written", "summary.json": "written"}
    assert check_summary(tmp_path / "flight.tlog") is not None
    assert on_disk["replans"] == [
        {"measured_tick": 10, "switch_tick": 12, "compute_ms": 1.1, "late": False},
        {"measured_tick": 20, "switch_tick": 22, "compute_ms": 2.5, "late": True},
    ]
    assert on_disk["replan_compute_ms_max"] == 2.5
    assert on_disk["tlog_status"] == {
        "records": 1000,
        "bytes": 64000,
        "lost_records": 2,
        "outages": 1,
        "resumed": 1,
        "degraded_at_end": False,
        "last_error": "ENOSPC",
    }
    v = on_disk["vehicles"][1]
    assert v["lost"] is True and v["disturbance_m_s2"] == [0.0123, 0.0, 0.0]
    assert v["velocity_bias_m_s"] == [-0.0155, 0.0, 0.0]
    assert v["longest_out_of_offboard_s"] == 0.123
    m = on_disk["measurement"]
    assert m["vehicles"][0]["delay_ms"] == {"p50": 3.0, "p95": 3.9, "max": 4.0, "min": 2.0}
    assert m["model"].startswith("arrival (delay-aware on")
    assert on_disk["command_ticks"]["ticks"] == 400 and on_disk["command_ticks"]["sent"]["p50_ms"] == 2.0
    assert on_disk["unknown_sysids"] == [[99, 3]]
    with np.load(tmp_path / "flight.npz") as npz:
        assert set(npz.files) == {"t", "x", "u", "lost", "ref"}
        np.testing.assert_array_equal(npz["x"], report.record.x)  # type: ignore[union-attr]


def test_the_figures_are_the_metrics_of_the_flown_ticks(tmp_path: Path) -> None:
    report = _report(tmp_path, flown=300)
    rec = report.record
    assert rec is not None
    f = figures(report)
    idx = np.arange(300)
    t0 = report.mission.spec.controller.tatd_start_s
    assert f["ticks_flown"] == 300
    assert f["tatd_x_m"] == pytest.approx(metrics.tatd(rec.x[idx], rec.ref[idx], rec.t[idx], t0, "x"))
    assert f["tatd_3d_m"] == pytest.approx(0.01)
    assert f["formation_deviation_m"] == pytest.approx(0.0, abs=1e-12)  # all moved alike
    # before tatd_start_s only the count; without a record (no mission) nothing
    assert figures(_report(tmp_path, flown=100)) == {"ticks_flown": 100}
    assert short_summary(_report(tmp_path, flown=0), "aborted")["figures"] == {"ticks_flown": 0}
