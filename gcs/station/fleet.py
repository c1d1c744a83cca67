"""The vehicles of a flight as the station sees them: link, telemetry, autopilot
profile and the per-vehicle constants that turn model inputs into attitude commands."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..mavlink.commands import send_attitude_target
from ..mavlink.frames import AttitudeCommand, build_attitude_command
from ..mavlink.link import Link
from ..mavlink.profiles import AutopilotProfile
from ..mavlink.telemetry import TelemetryUnavailable, VehicleTelemetry
from ..mission import Vehicle as VehicleSpec
from ..model import VehicleModel
from ..protection import ProtectionLimits, ThrustMap
from ..types import FloatArray


@dataclass
class FleetVehicle:
    """One vehicle of the team during a flight."""

    index: int
    """0-based drone number in the team."""
    spec: VehicleSpec
    """Its mission-file entry."""
    link: Link
    """The link it flies on."""
    telemetry: VehicleTelemetry
    """Its routed telemetry."""
    model: VehicleModel
    """Model constants."""
    limits: ProtectionLimits
    """Inclination protection."""
    thrust_map: ThrustMap
    """Normalized-thrust map in force (from the mission; hover may be read from the vehicle)."""
    profile: AutopilotProfile | None = None
    """Autopilot profile, chosen from its HEARTBEAT."""
    yaw_demand: float = 0.0
    """Heading demand in rad ENU, the integral of the r_d commands."""
    lost: bool = False
    """Silent longer than the link timeout."""
    landing: bool = False
    """A land command was sent."""
    commands_sent: int = 0
    """SET_ATTITUDE_TARGET messages sent."""
    last_command: AttitudeCommand | None = None
    """The last attitude command sent."""
    notes: list[str] = field(default_factory=list)
    """Human-readable notes from preflight."""

    @property
    def sysid(self) -> int:
        """MAVLink system id."""
        return self.spec.system_id

    @property
    def name(self) -> str:
        """Readable name."""
        return f"drone {self.index + 1} (sysid {self.sysid})"

    def state(self, max_age_s: float | None = None, source: str = "local") -> FloatArray:
        """Measured 10-state in the mission ENU frame (raises TelemetryUnavailable)."""
        return self.telemetry.state_enu(source=source, max_age_s=max_age_s, psi_center=self.yaw_demand)

    def try_state(self, max_age_s: float, source: str = "local") -> FloatArray | None:
        """Measured state, or None if missing or older than ``max_age_s``."""
        try:
            x = self.state(max_age_s, source)
        except (TelemetryUnavailable, ValueError):
            return None
        return x if np.all(np.isfinite(x)) else None

    def position_age(self, now: float, source: str = "local") -> float:
        """Seconds since the position telemetry behind :meth:`state` arrived (monotonic ``now``)."""
        rec = self.telemetry.local_position if source == "local" else self.telemetry.global_position
        return now - rec.monotonic if rec is not None else 0.0

    def state_now(self, now: float, u_last: FloatArray | None, max_age_s: float,
                  source: str = "local") -> FloatArray | None:
        """The measured state advanced from its arrival to ``now`` through the model,
        x + tau (A x + b u) with the command in force (tau is at most one telemetry
        period, so the neglected terms are of order (a tau)^2 / 2). None if unavailable."""
        x = self.try_state(max_age_s, source)
        if x is None:
            return None
        tau = min(max(self.position_age(now, source), 0.0), max_age_s)
        if tau > 0:
            A, b = self._ab
            x = x + tau * (A @ x + (b @ u_last if u_last is not None else 0.0))
        return x

    @property
    def _ab(self) -> tuple[FloatArray, FloatArray]:
        cached = getattr(self, "_ab_cache", None)
        if cached is None:
            cached = self.model.matrices()
            self._ab_cache = cached
        return cached

    def send_input(self, u: FloatArray, h: float, current_yaw: float) -> AttitudeCommand:
        """Turn the model input u = (theta_d, phi_d, dF_d, r_d) into SET_ATTITUDE_TARGET and send it.

        The yaw-rate demand is integrated into the heading demand over the period h (s);
        the protection clips roll, pitch and thrust inside :func:`build_attitude_command`.
        """
        r = float(u[3]) if math.isfinite(u[3]) else 0.0
        r = max(-self.limits.max_yaw_rate, min(self.limits.max_yaw_rate, r))
        self.yaw_demand += r * h
        cmd = build_attitude_command(u, self.yaw_demand, current_yaw, self.model, self.thrust_map, self.limits)
        send_attitude_target(self.link, self.sysid, cmd.q, cmd.thrust)
        self.commands_sent += 1
        self.last_command = cmd
        return cmd

    def send_level(self, current_yaw: float) -> AttitudeCommand:
        """A level hover setpoint at the current heading (the PX4 lead-in before OFFBOARD)."""
        self.yaw_demand = current_yaw
        return self.send_input(np.zeros(4), 0.0, current_yaw)
