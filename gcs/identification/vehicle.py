"""All fits of one vehicle from its :class:`~gcs.identification.logdata.VehicleSeries`
(pure: arrays in, results out)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fit import Estimate, FitSettings, LagFit, ThrustFit, fit_heading, fit_lag, fit_thrust
from .logdata import MAV_AUTOPILOT_ARDUPILOTMEGA, VehicleSeries

__all__ = ["GAP_FACTOR", "GAP_SETTLE_S", "VehicleIdentification", "gap_mask", "identify_vehicle"]


@dataclass(frozen=True)
class VehicleIdentification:
    """The identified model of one vehicle."""

    sysid: int
    pitch: LagFit
    """x axis (theta_d -> theta, or FRD pitch): ``pitch.a`` is a_theta."""
    roll: LagFit
    """y axis (phi_d -> phi, or FRD roll): ``roll.a`` is a_phi."""
    heading: LagFit
    """heading loop: ``heading.a`` is a_r, ``heading.gain`` the heading gain."""
    thrust: ThrustFit
    """thrust map: hover, slope."""
    t0: float
    """Start of the window, s since the epoch (fit times are relative to it)."""
    duration_s: float
    """Length of the window, s."""
    clock: str
    """How vehicle time was mapped (``timesync`` or ``arrival``)."""
    tilt_compensated: bool
    """Whether the thrust fit took the station's tilt compensation out."""
    tilt_frame: str = "world"
    """Frame of the tilt fits: ``world`` (the model's theta, phi) or ``body`` (FRD pitch, roll)."""

    def delay_estimate(self) -> Estimate:
        """``model.delay_s``: the attitude loops' dead time, mean of the identified pitch
        and roll delays, its interval spanning both of theirs (s)."""
        ds = [f.delay for f in (self.pitch, self.roll) if f.delay.identified]
        if not ds:
            return Estimate("delay_s", "s", None, reason="neither tilt loop identified")
        lo = min(d.ci95[0] for d in ds if d.ci95 is not None) if all(d.ci95 for d in ds) else None
        hi = max(d.ci95[1] for d in ds if d.ci95 is not None) if all(d.ci95 for d in ds) else None
        return Estimate(
            "delay_s",
            "s",
            float(np.mean([d.value for d in ds if d.value is not None])),
            (lo, hi) if lo is not None and hi is not None else None,
        )

    def estimates(self) -> dict[str, Estimate]:
        """The model constants by mission-file name, plus the delays."""
        return {
            "a_theta": self.pitch.a,
            "a_phi": self.roll.a,
            "a_r": self.heading.a,
            "delay_s": self.delay_estimate(),
            "hover": self.thrust.hover,
            "slope": self.thrust.slope,
            "delay_pitch": self.pitch.delay,
            "delay_roll": self.roll.delay,
            "delay_heading": self.heading.delay,
            "delay_thrust": self.thrust.delay,
        }

    def delay(self) -> float | None:
        """The command-to-response dead time of the attitude loops (s), None if unknown."""
        return self.delay_estimate().value


GAP_FACTOR = 2.5
"""A telemetry gap: consecutive vehicle sample times further apart than this many
median periods (the vehicle's loop stalled, or samples were lost)."""
GAP_SETTLE_S = 0.3
"""Samples this long after a gap are left out of the fits too: a vehicle that stalled
applied the setpoints of the gap late, which no log shows."""


def gap_mask(t: np.ndarray) -> np.ndarray:
    """Bool per sample (times ``t`` in s, sorted): False inside a telemetry gap's
    aftermath, (gap end, gap end + :data:`GAP_SETTLE_S`], True elsewhere."""
    keep = np.ones(t.size, dtype=bool)
    if t.size < 3:
        return keep
    dt = np.diff(t)
    period = float(np.median(dt))
    for i in np.nonzero(dt > GAP_FACTOR * period)[0]:
        keep[(t > t[i]) & (t <= t[i + 1] + GAP_SETTLE_S)] = False
    return keep


def identify_vehicle(
    v: VehicleSeries, settings: FitSettings = FitSettings(), tilt_frame: str = "auto"
) -> VehicleIdentification:
    """Fit pitch, roll, heading and thrust of one vehicle (times made relative to the
    window's start). Samples in and just after telemetry gaps are not weighed
    (:func:`gap_mask`).

    ``tilt_frame``: ``world`` fits the model's world-frame tilts (theta_d -> theta,
    phi_d -> phi; the vehicle rotates the demand into its heading, as the mock does),
    ``body`` the FRD angles (pitch_d -> pitch for a_theta, roll_d -> roll for a_phi; an
    autopilot that tracks the whole attitude quaternion, as ArduPilot, acts in body
    axes, and the two differ while the heading lags its demand); ``auto``: body for
    ArduPilot (HEARTBEAT), world otherwise.
    """
    if tilt_frame == "auto":
        tilt_frame = "body" if v.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA else "world"
    if tilt_frame not in ("world", "body"):
        raise ValueError(f"tilt_frame must be world, body or auto, got {tilt_frame!r}")
    t0 = float(v.t_att[0]) if v.t_att.size else (float(v.t_cmd[0]) if v.t_cmd.size else 0.0)
    tc, ta, tp = v.t_cmd - t0, v.t_att - t0, v.t_pos - t0
    if tilt_frame == "world":
        (ux, yx), (uy, yy) = (v.theta_d, v.theta), (v.phi_d, v.phi)
    else:
        (ux, yx), (uy, yy) = (v.pitch_d, v.pitch), (v.roll_d, v.roll)
    ma, mp = gap_mask(ta), gap_mask(tp)
    pitch = fit_lag(tc, ux, ta, yx, settings=settings, names=("a_theta", "delay", "gain"), mask=ma)
    roll = fit_lag(tc, uy, ta, yy, settings=settings, names=("a_phi", "delay", "gain"), mask=ma)
    heading = fit_heading(tc, v.psi_d, ta, v.psi, v.r, settings=settings, mask=ma)
    thrust = fit_thrust(tc, v.thrust_vertical, tp, v.vz, settings=settings, mask=mp)
    dur = float(v.t_att[-1] - v.t_att[0]) if v.t_att.size else 0.0
    return VehicleIdentification(
        v.sysid, pitch, roll, heading, thrust, t0, dur, v.clock, v.tilt_compensated, tilt_frame
    )
