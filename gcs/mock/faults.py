"""Fault injection in the mock vehicle's link and in the vehicle itself.

A :class:`FaultSpec` is written as one string of ``key=value`` pairs separated by commas
(``gcs mock --faults "jitter_ms=100,dup=0.1"``, ``MockConfig.faults``), so that it
travels unchanged from a test inside the config's JSON form to the mock process. Keys:

* ``burst_every_s``, ``burst_s``: loss bursts -- every ``burst_every_s`` seconds, every
  packet the vehicle sends is dropped for ``burst_s`` seconds (telemetry and
  COMMAND_ACKs alike, as a radio fade). The plain per-packet loss rate is
  ``MockConfig.loss`` (``--loss``).
* ``jitter_ms``: every outgoing packet is delayed by a uniform 0..jitter_ms on top of
  ``latency_ms``; packets overtake each other, as on a real radio with retries.
* ``dup``: probability of sending a packet twice (the copy 0..5 ms later).
* ``reorder``, ``reorder_ms``: probability of holding a packet back by ``reorder_ms``
  (default 30 ms) so that later packets overtake it.
* ``corrupt``: probability of flipping 1..3 random bytes of a packet (CRC failures,
  wrong lengths, bad magic: garbage on the station's side).
* ``freeze_at_s``, ``freeze_s``: the vehicle sends nothing for ``freeze_s`` seconds.
* ``reboot_at_s``: the autopilot reboots: same sysid, time_boot_ms back to zero,
  disarmed, on the ground below where it was (in simulation terms it fell).
* ``crash_at_s``: the vehicle's software fails (its loop raises :class:`VehicleCrash`, as
  a bug would) and it goes silent for good, as if its process were killed; in a process
  serving several vehicles (:mod:`gcs.mock.group`) the others fly on.

Timed faults (bursts, freeze, reboot, crash) count from the moment the vehicle first flies in
its offboard mode, i.e. from the station's hand-over, so a test can aim them at the
formation flight whatever connect and takeoff took. Rates and jitter apply always.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

_FLOAT_KEYS = (
    "burst_every_s",
    "burst_s",
    "jitter_ms",
    "dup",
    "reorder",
    "reorder_ms",
    "corrupt",
    "freeze_at_s",
    "freeze_s",
    "reboot_at_s",
    "crash_at_s",
)


class FaultSpecError(ValueError):
    """A fault specification that cannot be parsed or is out of range."""


class VehicleCrash(RuntimeError):
    """The ``crash_at_s`` fault: the vehicle's loop ends here, as on a software failure."""


@dataclass(frozen=True)
class FaultSpec:
    """Faults injected by one mock vehicle (module docstring)."""

    burst_every_s: float = 0.0
    burst_s: float = 0.0
    jitter_ms: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    reorder_ms: float = 30.0
    corrupt: float = 0.0
    freeze_at_s: float | None = None
    freeze_s: float = 0.0
    reboot_at_s: float | None = None
    crash_at_s: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None and (not math.isfinite(v) or v < 0):
                raise FaultSpecError(f"fault {f.name} must be a finite number >= 0, got {v}")
        for name in ("dup", "reorder", "corrupt"):
            if getattr(self, name) > 1:
                raise FaultSpecError(f"fault {name} is a probability in [0, 1], got {getattr(self, name)}")
        if self.burst_s > 0 and self.burst_every_s <= self.burst_s:
            raise FaultSpecError(f"fault burst_every_s ({self.burst_every_s}) must exceed burst_s ({self.burst_s})")
        if self.freeze_at_s is not None and self.freeze_s <= 0:
            raise FaultSpecError("fault freeze_at_s needs freeze_s > 0")

    @classmethod
    def parse(cls, text: str | None) -> FaultSpec:
        """Parse ``key=value,key=value`` (empty or None: no faults)."""
        kw: dict[str, float] = {}
        for part in (text or "").split(","):
            part = part.strip()
            if not part:
                continue
            key, eq, val = part.partition("=")
            key = key.strip()
            if not eq or key not in _FLOAT_KEYS:
                raise FaultSpecError(f"fault {part!r}: expected KEY=VALUE with KEY one of {', '.join(_FLOAT_KEYS)}")
            try:
                kw[key] = float(val)
            except ValueError:
                raise FaultSpecError(f"fault {key}: {val!r} is not a number") from None
        return cls(**kw)

    def __str__(self) -> str:
        default = FaultSpec()
        return ",".join(
            f"{f.name}={getattr(self, f.name)!r}"
            for f in fields(self)
            if getattr(self, f.name) != getattr(default, f.name)
        )

    @property
    def any(self) -> bool:
        """True if any fault is set."""
        return self != FaultSpec()


class FaultInjector:
    """Applies a :class:`FaultSpec` to the packets a mock sends, and times its vehicle faults."""

    def __init__(self, spec: FaultSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self.t0: float | None = None
        """Monotonic time of the first offboard flight (timed faults count from it)."""
        self.rebooted = False
        self.counts = {"burst_dropped": 0, "frozen_dropped": 0, "duplicated": 0, "reordered": 0, "corrupted": 0}

    def start_clock(self, now: float) -> None:
        """The vehicle flies offboard for the first time: timed faults start counting."""
        if self.t0 is None:
            self.t0 = now

    def _since(self, now: float) -> float | None:
        return None if self.t0 is None else now - self.t0

    def frozen(self, now: float) -> bool:
        """True while the telemetry freeze is on."""
        s, t = self.spec, self._since(now)
        return t is not None and s.freeze_at_s is not None and s.freeze_at_s <= t < s.freeze_at_s + s.freeze_s

    def in_burst(self, now: float) -> bool:
        """True during a loss burst."""
        s, t = self.spec, self._since(now)
        return t is not None and s.burst_s > 0 and (t % s.burst_every_s) < s.burst_s

    def reboot_due(self, now: float) -> bool:
        """True once, when the reboot is due."""
        s, t = self.spec, self._since(now)
        if self.rebooted or s.reboot_at_s is None or t is None or t < s.reboot_at_s:
            return False
        self.rebooted = True
        return True

    def crash_due(self, now: float) -> bool:
        """True once the crash is due (``crash_at_s`` after the first offboard flight)."""
        s, t = self.spec, self._since(now)
        return s.crash_at_s is not None and t is not None and t >= s.crash_at_s

    def outgoing(self, buf: bytes, t_send: float, now: float) -> list[tuple[float, bytes]]:
        """What becomes of one packet due at ``t_send``: zero, one or two (time, bytes).
        A corrupted packet is a new ``bytes`` object (``b is not buf``); the others are
        ``buf`` itself."""
        s, rng = self.spec, self.rng
        if self.frozen(now):
            self.counts["frozen_dropped"] += 1
            return []
        if self.in_burst(now):
            self.counts["burst_dropped"] += 1
            return []
        t = t_send
        if s.jitter_ms > 0:
            t += rng.random() * s.jitter_ms / 1000.0
        if s.reorder > 0 and rng.random() < s.reorder:
            t += s.reorder_ms / 1000.0
            self.counts["reordered"] += 1
        if s.corrupt > 0 and rng.random() < s.corrupt:
            b = bytearray(buf)
            for _ in range(int(rng.integers(1, 4))):
                i = int(rng.integers(0, len(b)))
                b[i] ^= int(rng.integers(1, 256))
            buf = bytes(b)
            self.counts["corrupted"] += 1
        out = [(t, buf)]
        if s.dup > 0 and rng.random() < s.dup:
            out.append((t + rng.random() * 0.005, buf))
            self.counts["duplicated"] += 1
        return out
