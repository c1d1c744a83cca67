"""Request/response exchanges with a vehicle, and the attitude setpoint.

* :func:`send_command_long`: COMMAND_LONG checked against its COMMAND_ACK (same command
  id from the target sysid, addressed to us or to everyone), re-sent with an
  incremented ``confirmation`` a bounded number of times; ``MAV_RESULT_IN_PROGRESS``
  keeps waiting without re-sending. Failures raise :class:`CommandError` subclasses
  whose message names the vehicle (sysid) and the command (``MAV_CMD_*`` name).
* helpers built on it: :func:`arm`, :func:`disarm`, :func:`request_message_interval`,
  :func:`request_message`;
* parameters: :func:`read_param` (PARAM_REQUEST_READ -> PARAM_VALUE) and
  :func:`set_param` (PARAM_SET -> PARAM_VALUE echo, verified), with the two encodings
  of integer parameters (ArduPilot: C cast; PX4: bytewise);
* :func:`send_attitude_target`: one SET_ATTITUDE_TARGET (#82) with the checks of
  docs/method.md §7 (unit quaternion LOCAL_NED -> BODY_FRD, thrust 0..1, never THROTTLE_IGNORE);
  :func:`attitude_target_packets`: a team's, checked together (the command tick's).
  Both send :class:`AttitudeTargetPacket`, packed without pymavlink's message objects
  into pymavlink's bytes.

All coroutines run in the event loop that the link delivers to.
"""

from __future__ import annotations

import asyncio
import math
import struct
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypedDict, Unpack

import numpy as np

from ..errors import GcsError
from .link import Link, Received, SendBatch, mavlink
from .paramcodec import ParamEncoding, decode_param_value, encode_param_value
from .wire import frame_v2

__all__ = [
    "ATTITUDE_TYPE_MASK_IGNORE_RATES",
    "AttitudeTargetPacket",
    "attitude_target_packets",
    "check_attitude_target",
    "CommandError",
    "CommandRejected",
    "CommandResult",
    "CommandTimeout",
    "ParamEncoding",
    "ParamError",
    "ParamValue",
    "Target",
    "arm",
    "command_name",
    "decode_param_value",
    "disarm",
    "encode_param_value",
    "read_param",
    "request_message",
    "request_message_interval",
    "result_name",
    "send_attitude_target",
    "send_command_long",
    "set_param",
]

Target = int | tuple[int, int]
"""A vehicle: its sysid (component 1, the autopilot) or ``(sysid, compid)``."""

ATTITUDE_TYPE_MASK_IGNORE_RATES = 7
"""SET_ATTITUDE_TARGET type_mask ignoring all body rates (docs/method.md §7)."""
_THROTTLE_IGNORE = 64
_FORCE_ARM_MAGIC = 21196.0


class CommandError(GcsError):
    """A command failed; the message names the vehicle and the command."""

    def __init__(self, message: str, *, sysid: int, command: int, result: CommandResult | None = None) -> None:
        super().__init__(message)
        self.sysid = sysid
        """Target system id."""
        self.command = command
        """MAV_CMD id."""
        self.result = result
        """The final COMMAND_ACK, if one came."""


class CommandTimeout(CommandError):
    """No (final) COMMAND_ACK after every attempt."""


class CommandRejected(CommandError):
    """The vehicle answered with a result other than MAV_RESULT_ACCEPTED."""


class ParamError(GcsError):
    """A parameter could not be read or set; names the vehicle and the parameter."""


def command_name(command: int) -> str:
    """``MAV_CMD_*`` name of a command id (``MAV_CMD <id>`` if the dialect lacks it)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def result_name(result: int) -> str:
    """``MAV_RESULT_*`` name of a result code."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def _target(target: Target) -> tuple[int, int]:
    if isinstance(target, tuple):
        sysid, compid = target
    else:
        sysid, compid = target, 1
    if not 1 <= sysid <= 255 or not 0 <= compid <= 255:
        raise ValueError(f"bad target sysid={sysid} compid={compid}")
    return int(sysid), int(compid)


@dataclass(frozen=True)
class CommandResult:
    """The outcome of one command."""

    sysid: int
    """Target system id."""
    compid: int
    """Target component id."""
    command: int
    """MAV_CMD id."""
    name: str
    """MAV_CMD name."""
    result: int
    """MAV_RESULT of the final COMMAND_ACK."""
    attempts: int
    """COMMAND_LONG messages sent (1 = no retry)."""
    progress: int | None
    """Last progress (percent) reported with MAV_RESULT_IN_PROGRESS, if any."""
    result_param2: int
    """Command-specific extra result."""
    elapsed_s: float
    """Seconds from the first send to the final ACK."""

    @property
    def accepted(self) -> bool:
        """True if the vehicle answered MAV_RESULT_ACCEPTED."""
        return self.result == mavlink.MAV_RESULT_ACCEPTED

    @property
    def result_name(self) -> str:
        """MAV_RESULT name."""
        return result_name(self.result)

    def __str__(self) -> str:
        return f"vehicle {self.sysid}: {self.name} -> {self.result_name} after {self.attempts} attempt(s)"


_locks: weakref.WeakKeyDictionary[Link, dict[tuple[int, int, int], asyncio.Lock]] = weakref.WeakKeyDictionary()


def _lock(link: Link, key: tuple[int, int, int]) -> asyncio.Lock:
    """One command of a given id in flight per target (MAVLink's command protocol)."""
    per_link = _locks.setdefault(link, {})
    lock = per_link.get(key)
    if lock is None:
        lock = per_link[key] = asyncio.Lock()
    return lock


def _addressed_to_us(link: Link, msg: object) -> bool:
    ts = getattr(msg, "target_system", 0) or 0
    tc = getattr(msg, "target_component", 0) or 0
    return ts in (0, link.source_system) and tc in (0, link.source_component)


class CommandOptions(TypedDict, total=False):
    """The keyword options of :func:`send_command_long`, passed on by its wrappers."""

    retries: int
    timeout: float
    progress_timeout: float
    check: bool


async def send_command_long(
    link: Link,
    target: Target,
    command: int,
    params: Sequence[float] = (),
    *,
    retries: int = 3,
    timeout: float = 1.0,
    progress_timeout: float = 10.0,
    check: bool = True,
) -> CommandResult:
    """Send COMMAND_LONG ``command`` with up to 7 ``params`` and wait for its ACK.

    Sends at most ``1 + retries`` times, waiting ``timeout`` s for an ACK after each.
    After an IN_PROGRESS ack it stops re-sending and waits up to ``progress_timeout`` s
    after each progress report for the final ACK. With ``check`` a final result other
    than ACCEPTED raises :class:`CommandRejected`; without, it is returned. No ACK at
    all raises :class:`CommandTimeout`. Both name the vehicle and the command.
    """
    sysid, compid = _target(target)
    if len(params) > 7:
        raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
    if retries < 0 or timeout <= 0 or progress_timeout <= 0:
        raise ValueError("retries must be >= 0 and timeouts > 0")
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    name = command_name(command)
    who = f"vehicle {sysid}"

    async with _lock(link, (sysid, compid, command)):
        acks: asyncio.Queue[Received] = asyncio.Queue()

        def on_ack(rx: Received) -> None:
            m = rx.msg
            if (
                m.command == command
                and m.get_srcSystem() == sysid
                and (compid == 0 or m.get_srcComponent() == compid)
                and _addressed_to_us(link, m)
            ):
                acks.put_nowait(rx)

        with link.subscribe(on_ack, ("COMMAND_ACK",)):
            t0 = time.monotonic()
            attempts = sent = 0
            progress: int | None = None
            in_progress = False
            while True:
                if not in_progress:
                    if attempts > retries:
                        why = "" if sent else f"; nothing could be sent (no peer on link {link.name})"
                        raise CommandTimeout(
                            f"{who}: {name} ({command}) got no COMMAND_ACK after {attempts} attempt(s), "
                            f"{timeout:g} s each, on link {link.name}{why}",
                            sysid=sysid,
                            command=command,
                        )
                    msg = link.mav.command_long_encode(sysid, compid, command, min(attempts, 255), *p)
                    sent += link.send(msg)
                    attempts += 1
                    wait = timeout
                else:
                    wait = progress_timeout
                try:
                    async with asyncio.timeout(wait):
                        rx = await acks.get()
                except TimeoutError:
                    if in_progress:
                        raise CommandTimeout(
                            f"{who}: {name} ({command}) reported IN_PROGRESS ({progress}%) but no final "
                            f"COMMAND_ACK followed within {progress_timeout:g} s",
                            sysid=sysid,
                            command=command,
                        ) from None
                    continue
                ack = rx.msg
                if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    in_progress = True
                    progress = int(ack.progress)
                    continue
                result = CommandResult(
                    sysid,
                    compid,
                    command,
                    name,
                    int(ack.result),
                    attempts,
                    progress,
                    int(getattr(ack, "result_param2", 0) or 0),
                    time.monotonic() - t0,
                )
                if check and not result.accepted:
                    raise CommandRejected(
                        f"{who}: {name} ({command}) rejected with {result.result_name}",
                        sysid=sysid,
                        command=command,
                        result=result,
                    )
                return result


# -- common commands ---------------------------------------------------------------
async def arm(link: Link, target: Target, *, force: bool = False, **kw: Any) -> CommandResult:
    """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1 (``force`` bypasses pre-arm checks)."""
    return await send_command_long(
        link, target, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, _FORCE_ARM_MAGIC if force else 0.0), **kw
    )


async def disarm(link: Link, target: Target, *, force: bool = False, **kw: Any) -> CommandResult:
    """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (``force`` disarms in flight: motors stop)."""
    return await send_command_long(
        link, target, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, _FORCE_ARM_MAGIC if force else 0.0), **kw
    )


def _message_id(message: int | str) -> int:
    if isinstance(message, int):
        return message
    try:
        return int(getattr(mavlink, f"MAVLINK_MSG_ID_{message.upper()}"))
    except AttributeError:
        raise ValueError(f"unknown MAVLink message {message!r}") from None


async def request_message_interval(
    link: Link, sysid: int | tuple[int, int], msg_id: int | str, rate_hz: float, **kw: Unpack[CommandOptions]
) -> CommandResult:
    """MAV_CMD_SET_MESSAGE_INTERVAL: stream ``msg_id`` (id or name, e.g. "ATTITUDE") at
    ``rate_hz``; ``rate_hz == 0`` stops the stream (interval -1)."""
    if not (rate_hz >= 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be >= 0, got {rate_hz}")
    interval_us = -1.0 if rate_hz == 0 else 1e6 / rate_hz
    return await send_command_long(
        link, sysid, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (float(_message_id(msg_id)), interval_us), **kw
    )


async def request_message(link: Link, target: Target, msg_id: int | str, **kw: Any) -> CommandResult:
    """MAV_CMD_REQUEST_MESSAGE: ask for one ``msg_id`` (e.g. AUTOPILOT_VERSION, HOME_POSITION)."""
    return await send_command_long(link, target, mavlink.MAV_CMD_REQUEST_MESSAGE, (float(_message_id(msg_id)),), **kw)


# -- parameters ------------------------------------------------------------------------


@dataclass(frozen=True)
class ParamValue:
    """One PARAM_VALUE, decoded."""

    name: str
    """Parameter id."""
    value: float
    """Decoded value (integers as exact floats)."""
    param_type: int
    """MAV_PARAM_TYPE."""
    index: int
    """Index on the vehicle."""
    count: int
    """Number of parameters on the vehicle."""

    @property
    def as_int(self) -> int:
        """The value as an integer (for integer parameters); ``ValueError`` if not finite."""
        if not math.isfinite(self.value):
            raise ValueError(f"{self.name} = {self.value} is not an integer")
        return int(round(self.value))


def _param_id(name: str) -> bytes:
    b = name.encode("ascii")
    if not 1 <= len(b) <= 16:
        raise ValueError(f"parameter id must be 1..16 ASCII characters, got {name!r}")
    return b


async def _param_exchange(
    link: Link, sysid: int, compid: int, name: str, make: object, retries: int, timeout: float, encoding: ParamEncoding
) -> ParamValue:
    replies: asyncio.Queue[Received] = asyncio.Queue()

    def on_value(rx: Received) -> None:
        m = rx.msg
        if m.get_srcSystem() == sysid and (compid == 0 or m.get_srcComponent() == compid) and m.param_id == name:
            replies.put_nowait(rx)

    with link.subscribe(on_value, ("PARAM_VALUE",)):
        for _ in range(retries + 1):
            link.send(make())  # type: ignore[operator]
            try:
                async with asyncio.timeout(timeout):
                    m = (await replies.get()).msg
            except TimeoutError:
                continue
            try:
                value = decode_param_value(m.param_value, m.param_type, encoding)
            except ValueError as err:
                raise ParamError(
                    f"vehicle {sysid}: {name} = {m.param_value} (MAV_PARAM_TYPE {m.param_type}) "
                    f"is no valid value: {err}"
                ) from None
            return ParamValue(name, value, int(m.param_type), int(m.param_index), int(m.param_count))
    raise ParamError(f"vehicle {sysid}: no PARAM_VALUE for {name} after {retries + 1} attempt(s), {timeout:g} s each")


async def read_param(
    link: Link,
    target: Target,
    name: str,
    *,
    encoding: ParamEncoding = "c_cast",
    retries: int = 3,
    timeout: float = 1.0,
) -> ParamValue:
    """Read parameter ``name`` with PARAM_REQUEST_READ; raises :class:`ParamError`."""
    sysid, compid = _target(target)
    pid = _param_id(name)
    return await _param_exchange(
        link,
        sysid,
        compid,
        name,
        lambda: link.mav.param_request_read_encode(sysid, compid, pid, -1),
        retries,
        timeout,
        encoding,
    )


async def set_param(
    link: Link,
    target: Target,
    name: str,
    value: float,
    param_type: int,
    *,
    encoding: ParamEncoding = "c_cast",
    retries: int = 3,
    timeout: float = 1.0,
) -> ParamValue:
    """Set parameter ``name`` with PARAM_SET and verify the PARAM_VALUE echo.

    Raises :class:`ParamError` if no echo comes or the echoed value differs (the
    vehicle refused or clipped it).
    """
    sysid, compid = _target(target)
    pid = _param_id(name)
    raw = encode_param_value(value, param_type, encoding)
    echo = await _param_exchange(
        link,
        sysid,
        compid,
        name,
        lambda: link.mav.param_set_encode(sysid, compid, pid, raw, param_type),
        retries,
        timeout,
        encoding,
    )
    if not math.isclose(echo.value, float(value), rel_tol=1e-6, abs_tol=1e-6):
        raise ParamError(f"vehicle {sysid}: {name} set to {value:g} but the vehicle reports {echo.value:g}")
    return echo


# -- setpoints ------------------------------------------------------------------------------
_SAT = mavlink.MAVLink_set_attitude_target_message
_SAT_PAYLOAD = struct.Struct("<I4fffffBBB")
"""SET_ATTITUDE_TARGET's payload in wire order: time_boot_ms, q[4], body roll, pitch and
yaw rates, thrust, target system, target component, type_mask."""
if _SAT_PAYLOAD.format != _SAT.unpacker.format:  # pragma: no cover - a changed dialect
    raise ImportError(f"SET_ATTITUDE_TARGET layout {_SAT.unpacker.format} is not {_SAT_PAYLOAD.format}")
_SAT_CRC_EXTRA = bytes((_SAT.crc_extra,))
_SAT_RECORD = np.dtype(
    [
        ("time_boot_ms", "<u4"),
        ("q", "<f4", (4,)),
        ("body_rates", "<f4", (3,)),
        ("thrust", "<f4"),
        ("target_system", "u1"),
        ("target_component", "u1"),
        ("type_mask", "u1"),
    ]
)
"""SET_ATTITUDE_TARGET's payload as a packed numpy record (the team's payloads in one array)."""
if _SAT_RECORD.itemsize != _SAT_PAYLOAD.size:  # pragma: no cover
    raise ImportError("SET_ATTITUDE_TARGET record size mismatch")


class AttitudeTargetPacket:
    """One SET_ATTITUDE_TARGET to send, as its field values; quacks like a pymavlink
    message for :meth:`Link.send` and :class:`SendBatch` (``target_system``,
    ``get_type``, ``pack(mav)``).

    :meth:`pack` writes pymavlink's bytes (``MAVLink_message.pack``: payload through
    the message's struct, trailing zeros truncated, MAVLink 2 header, CRC with CRC_EXTRA)
    without building its message, header and buffer objects (a few microseconds instead
    of some 30); a signing link or a MAVLink 1 packet goes through pymavlink's message
    (:meth:`message`), so those bytes are pymavlink's too. The fields are not checked
    here: :func:`send_attitude_target` and :func:`attitude_target_packets` check them."""

    __slots__ = (
        "body_rates",
        "payload",
        "q",
        "target_component",
        "target_system",
        "thrust",
        "time_boot_ms",
        "type_mask",
    )

    def __init__(
        self,
        time_boot_ms: int,
        target_system: int,
        target_component: int,
        type_mask: int,
        q: tuple[float, float, float, float],
        body_rates: tuple[float, float, float],
        thrust: float,
        payload: bytes | None = None,
    ) -> None:
        self.payload = payload
        """The fields' payload in wire order (39 bytes) when the maker packed it
        (:func:`attitude_target_packets`), else None (packed by :meth:`pack`)."""
        self.time_boot_ms = time_boot_ms
        self.target_system = target_system
        self.target_component = target_component
        self.type_mask = type_mask
        self.q = q
        """(w, x, y, z), LOCAL_NED -> BODY_FRD."""
        self.body_rates = body_rates
        """(roll, pitch, yaw) rates, rad/s FRD."""
        self.thrust = thrust
        """Normalized thrust 0..1."""

    def get_type(self) -> str:
        """``"SET_ATTITUDE_TARGET"``."""
        return "SET_ATTITUDE_TARGET"

    def message(self) -> Any:
        """The equivalent pymavlink message object."""
        return _SAT(
            self.time_boot_ms,
            self.target_system,
            self.target_component,
            self.type_mask,
            list(self.q),
            *self.body_rates,
            self.thrust,
        )

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        """The packet with ``mav``'s sequence number and source ids: pymavlink's bytes."""
        if force_mavlink1 or mav.signing.sign_outgoing or mavlink.WIRE_PROTOCOL_VERSION != "2.0":
            return bytes(self.message().pack(mav, force_mavlink1=force_mavlink1))
        payload = self.payload or _SAT_PAYLOAD.pack(
            self.time_boot_ms,
            *self.q,
            *self.body_rates,
            self.thrust,
            self.target_system,
            self.target_component,
            self.type_mask,
        )
        return frame_v2(payload, 82, _SAT_CRC_EXTRA, mav.seq, mav.srcSystem, mav.srcComponent)


def attitude_target_packets(
    sysids: Sequence[int], q: np.ndarray, thrust: np.ndarray, time_boot_ms: int
) -> list[AttitudeTargetPacket]:
    """The SET_ATTITUDE_TARGET packets of a team's commands, checked together as
    :func:`send_attitude_target` checks one: ``q`` (N, 4) unit quaternions (w, x, y, z)
    LOCAL_NED -> BODY_FRD within 1e-3, ``thrust`` (N,) normalized in [0, 1], to
    component 1 of ``sysids`` (N,), type_mask :data:`ATTITUDE_TYPE_MASK_IGNORE_RATES`,
    all stamped ``time_boot_ms``. Raises ``ValueError`` naming the first bad vehicle
    before any packet is made, so a tick sends all of its commands or none."""
    q = np.asarray(q, dtype=float)
    thrust = np.asarray(thrust, dtype=float)
    n = len(sysids)
    if q.shape != (n, 4) or thrust.shape != (n,):
        raise ValueError(f"need q (N, 4) and thrust (N,) for N = {n} vehicles, got {q.shape} and {thrust.shape}")
    finite = np.isfinite(q).all(axis=1)
    norm = np.sqrt((q * q).sum(axis=1))
    bad = ~finite | (np.abs(norm - 1.0) > 1e-3) | ~(np.isfinite(thrust) & (thrust >= 0.0) & (thrust <= 1.0))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        check_attitude_target(sysids[i], tuple(q[i].tolist()), float(thrust[i]))  # raises with the reason
        raise AssertionError("unreachable: the vectorized and the scalar checks disagree")  # pragma: no cover
    for sysid in sysids:
        if not 1 <= sysid <= 255:
            raise ValueError(f"bad target sysid={sysid} compid=1")
    ms = int(time_boot_ms) & 0xFFFFFFFF
    rates = (0.0, 0.0, 0.0)
    mask = ATTITUDE_TYPE_MASK_IGNORE_RATES
    rec = np.zeros(n, dtype=_SAT_RECORD)  # the payloads, float32 rounded as struct's "f" rounds
    rec["time_boot_ms"] = ms
    rec["q"] = q
    rec["thrust"] = thrust
    rec["target_system"] = sysids
    rec["target_component"] = 1
    rec["type_mask"] = mask
    buf, size = rec.tobytes(), _SAT_RECORD.itemsize
    return [
        AttitudeTargetPacket(ms, int(s), 1, mask, (w, x, y, z), rates, t, buf[i * size : (i + 1) * size])
        for i, (s, (w, x, y, z), t) in enumerate(zip(sysids, q.tolist(), thrust.tolist(), strict=True))
    ]


def check_attitude_target(sysid: int, q: Sequence[float], thrust: float, type_mask: int = 7) -> None:
    """Raise ``ValueError`` (naming vehicle ``sysid``) if ``q`` is no unit quaternion
    within 1e-3 of 4 finite numbers, ``thrust`` is outside [0, 1] or ``type_mask`` sets
    THROTTLE_IGNORE (64) or is out of range (the checks of :func:`send_attitude_target`)."""
    if len(q) != 4 or not all(math.isfinite(c) for c in q):
        raise ValueError(f"vehicle {sysid}: attitude quaternion must be 4 finite numbers, got {tuple(q)}")
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > 1e-3:
        raise ValueError(f"vehicle {sysid}: attitude quaternion has norm {norm:.6f}, needs 1 within 1e-3")
    if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
        raise ValueError(f"vehicle {sysid}: thrust must be in [0, 1], got {thrust}")
    if type_mask & _THROTTLE_IGNORE or not 0 <= type_mask <= 255:
        raise ValueError(f"vehicle {sysid}: type_mask {type_mask} is invalid or sets THROTTLE_IGNORE (64)")


def send_attitude_target(
    link: Link,
    target: Target,
    q: Sequence[float],
    thrust: float,
    *,
    type_mask: int = ATTITUDE_TYPE_MASK_IGNORE_RATES,
    body_rates: Sequence[float] = (0.0, 0.0, 0.0),
    time_boot_ms: int | None = None,
    batch: SendBatch | None = None,
) -> bool:
    """Send one SET_ATTITUDE_TARGET: ``q`` = (w, x, y, z) rotating LOCAL_NED into
    BODY_FRD, unit length within 1e-3; ``thrust`` normalized 0..1; ``body_rates``
    (rad/s, FRD) used only if ``type_mask`` does not ignore them.

    Raises ``ValueError`` for a non-unit or non-finite quaternion, thrust outside
    [0, 1], or a type_mask with THROTTLE_IGNORE (64), which ArduPilot rejects.
    Returns what :meth:`Link.send` returns; with ``batch``, the message is only
    queued there (sent when the batch is) and True is returned.
    """
    sysid, compid = _target(target)
    check_attitude_target(sysid, q, thrust, type_mask)
    if len(body_rates) != 3:
        raise ValueError("body_rates needs (roll, pitch, yaw) rates")
    msg = AttitudeTargetPacket(
        link.time_boot_ms() if time_boot_ms is None else int(time_boot_ms) & 0xFFFFFFFF,
        sysid,
        compid,
        type_mask,
        (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        (float(body_rates[0]), float(body_rates[1]), float(body_rates[2])),
        float(thrust),
    )
    if batch is not None:
        batch.add(link, msg)
        return True
    return link.send(msg)
