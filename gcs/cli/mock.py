"""``gcs mock``: run N mock vehicles (also ``python -m gcs.cli.mock``, as the children run).

The options are those of :class:`gcs.mock.config.MockConfig`'s fields (:data:`SETTINGS`:
flag, range, unit, help and default come from the field) and the fleet's (count, ports,
homes). With ``--count 1`` (or ``--in-process``) the vehicles run in this process, all in
one thread and one loop (:func:`gcs.mock.group.serve_group`); with ``--count N > 1`` each
runs in its own process, started with its whole config as JSON (``python -m gcs.cli.mock
--config-json ...``, see :func:`gcs.mock.spawn.spawn_configs`), and this one supervises
them. ``--config-json`` holds one vehicle's config (a JSON object) or several (a JSON
list: one process serving them all, as :func:`gcs.mock.spawn.spawn_groups` starts it).
Runs until Ctrl-C or SIGTERM, then stops every vehicle and exits 0.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any, TypeVar

import click
from click.core import ParameterSource

from ..mock.config import MockConfig
from ..mock.settings import Entry, SettingError, build, entries
from .params import FiniteRange

_LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"

F = TypeVar("F", bound=Callable[..., Any])

STREAM_GRID_ENV = "GCS_MOCK_STREAM_GRID"
"""Environment variable: "0" leaves the streams of a process's vehicles each at its own
phase (:func:`gcs.mock.group.serve_group` ``align=False``); default: one grid. Inherited by
the mock processes a dry run starts, for measurements (docs/performance.md)."""

SETTINGS: tuple[Entry, ...] = entries(MockConfig)
"""The vehicle settings, each one ``gcs mock`` option (from :class:`MockConfig`'s fields)."""
_BY_PATH = {e.path: e for e in SETTINGS}
_FLEET_FLAGS = {"connection": "--gcs", "home": "--home"}
"""The options of the fields that this command sets per vehicle from fleet options."""


def _flag(path: str) -> str:
    """The option that sets field ``path`` (for messages)."""
    e = _BY_PATH.get(path)
    return e.setting.option if e is not None else _FLEET_FLAGS.get(path, path)


class _Triple(click.ParamType):
    """Three finite numbers ``a,b,c``."""

    name = "triple"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, tuple):
            return value
        parts = [p.strip() for p in str(value).split(",")]
        try:
            vals = tuple(float(p) for p in parts)
        except ValueError:
            self.fail(f"must be three numbers a,b,c, got {value!r}", param, ctx)
        if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
            self.fail(f"must be three finite numbers a,b,c, got {value!r}", param, ctx)
        return vals


def _setting_option(e: Entry) -> Callable[[F], F]:
    """The click option of setting ``e``: its flag, a type that refuses what the field
    does not allow, its help and the field's default (in the option's unit); a setting
    not given on the command line keeps the field's own default."""
    s, kind = e.setting, e.kind
    default = s.to_option(e.default)
    text = s.help if s.default_text is None else f"{s.help} [default: {s.default_text}]"
    shown = s.default_text is None and default is not None and default is not False and default != ""
    kw: dict[str, Any] = {"help": text, "default": default, "metavar": s.metavar, "show_default": shown}
    if kind is bool:
        if "/" in s.flag:
            return click.option(s.name, s.flag, **kw)
        return click.option(s.name, s.flag, is_flag=True, **kw)
    if kind is float:
        t: click.ParamType = FiniteRange(min=s.lo, max=s.hi)
    elif kind is int:
        t = click.IntRange(None if s.lo is None else int(s.lo), None if s.hi is None else int(s.hi))
    elif kind is str:
        t = click.Choice(s.choices) if s.choices else click.Path(dir_okay=False) if s.is_file else click.STRING
    elif kind == tuple[float, float, float]:
        t = _Triple()
    else:
        raise TypeError(f"no option type for {e.path}: {e.type}")
    return click.option(s.name, s.flag, type=t, **kw)


def _settings_options(f: F) -> F:
    """Every :data:`SETTINGS` option, in field order."""
    for e in reversed(SETTINGS):
        f = _setting_option(e)(f)
    return f


def _config(values: dict[str, Any]) -> MockConfig:
    try:
        return build(MockConfig, values)
    except SettingError as err:
        raise click.BadParameter(err.render(_flag)) from None


@click.command("mock", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--count", type=click.IntRange(1, 255), default=1, show_default=True, help="Number of vehicles.")
@click.option(
    "--base-port",
    type=click.IntRange(1, 65535),
    default=14540,
    show_default=True,
    help="Vehicle i uses UDP port base-port + i.",
)
@click.option("--host", default="127.0.0.1", show_default=True, help="Address of the ground station (or to listen on).")
@click.option(
    "--listen",
    is_flag=True,
    help="Vehicles listen (udpin) and the station connects with udpout. Default: vehicles send to "
    "udpout:HOST:PORT and the station listens with udpin:HOST:PORT (as PX4 SITL, MAVSDK).",
)
@click.option(
    "--gcs",
    "gcs_url",
    default=None,
    metavar="URL",
    help="Explicit connection for a single vehicle, e.g. udpout:127.0.0.1:14550 or udpin:0.0.0.0:14560.",
)
@click.option(
    "--home",
    "homes",
    multiple=True,
    type=_Triple(),
    metavar="X,Y,Z",
    help="Start position ENU m about the origin; repeat once per vehicle.",
)
@click.option(
    "--spacing",
    type=FiniteRange(0.0, 1000.0),
    default=2.0,
    show_default=True,
    help="Without --home, vehicle i starts at (i*spacing, 0, 0) ENU m.",
)
@_settings_options
@click.option("--in-process", is_flag=True, help="Run all vehicles in this process, in one thread and one loop.")
@click.option(
    "--config-json",
    default=None,
    metavar="JSON",
    help="One vehicle's every setting as JSON, as its log's \"config\" line shows (what a mock "
    "process started by gcs gets), or a JSON list of such objects (several vehicles served by "
    "this one process); instead of the setting options.",
)
@click.option(
    "--parent-pid",
    type=click.IntRange(1, 2**22),
    default=None,
    hidden=True,
    help="When this process is no longer our parent (the station that spawned us died), fly the "
    "vehicle's own failsafe (hold, land) and exit once disarmed on the ground (set by spawn_mocks).",
)
@click.option(
    "--log-level", type=click.Choice(["DEBUG", "INFO", "WARNING", "ERROR"]), default="INFO", show_default=True
)
@click.pass_context
def mock(ctx: click.Context, /, in_process: bool, parent_pid: int | None, log_level: str, **_: Any) -> None:
    """Run mock MAVLink vehicles that fly the linear model of docs/method.md §2 and behave like PX4 (or ArduPilot).

    Vehicle i sends to udpout:HOST:(BASE_PORT+i); connect the station with
    udpin:HOST:(BASE_PORT+i) (MAVSDK: udpin://HOST:PORT). Prints one line
    "READY sysid=S connection=URL local=HOST:PORT" per vehicle on stdout when it runs.
    """
    logging.basicConfig(level=getattr(logging, log_level), stream=sys.stderr, format=_LOG_FORMAT)
    configs = option_configs(ctx)
    stop = threading.Event()
    orphaned = threading.Event()
    _install_signal_handlers(stop)
    if parent_pid is not None:
        _watch_parent(parent_pid, orphaned)
    if len(configs) == 1 or in_process or ctx.params["config_json"] is not None:
        _run_group(configs, stop, orphaned)
    else:
        _run_processes(configs, stop, orphaned)


def option_configs(ctx: click.Context) -> list[MockConfig]:
    """The vehicles that the parsed options of ``ctx`` (a ``gcs mock`` context) describe:
    one per ``--count``, or those of ``--config-json``. Raises click errors naming the
    option (exit 2)."""
    p = ctx.params
    if p["config_json"] is not None:
        return _from_json(ctx, p["config_json"])
    given = {
        e.path: e.setting.to_field(p[e.setting.name])
        for e in SETTINGS
        if ctx.get_parameter_source(e.setting.name) is not ParameterSource.DEFAULT
    }
    return _fleet(
        p["count"], p["base_port"], p["host"], p["listen"], p["gcs_url"], list(p["homes"]), p["spacing"], given
    )


def _from_json(ctx: click.Context, text: str) -> list[MockConfig]:
    """The vehicles of ``--config-json`` (one object, or a list), which no other vehicle
    option may join."""
    mixed = [
        p.opts[0]
        for p in ctx.command.params
        if isinstance(p, click.Option)
        and p.name not in ("config_json", "parent_pid", "log_level")
        and p.name is not None
        and ctx.get_parameter_source(p.name) is not ParameterSource.DEFAULT
    ]
    if mixed:
        raise click.UsageError(f"--config-json holds every setting of one vehicle: do not combine it with {mixed[0]}")
    try:
        return MockConfig.many_from_json(text)
    except SettingError as err:
        raise click.BadParameter(str(err), param_hint="--config-json") from None


def _fleet(
    count: int,
    base_port: int,
    host: str,
    listen: bool,
    gcs_url: str | None,
    homes: list[tuple[float, float, float]],
    spacing: float,
    given: dict[str, Any],
) -> list[MockConfig]:
    """The ``count`` vehicles of the options: vehicle i with sysid + i, seed + i, its own
    port, home and parameter file; every other setting as given."""
    if homes and len(homes) != count:
        raise click.BadParameter(f"give --home once per vehicle ({count}) or not at all, got {len(homes)}")
    if gcs_url is not None and count != 1:
        raise click.BadParameter("--gcs names one connection: use it with --count 1")
    sysid = given.get("sysid", _BY_PATH["sysid"].default)
    if sysid + count - 1 > 255:
        raise click.BadParameter(f"sysids {sysid}..{sysid + count - 1} exceed 255", param_hint="--sysid")
    seed, seed_hi = given.get("seed"), _BY_PATH["seed"].setting.hi
    if seed is not None and seed_hi is not None and seed + count - 1 > seed_hi:
        raise click.BadParameter(f"seeds {seed}..{seed + count - 1} exceed {int(seed_hi)}", param_hint="--seed")
    if base_port + count - 1 > 65535:
        raise click.BadParameter(f"ports {base_port}..{base_port + count - 1} exceed 65535", param_hint="--base-port")
    params_file = given.get("params_file")
    if params_file is not None and count > 1 and "{sysid}" not in params_file:
        raise click.BadParameter(
            "with --count > 1 the file needs {sysid} (one file per vehicle)", param_hint="--params-file"
        )
    # imported here so that `gcs --help` does not pay for them (a mock never loads the schema, gcs.mission)
    from ..connections import connection_problem
    from ..mock.spawn import default_home, mock_connection

    url = gcs_url if gcs_url is not None else mock_connection(0, base_port, host, listen)
    problem = connection_problem(url) if url != "mock" else "not a connection string"
    if problem:
        raise click.BadParameter(f"{url!r}: {problem}", param_hint="--gcs" if gcs_url is not None else "--host")
    configs = []
    for i in range(count):
        values = dict(
            given,
            sysid=sysid + i,
            connection=gcs_url if gcs_url is not None else mock_connection(i, base_port, host, listen),
            home=homes[i] if homes else default_home(i, spacing),
        )
        if seed is not None:
            values["seed"] = seed + i
        if params_file is not None:
            values["params_file"] = params_file.replace("{sysid}", str(sysid + i))
        configs.append(_config(values))
    return configs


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
                    "parent %d is gone: own failsafe (hold, land), exit once disarmed on the ground", parent_pid
                )
                orphaned.set()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _run_group(configs: list[MockConfig], stop: threading.Event, orphaned: threading.Event) -> None:
    """Serve ``configs`` in this thread, in one loop (:func:`gcs.mock.group.serve_group`),
    until ``stop`` (a signal), or until every vehicle has landed once ``orphaned``. A
    vehicle that fails is logged and left out, the others fly on; this then ends with an
    error (exit 1) once stopped, at once if no vehicle is left."""
    from ..mock.group import serve_group
    from ..mock.server import MockVehicle

    log = logging.getLogger("gcs.mock")
    vehicles: list[MockVehicle] = []
    try:
        for c in configs:
            vehicles.append(MockVehicle(c))
    except BaseException:
        for v in vehicles:
            v.close()
        raise
    for c in configs:  # the whole config as run: what a parent sent arrives unchanged (tested)
        log.info("sysid %d config %s", c.sysid, c.to_json())

    def ready(v: MockVehicle) -> None:
        host, port = v.local_address
        click.echo(f"READY sysid={v.cfg.sysid} connection={v.endpoint} local={host}:{port}")

    align = os.environ.get(STREAM_GRID_ENV, "1") != "0"
    failed = serve_group(vehicles, stop, orphaned, align=align, on_ready=ready)
    if failed and len(failed) == len(vehicles):
        raise click.ClickException("every mock vehicle stopped")
    if failed:
        raise click.ClickException(f"mock sysid(s) {sorted(failed)} had stopped unexpectedly")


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
                    log.error(
                        "mock sysid %d (pid %d) exited with code %d; the others fly on", c.sysid, p.pid, p.returncode
                    )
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
