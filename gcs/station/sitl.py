"""ArduCopter SITL vehicles for a mission, started by the station itself (``gcs fly --sitl``).

Each drone of the mission gets one ArduCopter software-in-the-loop process in its own
working folder (``<flight>/sitl/drone-<id>/``: its saved parameters, logs, stdout),
started at its home (right below its formation slot at the path start unless the
mission sets ``home``), facing the mission's heading, with the mission's system id. Its
first serial port sends MAVLink 2 to a free UDP port on 127.0.0.1 where the station
listens (``udpin:127.0.0.1:PORT``), as a real vehicle's telemetry radio would.

On top of the binary's own defaults file (``copter.parm`` beside the binary, or one
given) the launcher loads :data:`STATION_PARAMS`: the settings the station needs
(SET_ATTITUDE_TARGET.thrust read as thrust). Instances run in their own session, so a
Ctrl-C on the station's terminal reaches only the station, which then lands them.

The binary is the user's (a SITL build of ArduCopter): ``--sitl PATH`` or the
``GCS_ARDUCOPTER`` environment variable names it.
"""

from __future__ import annotations

import os
import socket
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..errors import GcsError
from ..mavlink.geodesy import MissionOrigin, enu_to_geodetic
from ..mission import Mission
from ..mock.spawn import stop_mocks
from .dryrun import free_udp_ports, mock_homes

ENV_BINARY = "GCS_ARDUCOPTER"
"""Environment variable naming the ArduCopter SITL binary."""

STATION_PARAMS = {
    "GUID_OPTIONS": 8,  # bit 3: SET_ATTITUDE_TARGET.thrust is a thrust, not a climb rate
}
"""Parameters the launcher sets on every instance (loaded after the defaults file)."""

TCP_BASE_PORT = 5760
"""Instance n serves TCP 5760 + 10 n (SERIAL0) and 5762 + 10 n; its simulator and RC
ports are offset by 10 n as well."""

MAX_INSTANCE = 200


class SitlError(GcsError):
    """A SITL instance could not be started."""


def find_binary(path: str | None) -> Path:
    """The ArduCopter SITL binary: ``path``, else ``$GCS_ARDUCOPTER``; checked executable."""
    p = path or os.environ.get(ENV_BINARY)
    if not p:
        raise SitlError(f"no ArduCopter SITL binary: pass --sitl PATH or set {ENV_BINARY}")
    b = Path(p).expanduser().resolve()
    if not b.is_file() or not os.access(b, os.X_OK):
        raise SitlError(f"--sitl {p}: not an executable file")
    return b


def default_params_file(binary: Path) -> Path | None:
    """ArduPilot's default SITL copter parameters beside the binary (``copter.parm``), if any."""
    for name in ("copter.parm", "default_params/copter.parm"):
        f = binary.parent / name
        if f.is_file():
            return f
    return None


def compass_heading_deg(heading_enu_deg: float) -> float:
    """A heading in ENU degrees from east (counter-clockwise) as a compass heading
    (degrees from north, clockwise, in [0, 360))."""
    return (90.0 - heading_enu_deg) % 360.0


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_instances(n: int, start: int = 1) -> list[int]:
    """``n`` SITL instance numbers whose TCP ports (5760/5762 + 10 k) are free now.

    Instance numbers also fix the simulator's own UDP ports, so two fleets on one
    machine must not share them."""
    out: list[int] = []
    k = start
    while len(out) < n:
        if k > MAX_INSTANCE:
            raise SitlError(f"no {n} free SITL instance numbers below {MAX_INSTANCE}")
        if _tcp_free(TCP_BASE_PORT + 10 * k) and _tcp_free(TCP_BASE_PORT + 2 + 10 * k):
            out.append(k)
        k += 1
    return out


@dataclass
class SitlFleet:
    """Running SITL instances and the connection strings the station uses for them."""

    procs: list[subprocess.Popen[bytes]]
    connections: tuple[str, ...]
    folders: tuple[Path, ...]

    def stop(self, timeout: float = 5.0) -> list[int | None]:
        """Stop every instance (SIGTERM, then SIGKILL after ``timeout`` s); exit codes."""
        return stop_mocks(self.procs, timeout)

    def kill(self, index: int) -> None:
        """Kill instance ``index`` (0-based drone) at once, as a crash would."""
        self.procs[index].kill()
        self.procs[index].wait(timeout=5)


def sitl_command(
    binary: Path,
    instance: int,
    sysid: int,
    home: tuple[float, float, float, float],
    defaults: Sequence[Path],
    port: int,
) -> list[str]:
    """The command line of one instance: ``home`` is (lat deg, lon deg, alt AMSL m,
    compass heading deg); it sends MAVLink on SERIAL0 to UDP 127.0.0.1:``port``."""
    lat, lon, alt, hdg = home
    return [
        str(binary),
        "--model",
        "+",
        "--speedup",
        "1",
        "--instance",
        str(instance),
        "--defaults",
        ",".join(str(d) for d in defaults),
        "--sysid",
        str(sysid),
        "--home",
        f"{lat:.8f},{lon:.8f},{alt:.3f},{hdg:.1f}",
        "-w",
        "--serial0",
        f"udpclient:127.0.0.1:{port}",
    ]


def start_sitl(mission: Mission, binary: Path, folder: Path, *, defaults: Path | None = None) -> SitlFleet:
    """Start one SITL instance per vehicle of ``mission`` in ``folder/drone-<id>/``.

    Returns once every process runs (the simulation itself starts on the first packet
    and its EKF takes tens of seconds to give a position: the station's preflight waits
    for that). Raises :class:`SitlError` if an instance exits at once.
    """
    base = defaults if defaults is not None else default_params_file(binary)
    own = folder / "station.parm"
    folder.mkdir(parents=True, exist_ok=True)
    own.write_text("".join(f"{k} {v}\n" for k, v in STATION_PARAMS.items()))
    files = [base, own] if base is not None else [own]
    o = mission.spec.origin
    origin = MissionOrigin(o.lat, o.lon, o.alt)
    hdg = compass_heading_deg(mission.spec.path.heading_deg)
    ports = free_udp_ports(mission.n)
    instances = free_instances(mission.n)
    procs: list[subprocess.Popen[bytes]] = []
    folders: list[Path] = []
    try:
        for v, home, port, inst in zip(mission.vehicles(), mock_homes(mission), ports, instances, strict=True):
            lat, lon, alt = enu_to_geodetic(*home, origin)
            d = folder / f"drone-{v.id}"
            d.mkdir(parents=True, exist_ok=True)
            cmd = sitl_command(binary, inst, v.system_id, (lat, lon, alt, hdg), files, port)
            with open(d / "sitl.log", "wb") as out:
                procs.append(
                    subprocess.Popen(
                        cmd,
                        cwd=d,
                        stdin=subprocess.DEVNULL,
                        stdout=out,
                        stderr=subprocess.STDOUT,
                        start_new_session=True,
                    )
                )
            folders.append(d)
        time.sleep(0.5)
        for v, p, d in zip(mission.vehicles(), procs, folders, strict=True):
            if p.poll() is not None:
                tail = (d / "sitl.log").read_text(errors="replace")[-400:]
                raise SitlError(f"SITL for drone {v.id} exited with code {p.returncode} at start: {tail}")
    except BaseException:
        SitlFleet(procs, (), tuple(folders)).stop()
        raise
    return SitlFleet(procs, tuple(f"udpin:127.0.0.1:{p}" for p in ports), tuple(folders))


def sitl_vehicles(mission: Mission, connections: Sequence[str]) -> list[dict[str, object]]:
    """The mission's ``vehicles`` entries re-pointed at ``connections`` with the ArduPilot
    profile (for a mission file that flies SITL instances started elsewhere)."""
    return [
        dict(v.model_dump(mode="json"), connection=c, profile="ardupilot")
        for v, c in zip(mission.vehicles(), connections, strict=True)
    ]


__all__ = [
    "ENV_BINARY",
    "STATION_PARAMS",
    "SitlError",
    "SitlFleet",
    "compass_heading_deg",
    "default_params_file",
    "find_binary",
    "free_instances",
    "sitl_command",
    "sitl_vehicles",
    "start_sitl",
]
