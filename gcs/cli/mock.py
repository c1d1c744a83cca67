"""``gcs mock``: run N mock vehicles (also ``python -m gcs.cli.mock``, as the children run).

With ``--count 1`` (or ``--in-process``) the vehicles run as threads of this process;
with ``--count N > 1`` each runs in its own process (``python -m gcs.cli.mock --count 1
...``, see :func:`gcs.mock.spawn.spawn_mocks`) and this one supervises them. Runs
until Ctrl-C or SIGTERM, then stops every vehicle and exits 0.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import sys
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING

import click

from ..model import VehicleModel
from ..protection import ProtectionLimits, ThrustMap
from .params import FiniteRange

if TYPE_CHECKING:
    from ..mock.config import MockConfig

_LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


def _triple(text: str, what: str) -> tuple[float, float, float]:
    parts = [p.strip() for p in text.split(",")]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise click.BadParameter(f"{what} must be three numbers a,b,c, got {text!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise click.BadParameter(f"{what} must be three finite numbers a,b,c, got {text!r}")
    return vals


def _homes(ctx: click.Context, param: click.Parameter, value: Sequence[str]) -> list[tuple[float, float, float]]:
    return [_triple(v, "--home") for v in value]


def _origin(ctx: click.Context, param: click.Parameter, value: str | None) -> tuple[float, float, float] | None:
    if value is None:
        return None
    lat, lon, alt = _triple(value, "--origin")
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise click.BadParameter(f"--origin latitude/longitude out of range: {value!r}")
    return lat, lon, alt


@click.command("mock", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--count", type=click.IntRange(1, 255), default=1, show_default=True, help="Number of vehicles.")
@click.option("--base-port", type=click.IntRange(1, 65535), default=14540, show_default=True,
              help="Vehicle i uses UDP port base-port + i.")
@click.option("--host", default="127.0.0.1", show_default=True, help="Address of the ground station (or to listen on).")
@click.option("--listen", is_flag=True,
              help="Vehicles listen (udpin) and the station connects with udpout. Default: vehicles send to "
                   "udpout:HOST:PORT and the station listens with udpin:HOST:PORT (as PX4 SITL, MAVSDK).")
@click.option("--gcs", "gcs_url", default=None, metavar="URL",
              help="Explicit connection for a single vehicle, e.g. udpout:127.0.0.1:14550 or udpin:0.0.0.0:14560.")
@click.option("--sysid", type=click.IntRange(1, 255), default=1, show_default=True,
              help="System id of vehicle 0; vehicle i gets sysid + i.")
@click.option("--home", "homes", multiple=True, callback=_homes, metavar="X,Y,Z",
              help="Start position ENU m about the origin; repeat once per vehicle.")
@click.option("--spacing", type=FiniteRange(0.0, 1000.0), default=2.0, show_default=True,
              help="Without --home, vehicle i starts at (i*spacing, 0, 0) ENU m.")
@click.option("--yaw-enu-deg", type=FiniteRange(-360.0, 360.0), default=90.0, show_default=True,
              help="Start heading, ENU degrees from east (90: north).")
@click.option("--origin", callback=_origin, default=None, metavar="LAT,LON,ALT",
              help="Mission origin (deg, deg, m) for GLOBAL_POSITION_INT [default: 47.397742,8.545594,488].")
@click.option("--autopilot", type=click.Choice(["px4", "ardupilot"]), default="px4", show_default=True,
              help="Autopilot to imitate (mode numbers, HEARTBEAT.autopilot, thrust reading).")
@click.option("--hover", type=FiniteRange(0.01, 0.99), default=None,
              help="Hover thrust 0..1 [default: px4 0.5, ardupilot 0.37].")
@click.option("--thrust-slope", type=FiniteRange(0.1, 1000.0), default=None,
              help="m/s^2 per unit thrust near hover [default: px4 g/hover, ardupilot 22].")
@click.option("--tilt-compensation/--no-tilt-compensation", default=None,
              help="Whether the station divides thrust by cos(roll)cos(pitch) [default: px4 yes, ardupilot no].")
@click.option("--a-theta", type=FiniteRange(0.01, 1000.0), default=VehicleModel.a_theta, show_default=True,
              help="Pitch loop 1/s.")
@click.option("--a-phi", type=FiniteRange(0.01, 1000.0), default=VehicleModel.a_phi, show_default=True,
              help="Roll loop 1/s.")
@click.option("--a-r", type=FiniteRange(0.01, 1000.0), default=VehicleModel.a_r, show_default=True,
              help="Yaw-rate loop 1/s.")
@click.option("--mass", type=FiniteRange(0.001, 100.0), default=VehicleModel.mass, show_default=True, help="kg.")
@click.option("--max-tilt-deg", type=FiniteRange(1.0, 89.0), default=45.0, show_default=True,
              help="Attitude limit of the vehicle.")
@click.option("--max-yaw-rate-deg", type=FiniteRange(1.0, 2000.0), default=360.0, show_default=True,
              help="Yaw-rate limit, deg/s.")
@click.option("--thrust-min", type=FiniteRange(0.0, 1.0), default=0.0, show_default=True,
              help="Lowest thrust the vehicle applies.")
@click.option("--thrust-max", type=FiniteRange(0.0, 1.0), default=1.0, show_default=True,
              help="Highest thrust the vehicle applies.")
@click.option("--yaw-gain", type=FiniteRange(0.1, 50.0), default=3.0, show_default=True,
              help="Heading loop 1/s: yaw-rate demand = gain * heading error.")
@click.option("--physics-hz", type=FiniteRange(10.0, 2000.0), default=200.0, show_default=True)
@click.option("--offboard-timeout", type=FiniteRange(0.05, 60.0), default=None,
              help="Setpoint timeout s [default: px4 1.0 (COM_OF_LOSS_T), ardupilot 3.0 (GUID_TIMEOUT)].")
@click.option("--gcs-loss-timeout", type=FiniteRange(0.0, 600.0), default=5.0, show_default=True,
              help="Airborne without a ground-station HEARTBEAT this long: land (0: never).")
@click.option("--takeoff-alt", type=FiniteRange(0.1, 100.0), default=2.5, show_default=True,
              help="Takeoff height above home when NAV_TAKEOFF gives none, m.")
@click.option("--climb-speed", type=FiniteRange(0.05, 10.0), default=1.0, show_default=True, help="m/s.")
@click.option("--land-speed", type=FiniteRange(0.05, 10.0), default=0.7, show_default=True, help="m/s.")
@click.option("--latency-ms", type=FiniteRange(0.0, 5000.0), default=0.0, show_default=True,
              help="Extra one-way delay on every packet, both directions.")
@click.option("--loss", type=FiniteRange(0.0, 0.99), default=0.0, show_default=True,
              help="Drop probability of each outgoing telemetry packet (COMMAND_ACKs are not dropped).")
@click.option("--noise", type=FiniteRange(0.0, 100.0), default=0.0, show_default=True, help="Position noise std, m.")
@click.option("--gust", type=FiniteRange(0.0, 50.0), default=0.0, show_default=True,
              help="Wind gust acceleration std, m/s^2 (0: no wind), clipped per axis to --gust-bound.")
@click.option("--gust-bound", type=FiniteRange(0.0, 50.0), default=1.0, show_default=True, help="m/s^2 per axis.")
@click.option("--seed", type=click.IntRange(0, 2**32 - 256), default=None,
              help="Seed of noise, loss and gusts (vehicle i uses seed + i).")
@click.option("--faults", default="", metavar="K=V,...",
              help="Fault injection (gcs.mock.faults): burst_every_s, burst_s, jitter_ms, dup, reorder, "
                   "reorder_ms, corrupt, freeze_at_s, freeze_s, reboot_at_s; timed ones count from offboard.")
@click.option("--signing-key-file", type=click.Path(dir_okay=False), default=None,
              help="MAVLink 2 signing key file: sign what is sent, reject badly signed packets.")
@click.option("--require-signing", is_flag=True, help="With --signing-key-file: ignore unsigned packets too.")
@click.option("--params-file", default=None, metavar="PATH",
              help="JSON file keeping the parameters set with PARAM_SET across restarts; \"{sysid}\" in it "
                   "becomes each vehicle's sysid (needed with --count > 1).")
@click.option("--in-process", is_flag=True, help="Run all vehicles as threads of this process.")
@click.option("--parent-pid", type=click.IntRange(1, 2**22), default=None, hidden=True,
              help="When this process is no longer our parent (the station that spawned us died), fly the "
                   "vehicle's own failsafe (hold, land) and exit once disarmed on the ground (set by spawn_mocks).")
@click.option("--log-level", type=click.Choice(["DEBUG", "INFO", "WARNING", "ERROR"]), default="INFO",
              show_default=True)
def mock(
    count: int, base_port: int, host: str, listen: bool, gcs_url: str | None, sysid: int,
    homes: list[tuple[float, float, float]], spacing: float, yaw_enu_deg: float,
    origin: tuple[float, float, float] | None, autopilot: str, hover: float | None,
    thrust_slope: float | None, tilt_compensation: bool | None, a_theta: float, a_phi: float, a_r: float,
    mass: float, max_tilt_deg: float, max_yaw_rate_deg: float, thrust_min: float, thrust_max: float,
    yaw_gain: float, physics_hz: float, offboard_timeout: float | None, gcs_loss_timeout: float, takeoff_alt: float,
    climb_speed: float, land_speed: float, latency_ms: float, loss: float, noise: float, gust: float,
    gust_bound: float, seed: int | None, faults: str, signing_key_file: str | None, require_signing: bool,
    params_file: str | None, in_process: bool, parent_pid: int | None, log_level: str,
) -> None:
    """Run mock MAVLink vehicles that fly the linear model of docs/method.md §2 and behave like PX4 (or ArduPilot).

    Vehicle i sends to udpout:HOST:(BASE_PORT+i); connect the station with
    udpin:HOST:(BASE_PORT+i) (MAVSDK: udpin://HOST:PORT). Prints one line
    "READY sysid=S connection=URL local=HOST:PORT" per vehicle on stdout when it runs.
    """
    logging.basicConfig(level=getattr(logging, log_level), stream=sys.stderr, format=_LOG_FORMAT)
    if homes and len(homes) != count:
        raise click.BadParameter(f"give --home once per vehicle ({count}) or not at all, got {len(homes)}")
    if gcs_url is not None and count != 1:
        raise click.BadParameter("--gcs names one connection: use it with --count 1")
    if sysid + count - 1 > 255:
        raise click.BadParameter(f"sysids {sysid}..{sysid + count - 1} exceed 255")
    if base_port + count - 1 > 65535:
        raise click.BadParameter(f"ports {base_port}..{base_port + count - 1} exceed 65535", param_hint="--base-port")
    # imported here so that `gcs --help` does not pay for scipy and pymap3d
    from ..connections import connection_problem
    from ..mock.config import DEFAULT_ORIGIN, MockConfig
    from ..mock.modes import PERSONALITIES
    from ..mock.spawn import default_home, mock_connection

    url = gcs_url if gcs_url is not None else mock_connection(0, base_port, host, listen)
    problem = connection_problem(url) if url != "mock" else "not a connection string"
    if problem:
        raise click.BadParameter(f"{url!r}: {problem}", param_hint="--gcs" if gcs_url is not None else "--host")

    p = PERSONALITIES[autopilot]
    base_tm = p.thrust_map
    tm = ThrustMap(
        hover=hover if hover is not None else base_tm.hover,
        slope=thrust_slope if thrust_slope is not None else base_tm.slope,
        tilt_compensation=tilt_compensation if tilt_compensation is not None else base_tm.tilt_compensation,
    )
    model = VehicleModel(a_theta=a_theta, a_phi=a_phi, a_r=a_r, mass=mass)
    if thrust_min >= thrust_max:
        raise click.BadParameter(f"--thrust-min ({thrust_min}) must be below --thrust-max ({thrust_max})")
    limits = ProtectionLimits(
        max_tilt=math.radians(max_tilt_deg), max_yaw_rate=math.radians(max_yaw_rate_deg),
        thrust_min=thrust_min, thrust_max=thrust_max,
    )
    from ..mock.faults import FaultSpec, FaultSpecError

    try:
        FaultSpec.parse(faults)
    except FaultSpecError as err:
        raise click.BadParameter(str(err), param_hint="--faults") from None
    if require_signing and not signing_key_file:
        raise click.BadParameter("--require-signing needs --signing-key-file")
    if params_file is not None and count > 1 and "{sysid}" not in params_file:
        raise click.BadParameter("with --count > 1 the file needs {sysid} (one file per vehicle)",
                                 param_hint="--params-file")
    configs = []
    for i in range(count):
        configs.append(
            MockConfig(
                sysid=sysid + i,
                connection=gcs_url if gcs_url is not None else mock_connection(i, base_port, host, listen),
                home=homes[i] if homes else default_home(i, spacing),
                yaw_enu=math.radians(yaw_enu_deg),
                origin=origin if origin is not None else DEFAULT_ORIGIN,
                autopilot=autopilot, model=model, thrust_map=tm, limits=limits, physics_hz=physics_hz,
                offboard_timeout_s=offboard_timeout, gcs_loss_timeout_s=gcs_loss_timeout, takeoff_alt_m=takeoff_alt,
                climb_speed=climb_speed,
                land_speed=land_speed, yaw_gain=yaw_gain, latency_ms=latency_ms, loss=loss, noise_std=noise,
                gust_std=gust, gust_bound=gust_bound, seed=None if seed is None else seed + i,
                faults=faults, signing_key_file=signing_key_file, require_signing=require_signing,
                params_file=None if params_file is None else params_file.replace("{sysid}", str(sysid + i)),
            )
        )
    stop = threading.Event()
    orphaned = threading.Event()
    _install_signal_handlers(stop)
    if parent_pid is not None:
        _watch_parent(parent_pid, orphaned)
    if count == 1 or in_process:
        _run_threads(configs, stop, orphaned)
    else:
        _run_processes(configs, stop, orphaned)


def _install_signal_handlers(stop: threading.Event) -> None:
    def handler(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def _watch_parent(parent_pid: int, orphaned: threading.Event) -> None:
    """Set ``orphaned`` once ``parent_pid`` is gone (we were re-parented): the vehicles
    then fly their own failsafe and exit once landed (:meth:`MockVehicle.exit_when_landed`),
    so that mocks never outlive the test or station that spawned them, nor vanish mid-air."""

    def watch() -> None:
        while not orphaned.wait(0.5):
            if os.getppid() != parent_pid:
                logging.getLogger("gcs.mock").warning(
                    "parent %d is gone: own failsafe (hold, land), exit once disarmed on the ground", parent_pid)
                orphaned.set()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _run_threads(configs: list[MockConfig], stop: threading.Event, orphaned: threading.Event) -> None:
    from ..mock.server import MockVehicle

    vehicles = [MockVehicle(c) for c in configs]
    try:
        for v in vehicles:
            v.start()
            host, port = v.local_address
            click.echo(f"READY sysid={v.cfg.sysid} connection={v.endpoint} local={host}:{port}")
        sys.stdout.flush()
        dead: set[int] = set()
        while not stop.wait(0.5):
            if orphaned.is_set():
                for v in vehicles:
                    v.exit_when_landed()
                if not any(v.running for v in vehicles):
                    return
                continue
            for v in vehicles:  # one vehicle's end must not take the others down
                if not v.running and v.cfg.sysid not in dead:
                    dead.add(v.cfg.sysid)
                    logging.getLogger("gcs.mock").error("mock sysid %d stopped unexpectedly; the others fly on",
                                                        v.cfg.sysid)
            if len(dead) == len(vehicles):
                raise click.ClickException("every mock vehicle stopped")
    finally:
        for v in vehicles:
            v.stop()
    if dead:
        raise click.ClickException(f"mock sysid(s) {sorted(dead)} had stopped unexpectedly")


def _run_processes(configs: list[MockConfig], stop: threading.Event, orphaned: threading.Event) -> None:
    from ..mock.spawn import MockError, spawn_configs, stop_mocks

    log = logging.getLogger("gcs.mock")
    procs = spawn_configs(configs)
    try:
        for c, p in zip(configs, procs, strict=True):
            click.echo(f"READY sysid={c.sysid} connection={c.connection} pid={p.pid}")
        sys.stdout.flush()
        dead: dict[int, int] = {}
        while not stop.wait(0.5) and not orphaned.is_set():
            for c, p in zip(configs, procs, strict=True):  # one vehicle's end must not take the others down
                if p.poll() is not None and c.sysid not in dead:
                    dead[c.sysid] = p.returncode
                    log.error("mock sysid %d (pid %d) exited with code %d; the others fly on",
                              c.sysid, p.pid, p.returncode)
            if len(dead) == len(procs):
                break
    finally:
        codes = stop_mocks(procs)
        log.info("stopped %d mock process(es), exit codes %s", len(procs), codes)
    if dead:
        raise MockError("mock process(es) exited early: " + ", ".join(f"sysid {s} code {c}" for s, c in dead.items()))


def main() -> None:
    """Run the ``mock`` command as a program (``python -m gcs.cli.mock``, what
    :mod:`gcs.mock.spawn` starts): usage errors exit as click decides, a
    :class:`gcs.errors.GcsError` exits 2."""
    from ..errors import GcsError

    try:
        mock.main(prog_name="gcs mock", standalone_mode=False)
    except click.ClickException as err:
        err.show()
        sys.exit(err.exit_code)
    except click.exceptions.Abort:
        sys.exit(130)
    except GcsError as err:
        click.echo(f"gcs mock: error: {err}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
