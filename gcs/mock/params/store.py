"""The mock's parameters: definitions, the live values, the PARAM protocol and persistence.

A :class:`ParamDef` is one row of a personality's table (:mod:`.px4`, :mod:`.ardupilot`):
the name the real autopilot uses, its MAV_PARAM_TYPE, default, documented range and
units, and optionally the :class:`Settings` field of the mock vehicle it drives
(``setting = value * scale``, in SI units).

Values at boot, later ones winning: the table's defaults; the values that the mock's
own options give (:meth:`Settings.from_config`: ``--takeoff-alt`` is MIS_TAKEOFF_ALT,
``--max-tilt-deg`` MPC_TILTMAX_AIR, ...); the values saved in the parameter file (JSON,
``MockConfig.params_file``), which holds every parameter changed with PARAM_SET and
is rewritten (atomically) after each change, as an autopilot saves to its EEPROM.
The system id parameter follows ``--sysid`` at every boot (the mock's identity and its
port come from the command line); a set is stored and reported, as a real autopilot
stores it for its next boot.

The protocol, as the imitated autopilot answers (``ParamStyle``):

* PARAM_REQUEST_LIST: every parameter in table order, ``param_index`` 0..count-1.
* PARAM_REQUEST_READ by name (``param_index`` -1) or by index; unknown: PX4 says so in a
  STATUSTEXT ("[pm] unknown param: NAME"), ArduPilot stays silent. ArduPilot reports
  ``param_index`` 65535 in answers to reads by name and to sets (seen on ArduCopter
  SITL), PX4 the real index.
* PARAM_SET: answered with PARAM_VALUE. Neither autopilot enforces the documented range
  (PX4 stores any value of the right type; ArduPilot stores any finite value, clamped
  to the integer type's limits and truncated as ``AP_Param::set_float`` does, and its
  pre-arm checks refuse to arm with some out of range: ANGLE_MAX, seen on SITL). Refused:
  PX4 a MAV_PARAM_TYPE other than the parameter's ("[pm] param types mismatch param"
  STATUSTEXT, no PARAM_VALUE); ArduPilot NaN or infinity (ignored, no answer; seen on
  SITL, which took 300 for an INT8 as 127, 2500.7 for an INT16 as 2500 and any finite
  float). A non-finite float is answered with the current value by the PX4 personality
  (the mock's choice: a NaN tilt limit would break its physics).
* Integers travel in PARAM_VALUE's float bytewise (PX4) or as a C cast (ArduPilot),
  through :func:`gcs.mavlink.paramcodec.encode_param_value`.

The vehicle uses a bound parameter clipped to the documented range (so an accepted
out-of-range value cannot break the simulation), as many autopilot modules constrain
their parameters where they read them.
"""

from __future__ import annotations

import json
import logging
import math
import os
import struct
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from pymavlink.dialects.v20 import common as mavlink

from ...errors import GcsError
from ...fileio import write_atomic
from ...mavlink.paramcodec import ParamEncoding, decode_param_value, encode_param_value

if TYPE_CHECKING:
    from ..config import MockConfig

log = logging.getLogger("gcs.mock")

ParamStyle = Literal["px4", "ardupilot"]

INT8 = mavlink.MAV_PARAM_TYPE_INT8
INT16 = mavlink.MAV_PARAM_TYPE_INT16
INT32 = mavlink.MAV_PARAM_TYPE_INT32
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32

_INT_LIMITS = {INT8: (-(2**7), 2**7 - 1), INT16: (-(2**15), 2**15 - 1), INT32: (-(2**31), 2**31 - 1)}
"""Range of each integer MAV_PARAM_TYPE the tables use."""

INDEX_UNKNOWN = 65535
"""PARAM_VALUE.param_index ArduPilot sends when it answers by name."""
FILE_VERSION = 1
"""Version of the parameter file's layout."""


@dataclass
class Settings:
    """The mock vehicle's tunables that parameters drive, SI units (m, m/s, rad, s).

    :class:`gcs.mock.vehicle.MockAutopilot` reads them on every use, so a PARAM_SET
    takes effect at once (the takeoff altitude at the next takeoff, the tilt limit at
    the next setpoint or controller step).
    """

    takeoff_alt_m: float
    """Takeoff height above home when NAV_TAKEOFF gives none, m."""
    climb_speed: float
    """Takeoff climb rate, m/s."""
    land_speed: float
    """Landing descent rate, m/s."""
    max_tilt: float
    """Attitude limit of the vehicle's own controller and of accepted setpoints, rad."""
    offboard_timeout_s: float
    """Setpoint timeout, s."""
    gcs_loss_timeout_s: float
    """Data-link loss timeout, s."""
    gcs_loss_action: int
    """The data-link-loss action parameter's value (PX4 NAV_DLL_ACT, ArduPilot
    FS_GCS_ENABLE; see :attr:`gcs.mock.modes.Personality.gcs_loss_actions`, 0: off)."""
    hover_thrust: float
    """Hover thrust 0..1 the vehicle reports (its physics keep the configured thrust map)."""
    sysid: int
    """The system id parameter (applied only through ``--sysid``)."""
    rtl_speed: float = 5.0
    """Return-to-launch speed, m/s."""
    rtl_return_alt_m: float = 0.0
    """Lowest altitude above home a return to launch flies home at, m (it first climbs
    to it; a vehicle already higher returns at its altitude)."""
    xy_vel_max: float = 12.0
    """Largest horizontal speed of a velocity/position target, m/s."""
    z_vel_max_up: float = 3.0
    """Largest climb rate of a target, m/s."""
    z_vel_max_dn: float = 1.5
    """Largest descent rate of a target, m/s."""
    offboard_loss_action: int = 0
    """The loss-action parameter's value (PX4 COM_OBL_RC_ACT; see
    :attr:`gcs.mock.modes.Personality.offboard_loss_actions`)."""
    disarm_delay_s: float = 0.0
    """An armed vehicle resting on the ground, neither taking off nor landing, disarms
    after this long, s (ArduPilot DISARM_DELAY, 10 s; 0: never)."""

    @classmethod
    def from_config(cls, cfg: MockConfig) -> Settings:
        """The settings the mock's options give."""
        on = cfg.gcs_loss_timeout_s > 0
        return cls(
            takeoff_alt_m=cfg.takeoff_alt_m,
            climb_speed=cfg.climb_speed,
            land_speed=cfg.land_speed,
            max_tilt=cfg.limits.max_tilt,
            offboard_timeout_s=cfg.effective_offboard_timeout,
            gcs_loss_timeout_s=cfg.gcs_loss_timeout_s if on else 5.0,
            gcs_loss_action=cfg.personality.gcs_loss_land if on else 0,
            hover_thrust=cfg.effective_thrust_map.hover,
            sysid=cfg.sysid,
            rtl_speed=cfg.personality.rtl_speed,
            rtl_return_alt_m=cfg.personality.rtl_return_alt,
        )


_SETTING_NAMES = frozenset(f.name for f in fields(Settings))


@dataclass(frozen=True)
class ParamDef:
    """One parameter as the real autopilot has it."""

    name: str
    """Parameter id (at most 16 characters)."""
    ptype: int
    """MAV_PARAM_TYPE."""
    default: float
    """The autopilot's default."""
    lo: float
    """Documented minimum."""
    hi: float
    """Documented maximum."""
    units: str
    """Units of the value ("" for none)."""
    doc: str
    """What it means (and what the mock does with it)."""
    setting: str | None = None
    """The :class:`Settings` field it drives; None: stored and reported only."""
    scale: float = 1.0
    """``setting = value * scale`` (e.g. 0.01 for cm -> m); for a bool setting: value != 0."""
    mock_value: float | None = None
    """The value the mock boots with when it is not :attr:`default` because the mock
    behaves so (ArduPilot's GUID_OPTIONS 8: it reads thrust as thrust); stored only."""
    arm_check: bool = False
    """Out of [lo, hi], the autopilot refuses to arm ("PreArm: Check NAME")."""

    def __post_init__(self) -> None:
        if not 1 <= len(self.name) <= 16:
            raise ValueError(f"parameter id {self.name!r} must be 1..16 characters")
        if self.ptype not in (*_INT_LIMITS, REAL32):
            raise ValueError(f"{self.name}: unsupported MAV_PARAM_TYPE {self.ptype}")
        if self.setting is not None and self.setting not in _SETTING_NAMES:
            raise ValueError(f"{self.name}: no mock setting {self.setting!r}")
        if not self.lo <= self.default <= self.hi and not self.arm_check:
            raise ValueError(f"{self.name}: default {self.default} outside [{self.lo}, {self.hi}]")

    @property
    def is_int(self) -> bool:
        """True for an integer type."""
        return self.ptype != REAL32

    def coerce(self, value: float) -> float:
        """``value`` as the parameter stores it: integers in the type's range, floats as float32."""
        if self.is_int:
            lo, hi = _INT_LIMITS[self.ptype]
            return float(min(max(round(value), lo), hi))
        return float(struct.unpack("<f", struct.pack("<f", value))[0]) if math.isfinite(value) else value

    def to_setting(self, value: float) -> float:
        """The setting this value gives (clipped to the documented range)."""
        return min(max(value, self.lo), self.hi) * self.scale

    def from_setting(self, setting: float) -> float:
        """The parameter value that stands for ``setting``."""
        return self.coerce(float(setting) / self.scale)


class ParamFileError(GcsError):
    """A parameter file that cannot be used (unreadable, not JSON, another autopilot's)."""


@dataclass(frozen=True)
class ParamTable:
    """A personality's parameters, in the order PARAM_REQUEST_LIST sends them."""

    style: ParamStyle
    """How the autopilot answers (module docstring)."""
    params: tuple[ParamDef, ...]
    """The rows."""

    def __post_init__(self) -> None:
        names = [p.name for p in self.params]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate parameter names in the {self.style} table")

    @property
    def encoding(self) -> ParamEncoding:
        """How integers travel in PARAM_VALUE."""
        return "bytewise" if self.style == "px4" else "c_cast"

    def index(self, name: str) -> int:
        """Index of ``name``; ``KeyError`` if the table has no such parameter."""
        for i, p in enumerate(self.params):
            if p.name == name:
                return i
        raise KeyError(name)


@dataclass(frozen=True)
class Answer:
    """What a PARAM message asks the vehicle to send."""

    values: tuple[tuple[int, int], ...] = ()
    """(table index, param_index to report) of each PARAM_VALUE to send."""
    text: str | None = None
    """A STATUSTEXT to send (severity INFO for PX4, WARNING for ArduPilot)."""


class ParamStore:
    """The live parameter values of one mock vehicle, and the protocol on them."""

    def __init__(self, table: ParamTable, settings: Settings, path: str | os.PathLike[str] | None = None) -> None:
        self.table = table
        self.settings = settings
        """The vehicle's settings, updated in place by every accepted set."""
        self.path = Path(path) if path is not None else None
        """The parameter file (None: nothing persisted)."""
        self.values: list[float] = []
        for p in table.params:
            if p.setting is not None:
                self.values.append(p.from_setting(getattr(settings, p.setting)))
            else:
                self.values.append(p.coerce(p.default if p.mock_value is None else p.mock_value))
        self.changed: dict[str, float] = {}
        """Parameters set with PARAM_SET (what the file holds)."""
        if self.path is not None and self.path.exists():
            self._load()
        self._sync_sysid()

    # --- values ------------------------------------------------------------------------

    def _sync_sysid(self) -> None:
        for i, p in enumerate(self.table.params):
            if p.setting == "sysid" and self.values[i] != p.coerce(self.settings.sysid):
                if p.name in self.changed:
                    log.warning(
                        "sysid %d: %s = %g saved, but --sysid rules", self.settings.sysid, p.name, self.values[i]
                    )
                self.values[i] = p.coerce(self.settings.sysid)

    def get(self, name: str) -> float:
        """The value of ``name``; ``KeyError`` if there is none."""
        return self.values[self.table.index(name)]

    def set(self, name: str, value: float) -> float:
        """Store ``value`` for ``name`` (coerced to its type), update the setting it drives and
        the file; returns the stored value. The protocol checks are :meth:`handle_set`'s."""
        i = self.table.index(name)
        p = self.table.params[i]
        v = p.coerce(value)
        self.values[i] = v
        if p.setting is not None and p.setting != "sysid":
            setattr(self.settings, p.setting, p.to_setting(v))
        self.changed[name] = v
        self._save()
        return v

    def arm_failures(self) -> list[str]:
        """Parameters whose value makes the autopilot refuse to arm."""
        return [
            p.name for p, v in zip(self.table.params, self.values, strict=True) if p.arm_check and not p.lo <= v <= p.hi
        ]

    # --- protocol ----------------------------------------------------------------------

    def value_message(
        self, mav: mavlink.MAVLink, i: int, index: int | None = None
    ) -> mavlink.MAVLink_param_value_message:
        """PARAM_VALUE for table row ``i`` (``index``: the param_index to report, default ``i``)."""
        p = self.table.params[i]
        raw = encode_param_value(self.values[i], p.ptype, self.table.encoding)
        report = i if index is None else index
        return mav.param_value_encode(p.name.encode("ascii"), raw, p.ptype, len(self.values), report)

    def handle_list(self) -> Answer:
        """PARAM_REQUEST_LIST."""
        return Answer(tuple((i, i) for i in range(len(self.values))))

    def handle_read(self, name: str, index: int) -> Answer:
        """PARAM_REQUEST_READ (``index`` -1: by ``name``)."""
        px4 = self.table.style == "px4"
        if index >= 0:
            if index < len(self.values):
                return Answer(((index, index),))
            return Answer(text=f"[pm] unknown param ID: {index}" if px4 else None)
        try:
            i = self.table.index(name)
        except KeyError:
            return Answer(text=f"[pm] unknown param: {name}" if px4 else None)
        return Answer(((i, i if px4 else INDEX_UNKNOWN),))

    def handle_set(self, name: str, raw: float, param_type: int) -> Answer:
        """PARAM_SET with PARAM_VALUE's float ``raw`` and the sender's MAV_PARAM_TYPE."""
        px4 = self.table.style == "px4"
        try:
            i = self.table.index(name)
        except KeyError:
            return Answer(text=f"[pm] unknown param: {name}" if px4 else None)
        p = self.table.params[i]
        report = i if px4 else INDEX_UNKNOWN
        if px4:
            if param_type != p.ptype:
                return Answer(text=f"[pm] param types mismatch param: {name}")
            try:
                value = decode_param_value(raw, p.ptype, "bytewise")
            except ValueError:
                return Answer(((i, report),))
            if not math.isfinite(value):
                return Answer(((i, report),), text=f"[pm] {name}: {value} refused")
        else:
            if not math.isfinite(raw):
                return Answer()
            value = raw
            if p.is_int:  # AP_Param::set_float: add 0.01 away from zero, truncate, clamp
                value = float(math.trunc(raw + (0.01 if raw >= 0 else -0.01)))
        old = self.values[i]
        new = self.set(name, value)
        if new != old:
            log.info("sysid %d: param %s %g -> %g", self.settings.sysid, name, old, new)
        return Answer(((i, report),))

    # --- persistence -------------------------------------------------------------------

    def _load(self) -> None:
        assert self.path is not None
        try:
            data = json.loads(self.path.read_text())
            style, saved = data["autopilot"], data["params"]
            if not isinstance(saved, dict):
                raise TypeError("params is not an object")
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ParamFileError(f"parameter file {self.path}: {err}") from None
        if style != self.table.style:
            raise ParamFileError(
                f"parameter file {self.path} is for {style!r}, this mock imitates {self.table.style!r}"
            )
        for name, value in saved.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                log.warning("parameter file %s: %s = %r is not a number: ignored", self.path, name, value)
                continue
            try:
                i = self.table.index(name)
            except KeyError:
                log.warning("parameter file %s: no parameter %s: ignored", self.path, name)
                continue
            p = self.table.params[i]
            v = p.coerce(float(value))
            self.values[i] = v
            self.changed[name] = v
            if p.setting is not None and p.setting != "sysid":
                setattr(self.settings, p.setting, p.to_setting(v))

    def _save(self) -> None:
        if self.path is None:
            return
        body = {"version": FILE_VERSION, "autopilot": self.table.style, "params": dict(sorted(self.changed.items()))}
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(self.path, json.dumps(body, indent=1) + "\n", durable=False)
        except OSError as err:  # a full disk must not stop the vehicle
            log.error("sysid %d: cannot save parameters to %s: %s", self.settings.sysid, self.path, err)
