"""Settings of one mock vehicle (the built-in vehicle of docs/method.md §7), described once."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..model import VehicleModel
from ..protection import ProtectionLimits, ThrustMap
from .modes import PERSONALITIES, Personality
from .settings import Setting, SettingError, check, escape, from_dict, from_json, option, options, to_json

DEFAULT_ORIGIN: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
"""Default geodetic origin (lat deg, lon deg, alt m): PX4 SITL's default home, Zurich."""


def _by_autopilot(value: Callable[[Personality], str]) -> str:
    """A default that each imitated autopilot sets, for ``--help``: "px4 0.5, ardupilot 0.37"."""
    return ", ".join(f"{name} {value(p)}" for name, p in PERSONALITIES.items())


def _autopilot_thrust_map(fields: Mapping[str, Any]) -> ThrustMap:
    """Where ``--hover`` and the other thrust-map settings start: the autopilot's own map."""
    return PERSONALITIES[fields["autopilot"]].thrust_map


@dataclass(frozen=True)
class MockConfig:
    """Everything that defines one mock vehicle: the one description of its settings.

    Positions are ENU metres about the mission origin; ``home`` is where the vehicle
    boots, the origin of its own LOCAL_POSITION_NED frame (as a real autopilot's EKF
    origin) and its HOME_POSITION. The ground is the plane z = 0 of the mission frame.

    Each field's metadata names its ``gcs mock`` option, range and help
    (:mod:`gcs.mock.settings`): the command line's options are made from them, the
    ranges are checked here whoever sets a field, and a config travels to a mock process
    as its JSON form (:meth:`to_json`, :meth:`from_json`). A new setting is one field.
    """

    sysid: int = field(
        default=1, metadata=option("--sysid", "System id of vehicle 0; vehicle i gets sysid + i.", lo=1, hi=255)
    )
    """MAVLink system id (component id is always 1, MAV_COMP_ID_AUTOPILOT1)."""
    connection: str = "udpout:127.0.0.1:14540"
    """Where to talk: ``udpout:HOST:PORT`` sends to a ground station listening there
    (as PX4 SITL does); ``udpin:HOST:PORT`` listens and answers whoever writes to it.
    (``gcs mock``: ``--gcs``, or ``--host``, ``--base-port`` and ``--listen``.)"""
    home: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Start position, ENU m about the mission origin (``gcs mock``: ``--home``, ``--spacing``)."""
    yaw_enu: float = field(
        default=math.pi / 2,
        metadata=option(
            "--yaw-enu-deg", "Start heading, ENU degrees from east (90: north).", lo=-360.0, hi=360.0, deg=True
        ),
    )
    """Start heading in rad, ENU (counter-clockwise from east); pi/2 faces north."""
    origin: tuple[float, float, float] = field(
        default=DEFAULT_ORIGIN,
        metadata=option("--origin", "Mission origin (deg, deg, m) for GLOBAL_POSITION_INT.", metavar="LAT,LON,ALT"),
    )
    """Mission origin (lat deg, lon deg, alt m) for GLOBAL_POSITION_INT and HOME_POSITION.
    The altitude is reported as AMSL as is (the mock has no geoid)."""
    autopilot: str = field(
        default="px4",
        metadata=option(
            "--autopilot",
            "Autopilot to imitate (mode numbers, HEARTBEAT.autopilot, thrust reading).",
            choices=tuple(PERSONALITIES),
        ),
    )
    """Which autopilot to imitate: "px4" or "ardupilot"."""
    model: VehicleModel = field(
        default_factory=VehicleModel,
        metadata=options(
            a_theta=Setting("--a-theta", "Pitch loop 1/s.", lo=0.01, hi=1000.0),
            a_phi=Setting("--a-phi", "Roll loop 1/s.", lo=0.01, hi=1000.0),
            a_r=Setting("--a-r", "Yaw-rate loop 1/s.", lo=0.01, hi=1000.0),
            mass=Setting("--mass", "kg.", lo=0.001, hi=100.0),
        ),
    )
    """The model it flies (docs/method.md §2)."""
    thrust_map: ThrustMap | None = field(
        default=None,
        metadata=options(
            _autopilot_thrust_map,
            hover=Setting(
                "--hover",
                "Hover thrust 0..1.",
                lo=0.01,
                hi=0.99,
                default_text=_by_autopilot(lambda p: f"{p.thrust_map.hover:g}"),
            ),
            slope=Setting(
                "--thrust-slope",
                "m/s^2 per unit thrust near hover.",
                lo=0.1,
                hi=1000.0,
                default_text=_by_autopilot(
                    lambda p: "g/hover" if p.thrust_map.slope is None else f"{p.thrust_map.slope:g}"
                ),
            ),
            tilt_compensation=Setting(
                "--tilt-compensation/--no-tilt-compensation",
                "Whether the station divides thrust by cos(roll)cos(pitch).",
                default_text=_by_autopilot(lambda p: "yes" if p.thrust_map.tilt_compensation else "no"),
            ),
        ),
    )
    """How it reads SET_ATTITUDE_TARGET.thrust; None: the personality's default. The
    options give single fields of the map; the others stay the autopilot's."""
    limits: ProtectionLimits = field(
        default_factory=ProtectionLimits,
        metadata=options(
            max_tilt=Setting("--max-tilt-deg", "Attitude limit of the vehicle, deg.", lo=1.0, hi=89.0, deg=True),
            max_yaw_rate=Setting("--max-yaw-rate-deg", "Yaw-rate limit, deg/s.", lo=1.0, hi=2000.0, deg=True),
            thrust_min=Setting("--thrust-min", "Lowest thrust the vehicle applies.", lo=0.0, hi=1.0),
            thrust_max=Setting("--thrust-max", "Highest thrust the vehicle applies.", lo=0.0, hi=1.0),
        ),
    )
    """Its own attitude, yaw-rate and thrust limits."""
    physics_hz: float = field(default=200.0, metadata=option("--physics-hz", "Physics rate, Hz.", lo=10.0, hi=2000.0))
    """Physics rate in Hz."""
    offboard_timeout_s: float | None = field(
        default=None,
        metadata=option(
            "--offboard-timeout",
            "Setpoint timeout s (PX4 COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT).",
            lo=0.05,
            hi=60.0,
            default_text=_by_autopilot(lambda p: f"{p.offboard_timeout_s:g}"),
        ),
    )
    """Setpoint timeout in s (PX4 COM_OF_LOSS_T); None: the personality's default."""
    gcs_loss_timeout_s: float = field(
        default=5.0,
        metadata=option(
            "--gcs-loss-timeout",
            "Airborne without a ground-station HEARTBEAT this long: land (0: never).",
            lo=0.0,
            hi=600.0,
        ),
    )
    """Data-link loss: airborne and without a ground-station HEARTBEAT for this long, the
    vehicle lands (PX4 COM_DL_LOSS_T with NAV_DLL_ACT = land). 0 disables it."""
    takeoff_alt_m: float = field(
        default=2.5,
        metadata=option("--takeoff-alt", "Takeoff height above home when NAV_TAKEOFF gives none, m.", lo=0.1, hi=100.0),
    )
    """Takeoff height above home in m when NAV_TAKEOFF gives no altitude (MIS_TAKEOFF_ALT)."""
    climb_speed: float = field(default=1.0, metadata=option("--climb-speed", "m/s.", lo=0.05, hi=10.0))
    """Takeoff climb rate in m/s."""
    land_speed: float = field(default=0.7, metadata=option("--land-speed", "m/s.", lo=0.05, hi=10.0))
    """Landing descent rate in m/s (MPC_LAND_SPEED)."""
    yaw_gain: float = field(
        default=3.0,
        metadata=option("--yaw-gain", "Heading loop 1/s: yaw-rate demand = gain * heading error.", lo=0.1, hi=50.0),
    )
    """Heading loop in 1/s: r_d = yaw_gain * wrap(yaw_d - yaw)."""
    latency_ms: float = field(
        default=0.0,
        metadata=option("--latency-ms", "Extra one-way delay on every packet, both directions.", lo=0.0, hi=5000.0),
    )
    """Extra one-way delay in ms on every packet sent and every packet received."""
    loss: float = field(
        default=0.0,
        metadata=option(
            "--loss",
            "Drop probability of each outgoing telemetry packet (COMMAND_ACKs are not dropped).",
            lo=0.0,
            hi=0.99,
        ),
    )
    """Probability 0..0.99 of dropping each outgoing telemetry packet (not COMMAND_ACKs)."""
    datagram_bytes: int = field(
        default=0,
        metadata=option(
            "--datagram-bytes",
            "Most bytes of packets due together sent in one UDP datagram, e.g. 1400 (0: one packet per datagram).",
            lo=0,
            hi=65507,
        ),
    )
    """Packets due at the same instant go out in one UDP datagram of at most this many
    bytes (a packet longer than that goes alone), as PX4's and ArduPilot's UDP ports send
    what their buffer holds; 0 (the default) sends every packet in a datagram of its own.
    Loss and faults still act on each packet; a corrupted one is always sent alone. Off by
    default: 20 x 50 Hz flights with 1400 tracked 0.17-0.27 m worse (TATD) than with 0, for
    a reason not found yet (docs/performance.md, "The receive path")."""
    noise_std: float = field(default=0.0, metadata=option("--noise", "Position noise std, m.", lo=0.0, hi=100.0))
    """Standard deviation in m of white noise on the reported positions."""
    gust_std: float = field(
        default=0.0,
        metadata=option(
            "--gust",
            "Wind gust acceleration std, m/s^2 (0: no wind), clipped per axis to --gust-bound.",
            lo=0.0,
            hi=50.0,
        ),
    )
    """Standard deviation in m/s^2 of the wind-gust acceleration (0: no wind)."""
    gust_bound: float = field(default=1.0, metadata=option("--gust-bound", "m/s^2 per axis.", lo=0.0, hi=50.0))
    """Largest gust acceleration per axis in m/s^2."""
    wind_east: float = field(
        default=0.0,
        metadata=option("--wind-east", "Steady wind force per unit mass toward east, m/s^2.", lo=-5.0, hi=5.0),
    )
    """Steady horizontal acceleration toward east (ENU x) in m/s^2: a constant wind or trim."""
    wind_north: float = field(
        default=0.0,
        metadata=option("--wind-north", "Steady wind force per unit mass toward north, m/s^2.", lo=-5.0, hi=5.0),
    )
    """Steady horizontal acceleration toward north (ENU y) in m/s^2."""
    position_after_s: float = field(
        default=0.0,
        metadata=option(
            "--position-after",
            "Seconds from boot to the first position estimate (ArduCopter SITL: about 40 s).",
            lo=0.0,
            hi=600.0,
        ),
    )
    """Time from boot to the vehicle's first position estimate, s. Until then it sends no
    LOCAL_POSITION_NED, GPS_GLOBAL_ORIGIN or HOME_POSITION, and GLOBAL_POSITION_INT as
    its autopilot does without a fix (ArduPilot: lat = lon = 0; PX4: none). ArduCopter
    SITL: GLOBAL_POSITION_INT with zeros from boot, its origin at about 19 s,
    LOCAL_POSITION_NED at about 40 s."""
    velocity_bias_east: float = field(
        default=0.0,
        metadata=option(
            "--velocity-bias-east",
            "Bias of the reported east velocity against the position's rate of change, m/s.",
            lo=-1.0,
            hi=1.0,
        ),
    )
    """Added to the reported east velocity (ENU x), m/s: an estimator whose velocity is not
    its position's rate of change (ArduCopter SITL reports about -0.016 m/s north and east
    in flight)."""
    velocity_bias_north: float = field(
        default=0.0,
        metadata=option("--velocity-bias-north", "Same for the north velocity, m/s.", lo=-1.0, hi=1.0),
    )
    """Added to the reported north velocity (ENU y), m/s."""
    drag_per_s: float = field(
        default=0.0,
        metadata=option(
            "--drag", "Linear air drag: horizontal deceleration per unit of ground speed, 1/s.", lo=0.0, hi=5.0
        ),
    )
    """Linear horizontal drag in 1/s: an acceleration ``-drag_per_s * (xdot, ydot)`` (no wind
    velocity: the air is still)."""
    seed: int | None = field(
        default=None,
        metadata=option("--seed", "Seed of noise, loss and gusts (vehicle i uses seed + i).", lo=0, hi=2**32 - 1),
    )
    """Seed of the noise, loss and gust generators (None: random)."""
    faults: str = field(
        default="",
        metadata=option(
            "--faults",
            "Fault injection (gcs.mock.faults): burst_every_s, burst_s, jitter_ms, dup, reorder, "
            "reorder_ms, corrupt, freeze_at_s, freeze_s, reboot_at_s, crash_at_s; timed ones count from offboard.",
            metavar="K=V,...",
        ),
    )
    """Injected faults, ``key=value,...`` (see :mod:`gcs.mock.faults`); empty: none."""
    signing_key_file: str | None = field(
        default=None,
        metadata=option(
            "--signing-key-file",
            "MAVLink 2 signing key file: sign what is sent, reject badly signed packets.",
            is_file=True,
        ),
    )
    """MAVLink 2 signing key file (see :mod:`gcs.mavlink.signing`): the mock signs what it
    sends and rejects badly signed packets. None: no signing."""
    require_signing: bool = field(
        default=False, metadata=option("--require-signing", "With --signing-key-file: ignore unsigned packets too.")
    )
    """With a key: ignore unsigned packets too (commands and setpoints)."""
    params_file: str | None = field(
        default=None,
        metadata=option(
            "--params-file",
            'JSON file keeping the parameters set with PARAM_SET across restarts; "{sysid}" in it '
            "becomes each vehicle's sysid (needed with --count > 1).",
            metavar="PATH",
        ),
    )
    """JSON file keeping the parameters set with PARAM_SET across restarts (read at boot,
    rewritten after every change; see :mod:`gcs.mock.params.store`). None: not kept."""

    def __post_init__(self) -> None:
        check(self)  # every setting's type and range, whoever set it
        for name, value in (("home", self.home), ("origin", self.origin)):
            if not (
                isinstance(value, tuple)
                and len(value) == 3
                and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)
            ):
                raise SettingError("{0} must be three finite numbers, got " + escape(repr(value)), name)
        lat, lon, _ = self.origin
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise SettingError(
                f"{{0}}: latitude must be in [-90, 90] and longitude in [-180, 180], got {lat!r}, {lon!r}", "origin"
            )
        from .faults import FaultSpec, FaultSpecError

        try:
            FaultSpec.parse(self.faults)
        except FaultSpecError as err:
            raise SettingError("{0}: " + escape(str(err)), "faults") from None
        if self.require_signing and not self.signing_key_file:
            raise SettingError("{0} needs {1}", "require_signing", "signing_key_file")

    def to_json(self) -> str:
        """This config as one line of JSON (every field; :meth:`from_json` reads it back equal)."""
        return to_json(self)

    @classmethod
    def from_json(cls, text: str) -> MockConfig:
        """The config ``text`` describes (as :meth:`to_json` writes it; fields left out keep
        their defaults). Raises :class:`SettingError` naming the field for an unknown
        field, a value of the wrong type or one out of its range."""
        return from_json(cls, text)

    @classmethod
    def many_to_json(cls, configs: Sequence[MockConfig]) -> str:
        """Several configs as one line of JSON, a list (what one process serving them all
        receives in ``--config-json``); :meth:`many_from_json` reads it back equal."""
        return "[" + ",".join(c.to_json() for c in configs) + "]"

    @classmethod
    def many_from_json(cls, text: str) -> list[MockConfig]:
        """The configs ``text`` describes: a JSON list of config objects (:meth:`many_to_json`),
        or one object (:meth:`to_json`), which gives one config. Raises :class:`SettingError`
        as :meth:`from_json`, naming the vehicle (its place in the list) too; an empty list,
        or two vehicles with one sysid, are refused."""
        try:
            data = json.loads(text)
        except (ValueError, RecursionError):
            return [from_json(cls, text)]  # the same message as for one config
        if not isinstance(data, list):
            return [from_dict(cls, data)]
        if not data:
            raise SettingError("the configuration list is empty: give at least one vehicle")
        out = []
        for i, item in enumerate(data):
            try:
                out.append(from_dict(cls, item))
            except SettingError as err:
                raise SettingError(f"vehicle {i} of the list: " + err.template, *err.fields) from None
        sysids = [c.sysid for c in out]
        for i, sysid in enumerate(sysids):
            if sysid in sysids[:i]:
                raise SettingError(
                    f"vehicles {sysids.index(sysid)} and {i} of the list both have {{0}} {sysid}", "sysid"
                )
        return out

    @property
    def personality(self) -> Personality:
        """The imitated autopilot."""
        return PERSONALITIES[self.autopilot]

    @property
    def effective_thrust_map(self) -> ThrustMap:
        """The thrust map in force."""
        return self.thrust_map if self.thrust_map is not None else self.personality.thrust_map

    @property
    def effective_offboard_timeout(self) -> float:
        """The setpoint timeout in force, s."""
        return self.offboard_timeout_s if self.offboard_timeout_s is not None else self.personality.offboard_timeout_s
