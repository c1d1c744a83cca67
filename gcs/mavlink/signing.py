"""MAVLink 2 signing: key files, and signing set up right on station links and mocks.

Key file (``signing: {key_file: PATH}`` in the mission, ``gcs mock --signing-key-file``):
either the 32-byte secret itself (raw, or 64 hex digits on one line), or any other text,
a passphrase, whose SHA-256 is the key (the MAVProxy / QGroundControl convention). The
key is never printed or logged; errors name the file only.

pymavlink's quirks (docs/method.md §10), handled here:

* Its ``allow_unsigned_callback`` is consulted for packets with a *bad* signature too,
  so a callback that lets unsigned packets through would also accept a wrong key.
  :class:`SigningGuard` tells the two cases apart (pymavlink raises ``badsig_count``
  just before it asks about a badly signed packet) and never accepts a bad signature.
* Its ``check_signature`` records a stream's timestamp *before* it checks the
  signature, so a forged packet with a far-future timestamp would make every later
  genuine packet of that stream look replayed. :func:`_check_signature` checks the
  signature first and only then updates the stream.

Replayed packets (a timestamp not newer than the stream's last) and new streams more
than a minute behind are rejected, as pymavlink does.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import stat
import time
import types
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ..errors import GcsError

log = logging.getLogger("gcs.signing")

EPOCH_2015 = 1420070400
"""Signing timestamps count 10 us units since 2015-01-01 (MAVLink 2 signing spec)."""
_ONE_MINUTE = 6000 * 1000


class SigningError(GcsError):
    """A signing key file that cannot be used."""


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte secret key from ``path`` (module docstring); raises :class:`SigningError`."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise SigningError(f"signing key file {p}: cannot read ({err.strerror or err})") from None
    try:
        mode = p.stat().st_mode
        if mode & (stat.S_IRGRP | stat.S_IROTH):
            log.warning("signing key file %s is readable by other users; chmod 600 it", p)
    except OSError:
        pass
    if len(data) == 32:
        return data
    text = data.strip()
    if not text:
        raise SigningError(f"signing key file {p}: empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    return hashlib.sha256(text).digest()


def initial_timestamp(now: float | None = None) -> int:
    """The signing timestamp for wall time ``now`` (10 us units since 2015)."""
    t = time.time() if now is None else now
    return int(max(t - EPOCH_2015, 0.0) * 100 * 1000)


class SigningGuard:
    """pymavlink's ``allow_unsigned_callback`` done right, with counters.

    ``require``: unsigned packets are rejected (except message ids in ``allow_ids``, e.g.
    RADIO_STATUS from a local radio); otherwise unsigned packets are accepted. A packet
    with a bad or replayed signature is always rejected.
    """

    def __init__(self, require: bool = True, allow_ids: Iterable[int] = ()) -> None:
        self.require = require
        self.allow_ids = frozenset(allow_ids)
        self.unsigned_rejected = 0
        """Unsigned packets dropped."""
        self.bad_signature_rejected = 0
        """Packets with a wrong key, a replayed or a stale timestamp, dropped."""
        self.unsigned_accepted = 0
        """Unsigned packets let through (require False, or an allowed id)."""
        self._badsig_seen = 0

    def __call__(self, mav: Any, msg_id: int) -> bool:
        badsig = mav.signing.badsig_count
        if badsig != self._badsig_seen:  # pymavlink asks about a packet whose signature failed
            self._badsig_seen = badsig
            self.bad_signature_rejected += 1
            return False
        if not self.require or msg_id in self.allow_ids:
            self.unsigned_accepted += 1
            return True
        self.unsigned_rejected += 1
        return False

    def counts(self) -> dict[str, int]:
        """The counters as a dict."""
        return {
            "unsigned_dropped": self.unsigned_rejected,
            "bad_signature_dropped": self.bad_signature_rejected,
            "unsigned_accepted": self.unsigned_accepted,
        }


def _check_signature(self: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """pymavlink's check, but the stream's timestamp moves only for a genuine signature."""
    sig = self.signing
    link_id = msgbuf[-13]
    tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
    timestamp = tlow + (thigh << 32)
    h = hashlib.sha256()
    h.update(sig.secret_key)
    h.update(msgbuf[:-6])
    if not hmac.compare_digest(h.digest()[:6], bytes(msgbuf[-6:])):
        return False
    key = (link_id, src_system, src_component)
    last = sig.stream_timestamps.get(key)
    if last is not None:
        if timestamp <= last:
            return False  # replayed
    elif timestamp + _ONE_MINUTE < sig.timestamp:
        return False  # a new stream more than a minute old
    sig.stream_timestamps[key] = timestamp
    sig.timestamp = max(sig.timestamp, timestamp)
    return True


def configure(
    mav: Any,
    key: bytes,
    *,
    sign_outgoing: bool = True,
    guard: SigningGuard | None = None,
    link_id: int = 0,
    timestamp: int | None = None,
) -> SigningGuard:
    """Turn on signing on a pymavlink ``MAVLink`` object (a mock's codec, a link's ``mav``).

    Returns the guard in force (a new requiring one when ``guard`` is None).
    """
    if len(key) != 32:
        raise SigningError("signing key must be 32 bytes")
    g = guard if guard is not None else SigningGuard(require=True)
    s = mav.signing
    s.secret_key = bytes(key)
    s.sign_outgoing = sign_outgoing
    s.allow_unsigned_callback = g
    s.link_id = link_id & 0xFF
    s.timestamp = initial_timestamp() if timestamp is None else timestamp
    mav.check_signature = types.MethodType(_check_signature, mav)
    return g


def setup_link(link: Any, key: bytes, *, require: bool = True, link_id: int = 0) -> SigningGuard:
    """Sign everything a :class:`gcs.mavlink.link.Link` sends and check what it receives;
    with ``require``, only a validly signed packet binds a system id to its UDP address
    (:mod:`gcs.mavlink.peers`).

    Safe against the reader thread: the guard and the patched check are installed on
    the link's own codec under its send lock (via ``Link.setup_signing``).
    """
    guard = SigningGuard(require=require)
    link.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=guard, link_id=link_id)
    link.bind_signed_only(require)  # a vehicle binds to its address (and moves) by signature only
    configure(link.mav, key, sign_outgoing=True, guard=guard, link_id=link_id, timestamp=link.mav.signing.timestamp)
    return guard
