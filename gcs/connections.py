"""The forms of a vehicle connection string the station opens (:func:`connection_problem`).

Plain string checks, no dependencies: the mission schema (:mod:`gcs.mission`) checks
every vehicle's ``connection`` with it when the mission is read, and ``gcs mock``
checks its own without loading the schema (a mock process starts in a fraction of
the time).
"""

from __future__ import annotations

import re

NET_SCHEMES = ("udpin", "udpout", "udpbcast", "udp", "tcp", "tcpin")
"""Network schemes of ``SCHEME:HOST:PORT`` connection strings."""

_SERIAL = re.compile(r"^(/dev/[\w./+-]+|COM\d{1,3})(,\d{3,7})?$")


def connection_problem(url: str) -> str | None:
    """What is wrong with a vehicle's connection string, or None if it has a form the
    station opens: ``mock``, ``SCHEME:HOST:PORT`` for udpin/udpout/udpbcast/udp/tcp/tcpin
    with a port 1..65535, or a serial device ``/dev/ttyUSB0[,BAUD]`` / ``COM3[,BAUD]``.
    Checked when the mission is read, before anything connects (the link checks the
    URL it opens again)."""
    if url == "mock":
        return None
    scheme, sep, rest = url.partition(":")
    if sep and scheme in NET_SCHEMES:
        host, sep2, port = rest.rpartition(":")
        if not sep2 or not host or not (port.isdigit() and len(port) <= 5) or not 1 <= int(port) <= 65535:
            return f"expected {scheme}:HOST:PORT with a port 1..65535"
        if any(c.isspace() for c in host) or "/" in host:
            return f"expected {scheme}:HOST:PORT, the host {host!r} is not a host name or address"
        return None
    if _SERIAL.match(url):
        return None
    return (
        "not a connection string: use mock, udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, "
        "tcp:HOST:PORT, tcpin:HOST:PORT or a serial device such as /dev/ttyUSB0,57600"
    )
