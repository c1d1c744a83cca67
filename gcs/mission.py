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
from pathlib import Path as FsPath
from types import UnionType
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic.fields import FieldInfo

from .errors import MissionError
from .model import GRAVITY, VehicleModel
from .protection import InputBounds, ProtectionLimits, ThrustMap
from .team import Team

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]

Strategy = Literal["closed", "open", "semi-open", "nash", "open-nash", "lqr"]
"""Controller strategies: cooperative closed/open/semi-open loop, feedback Nash,
open-loop Nash, and general optimal control (independent LQR)."""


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

    a_theta: float = Field(10.0, gt=0, le=1000, description="pitch loop, 1/s")
    a_phi: float = Field(10.0, gt=0, le=1000, description="roll loop, 1/s")
    a_r: float = Field(5.0, gt=0, le=1000, description="yaw-rate loop, 1/s")
    delay_s: float = Field(0.0, ge=0, le=0.5, description="dead time from a command leaving the station to "
                           "the vehicle's attitude responding, s (gcs identify measures it); the station "
                           "compensates it by predicting the state that far ahead")
    mass: float = Field(0.027, gt=0, le=100, description="kg")


class ThrustSettings(_Strict):
    """Normalized-thrust mapping of docs/method.md §7."""

    hover: float = Field(0.5, gt=0, lt=1, description="normalized hover thrust")
    slope: float | None = Field(None, gt=0, le=1000, description="m/s^2 per unit thrust; default g/hover")
    tilt_compensation: bool = Field(True, description="station divides by cos(roll)cos(pitch)")


class ProtectionSettings(_Strict):
    """Inclination protection (always on)."""

    max_tilt_deg: float = Field(45.0, gt=0, le=60, description="largest |pitch|, |roll| in degrees")
    max_yaw_rate_deg_s: float = Field(360.0, gt=0, le=720, description="largest |yaw rate| in deg/s")
    thrust_min: float = Field(0.0, ge=0, lt=1)
    thrust_max: float = Field(1.0, gt=0, le=1)

    @model_validator(mode="after")
    def _thrust_order(self) -> "ProtectionSettings":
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
    connection: str = Field("mock", min_length=1, description="pymavlink connection string, or 'mock'")
    sysid: int | None = Field(None, ge=1, le=255, description="MAVLink system id (default: id)")
    profile: Literal["auto", "px4", "ardupilot", "mock"] = "auto"
    model: ModelConstants | None = None
    thrust: ThrustSettings | None = None
    protection: ProtectionSettings | None = None
    home: Vec3 | None = Field(None, description="mock start position, ENU m (default: below its formation slot)")

    @property
    def system_id(self) -> int:
        """MAVLink system id."""
        return self.sysid if self.sysid is not None else self.id


class TeamSettings(_Strict):
    """The team game (docs/method.md §3)."""

    leader: int = Field(1, ge=1, description="1-based leader drone")
    alpha: list[Annotated[float, Field(ge=0, le=1)]] = Field(description="Pareto weights, sum 1")
    R: list[PositiveFloat | Annotated[list[PositiveFloat], Field(min_length=4, max_length=4)]] = Field(
        description="per drone: a scalar (R_i = r I_4) or the 4 diagonal entries"
    )
    q: float = Field(5.0, ge=0, le=1e6, description="leader's absolute-tracking weight")
    leader_tracks_formation: bool = True
    edges: list[Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=2, max_length=2)]]
    weights: PositiveFloat | list[list[Annotated[float, Field(ge=0)]]] = Field(
        5.0, description="scalar w: each drone weights the edges it touches; or an N x E matrix"
    )
    offsets: list[Vec3] = Field(description="formation offsets from the central path, ENU m")


class PathSettings(_Strict):
    """The central path (docs/method.md §5)."""

    waypoints: list[Vec3] = Field(min_length=2, description="ENU m")
    speed: float = Field(gt=0, le=20, description="mean speed along the path in m/s")
    r_min: float = Field(gt=0, le=100, description="fillet radius in m")
    heading_deg: float = Field(0.0, ge=-360, le=360, description="fixed heading, ENU degrees from east")
    hold_s: float = Field(5.0, ge=0, le=600, description="time held at the last waypoint")


class ControllerSettings(_Strict):
    """How the game's strategy is computed and applied."""

    strategy: Strategy = "semi-open"
    Ts: float = Field(2.0, gt=0, le=3600, description="semi-open-loop period in s")
    command_rate_hz: float = Field(50.0, ge=1, le=2000)
    design: Literal["sampled", "continuous"] = "sampled"
    predictor_knows_protection: bool = True
    tatd_start_s: float = Field(5.0, ge=0, le=3600, allow_inf_nan=False, description="TATD counts from this time after the start")
    switch_blend_s: float = Field(0.0, ge=0, le=10, description="semi-open loop: time over which each new "
                                  "prediction's commands take over from the old one's (0: at once), s")
    delay_aware: bool = Field(True, description="advance each measurement from the vehicle's own sample time "
                              "(time_boot_ms mapped by TIMESYNC), i.e. over the link delay too; false: from its arrival")


class FailsafeSettings(_Strict):
    """What the station does when things go wrong."""

    link_timeout_s: float = Field(1.5, gt=0, le=60)
    on_link_loss: Literal["hold", "continue"] = "hold"
    takeoff_alt_m: float = Field(1.0, gt=0, le=100)
    stale_after_s: float = Field(0.5, gt=0, le=60, description="a vehicle whose position is older than this "
                                 "is no longer extrapolated: the others' laws see it on its slot plus its last "
                                 "deviation, fading, until it is heard again, s; must be below link_timeout_s")
    offboard_regain_s: float = Field(2.0, gt=0, le=60, description="longest time a vehicle may be out of the "
                                     "offboard mode during the mission (the station re-engages it meanwhile) "
                                     "before the failsafe, s")

    @model_validator(mode="after")
    def _stale_before_lost(self) -> "FailsafeSettings":
        if self.stale_after_s >= self.link_timeout_s:
            raise ValueError(f"stale_after_s ({self.stale_after_s:g}) must be below link_timeout_s "
                             f"({self.link_timeout_s:g})")
        return self


class SigningSettings(_Strict):
    """MAVLink 2 signing of every link (gcs.mavlink.signing)."""

    key_file: str = Field(min_length=1, description="file with the 32-byte key (raw or hex) or a passphrase; "
                                                    "relative to the mission file; never printed")
    require: bool = Field(True, description="drop unsigned telemetry too (badly signed is always dropped)")


class LinkSettings(_Strict):
    """How the station treats the vehicles' UDP addresses (gcs.mavlink.peers)."""

    allow_address_change: bool = Field(
        False, description="let an unsigned vehicle move to a new UDP address (its HEARTBEAT from there after "
                           "2 s of silence from the old one); without it only a valid signature moves a vehicle, "
                           "and packets with its system id from any other address are ignored")


class MissionFile(_Strict):
    """The whole mission file."""

    name: str = "mission"
    origin: Origin
    vehicle_defaults: VehicleSettings = VehicleSettings()
    vehicles: list[Vehicle] = Field(min_length=1)
    team: TeamSettings
    path: PathSettings
    controller: ControllerSettings = ControllerSettings()
    failsafe: FailsafeSettings = FailsafeSettings()
    signing: SigningSettings | None = None
    links: LinkSettings = LinkSettings()
    initial_states: list[Annotated[list[Finite], Field(min_length=10, max_length=10)]] | None = Field(
        None, description="per drone (x, xdot, theta, y, ydot, phi, z, zdot, psi, r) for offline runs"
    )

    @model_validator(mode="after")
    def _consistent(self) -> "MissionFile":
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
        if any(a == 0 for a in t.alpha):
            raise ValueError("team.alpha: every weight must be > 0 (u_i scales with 1/alpha_i)")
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
                    raise ValueError(f"team.offsets: drones {a + 1} and {b + 1} would fly {d:.2f} m apart "
                                     f"(their desired positions at every time); need >= {MIN_SEPARATION_M:g} m")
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
        return InputBounds.from_limits(
            self.protection_limits(), self.thrust_maps(), [m.mass for m in models], GRAVITY
        )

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

    def with_updates(self, updates: dict) -> "Mission":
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


def _allowed_range(loc: tuple) -> tuple[str, str]:
    """Lower and upper bound, e.g. ``("0 < ", " <= 20")``, of the numeric field at
    ``loc`` of :class:`MissionFile`; empty strings where there is none or the field
    cannot be resolved (e.g. a member of a union)."""
    tp: Any = MissionFile
    meta: list = []
    for part in loc:
        tp, _ = _strip_type(tp)
        if isinstance(part, int) and get_origin(tp) is list:
            tp, meta = get_args(tp)[0], []
        elif isinstance(part, str) and isinstance(tp, type) and issubclass(tp, BaseModel) and part in tp.model_fields:
            field = tp.model_fields[part]
            tp, meta = field.annotation, list(field.metadata)
        else:
            return "", ""
    meta += _strip_type(tp)[1]

    def num(v: object) -> str:
        return f"{v:g}" if isinstance(v, int | float) else str(v)

    lower = next((f"{num(m.gt)} < " for m in meta if hasattr(m, "gt")), "") or next(
        (f"{num(m.ge)} <= " for m in meta if hasattr(m, "ge")), ""
    )
    upper = next((f" < {num(m.lt)}" for m in meta if hasattr(m, "lt")), "") or next(
        (f" <= {num(m.le)}" for m in meta if hasattr(m, "le")), ""
    )
    return lower, upper


def _format_error(source: str, err: ValidationError) -> str:
    """One line per field: file, field path, what is wrong, what was given and, for
    range errors, the whole allowed range. Failures of the members of a union at one
    field are joined on one line."""
    problems: dict[str, tuple[list[str], str]] = {}
    for e in err.errors():
        parts = tuple(p for p in e["loc"] if not _is_union_tag(p))
        loc = ".".join(str(p) if not isinstance(p, int) else f"[{p}]" for p in parts).replace(".[", "[")
        msg = e["msg"].removeprefix("Value error, ")
        got = e.get("input")
        if e["type"] in _RANGE_ERRORS:
            non_finite = e["type"] == "finite_number" or (isinstance(got, float) and not math.isfinite(got))
            if non_finite:
                msg = "Input should be a finite number"
            lower, upper = _allowed_range(parts)
            # pydantic names only the violated bound: add the range when that says more.
            if (lower and upper) or ((lower or upper) and non_finite):
                msg += f"; allowed: {lower}value{upper}"
        if not loc:  # model validators name the field at the start of their message
            head, sep, rest = msg.partition(": ")
            if sep and re.fullmatch(r"[A-Za-z_][\w.\[\]]*", head):
                loc, msg = head, rest
        got_s = "" if isinstance(got, dict | list) or got is None else f" (got {got!r})"
        where = loc or "(top level)"
        if where in problems:
            problems[where][0].append(msg)
        else:
            problems[where] = ([msg], got_s)
    n = len(problems)
    lines = [f"{source}: invalid mission ({n} problem{'s' if n > 1 else ''})"]
    for where, (msgs, got_s) in problems.items():
        lines.append(f"  {where}: {'; or '.join(msgs)}{got_s}")
    return "\n".join(lines)


def _validate(data: object, source: str) -> MissionFile:
    if not isinstance(data, dict):
        raise MissionError(f"{source}: a mission must be a YAML mapping at the top level")
    try:
        return MissionFile.model_validate(data)
    except ValidationError as err:
        raise MissionError(_format_error(source, err)) from None


def load_mission(path: str | FsPath) -> Mission:
    """Read and validate a mission file; raise :class:`MissionError` naming the file and field."""
    p = FsPath(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise MissionError(f"{p}: cannot read mission file ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise MissionError(f"{p}: not a UTF-8 text file (byte {err.start})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise MissionError(f"{p}: not valid YAML: {err}") from None
    return Mission(_validate(data, str(p)), str(p))
