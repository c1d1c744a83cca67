"""Mission files: the YAML schema, its validation, and conversion to the numerical
objects of the core.

A mission holds the origin of the common ENU frame, the vehicles, the team game, the
desired path, the controller settings, the failsafe policy and (for offline runs) the
initial states. Validation uses pydantic; every error names the file, the field and
what is allowed, and is raised as :class:`gcs.errors.MissionError`.

Indices in the file are 1-based (drone 1 .. N); inside the code they are 0-based.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path as FsPath
from types import UnionType
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union, get_args, get_origin

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic.fields import FieldInfo

from .connections import connection_problem
from .errors import MissionError, PathError
from .model import GRAVITY, VehicleModel
from .path import CentralPath
from .protection import InputBounds, ProtectionLimits, ThrustMap
from .team import Team

if TYPE_CHECKING:  # the solvers are not loaded to read a mission file
    from .games import Game

MAX_EXTENT_M = 10_000.0
"""Largest |coordinate| of a waypoint, home or initial position, ENU m about the origin:
10 km, far beyond any formation flight (a typo such as 1e6 is refused, not planned)."""
MAX_OFFSET_M = 1_000.0
"""Largest |formation offset| per axis, m."""
ALPHA_MIN = 1e-3
"""Smallest Pareto weight of a drone (u_i scales with 1/alpha_i)."""
R_MIN, R_MAX = 1e-4, 1e9
"""Range of every control weight R_i (the paper's largest is 5600)."""
WEIGHT_MAX = 1e6
"""Largest edge weight w."""

Finite = Annotated[float, Field(allow_inf_nan=False)]
Coordinate = Annotated[float, Field(ge=-MAX_EXTENT_M, le=MAX_EXTENT_M, allow_inf_nan=False)]
Offset = Annotated[float, Field(ge=-MAX_OFFSET_M, le=MAX_OFFSET_M, allow_inf_nan=False)]
RWeight = Annotated[float, Field(ge=R_MIN, le=R_MAX, allow_inf_nan=False)]
Vec3 = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
OffsetVec = Annotated[list[Offset], Field(min_length=3, max_length=3)]

Strategy = Literal["closed", "open", "semi-open", "nash", "open-nash", "lqr"]
"""Controller strategies: cooperative closed/open/semi-open loop, feedback Nash,
open-loop Nash, and general optimal control (independent LQR). :data:`STRATEGIES`
says which game each plays and how it closes the loop."""

Loop = Literal["closed", "open", "semi-open"]
"""How a strategy uses the measurements: "closed" applies the law to the measured
state every tick; "open" flies one prediction from the first measurement;
"semi-open" re-predicts from the measured state every ``controller.Ts``."""


@dataclass(frozen=True)
class StrategyKind:
    """One row of :data:`STRATEGIES`."""

    game: Game
    """The game whose law it flies (:func:`gcs.games.solve_game`)."""
    loop: Loop
    """How it closes the loop."""

    @property
    def open_loop(self) -> bool:
        """Whether its commands come from predictions (open or semi-open loop)."""
        return self.loop != "closed"


STRATEGIES: dict[str, StrategyKind] = {
    "closed": StrategyKind("pareto", "closed"),
    "open": StrategyKind("pareto", "open"),
    "semi-open": StrategyKind("pareto", "semi-open"),
    "nash": StrategyKind("nash", "closed"),
    "open-nash": StrategyKind("open-nash", "closed"),
    "lqr": StrategyKind("lqr", "closed"),
}
"""The strategy table, in the order of :data:`Strategy`: each strategy's game and loop
(the open-loop Nash game is open loop in its information pattern, but its law runs on
the measured state every tick like the other games'). The command line's choices are
its keys."""


MIN_SEPARATION_M = 0.5
"""Smallest distance allowed between two drones' desired positions (the formation is
rigid: path point + constant offsets, so it is the distance between their offsets)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Origin(_Strict):
    """Geodetic origin of the mission's ENU frame (WGS-84)."""

    lat: float = Field(ge=-90, le=90, description="latitude in degrees")
    lon: float = Field(ge=-180, le=180, description="longitude in degrees")
    alt: float = Field(ge=-500, le=9000, description="altitude above the WGS-84 ellipsoid in m")


class ModelConstants(_Strict):
    """First-order inner-loop constants and mass (docs/method.md §2, §9)."""

    a_theta: float = Field(10.0, ge=0.01, le=1000, allow_inf_nan=False, description="pitch loop, 1/s")
    a_phi: float = Field(10.0, ge=0.01, le=1000, allow_inf_nan=False, description="roll loop, 1/s")
    a_r: float = Field(5.0, ge=0.01, le=1000, allow_inf_nan=False, description="yaw-rate loop, 1/s")
    delay_s: float = Field(
        0.0,
        ge=0,
        le=0.5,
        allow_inf_nan=False,
        description="dead time from a command leaving "
        "the station to the vehicle's attitude responding, s (gcs identify measures it); the "
        "station compensates it by predicting the state that far ahead",
    )
    mass: float = Field(0.027, ge=0.001, le=100, allow_inf_nan=False, description="kg")


class ThrustSettings(_Strict):
    """Normalized-thrust mapping of docs/method.md §7."""

    hover: float = Field(0.5, ge=0.01, le=0.99, allow_inf_nan=False, description="normalized hover thrust")
    slope: float | None = Field(
        None, ge=0.1, le=1000, allow_inf_nan=False, description="m/s^2 per unit thrust; default g/hover"
    )
    tilt_compensation: bool = Field(True, description="station divides by cos(roll)cos(pitch)")


class ProtectionSettings(_Strict):
    """Inclination protection (always on)."""

    max_tilt_deg: float = Field(
        45.0, ge=1, le=60, allow_inf_nan=False, description="largest |pitch|, |roll| in degrees"
    )
    max_yaw_rate_deg_s: float = Field(
        360.0, ge=1, le=720, allow_inf_nan=False, description="largest |yaw rate| in deg/s"
    )
    thrust_min: float = Field(0.0, ge=0, lt=1, allow_inf_nan=False)
    thrust_max: float = Field(1.0, gt=0, le=1, allow_inf_nan=False)

    @model_validator(mode="after")
    def _thrust_order(self) -> ProtectionSettings:
        if self.thrust_min >= self.thrust_max:
            raise ValueError(f"thrust_min ({self.thrust_min}) must be < thrust_max ({self.thrust_max})")
        return self


class VehicleSettings(_Strict):
    """Settings shared by all vehicles unless a vehicle overrides them."""

    model: ModelConstants = ModelConstants()
    thrust: ThrustSettings = ThrustSettings()
    protection: ProtectionSettings = ProtectionSettings()


class Vehicle(_Strict):
    """One vehicle of the team; ``id`` is its 1-based drone number."""

    id: int = Field(ge=1, le=255)
    connection: str = Field(
        "mock",
        min_length=1,
        max_length=256,
        description="pymavlink connection string (udpin:HOST:PORT, udpout:, udp:, tcp:, "
        "tcpin:, a serial device [,BAUD]), or 'mock'",
    )
    sysid: int | None = Field(None, ge=1, le=255, description="MAVLink system id (default: id)")
    profile: Literal["auto", "px4", "ardupilot", "mock"] = "auto"
    model: ModelConstants | None = None
    thrust: ThrustSettings | None = None
    protection: ProtectionSettings | None = None
    home: Vec3 | None = Field(None, description="mock start position, ENU m (default: below its formation slot)")

    @field_validator("connection")
    @classmethod
    def _connection(cls, v: str) -> str:
        problem = connection_problem(v)
        if problem:
            raise ValueError(problem)
        return v

    @property
    def system_id(self) -> int:
        """MAVLink system id."""
        return self.sysid if self.sysid is not None else self.id


class TeamSettings(_Strict):
    """The team game (docs/method.md §3)."""

    leader: int = Field(1, ge=1, le=255, description="1-based leader drone")
    alpha: list[Annotated[float, Field(ge=ALPHA_MIN, le=1, allow_inf_nan=False)]] = Field(
        description="Pareto weights, sum 1"
    )
    R: list[RWeight | Annotated[list[RWeight], Field(min_length=4, max_length=4)]] = Field(
        description="per drone: a scalar (R_i = r I_4) or the 4 diagonal entries"
    )
    q: float = Field(5.0, ge=0, le=1e6, allow_inf_nan=False, description="leader's absolute-tracking weight")
    leader_tracks_formation: bool = True
    edges: list[Annotated[list[Annotated[int, Field(ge=1, le=255)]], Field(min_length=2, max_length=2)]]
    weights: (
        Annotated[float, Field(gt=0, le=WEIGHT_MAX, allow_inf_nan=False)]
        | list[list[Annotated[float, Field(ge=0, le=WEIGHT_MAX, allow_inf_nan=False)]]]
    ) = Field(5.0, description="scalar w: each drone weights the edges it touches; or an N x E matrix")
    offsets: list[OffsetVec] = Field(description="formation offsets from the central path, ENU m")


class PathSettings(_Strict):
    """The central path (docs/method.md §5)."""

    waypoints: list[Vec3] = Field(min_length=2, max_length=10_000, description="ENU m")
    speed: float = Field(ge=0.01, le=20, allow_inf_nan=False, description="mean speed along the path in m/s")
    r_min: float = Field(ge=0.01, le=100, allow_inf_nan=False, description="fillet radius in m")
    heading_deg: float = Field(
        0.0, ge=-360, le=360, allow_inf_nan=False, description="fixed heading, ENU degrees from east"
    )
    hold_s: float = Field(5.0, ge=0, le=600, allow_inf_nan=False, description="time held at the last waypoint")


class ControllerSettings(_Strict):
    """How the game's strategy is computed and applied."""

    strategy: Strategy = "semi-open"
    Ts: float = Field(
        2.0,
        ge=0.0005,
        le=3600,
        allow_inf_nan=False,
        description="semi-open-loop period in s (one tick at 2000 Hz and up)",
    )
    command_rate_hz: float = Field(50.0, ge=1, le=2000, allow_inf_nan=False)
    design: Literal["sampled", "continuous"] = "sampled"
    predictor_knows_protection: bool = True
    tatd_start_s: float = Field(
        5.0, ge=0, le=3600, allow_inf_nan=False, description="TATD counts from this time after the start"
    )
    switch_blend_s: float = Field(
        0.0,
        ge=0,
        le=10,
        allow_inf_nan=False,
        description="semi-open loop: time over which each new "
        "prediction's commands take over from the old one's (0: at once), s",
    )
    disturbance_tau_s: float = Field(
        0.0,
        ge=0,
        le=600,
        allow_inf_nan=False,
        description="time constant of each vehicle's "
        "estimate of a constant acceleration disturbance (trim, attitude bias, wind, "
        "a wrong hover thrust), which the commands then cancel, s; 0: off",
    )
    velocity_bias_tau_s: float = Field(
        0.0,
        ge=0,
        le=600,
        allow_inf_nan=False,
        description="time constant of each vehicle's estimate of a constant bias of its "
        "reported velocity against its reported position's rate of change, which the "
        "measurement then removes, s; 0: off",
    )
    delay_aware: bool = Field(
        True,
        description="advance each measurement from the vehicle's own sample time "
        "(time_boot_ms mapped by TIMESYNC), i.e. over the link delay too; "
        "false: from its arrival",
    )


class FailsafeSettings(_Strict):
    """What the station does when things go wrong."""

    link_timeout_s: float = Field(1.5, ge=0.1, le=60, allow_inf_nan=False)
    on_link_loss: Literal["hold", "continue"] = "hold"
    takeoff_alt_m: float = Field(1.0, ge=0.1, le=100, allow_inf_nan=False)
    min_height_m: float = Field(
        0.5,
        ge=0,
        le=100,
        allow_inf_nan=False,
        description="lowest desired height of any drone above its home (vehicles[i].home z, "
        "default 0), m; `gcs fly` refuses a path below it (offline runs do not)",
    )
    stale_after_s: float = Field(
        0.5,
        gt=0,
        le=60,
        allow_inf_nan=False,
        description="a vehicle whose position is "
        "older than this is no longer extrapolated: the others' laws see it on its slot "
        "plus its last deviation, fading, until it is heard again, s; must be below "
        "link_timeout_s",
    )
    offboard_regain_s: float = Field(
        2.0,
        gt=0,
        le=60,
        allow_inf_nan=False,
        description="longest time a vehicle "
        "may be out of the offboard mode during the mission (the station re-engages "
        "it meanwhile) before the failsafe, s",
    )

    @model_validator(mode="after")
    def _stale_before_lost(self) -> FailsafeSettings:
        if self.stale_after_s >= self.link_timeout_s:
            raise ValueError(
                f"stale_after_s ({self.stale_after_s:g}) must be below link_timeout_s ({self.link_timeout_s:g})"
            )
        return self


class SigningSettings(_Strict):
    """MAVLink 2 signing of every link (gcs.mavlink.signing)."""

    key_file: str = Field(
        min_length=1,
        max_length=4096,
        description="file with the 32-byte key (raw or hex) or a passphrase; "
        "relative to the mission file; never printed",
    )
    require: bool = Field(True, description="drop unsigned telemetry too (badly signed is always dropped)")


class LinkSettings(_Strict):
    """How the station treats the vehicles' UDP addresses (gcs.mavlink.peers)."""

    allow_address_change: bool = Field(
        False,
        description="let an unsigned vehicle move to a new UDP address (its HEARTBEAT from there after "
        "2 s of silence from the old one); without it only a valid signature moves a vehicle, "
        "and packets with its system id from any other address are ignored",
    )


class MissionFile(_Strict):
    """The whole mission file."""

    name: str = Field(
        "mission",
        min_length=1,
        max_length=100,
        pattern=r"^[^/\\\x00]+$",
        description="used in folder names: no slashes",
    )
    origin: Origin
    vehicle_defaults: VehicleSettings = VehicleSettings()
    vehicles: list[Vehicle] = Field(min_length=1, max_length=255)
    team: TeamSettings
    path: PathSettings
    controller: ControllerSettings = ControllerSettings()
    failsafe: FailsafeSettings = FailsafeSettings()
    signing: SigningSettings | None = None
    links: LinkSettings = LinkSettings()
    initial_states: list[Annotated[list[Coordinate], Field(min_length=10, max_length=10)]] | None = Field(
        None, description="per drone (x, xdot, theta, y, ydot, phi, z, zdot, psi, r) for offline runs"
    )

    @model_validator(mode="after")
    def _consistent(self) -> MissionFile:
        n = len(self.vehicles)
        ids = [v.id for v in self.vehicles]
        if sorted(ids) != list(range(1, n + 1)):
            raise ValueError(f"vehicles: ids must be 1..{n} each once, got {ids}")
        sysids = [v.system_id for v in self.vehicles]
        if len(set(sysids)) != n:
            raise ValueError(f"vehicles: MAVLink system ids must be distinct, got {sysids}")
        t = self.team
        for name, seq in (("team.alpha", t.alpha), ("team.R", t.R), ("team.offsets", t.offsets)):
            if len(seq) != n:
                raise ValueError(f"{name}: needs one entry per vehicle ({n}), got {len(seq)}")
        if not math.isclose(sum(t.alpha), 1.0, abs_tol=1e-9):
            raise ValueError(f"team.alpha: must sum to 1, sums to {sum(t.alpha):.6g}")
        if not 1 <= t.leader <= n:
            raise ValueError(f"team.leader: must be in 1..{n}, got {t.leader}")
        seen = set()
        for k, (a, b) in enumerate(t.edges):
            if not (1 <= a <= n and 1 <= b <= n) or a == b:
                raise ValueError(f"team.edges[{k}]: ({a}, {b}) must join two different drones in 1..{n}")
            key = (min(a, b), max(a, b))
            if key in seen:
                raise ValueError(f"team.edges[{k}]: edge ({a}, {b}) is listed twice")
            seen.add(key)
        for a in range(n):
            for b in range(a + 1, n):
                d = math.dist(t.offsets[a], t.offsets[b])
                if d < MIN_SEPARATION_M:
                    raise ValueError(
                        f"team.offsets: drones {a + 1} and {b + 1} would fly {d:.2f} m apart "
                        f"(their desired positions at every time); need >= {MIN_SEPARATION_M:g} m"
                    )
        if isinstance(t.weights, list):
            if len(t.weights) != n or any(len(r) != len(t.edges) for r in t.weights):
                raise ValueError(f"team.weights: must be a scalar or an {n} x {len(t.edges)} matrix")
        if self.initial_states is not None and len(self.initial_states) != n:
            raise ValueError(f"initial_states: needs one row per vehicle ({n}), got {len(self.initial_states)}")
        return self


class Mission:
    """A validated mission plus its conversions to the numerical core."""

    def __init__(self, spec: MissionFile, source: str = "<mission>") -> None:
        self.spec = spec
        """The validated file content."""
        self.source = source
        """Where it was read from (for messages)."""

    @property
    def n(self) -> int:
        """Number of drones."""
        return len(self.spec.vehicles)

    def vehicles(self) -> list[Vehicle]:
        """Vehicles ordered by drone number."""
        return sorted(self.spec.vehicles, key=lambda v: v.id)

    def _setting(self, v: Vehicle, name: str):
        own = getattr(v, name)
        return own if own is not None else getattr(self.spec.vehicle_defaults, name)

    def vehicle_models(self) -> list[VehicleModel]:
        """Per-drone model constants."""
        out = []
        for v in self.vehicles():
            m = self._setting(v, "model")
            out.append(VehicleModel(a_theta=m.a_theta, a_phi=m.a_phi, a_r=m.a_r, mass=m.mass, g=GRAVITY))
        return out

    def thrust_field(self, v: Vehicle) -> tuple[bool, str]:
        """Whether the file sets vehicle ``v``'s thrust map, and the field that does
        (or would): ``vehicles[i].thrust`` or ``vehicle_defaults.thrust``."""
        if v.thrust is not None:
            return True, f"vehicles[{self.spec.vehicles.index(v)}].thrust"
        return "thrust" in self.spec.vehicle_defaults.model_fields_set, "vehicle_defaults.thrust"

    def vehicle_delays(self) -> list[float]:
        """Per-drone command-to-response dead time, s (``model.delay_s``)."""
        return [float(self._setting(v, "model").delay_s) for v in self.vehicles()]

    def thrust_maps(self) -> list[ThrustMap]:
        """Per-drone normalized-thrust maps."""
        return [
            ThrustMap(hover=t.hover, slope=t.slope, tilt_compensation=t.tilt_compensation)
            for t in (self._setting(v, "thrust") for v in self.vehicles())
        ]

    def protection_limits(self) -> list[ProtectionLimits]:
        """Per-drone protection limits."""
        out = []
        for v in self.vehicles():
            p = self._setting(v, "protection")
            out.append(
                ProtectionLimits(
                    max_tilt=math.radians(p.max_tilt_deg),
                    max_yaw_rate=math.radians(p.max_yaw_rate_deg_s),
                    thrust_min=p.thrust_min,
                    thrust_max=p.thrust_max,
                )
            )
        return out

    def input_bounds(self) -> InputBounds:
        """Box bounds of the team input that the protection enforces."""
        models = self.vehicle_models()
        return InputBounds.from_limits(self.protection_limits(), self.thrust_maps(), [m.mass for m in models], GRAVITY)

    def team(self) -> Team:
        """The team game with 0-based indices."""
        t = self.spec.team
        n = self.n
        edges = tuple((a - 1, b - 1) for a, b in t.edges)
        if isinstance(t.weights, list):
            W = np.array(t.weights, dtype=float).reshape(n, len(edges))
        else:
            W = np.zeros((n, len(edges)))
            for e, (a, b) in enumerate(edges):
                W[a, e] = W[b, e] = float(t.weights)
        R = np.array([[r] * 4 if not isinstance(r, list) else r for r in t.R], dtype=float)
        return Team(
            alpha=np.array(t.alpha, dtype=float),
            R=R,
            edges=edges,
            weights=W,
            leader=t.leader - 1,
            q=t.q,
            leader_tracks_formation=t.leader_tracks_formation,
            offsets=np.array(t.offsets, dtype=float),
        )

    def signing_key_path(self) -> FsPath | None:
        """The signing key file (relative paths are relative to the mission file), or None."""
        sg = self.spec.signing
        if sg is None:
            return None
        path = FsPath(sg.key_file)
        return path if path.is_absolute() else FsPath(self.source).parent / path

    def initial_states(self) -> np.ndarray | None:
        """Initial states (N, 10) for offline runs, or None."""
        s = self.spec.initial_states
        return None if s is None else np.array(s, dtype=float)

    def with_updates(self, updates: dict) -> Mission:
        """A copy with nested fields replaced, e.g. ``{"team": {"leader": 3}}``; re-validated."""
        data = _deep_merge(self.spec.model_dump(), updates)
        return Mission(_validate(data, self.source), self.source)


def _deep_merge(base: dict, updates: dict) -> dict:
    out = dict(base)
    for k, v in updates.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


_RANGE_ERRORS = frozenset({"greater_than", "greater_than_equal", "less_than", "less_than_equal", "finite_number"})


def _is_union_tag(part: object) -> bool:
    """True for the loc entries pydantic adds for union members ('constrained-float',
    'list[constrained-float]', ...): they are not field names."""
    return isinstance(part, str) and (not part.isidentifier() or part in {"int", "float", "str", "bool"})


def _strip_type(tp: Any) -> tuple[Any, list]:
    """Unwrap ``Annotated`` and ``X | None``; return the inner type and the constraints met."""
    meta: list = []
    while True:
        if get_origin(tp) is Annotated:
            tp, *extra = get_args(tp)
            for m in extra:
                meta.extend(m.metadata if isinstance(m, FieldInfo) else [m])
        elif get_origin(tp) in (Union, UnionType) and sum(a is not type(None) for a in get_args(tp)) == 1:
            tp = next(a for a in get_args(tp) if a is not type(None))
        else:
            return tp, meta


def _member(tp: Any, want_list: bool) -> Any:
    """The list member (``want_list``) or the numeric member of a union such as
    ``float | list[float]`` (team.R, team.weights); ``tp`` itself if it is no union."""
    inner, _ = _strip_type(tp)
    if get_origin(inner) in (Union, UnionType):
        for a in get_args(inner):
            t, m = _strip_type(a)
            if (get_origin(t) is list) if want_list else t in (int, float):
                return Annotated[t, *m] if m else t
    return tp


def field_bounds(loc: str | tuple, model: type[BaseModel] | None = None) -> dict[str, float]:
    """The numeric bounds (``gt``, ``ge``, ``lt``, ``le``) of the field at ``loc`` of
    :class:`MissionFile`, e.g. ``"controller.Ts"`` or ``("team", "R", 0)``; empty where
    there is none or the field cannot be resolved. The one home of the ranges that the
    command line's options share with the file (:mod:`gcs.cli.params`)."""
    if isinstance(loc, str):
        loc = tuple(int(p) if p.isdigit() else p for p in re.split(r"[.\[\]]+", loc) if p)
    tp: Any = model or MissionFile
    meta: list = []
    for part in loc:
        tp, _ = _strip_type(_member(tp, isinstance(part, int)))
        if isinstance(part, int) and get_origin(tp) is list:
            tp, meta = get_args(tp)[0], []
        elif isinstance(part, str) and isinstance(tp, type) and issubclass(tp, BaseModel) and part in tp.model_fields:
            field = tp.model_fields[part]
            tp, meta = field.annotation, list(field.metadata)
        else:
            return {}
    meta += _strip_type(_member(tp, False))[1]
    out: dict[str, float] = {}
    for key in ("gt", "ge", "lt", "le"):
        v = next((getattr(m, key) for m in meta if getattr(m, key, None) is not None), None)
        if v is not None:
            out[key] = v
    return out


def describe_bounds(b: dict[str, float]) -> str:
    """``{"gt": 0, "le": 20}`` -> ``"0 < value <= 20"`` ("" without bounds)."""
    lower = f"{b['gt']:g} < " if "gt" in b else f"{b['ge']:g} <= " if "ge" in b else ""
    upper = f" < {b['lt']:g}" if "lt" in b else f" <= {b['le']:g}" if "le" in b else ""
    return f"{lower}value{upper}" if lower or upper else ""


def _allowed_range(loc: tuple, model: type[BaseModel] | None = None) -> tuple[str, str]:
    """Lower and upper bound, e.g. ``("0 < ", " <= 20")``, of the numeric field at
    ``loc`` of ``model`` (default :class:`MissionFile`); empty strings where there is
    none or the field cannot be resolved."""
    b = field_bounds(loc, model)
    lower = f"{b['gt']:g} < " if "gt" in b else f"{b['ge']:g} <= " if "ge" in b else ""
    upper = f" < {b['lt']:g}" if "lt" in b else f" <= {b['le']:g}" if "le" in b else ""
    return lower, upper


def _cut(text: str, limit: int) -> str:
    """``text`` cut to ``limit`` characters."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _short(value: object, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (a message never echoes a megabyte)."""
    r = repr(value)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def format_validation_error(
    source: str, err: ValidationError, model: type[BaseModel] | None = None, what: str = "mission"
) -> str:
    """One line per field: file, field path, what is wrong, what was given and, for
    range errors, the whole allowed range (of ``model``'s field, default
    :class:`MissionFile`). Failures of the members of a union at one field are joined
    on one line."""
    problems: dict[str, tuple[list[str], str]] = {}
    for e in err.errors():
        parts = tuple(p for p in e["loc"] if not _is_union_tag(p))
        loc = ".".join(_short(p, 40).strip("'") if not isinstance(p, int) else f"[{p}]" for p in parts).replace(
            ".[", "["
        )
        msg = e["msg"].removeprefix("Value error, ")
        got = e.get("input")
        if e["type"] in _RANGE_ERRORS:
            non_finite = e["type"] == "finite_number" or (isinstance(got, float) and not math.isfinite(got))
            if non_finite:
                msg = "Input should be a finite number"
            lower, upper = _allowed_range(parts, model)
            # pydantic names only the violated bound: add the range when that says more.
            if (lower and upper) or ((lower or upper) and non_finite):
                msg += f"; allowed: {lower}value{upper}"
        elif e["type"].startswith(("int_", "float_")):  # not a number of the field's type: say what is
            lower, upper = _allowed_range(parts, model)
            if lower or upper:
                msg += f"; allowed: {lower}value{upper}"
        if not loc:  # model validators name the field at the start of their message
            head, sep, rest = msg.partition(": ")
            if sep and re.fullmatch(r"[A-Za-z_][\w.\[\]]*", head):
                loc, msg = head, rest
        got_s = "" if isinstance(got, dict | list) or got is None else f" (got {_short(got)})"
        where = loc or "(top level)"
        if where in problems:
            problems[where][0].append(msg)
        else:
            problems[where] = ([msg], got_s)
    n = len(problems)
    lines = [f"{source}: invalid {what} ({n} problem{'s' if n > 1 else ''})"]
    for where, (msgs, got_s) in list(problems.items())[:MAX_LISTED_PROBLEMS]:
        lines.append(f"  {where}: {'; or '.join(msgs)}{got_s}")
    if n > MAX_LISTED_PROBLEMS:
        lines.append(f"  ... and {n - MAX_LISTED_PROBLEMS} more")
    return "\n".join(lines)


MAX_LISTED_PROBLEMS = 20
"""Problems listed in one error message (the count names them all)."""


def _problem(source: str, field: str, msg: str) -> MissionError:
    """A one-problem :class:`MissionError` in the format of :func:`format_validation_error`."""
    return MissionError(f"{source}: invalid mission (1 problem)\n  {field}: {msg}")


def _validate(data: object, source: str) -> MissionFile:
    if not isinstance(data, dict):
        kind = "empty" if data is None else f"a YAML {type(data).__name__}"
        raise MissionError(f"{source}: a mission must be a YAML mapping at the top level (the file is {kind})")
    _check_size(data, source)
    try:
        spec = MissionFile.model_validate(data)
    except ValidationError as err:
        raise MissionError(format_validation_error(source, err)) from None
    except (RecursionError, ValueError, TypeError, OverflowError) as err:  # pydantic's own are ValidationErrors
        raise MissionError(f"{source}: invalid mission: {type(err).__name__}: {_cut(str(err), 200)}") from None
    _check_feasible(spec, source)
    return spec


# -- connection strings: gcs.connections (connection_problem, re-exported here) ------


# -- size and feasibility -----------------------------------------------------------

MAX_FILE_BYTES = 4 * 2**20
"""Largest mission file read, bytes (a 255-drone mission is a few hundred kB)."""
MAX_VALUES = 500_000
"""Most values (mappings, lists, scalars) of a mission once YAML aliases are expanded."""
MAX_DEPTH = 40
"""Deepest nesting of a mission's YAML (the schema needs 5)."""


def _check_size(data: object, source: str) -> None:
    """Refuse a document that is nested too deeply, refers to itself, or expands (through
    YAML aliases, e.g. a "billion laughs" file) to more than :data:`MAX_VALUES` values,
    before the schema walks it."""
    count = 0
    stack: list[tuple[object, int]] = [(data, 0)]
    while stack:
        node, depth = stack.pop()
        count += 1
        if count > MAX_VALUES:
            raise MissionError(
                f"{source}: the document has more than {MAX_VALUES} values once its YAML aliases "
                "are expanded: not a mission"
            )
        if depth > MAX_DEPTH:
            raise MissionError(
                f"{source}: the document is nested deeper than {MAX_DEPTH} levels "
                "(or a YAML alias refers to itself): not a mission"
            )
        if isinstance(node, dict):
            stack.extend((v, depth + 1) for v in node.values())
        elif isinstance(node, list):
            stack.extend((v, depth + 1) for v in node)


RUN_BYTES_PER_DRONE_TICK = 1024
"""Memory of a plan and an offline run per drone and command tick, bytes: measured
0.68 kB (N = 5, 82 k ticks, 2000 Hz) to 1.05 kB (N = 50, 50 Hz) by the RSS growth of
`gcs sim`, rounded up."""
RUN_SECONDS_PER_DRONE_TICK = 1e-4
"""Time of a plan and an offline run per drone and command tick, s (measured 15-100 us)."""
RUN_BASE_BYTES = 256 * 2**20
"""Memory of the process before the plan (numpy, numba's kernels), bytes."""
MAX_RUN_BYTES = 4 * 2**30
"""Largest estimated memory of a run, bytes (also capped at 80 % of the memory available)."""
MAX_RUN_SECONDS = 3600.0
"""Longest estimated plan and offline run, s."""


def run_cost(n: int, ticks: int) -> tuple[float, float]:
    """Estimated (bytes, seconds) of the plan and an offline run of ``n`` drones over
    ``ticks`` command ticks (4 axes; see :data:`RUN_BYTES_PER_DRONE_TICK`)."""
    dt = float(n) * float(ticks + 1)
    return RUN_BASE_BYTES + RUN_BYTES_PER_DRONE_TICK * dt + 4 * 8 * 4 * float(n) ** 2, RUN_SECONDS_PER_DRONE_TICK * dt


def memory_limit() -> float:
    """Bytes a run may take: :data:`MAX_RUN_BYTES`, or 80 % of MemAvailable if less."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            avail = next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
        return min(MAX_RUN_BYTES, 0.8 * avail)
    except (OSError, StopIteration, ValueError):
        return MAX_RUN_BYTES


def _size(b: float) -> str:
    return f"{b / 2**30:.3g} GiB" if b >= 2**30 else f"{b / 2**20:.3g} MiB"


def _duration(s: float) -> str:
    return f"{s / 3600:.3g} h" if s >= 3600 else f"{s / 60:.3g} min" if s >= 60 else f"{s:.3g} s"


def run_size_problem(n: int, duration_s: float, rate_hz: float) -> str | None:
    """Why a run of ``n`` drones over ``duration_s`` s at ``rate_hz`` is refused before
    anything is allocated (too much memory or time), or None."""
    ticks = math.ceil(duration_s * rate_hz)
    mem, secs = run_cost(n, ticks)
    limit = memory_limit()
    if mem <= limit and secs <= MAX_RUN_SECONDS:
        return None
    return (
        f"{duration_s:.6g} s at {rate_hz:g} Hz is {ticks:,} command ticks x {n} drones: about {_size(mem)} and "
        f"{_duration(secs)} to plan and fly offline, over the limit of {_size(limit)} and "
        f"{_duration(MAX_RUN_SECONDS)}; lower controller.command_rate_hz or shorten the mission "
        "(path.waypoints, path.speed, path.hold_s)"
    )


def _check_feasible(spec: MissionFile, source: str) -> None:
    """Checks that need the path: a path that can be built, a mission longer than
    ``controller.tatd_start_s``, and a size that fits (:func:`run_size_problem`)."""
    p = spec.path
    try:
        path = CentralPath(np.array(p.waypoints, dtype=float), p.speed, p.r_min, hold_s=p.hold_s)
    except PathError as err:
        raise _problem(source, "path.waypoints", str(err)) from None
    duration = path.duration
    c = spec.controller
    if c.tatd_start_s >= duration:
        raise _problem(
            source,
            "controller.tatd_start_s",
            f"{c.tatd_start_s:g} s is not shorter than the mission ({duration:.4g} s: "
            f"{path.length:.4g} m of path at path.speed {p.speed:g} m/s + path.hold_s {p.hold_s:g} s); "
            "TATD would count nothing",
        )
    problem = run_size_problem(len(spec.vehicles), duration, c.command_rate_hz)
    if problem:
        raise _problem(source, "controller.command_rate_hz", problem)


class _Loader(yaml.SafeLoader):
    """The safe loader, refusing duplicate keys and remembering where it is (for the
    errors that PyYAML's constructors raise as plain ValueError / OverflowError)."""

    last_mark: Any = None

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        self.last_mark = node.start_mark
        return super().construct_object(node, deep)


def _construct_map(loader: _Loader, node: yaml.MappingNode) -> Any:
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
            key = loader.construct_object(key_node)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    "while reading a mapping",
                    node.start_mark,
                    f"found duplicate key {_short(key)} (first on line {seen[key] + 1})",
                    key_node.start_mark,
                )
            seen[key] = key_node.start_mark.line
    data: dict = {}
    yield data
    data.update(loader.construct_mapping(node))


_Loader.add_constructor("tag:yaml.org,2002:map", _construct_map)


def parse_yaml(text: str, source: str) -> Any:
    """``text`` parsed as YAML (safe tags only, no duplicate keys); any failure is a
    :class:`MissionError` naming ``source`` and, where known, the line."""
    loader: _Loader | None = None
    try:
        loader = _Loader(text)
        return loader.get_single_data()
    except yaml.YAMLError as err:
        raise MissionError(f"{source}: not valid YAML: {_cut(str(err), 600)}") from None
    except (ValueError, OverflowError, TypeError) as err:  # e.g. !!timestamp 2001-02-30, a 5000-digit int
        m = loader.last_mark if loader is not None else None
        where = f" (line {m.line + 1}, column {m.column + 1})" if m is not None else ""
        raise MissionError(f"{source}: not valid YAML: a value cannot be read{where}: {_cut(str(err), 200)}") from None
    except RecursionError:
        raise MissionError(f"{source}: not valid YAML: nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()


def load_mission(path: str | FsPath) -> Mission:
    """Read and validate a mission file; raise :class:`MissionError` naming the file and field."""
    p = FsPath(path)
    try:
        if p.is_dir():
            raise MissionError(f"{p}: is a folder, not a mission file")
        with p.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as err:
        raise MissionError(f"{p}: cannot read mission file ({err.strerror or err})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise MissionError(f"{p}: larger than {MAX_FILE_BYTES // 2**20} MiB: not a mission file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise MissionError(f"{p}: not a UTF-8 text file (byte {err.start})") from None
    return Mission(_validate(parse_yaml(text, str(p)), str(p)), str(p))
