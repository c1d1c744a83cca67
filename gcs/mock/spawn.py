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
it runs; :func:`spawn_mocks` starts children from ``gcs mock`` options instead.

Each child prints one line ``READY sysid=S connection=URL local=HOST:PORT`` on stdout
once its socket is bound; :func:`spawn_mocks` returns when every child has.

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
    return _spawn(cmds, [sysid_base + i for i in range(count)], ready_timeout, stderr)


def spawn_configs(
    configs: Sequence[MockConfig], *, ready_timeout: float = 20.0, stderr: IO[str] | int | None = None
) -> list[subprocess.Popen[str]]:
    """Start one mock process per config and wait until all are ready. Each child gets its
    config whole as JSON (:func:`config_command`) and runs exactly it. Raises
    :class:`MockError` like :func:`spawn_mocks`."""
    cmds = [config_command(c) for c in configs]
    return _spawn(cmds, [c.sysid for c in configs], ready_timeout, stderr)


def _spawn(
    cmds: list[list[str]], sysids: list[int], ready_timeout: float, stderr: IO[str] | int | None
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
        for sysid, p in zip(sysids, procs, strict=True):
            _wait_ready(p, sysid, deadline)
    except BaseException:
        stop_mocks(procs)
        raise
    return procs


def _wait_ready(p: subprocess.Popen[str], sysid: int, deadline: float) -> str:
    assert p.stdout is not None
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise MockError(f"mock sysid {sysid} not ready in time")
        r, _, _ = select.select([p.stdout], [], [], min(left, 0.5))
        if r:
            line = p.stdout.readline()
            if line.startswith(READY_PREFIX):
                return line.strip()
            if line == "":
                code = p.wait(timeout=5)
                raise MockError(f"mock sysid {sysid} exited with code {code} before it was ready")
        elif p.poll() is not None:
            raise MockError(f"mock sysid {sysid} exited with code {p.returncode} before it was ready")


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
