"""Settings of one mock vehicle (the built-in vehicle of docs/method.md §7)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..model import VehicleModel
from ..protection import ProtectionLimits, ThrustMap
from .modes import PERSONALITIES, Personality

DEFAULT_ORIGIN: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
"""Default geodetic origin (lat deg, lon deg, alt m): PX4 SITL's default home, Zurich."""

_WGS84_A = 6378137.0
_WGS84_B = _WGS84_A * (1.0 - 1.0 / 298.257223563)
_WGS84_E2 = 1.0 - (_WGS84_B * _WGS84_B) / (_WGS84_A * _WGS84_A)
_WGS84_EP2 = (_WGS84_A * _WGS84_A) / (_WGS84_B * _WGS84_B) - 1.0


class EnuToGeodetic:
    """ENU metres about a fixed geodetic origin -> (lat deg, lon deg, alt m), WGS84.

    The same conversion as ``pymap3d.enu2geodetic`` (to 1e-13 deg and 1e-8 m within
    kilometres of the origin, checked in the tests) in plain floats, about 1.5 us instead
    of 200 us: ENU -> ECEF with the origin's rotation, then Heikkinen's closed-form
    ECEF -> geodetic (no iteration). Not defined at the poles themselves.
    """

    def __init__(self, lat0: float, lon0: float, h0: float) -> None:
        la, lo = math.radians(lat0), math.radians(lon0)
        sla, cla, slo, clo = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
        n = _WGS84_A / math.sqrt(1.0 - _WGS84_E2 * sla * sla)
        self._o = ((n + h0) * cla * clo, (n + h0) * cla * slo, (n * (1.0 - _WGS84_E2) + h0) * sla)
        self._r = ((-slo, -sla * clo, cla * clo), (clo, -sla * slo, cla * slo), (0.0, cla, sla))

    def __call__(self, e: float, n: float, u: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of the point ``(e, n, u)`` m ENU."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._r
        X = self._o[0] + r00 * e + r01 * n + r02 * u
        Y = self._o[1] + r10 * e + r11 * n + r12 * u
        Z = self._o[2] + r20 * e + r21 * n + r22 * u
        a, b, e2 = _WGS84_A, _WGS84_B, _WGS84_E2
        p2 = X * X + Y * Y
        p = math.sqrt(p2)
        F = 54.0 * b * b * Z * Z
        G = p2 + (1.0 - e2) * Z * Z - e2 * (a * a - b * b)
        c = e2 * e2 * F * p2 / (G * G * G)
        s = (1.0 + c + math.sqrt(c * c + 2.0 * c)) ** (1.0 / 3.0)
        k = s + 1.0 + 1.0 / s
        P = F / (3.0 * k * k * G * G)
        Q = math.sqrt(1.0 + 2.0 * e2 * e2 * P)
        r0 = -(P * e2 * p) / (1.0 + Q) + math.sqrt(
            0.5 * a * a * (1.0 + 1.0 / Q) - P * (1.0 - e2) * Z * Z / (Q * (1.0 + Q)) - 0.5 * P * p2)
        t = p - e2 * r0
        U = math.sqrt(t * t + Z * Z)
        V = math.sqrt(t * t + (1.0 - e2) * Z * Z)
        z0 = b * b * Z / (a * V)
        return (math.degrees(math.atan((Z + _WGS84_EP2 * z0) / p)), math.degrees(math.atan2(Y, X)),
                U * (1.0 - b * b / (a * V)))


@dataclass(frozen=True)
class MockConfig:
    """Everything that defines one mock vehicle.

    Positions are ENU metres about the mission origin; ``home`` is where the vehicle
    boots, the origin of its own LOCAL_POSITION_NED frame (as a real autopilot's EKF
    origin) and its HOME_POSITION. The ground is the plane z = 0 of the mission frame.
    """

    sysid: int = 1
    """MAVLink system id (component id is always 1, MAV_COMP_ID_AUTOPILOT1)."""
    connection: str = "udpout:127.0.0.1:14540"
    """Where to talk: ``udpout:HOST:PORT`` sends to a ground station listening there
    (as PX4 SITL does); ``udpin:HOST:PORT`` listens and answers whoever writes to it."""
    home: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Start position, ENU m about the mission origin."""
    yaw_enu: float = math.pi / 2
    """Start heading in rad, ENU (counter-clockwise from east); pi/2 faces north."""
    origin: tuple[float, float, float] = DEFAULT_ORIGIN
    """Mission origin (lat deg, lon deg, alt m) for GLOBAL_POSITION_INT and HOME_POSITION.
    The altitude is reported as AMSL as is (the mock has no geoid)."""
    autopilot: str = "px4"
    """Which autopilot to imitate: "px4" or "ardupilot"."""
    model: VehicleModel = field(default_factory=VehicleModel)
    """The model it flies (docs/method.md §2)."""
    thrust_map: ThrustMap | None = None
    """How it reads SET_ATTITUDE_TARGET.thrust; None: the personality's default."""
    limits: ProtectionLimits = field(default_factory=ProtectionLimits)
    """Its own attitude, yaw-rate and thrust limits."""
    physics_hz: float = 200.0
    """Physics rate in Hz."""
    offboard_timeout_s: float | None = None
    """Setpoint timeout in s (PX4 COM_OF_LOSS_T); None: the personality's default."""
    gcs_loss_timeout_s: float = 5.0
    """Data-link loss: airborne and without a ground-station HEARTBEAT for this long, the
    vehicle lands (PX4 COM_DL_LOSS_T with NAV_DLL_ACT = land). 0 disables it."""
    takeoff_alt_m: float = 2.5
    """Takeoff height above home in m when NAV_TAKEOFF gives no altitude (MIS_TAKEOFF_ALT)."""
    climb_speed: float = 1.0
    """Takeoff climb rate in m/s."""
    land_speed: float = 0.7
    """Landing descent rate in m/s (MPC_LAND_SPEED)."""
    yaw_gain: float = 3.0
    """Heading loop in 1/s: r_d = yaw_gain * wrap(yaw_d - yaw)."""
    latency_ms: float = 0.0
    """Extra one-way delay in ms on every packet sent and every packet received."""
    loss: float = 0.0
    """Probability 0..1 of dropping each outgoing telemetry packet (not COMMAND_ACKs)."""
    noise_std: float = 0.0
    """Standard deviation in m of white noise on the reported positions."""
    gust_std: float = 0.0
    """Standard deviation in m/s^2 of the wind-gust acceleration (0: no wind)."""
    gust_bound: float = 1.0
    """Largest gust acceleration per axis in m/s^2."""
    seed: int | None = None
    """Seed of the noise, loss and gust generators (None: random)."""
    faults: str = ""
    """Injected faults, ``key=value,...`` (see :mod:`gcs.mock.faults`); empty: none."""
    signing_key_file: str | None = None
    """MAVLink 2 signing key file (see :mod:`gcs.mavlink.signing`): the mock signs what it
    sends and rejects badly signed packets. None: no signing."""
    require_signing: bool = False
    """With a key: ignore unsigned packets too (commands and setpoints)."""
    params_file: str | None = None
    """JSON file keeping the parameters set with PARAM_SET across restarts (read at boot,
    rewritten after every change; see :mod:`gcs.mock.params.store`). None: not kept."""

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid must be in 1..255, got {self.sysid}")
        if self.autopilot not in PERSONALITIES:
            raise ValueError(f"autopilot must be one of {sorted(PERSONALITIES)}, got {self.autopilot!r}")
        if len(self.home) != 3 or len(self.origin) != 3:
            raise ValueError("home and origin need three values each")
        if self.physics_hz <= 0 or self.climb_speed <= 0 or self.land_speed <= 0 or self.takeoff_alt_m <= 0:
            raise ValueError("physics_hz, climb_speed, land_speed and takeoff_alt_m must be > 0")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {self.loss}")
        if self.latency_ms < 0 or self.noise_std < 0 or self.gust_std < 0 or self.gust_bound < 0:
            raise ValueError("latency_ms, noise_std, gust_std and gust_bound must be >= 0")
        if self.gcs_loss_timeout_s < 0:
            raise ValueError(f"gcs_loss_timeout_s must be >= 0, got {self.gcs_loss_timeout_s}")
        if self.offboard_timeout_s is not None and self.offboard_timeout_s <= 0:
            raise ValueError(f"offboard_timeout_s must be > 0, got {self.offboard_timeout_s}")
        from .faults import FaultSpec

        FaultSpec.parse(self.faults)  # raises FaultSpecError (a ValueError) naming the fault
        if self.require_signing and not self.signing_key_file:
            raise ValueError("require_signing needs signing_key_file")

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
