"""The dry run: mock vehicles for a mission, started by the station itself.

Each vehicle of the mission gets a mock (``python -m gcs.cli.mock``) with the mission's
model constants, thrust map, protection limits and heading, sending to a free UDP port
on 127.0.0.1 where the station listens. Up to :data:`ONE_PROCESS_EACH_UP_TO` vehicles,
each mock has a process of its own (a test or an operator can kill one vehicle); beyond
that the vehicles are split into :func:`mock_processes` processes, each serving its
share in one thread and one loop (:mod:`gcs.mock.group`), so that the station's
commands of one tick wake a few processes, not one per vehicle (docs/performance.md,
"100 vehicles"). The mocks run in their own session, so a Ctrl-C on the station's terminal reaches only the station,
which then lands them; if the station dies, each flies its own failsafe (hold, then
land) and exits once disarmed on the ground. Their log lines go to a file (the flight
folder's ``mocks.log`` for ``gcs fly --dry-run``), not to the operator's terminal.
"""

from __future__ import annotations

import math
import socket
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import GcsError
from ..mission import Mission
from ..mock.config import MockConfig
from ..mock.settings import build
from ..mock.spawn import spawn_groups, stop_mocks
from ..planning import mission_path

ONE_PROCESS_EACH_UP_TO = 10
"""Dry runs of at most this many vehicles run one mock process per vehicle."""

VEHICLES_PER_PROCESS = 25
"""Beyond :data:`ONE_PROCESS_EACH_UP_TO`, most vehicles one mock process serves. A process's
CPU grows with its vehicles (about 0.5 % of a core each at 10 Hz streams), and on a busy
machine the scheduler gives each runnable process an equal share: a process of 50 needed
more than its share and fell behind, its vehicles stale at once (docs/performance.md,
"100 vehicles"); fewer, larger processes wake the station's core less often."""

EPHEMERAL_DEFAULT = (32768, 60999)
"""Linux's default ephemeral port range (``net.ipv4.ip_local_port_range``)."""

DRY_RUN_PORTS = (20000, 32767)
"""Where the dry run's station ports are drawn from when the ephemeral range starts above it."""


def _ephemeral_range() -> tuple[int, int]:
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[:2]
        return int(lo), int(hi)
    except (OSError, ValueError):
        return EPHEMERAL_DEFAULT


def free_udp_ports(n: int) -> list[int]:
    """n distinct UDP ports free on 127.0.0.1 right now, outside the ephemeral range.

    The station binds them only after the mocks have started, and a port the kernel
    handed out as ephemeral (``bind(0)``) can meanwhile go to any other process's
    socket that sends without binding (a CI run saw "Address already in use"). Ports
    below the ephemeral range are never handed out that way: they are drawn at random
    from :data:`DRY_RUN_PORTS` and checked by binding; where the ephemeral range
    leaves no room below it, the kernel's choice is used."""
    lo_eph, _ = _ephemeral_range()
    lo, hi = DRY_RUN_PORTS[0], min(DRY_RUN_PORTS[1], lo_eph - 1)
    rng = np.random.default_rng()
    socks: list[socket.socket] = []
    ports: list[int] = []
    try:
        for _ in range(50 * n):
            if len(ports) == n or hi - lo < 10 * n:
                break
            port = int(rng.integers(lo, hi + 1))
            if port in ports:
                continue
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                s.close()
                continue
            socks.append(s)
            ports.append(port)
        while len(ports) < n:  # no room below the ephemeral range: the kernel's choice
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def mock_homes(mission: Mission) -> list[tuple[float, float, float]]:
    """Each vehicle's home: its mission ``home``, else on the ground under its slot at the start."""
    start = mission_path(mission).sample(np.array([0.0]))[0][0]
    offsets = mission.team().offsets
    out = []
    for v in mission.vehicles():
        if v.home is not None:
            out.append((float(v.home[0]), float(v.home[1]), float(v.home[2])))
        else:
            p = start + offsets[v.id - 1]
            out.append((float(p[0]), float(p[1]), 0.0))
    return out


def mock_processes(n: int) -> int:
    """How many mock processes a dry run of ``n`` vehicles uses: ``n`` (one each) up to
    :data:`ONE_PROCESS_EACH_UP_TO` vehicles; beyond that processes of at most
    :data:`VEHICLES_PER_PROCESS` vehicles, at least 2 (a process that fails then grounds at
    most half of the team)."""
    if n <= ONE_PROCESS_EACH_UP_TO:
        return n
    return max(2, math.ceil(n / VEHICLES_PER_PROCESS))


def split_groups(n: int, processes: int) -> list[range]:
    """Vehicles 0..n-1 (mission order) in ``processes`` runs of consecutive vehicles, as
    even as can be (the first ones one longer)."""
    if not 1 <= processes <= n:
        raise ValueError(f"need 1..{n} processes for {n} vehicles, got {processes}")
    q, r = divmod(n, processes)
    out, start = [], 0
    for k in range(processes):
        stop = start + q + (1 if k < r else 0)
        out.append(range(start, stop))
        start = stop
    return out


@dataclass
class DryRun:
    """Mock vehicles for one flight, and the connection strings the station uses for them."""

    procs: list[subprocess.Popen]
    """The mock processes, in mission order of their vehicles (:attr:`groups`)."""
    connections: tuple[str, ...]
    configs: tuple[MockConfig, ...] = ()
    """What each mock runs (its process received it whole, as JSON)."""
    groups: tuple[tuple[int, ...], ...] = ()
    """The vehicles (0-based, mission order) each of :attr:`procs` serves; empty: one each."""

    def process_of(self, index: int) -> subprocess.Popen:
        """The process serving vehicle ``index`` (0-based, mission order)."""
        if not self.groups:
            return self.procs[index]
        return next(p for p, g in zip(self.procs, self.groups, strict=True) if index in g)

    def stop(self) -> list[int | None]:
        """Stop every mock (SIGTERM, then SIGKILL)."""
        return stop_mocks(self.procs)


def mock_vehicles(mission: Mission, connections: tuple[str, ...]) -> list[dict]:
    """The mission's ``vehicles`` entries re-pointed at ``connections`` with the mock profile
    (for a mission file that flies mocks started elsewhere, as real vehicles)."""
    return [
        dict(v.model_dump(mode="json"), connection=c, profile="mock")
        for v, c in zip(mission.vehicles(), connections, strict=True)
    ]


def start_dry_run(
    mission: Mission,
    extra: dict | None = None,
    per_vehicle: dict[int, dict] | None = None,
    log_file: Path | None = None,
    processes: int | None = None,
) -> DryRun:
    """Start one mock per vehicle and return when all are ready.

    ``extra`` overrides :class:`MockConfig` fields for every mock, ``per_vehicle``
    (drone number -> fields) for single ones; both may override the fields taken from
    the mission (model, thrust map, limits, start heading ``yaw_enu``), whole or one
    setting of them (``{"model.a_theta": 8.0}``). A field or value the config does not
    allow raises :class:`gcs.mock.settings.SettingError` naming it. ``log_file``:
    where the mocks' log lines go (appended; its folder is created); None: this
    process's stderr. Each mock process receives its :class:`MockConfig` whole (as JSON,
    :func:`gcs.mock.spawn.spawn_groups`); they are in the returned ``configs``.
    ``processes``: how many processes serve the mocks (1..n, runs of consecutive
    vehicles, :func:`split_groups`); None: :func:`mock_processes`.
    """
    if processes is None:
        processes = mock_processes(mission.n)
    groups = split_groups(mission.n, processes)  # ValueError before anything starts
    ports = free_udp_ports(mission.n)
    o = mission.spec.origin
    heading = math.radians(mission.spec.path.heading_deg)
    models, maps, limits = mission.vehicle_models(), mission.thrust_maps(), mission.protection_limits()
    extra = dict(extra or {})
    key = mission.signing_key_path()
    if key is not None:  # the mocks sign too, and refuse unsigned commands
        extra.setdefault("signing_key_file", str(key))
        extra.setdefault("require_signing", True)
    configs = [
        build(
            MockConfig,
            {
                "sysid": v.system_id,
                "connection": f"udpout:127.0.0.1:{port}",
                "home": home,
                "yaw_enu": heading,
                "origin": (o.lat, o.lon, o.alt),
                "model": models[i],
                "thrust_map": maps[i],
                "limits": limits[i],
                **extra,
                **(per_vehicle or {}).get(v.id, {}),  # any field, the mission's ones too (e.g. yaw_enu)
            },
        )
        for i, (v, port, home) in enumerate(zip(mission.vehicles(), ports, mock_homes(mission), strict=True))
    ]
    config_groups = [[configs[i] for i in g] for g in groups]
    if log_file is None:
        procs = spawn_groups(config_groups)
    else:
        try:
            log_file.parent.mkdir(parents=True, exist_ok=True)
            stream = open(log_file, "a", encoding="utf-8")  # noqa: SIM115 - the children keep their own copy
        except OSError as err:
            raise GcsError(f"cannot open the mock log {log_file}: {err.strerror or err}") from None
        with stream:
            procs = spawn_groups(config_groups, stderr=stream)
    return DryRun(procs, tuple(f"udpin:127.0.0.1:{p}" for p in ports), tuple(configs), tuple(tuple(g) for g in groups))
