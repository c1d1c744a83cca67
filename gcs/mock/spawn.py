"""Start mock vehicles as separate processes (``gcs mock``, run as
``python -m`` :data:`MOCK_PROGRAM`) and stop them.

Convention (as PX4 SITL and MAVSDK): mock i (0-based) has sysid ``sysid_base + i``
and *sends* to ``udpout:HOST:(base_port + i)``; the ground station listens there with
``udpin:HOST:(base_port + i)`` (MAVSDK: ``udpin://HOST:(base_port + i)``). With
``listen=True`` it is the other way round: the mock listens on ``udpin:HOST:PORT`` and
the station connects with ``udpout:HOST:PORT``. :func:`station_connections` gives the
strings for the station side.

A child started from a :class:`MockConfig` (:func:`spawn_configs`) receives it whole, as
its JSON form in one ``--config-json`` argument, and logs it back (``config {...}``) once
it runs; :func:`spawn_groups` starts a child per *list* of configs, which serves all of
its vehicles in one thread and one loop (:mod:`gcs.mock.group`); :func:`spawn_mocks`
starts children from ``gcs mock`` options instead.

Each child prints one line ``READY sysid=S connection=URL local=HOST:PORT`` on stdout per
vehicle once its socket is bound; the spawn functions return when every vehicle has.

Each child runs in its own session (``start_new_session``): a Ctrl-C on the terminal
(SIGINT to the foreground process group) reaches only the station, which then lands
them; and with ``--parent-pid`` a child whose parent died flies its own failsafe (hold,
then land, as PX4 on data-link loss) and exits once disarmed on the ground.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO

from ..errors import GcsError
from .config import MockConfig

READY_PREFIX = "READY "

MAX_ARG_BYTES = 131072
"""Longest single command-line argument on Linux (MAX_ARG_STRLEN, 32 pages), bytes."""

MOCK_PROGRAM = "gcs.cli.mock"
"""The module that runs one ``gcs mock`` command as a program: the command line's,
started by name (this package does not import the command line)."""


class MockError(GcsError):
    """A mock vehicle process did not start or died."""


def mock_connection(i: int, base_port: int, host: str = "127.0.0.1", listen: bool = False) -> str:
    """The connection string mock ``i`` (0-based) uses."""
    return f"{'udpin' if listen else 'udpout'}:{host}:{base_port + i}"


def station_connections(count: int, base_port: int, host: str = "127.0.0.1", listen: bool = False) -> list[str]:
    """pymavlink connection strings the ground station uses for mocks 0..count-1.

    ``listen`` is the mocks' setting: False (they send) -> the station listens with
    ``udpin:HOST:PORT``; True (they listen) -> the station sends with ``udpout:HOST:PORT``.
    """
    return [f"{'udpout' if listen else 'udpin'}:{host}:{base_port + i}" for i in range(count)]


def default_home(i: int, spacing: float) -> tuple[float, float, float]:
    """Home of mock ``i`` when none is given: on the ground, ``spacing`` m apart along +x (east)."""
    return (i * spacing, 0.0, 0.0)


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # the directory holding the gcs package
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def mock_command(sysid: int, connection: str, home: Sequence[float], args: Sequence[str] = ()) -> list[str]:
    """Argument vector that starts one mock process with extra ``gcs mock`` options ``args``."""
    return [
        sys.executable,
        "-m",
        MOCK_PROGRAM,
        "--sysid",
        str(sysid),
        "--gcs",
        connection,
        "--home",
        ",".join(repr(float(v)) for v in home),
        "--parent-pid",
        str(os.getpid()),
        *args,
    ]


def config_command(cfg: MockConfig) -> list[str]:
    """Argument vector that starts one mock process running ``cfg``: its JSON form
    (:meth:`MockConfig.to_json`) in ``--config-json``, read back and checked by the child."""
    return [sys.executable, "-m", MOCK_PROGRAM, "--parent-pid", str(os.getpid()), "--config-json", cfg.to_json()]


def group_command(configs: Sequence[MockConfig]) -> list[str]:
    """Argument vector that starts one mock process serving every vehicle of ``configs``
    in one loop: their JSON list (:meth:`MockConfig.many_to_json`) in ``--config-json``.
    Raises :class:`MockError` if the list is longer than one argument may be
    (:data:`MAX_ARG_BYTES`): split the vehicles over more processes then."""
    text = MockConfig.many_to_json(configs)
    if len(text.encode()) >= MAX_ARG_BYTES:
        raise MockError(
            f"the configs of {len(configs)} vehicles take {len(text.encode())} bytes, more than one "
            f"command-line argument may hold ({MAX_ARG_BYTES}): serve them from more processes"
        )
    return [sys.executable, "-m", MOCK_PROGRAM, "--parent-pid", str(os.getpid()), "--config-json", text]


def spawn_mocks(
    count: int,
    base_port: int,
    *,
    host: str = "127.0.0.1",
    listen: bool = False,
    sysid_base: int = 1,
    homes: Sequence[Sequence[float]] | None = None,
    spacing: float = 2.0,
    args: Sequence[str] = (),
    ready_timeout: float = 20.0,
    stderr: IO[str] | int | None = None,
) -> list[subprocess.Popen[str]]:
    """Start ``count`` mock vehicles, each in its own process, and wait until all are ready.

    Mock i gets sysid ``sysid_base + i``, connection :func:`mock_connection` and home
    ``homes[i]`` (ENU m) or :func:`default_home`. ``args`` are extra ``gcs mock`` options
    passed to every child (e.g. ``["--autopilot", "ardupilot", "--latency-ms", "20"]``).
    ``stderr`` receives the children's logs (default: this process's stderr).
    Raises :class:`MockError` (after stopping the started ones) if a child fails.
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if homes is not None and len(homes) != count:
        raise ValueError(f"need one home per mock ({count}), got {len(homes)}")
    if not (1 <= sysid_base and sysid_base + count - 1 <= 255):
        raise ValueError(f"sysids {sysid_base}..{sysid_base + count - 1} do not fit 1..255")
    cmds = []
    for i in range(count):
        home = homes[i] if homes is not None else default_home(i, spacing)
        cmds.append(mock_command(sysid_base + i, mock_connection(i, base_port, host, listen), home, args))
    return _spawn(cmds, [[sysid_base + i] for i in range(count)], ready_timeout, stderr)


def spawn_configs(
    configs: Sequence[MockConfig], *, ready_timeout: float = 20.0, stderr: IO[str] | int | None = None
) -> list[subprocess.Popen[str]]:
    """Start one mock process per config and wait until all are ready. Each child gets its
    config whole as JSON (:func:`config_command`) and runs exactly it. Raises
    :class:`MockError` like :func:`spawn_mocks`."""
    cmds = [config_command(c) for c in configs]
    return _spawn(cmds, [[c.sysid] for c in configs], ready_timeout, stderr)


def spawn_groups(
    groups: Sequence[Sequence[MockConfig]],
    *,
    ready_timeout: float = 20.0,
    stderr: IO[str] | int | None = None,
) -> list[subprocess.Popen[str]]:
    """Start one mock process per group of configs (a group of one: as :func:`spawn_configs`;
    more: :func:`group_command`, the vehicles served in one loop) and wait until every
    vehicle is ready. Returns the processes, in the order of ``groups``. Raises
    :class:`MockError` like :func:`spawn_mocks`."""
    if any(not g for g in groups):
        raise ValueError("every group needs at least one vehicle")
    cmds = [config_command(g[0]) if len(g) == 1 else group_command(g) for g in groups]
    return _spawn(cmds, [[c.sysid for c in g] for g in groups], ready_timeout, stderr)


def _spawn(
    cmds: list[list[str]], sysids: list[list[int]], ready_timeout: float, stderr: IO[str] | int | None
) -> list[subprocess.Popen[str]]:
    env = _child_env()
    procs: list[subprocess.Popen[str]] = []
    try:
        for cmd in cmds:
            procs.append(
                subprocess.Popen(
                    cmd,
                    stdout=subprocess.PIPE,
                    stderr=stderr,
                    stdin=subprocess.DEVNULL,
                    text=True,
                    env=env,
                    start_new_session=True,
                )
            )
        deadline = time.monotonic() + ready_timeout
        for group, p in zip(sysids, procs, strict=True):
            _wait_ready(p, group, deadline)  # one READY line per vehicle, in the order of its configs
    except BaseException:
        stop_mocks(procs)
        raise
    return procs


def _wait_ready(p: subprocess.Popen[str], sysids: list[int], deadline: float) -> list[str]:
    """Read ``p``'s stdout until one READY line per vehicle of ``sysids`` (in their order)
    has come; returns them. Reads the pipe's bytes directly: a text reader's buffer could
    hold several lines that ``select`` no longer sees."""
    assert p.stdout is not None
    fd = p.stdout.fileno()
    buf = b""
    lines: list[str] = []
    while len(lines) < len(sysids):
        sysid = sysids[len(lines)]
        left = deadline - time.monotonic()
        if left <= 0:
            raise MockError(f"mock sysid {sysid} not ready in time")
        r, _, _ = select.select([fd], [], [], min(left, 0.5))
        if r:
            chunk = os.read(fd, 65536)
            if not chunk:
                code = p.wait(timeout=5)
                raise MockError(f"mock sysid {sysid} exited with code {code} before it was ready")
            buf += chunk
            *done, buf = buf.split(b"\n")
            lines += [t for t in (d.decode(errors="replace").strip() for d in done) if t.startswith(READY_PREFIX)]
        elif p.poll() is not None:
            raise MockError(f"mock sysid {sysid} exited with code {p.returncode} before it was ready")
    return lines


def stop_mocks(
    procs: Sequence[subprocess.Popen[str] | subprocess.Popen[bytes]], timeout: float = 5.0
) -> list[int | None]:
    """Stop mock processes: SIGTERM, then SIGKILL after ``timeout`` s. Returns exit codes."""
    for p in procs:
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + timeout
    codes: list[int | None] = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=max(0.0, deadline - time.monotonic())))
        except subprocess.TimeoutExpired:
            p.kill()
            codes.append(p.wait(timeout=5))
        if p.stdout is not None:
            p.stdout.close()
    return codes
