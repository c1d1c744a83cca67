"""Which UDP address speaks for which MAVLink system on one link: the sender table.

A UDP link hears from whoever writes to its port, and a MAVLink packet's system id is
whatever its sender put there. So an address must earn the right to speak for a
system, and nobody may take it away afterwards:

* **Binding.** A system id is bound to the address it first *proved itself* from:
  with signing on (:attr:`SenderTable.signed_binding`), a packet with a valid
  signature; otherwise its first HEARTBEAT (trust on first use: an intruder that
  speaks before the vehicle takes its place; only signing prevents that). On a link
  that names its systems (:meth:`SenderTable.expect`), other system ids never bind.
* **Other addresses.** Once bound, packets of that system id from any other address
  are not delivered (and not logged); they are counted, and each such source is
  reported once (:class:`SenderEvent` ``spoof-ignored``, at most
  :data:`MAX_REPORTED_SOURCES` per link, then one ``spoof-sources`` event).
* **Address change.** A bound system moves to a new address only with a valid
  signature from it (``address-change``), or, if the operator allows it
  (``allow_address_change``), with a HEARTBEAT from the new address once the bound one
  has been silent for :attr:`SenderTable.quiet_s` (a NAT or radio bridge that moved).
* **Sending.** Untargeted traffic (the station's HEARTBEAT, TIMESYNC) goes only to
  bound addresses; traffic for one system only to its bound address. Senders that
  never proved anything are kept in a separate table of at most ``max_unverified``
  entries (least recently heard evicted), for the counts; they can never displace a
  bound vehicle, whatever their number.

Pure bookkeeping, no sockets; the link (:mod:`gcs.mavlink.link`) feeds it.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, NamedTuple

__all__ = ["MAX_REPORTED_SOURCES", "SenderEvent", "SenderTable"]

MAX_REPORTED_SOURCES = 8
"""Sources reported one by one per link; after these, one summary event, then counts only."""


class SenderEvent(NamedTuple):
    """Something the operator should hear about a link's senders."""

    kind: str
    """``spoof-ignored``, ``spoof-sources`` or ``address-change``."""
    sysid: int
    """The system id concerned."""
    address: Any
    """The (host, port) that sent it."""
    detail: str
    """A readable sentence (names the link's side only by address)."""


@dataclass
class _Binding:
    address: Any
    signed: bool
    """Bound by a valid signature (False: by a HEARTBEAT only)."""
    last_seen: float
    """Monotonic s of the last packet from the bound address."""


@dataclass
class _Stranger:
    datagrams: int = 0
    """Datagrams from this address (any content)."""
    dropped: int = 0
    """Packets for a bound system from this address, not delivered."""


def _fmt(addr: Any) -> str:
    try:
        return f"{addr[0]}:{addr[1]}"
    except (TypeError, IndexError):
        return str(addr)


class SenderTable:
    """The binding of system ids to addresses of one link (module docstring)."""

    def __init__(self, *, max_unverified: int = 64, allow_address_change: bool = False, quiet_s: float = 2.0) -> None:
        """``max_unverified`` (>= 1) bounds the table of senders that proved nothing;
        ``allow_address_change`` lets an unsigned vehicle move after ``quiet_s`` s of
        silence from its bound address."""
        if max_unverified < 1 or quiet_s < 0:
            raise ValueError("max_unverified must be >= 1 and quiet_s >= 0")
        self.max_unverified = max_unverified
        self.allow_address_change = allow_address_change
        self.quiet_s = quiet_s
        """Silence of the bound address, s, before an unsigned move is allowed."""
        self.signed_binding = False
        """True when the link checks signatures: only signed packets bind or move a system."""
        self.expected: set[int] | None = None
        """System ids allowed to bind (None: any)."""
        self.bound: dict[int, _Binding] = {}
        self.strangers: OrderedDict[Any, _Stranger] = OrderedDict()
        """Addresses that are bound to no system, least recently heard first."""
        self.dropped = 0
        """Packets for a bound system from another address, not delivered."""
        self.address_changes = 0
        """Bound systems moved to a new address."""
        self._addrs: frozenset[Any] = frozenset()
        self._reported: set[tuple[int, Any]] = set()
        self._more_reported = False

    # -- configuration ---------------------------------------------------------------
    def expect(self, sysid: int) -> None:
        """Let ``sysid`` bind; once called, only the expected system ids bind."""
        if self.expected is None:
            self.expected = set()
        self.expected.add(sysid)

    # -- input ------------------------------------------------------------------------
    def _bind(self, sysid: int, addr: Any, signed: bool, now: float) -> None:
        self.bound[sysid] = _Binding(addr, signed, now)
        self.strangers.pop(addr, None)
        self._addrs = frozenset(b.address for b in self.bound.values())

    def is_bound_address(self, addr: Any) -> bool:
        """True if ``addr`` speaks for some system."""
        return addr in self._addrs

    def seen(self, addr: Any) -> None:
        """A datagram arrived from ``addr`` (before it is parsed)."""
        if addr in self._addrs:
            return
        s = self.strangers.get(addr)
        if s is None:
            if len(self.strangers) >= self.max_unverified:
                self.strangers.popitem(last=False)
            s = self.strangers[addr] = _Stranger()
        else:
            self.strangers.move_to_end(addr)
        s.datagrams += 1

    def admit(self, sysid: int, addr: Any, mtype: str, signed: bool, now: float, events: list[SenderEvent]) -> bool:
        """Whether a parsed packet of ``sysid`` (type ``mtype``, with a valid signature
        if ``signed``) from ``addr`` is delivered; at monotonic ``now`` s. Appends what
        the operator should hear to ``events``."""
        b = self.bound.get(sysid)
        if b is None:
            may_bind = self.expected is None or sysid in self.expected
            if may_bind and (signed or (mtype == "HEARTBEAT" and not self.signed_binding)):
                self._bind(sysid, addr, signed, now)
            return True
        if addr == b.address:
            b.last_seen = now
            b.signed = b.signed or signed
            return True
        if signed or (
            self.allow_address_change
            and not self.signed_binding
            and mtype == "HEARTBEAT"
            and not b.signed
            and now - b.last_seen >= self.quiet_s
        ):
            old = b.address
            self._bind(sysid, addr, signed, now)
            self.address_changes += 1
            how = "a valid signature" if signed else f"a HEARTBEAT after {now - b.last_seen:.1f} s of silence (allowed)"
            events.append(
                SenderEvent(
                    "address-change", sysid, addr, f"system {sysid} moved from {_fmt(old)} to {_fmt(addr)} with {how}"
                )
            )
            return True
        self.dropped += 1
        if addr not in self._addrs:  # (a bound address speaking for another system: counted only)
            if addr not in self.strangers:
                self.seen(addr)
            self.strangers[addr].dropped += 1
        key = (sysid, addr)
        if key not in self._reported:
            if len(self._reported) < MAX_REPORTED_SOURCES:
                self._reported.add(key)
                events.append(
                    SenderEvent(
                        "spoof-ignored",
                        sysid,
                        addr,
                        f"{mtype} with system id {sysid} from {_fmt(addr)}, but system {sysid} speaks from "
                        f"{_fmt(b.address)}: ignoring that source (counted)",
                    )
                )
            elif not self._more_reported:
                self._more_reported = True
                events.append(
                    SenderEvent(
                        "spoof-sources",
                        sysid,
                        addr,
                        f"more than {MAX_REPORTED_SOURCES} sources send packets with bound system ids; "
                        "all ignored, counted only from now on",
                    )
                )
        return False

    # -- output ------------------------------------------------------------------------
    def address_of(self, sysid: int) -> Any | None:
        """The bound address of ``sysid``, or None."""
        b = self.bound.get(sysid)
        return None if b is None else b.address

    def destinations(self) -> list[Any]:
        """Every bound address, once (where untargeted traffic goes)."""
        return list(self._addrs)

    def snapshot(self) -> dict[str, Any]:
        """Bindings and counts, for a flight summary (addresses as ``host:port``)."""
        return {
            "bound": {str(s): {"address": _fmt(b.address), "signed": b.signed} for s, b in sorted(self.bound.items())},
            "dropped_foreign": self.dropped,
            "address_changes": self.address_changes,
            "strangers_kept": len(self.strangers),
            "top_dropping_sources": [
                {"address": _fmt(a), "dropped": s.dropped}
                for a, s in sorted(self.strangers.items(), key=lambda kv: -kv[1].dropped)[:5]
                if s.dropped
            ],
        }
