"""Settings of one mock vehicle (the built-in vehicle of docs/method.md §7)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..model import VehicleModel
from ..protection import ProtectionLimits, ThrustMap
from .modes import PERSONALITIES, Personality

DEFAULT_ORIGIN: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
"""Default geodetic origin (lat deg, lon deg, alt m): PX4 SITL's default home, Zurich."""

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
