"""The flight's report: plain, frozen values the station takes at the end of a flight
(:meth:`gcs.station.flight.Station.report`), from which :mod:`gcs.station.summary`
writes summary.json and flight.npz without reading the station."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..mavlink.link import Link
from ..mission import Mission, SigningSettings
from .controller import ReplanEvent
from .fleet import FleetVehicle
from .loghealth import TlogReport
from .record import FlightRecord


@dataclass(frozen=True)
class ClockReport:
    """One vehicle's clock as the station mapped it (TIMESYNC) and its measurements."""

    offset_s: float | None
    """Vehicle time since boot minus station monotonic time, s (None: no estimate)."""
    rtt_s: float | None
    """TIMESYNC round trip, s."""
    uncertainty_s: float | None
    """Error bound of the offset, s."""
    timesync_answers: int
    """TIMESYNC answers used."""
    timesync_ignored: int
    """TIMESYNC answers ignored."""
    clock_resets: int
    """Resets of the estimate (clock jumps, reboots)."""
    reboots_seen: int
    """Vehicle reboots seen in its time stamps."""
    stamps_refused: int
    """Time stamps refused as implausible."""
    ticks_measured: int
    """Mission ticks that measured the vehicle."""
    ticks_vehicle_time: int
    """... of them from its sample's vehicle time (delay-aware)."""
    delays_s: np.ndarray
    """Link delay (arrival - sample time) of the samples those ticks used, s."""


@dataclass(frozen=True)
class VehicleReport:
    """One vehicle at the end of the flight."""

    drone: int
    """The drone's number (1-based, mission order)."""
    sysid: int
    """Its MAVLink system id."""
    profile: str | None
    """Its autopilot profile (None: never heard)."""
    commands_sent: int
    """Attitude setpoints sent to it."""
    lost: bool
    """Declared lost (silent, or disarmed in flight)."""
    stale_periods: int
    """Times its position went stale during the mission."""
    disturbance_m_s2: tuple[float, ...]
    """Estimated constant disturbance per axis, m/s^2."""
    velocity_bias_m_s: tuple[float, ...]
    """Estimated bias of its reported velocity per axis, ENU m/s."""
    longest_out_of_offboard_s: float
    """Longest time out of the offboard mode during the mission, s."""
    notes: tuple[str, ...]
    """Preflight notes (requests it refused)."""
    clock: ClockReport
    """Its clock and measurements."""


def vehicle_report(v: FleetVehicle) -> VehicleReport:
    """A snapshot of ``v`` for the summary."""
    clock = v.telemetry.clock
    est = clock.estimator
    m = v.measured
    return VehicleReport(
        drone=v.index + 1,
        sysid=v.sysid,
        profile=v.chosen_profile.name if v.chosen_profile else None,
        commands_sent=v.commands_sent,
        lost=v.lost,
        stale_periods=v.stale_periods,
        disturbance_m_s2=tuple(float(a) for a in v.disturbance),
        velocity_bias_m_s=tuple(float(a) for a in v.velocity_bias),
        longest_out_of_offboard_s=v.out_of_offboard_s,
        notes=tuple(v.notes),
        clock=ClockReport(
            offset_s=est.offset_s,
            rtt_s=est.rtt_s,
            uncertainty_s=est.uncertainty_s,
            timesync_answers=est.accepted,
            timesync_ignored=est.ignored,
            clock_resets=est.resets,
            reboots_seen=clock.reboots,
            stamps_refused=clock.implausible,
            ticks_measured=m.ticks,
            ticks_vehicle_time=m.vehicle_time,
            delays_s=np.array(m.delays_s, dtype=float),
        ),
    )


def signing_section(signing: SigningSettings | None, guards: list[Any], links: dict[str, Link]) -> dict[str, Any]:
    """The summary's signing section, now: on or off (``signing`` is the mission's
    settings, ``guards`` the links' :class:`gcs.mavlink.signing.SigningGuard`), and what
    happened to the telemetry received on ``links``."""
    if signing is None or not guards:
        return {"enabled": False}
    c = {k: sum(g.counts()[k] for g in guards) for k in guards[0].counts()}
    signed_ok = sum(int(getattr(link.mav.signing, "goodsig_count", 0)) for link in links.values())
    return {
        "enabled": True,
        "require": signing.require,
        "accepted": signed_ok + c["unsigned_accepted"],
        "accepted_signed": signed_ok,
        "accepted_unsigned": c["unsigned_accepted"],
        "rejected": c["unsigned_dropped"] + c["bad_signature_dropped"],
        "rejected_unsigned": c["unsigned_dropped"],
        "rejected_bad_signature": c["bad_signature_dropped"],
        "unsigned": c["unsigned_accepted"] + c["unsigned_dropped"],
    }


@dataclass(frozen=True)
class FlightReport:
    """Everything the summary states about one flight, taken when it ended."""

    mission: Mission
    """The mission flown (its name, file and settings)."""
    out_dir: Path
    """The flight's folder."""
    position_source: str
    """"local" or "global" (:attr:`gcs.station.options.FlightOptions.position_source`)."""
    strategy: str
    """The strategy flown."""
    Ts: float
    """The semi-open period, s."""
    delay_aware: bool
    """Measurements advanced from the vehicles' own sample time."""
    mono_minus_unix_s: float
    """Station monotonic clock minus Unix time, s."""
    mission_start_unix: float | None
    """Unix time of the first mission tick, s (None: the mission did not start)."""
    record: FlightRecord | None
    """The per-tick record (None: the mission did not start)."""
    replans: tuple[ReplanEvent, ...]
    """The semi-open re-plans, in order."""
    vehicles: tuple[VehicleReport, ...]
    """The vehicles, in mission order (those whose link was opened)."""
    tick_lateness_s: np.ndarray
    """Per mission tick: streamer wake minus scheduled time, s."""
    sent_lateness_s: np.ndarray
    """Per mission tick: its last command sent minus scheduled time, s."""
    events: list[dict[str, Any]]
    """The journal's events (:class:`gcs.station.journal.FlightJournal`)."""
    unknown_sysids: list[tuple[int, int]]
    """System ids heard that belong to no vehicle (:meth:`gcs.mavlink.router.Router.unknown_sysids`)."""
    signing: dict[str, Any]
    """The signing section (:func:`signing_section`)."""
    senders: dict[str, Any]
    """Per link (by connection string): the sources it heard and bound
    (:meth:`gcs.mavlink.peers.SenderTable.snapshot`)."""
    tlog: TlogReport
    """The .tlog's health."""
