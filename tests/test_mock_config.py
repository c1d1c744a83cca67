"""The mock's configuration, written once (gcs/mock/config.py): the ``gcs mock`` options
are made from MockConfig's fields, and a config reaches a mock process whole as JSON.

Round trips end to end: the options of ``gcs mock --count N`` and the settings a dry run
gives its mocks (mission, ``extra``, ``per_vehicle``) arrive in each child process
unchanged (each child logs the config it runs); a serialized form with an unknown or
invalid field is refused naming the field, by the codec and by a real child (exit 2).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import click
import pytest
from hypothesis import given, settings, strategies as st

from gcs.cli.mock import SETTINGS, mock, option_configs
from gcs.mock.config import DEFAULT_ORIGIN, MockConfig
from gcs.mock.modes import PERSONALITIES
from gcs.mock.settings import Entry, SettingError, build, entries, from_json, to_json
from gcs.model import VehicleModel
from gcs.protection import ProtectionLimits, ThrustMap

ROOT = Path(__file__).resolve().parents[1]
WAYPOINTS = ROOT / "missions" / "waypoints.yaml"
CONFIG_LINE = re.compile(r"gcs\.mock INFO sysid (\d+) config (\{.*\})$")

DOCUMENTED_OPTIONS = {  # `gcs mock` options before the settings were derived: every one must stay
    "--count",
    "--base-port",
    "--host",
    "--listen",
    "--gcs",
    "--sysid",
    "--home",
    "--spacing",
    "--yaw-enu-deg",
    "--origin",
    "--autopilot",
    "--hover",
    "--thrust-slope",
    "--tilt-compensation",
    "--no-tilt-compensation",
    "--a-theta",
    "--a-phi",
    "--a-r",
    "--mass",
    "--max-tilt-deg",
    "--max-yaw-rate-deg",
    "--thrust-min",
    "--thrust-max",
    "--yaw-gain",
    "--physics-hz",
    "--offboard-timeout",
    "--gcs-loss-timeout",
    "--takeoff-alt",
    "--climb-speed",
    "--land-speed",
    "--latency-ms",
    "--loss",
    "--noise",
    "--gust",
    "--gust-bound",
    "--seed",
    "--faults",
    "--signing-key-file",
    "--require-signing",
    "--params-file",
    "--in-process",
    "--parent-pid",
    "--log-level",
}


def _configs(*args: str) -> list[MockConfig]:
    """What ``gcs mock ARGS`` would run, parsed by the command itself (nothing started)."""
    return option_configs(mock.make_context("mock", list(args)))


def _logged(text: str) -> dict[int, MockConfig]:
    """The configs the mock processes logged, by sysid."""
    out = {}
    for line in text.splitlines():
        m = CONFIG_LINE.search(line)
        if m:
            out[int(m.group(1))] = MockConfig.from_json(m.group(2))
    return out


def _free_ports(n: int) -> int:
    """A base port with ``n`` consecutive UDP ports free on 127.0.0.1 right now."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        socks = []
        try:
            for i in range(n):
                t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(t)
                t.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
    raise RuntimeError(f"no {n} consecutive free UDP ports")


# -- one description -------------------------------------------------------------------------


def test_every_field_is_an_option_or_set_by_the_fleet_options() -> None:
    paths = {e.path for e in SETTINGS}
    fleet = {"connection", "home"}  # --gcs / --host / --base-port / --listen, --home / --spacing
    for f in dataclasses.fields(MockConfig):
        nested = [p for p in paths if p.startswith(f.name + ".")]
        assert f.name in paths or nested or f.name in fleet, f"MockConfig.{f.name} has no gcs mock option"
    opts = {o for p in mock.params for o in (*p.opts, *p.secondary_opts)}
    assert DOCUMENTED_OPTIONS <= opts, sorted(DOCUMENTED_OPTIONS - opts)
    for e in SETTINGS:
        assert e.setting.help and e.setting.option in opts, e.path


def test_the_options_defaults_are_the_fields_defaults() -> None:
    """No option restates a default: a vehicle given nothing is MockConfig() itself."""
    [cfg] = _configs("--gcs", "udpin:127.0.0.1:14999")
    assert cfg == MockConfig(connection="udpin:127.0.0.1:14999")
    by_flag = {p.opts[0]: p for p in mock.params}
    for e in SETTINGS:
        shown = by_flag[e.setting.option].default
        if e.default is not None and e.setting.default_text is None:
            assert e.setting.to_field(shown) == e.default, e.path  # what --help shows is what runs
    # a default that depends on the autopilot is the autopilot's own, and --help says so
    for name, p in PERSONALITIES.items():
        [c] = _configs("--autopilot", name, "--hover", "0.42")
        assert c.effective_thrust_map == dataclasses.replace(p.thrust_map, hover=0.42)
        assert c.effective_offboard_timeout == p.offboard_timeout_s
        assert f"{name} {p.thrust_map.hover:g}" in by_flag["--hover"].help


def test_options_build_the_fleet_per_vehicle() -> None:
    cfgs = _configs(
        "--count",
        "3",
        "--base-port",
        "15000",
        "--sysid",
        "40",
        "--spacing",
        "4",
        "--seed",
        "9",
        "--params-file",
        "p{sysid}.json",
        "--yaw-enu-deg",
        "30",
        "--max-tilt-deg",
        "25",
        "--a-r",
        "4.5",
        "--autopilot",
        "ardupilot",
        "--no-tilt-compensation",
        "--origin",
        "46.5,7.25,510",
        "--gcs-loss-timeout",
        "0",
        "--require-signing",
        "--signing-key-file",
        "k.key",
    )
    tm = dataclasses.replace(PERSONALITIES["ardupilot"].thrust_map, tilt_compensation=False)
    want = [
        MockConfig(
            sysid=40 + i,
            connection=f"udpout:127.0.0.1:{15000 + i}",
            home=(4.0 * i, 0.0, 0.0),
            seed=9 + i,
            params_file=f"p{40 + i}.json",
            yaw_enu=math.radians(30.0),
            limits=ProtectionLimits(max_tilt=math.radians(25.0)),
            model=VehicleModel(a_r=4.5),
            autopilot="ardupilot",
            thrust_map=tm,
            origin=(46.5, 7.25, 510.0),
            gcs_loss_timeout_s=0.0,
            require_signing=True,
            signing_key_file="k.key",
        )
        for i in range(3)
    ]
    assert cfgs == want


def test_build_sets_one_field_of_a_nested_object_or_refuses_naming_it() -> None:
    c = build(
        MockConfig,
        {"model": VehicleModel(a_r=4.0), "model.a_theta": 8.0, "thrust_map.hover": 0.3, "autopilot": "ardupilot"},
    )
    assert c.model == VehicleModel(a_theta=8.0, a_r=4.0)  # the whole object given, one field replaced
    assert c.thrust_map == dataclasses.replace(PERSONALITIES["ardupilot"].thrust_map, hover=0.3)
    with pytest.raises(SettingError, match="unknown setting model.g"):  # not a setting of the model
        build(MockConfig, {"model.g": 9.7})
    with pytest.raises(SettingError, match="unknown setting latency"):
        build(MockConfig, {"latency": 20.0})
    with pytest.raises(SettingError) as info:
        build(MockConfig, {"limits.thrust_min": 0.7, "limits.thrust_max": 0.6})
    assert info.value.fields == ("limits.thrust_min", "limits.thrust_max")
    assert info.value.render(lambda f: f.upper()).startswith("LIMITS.THRUST_MIN, LIMITS.THRUST_MAX: need 0 <=")


def _cli_values(e: Entry) -> st.SearchStrategy[str]:
    """Option values setting ``e`` allows, as typed on the command line."""
    s, kind = e.setting, e.kind
    if kind is float:
        return st.floats(s.lo, s.hi, allow_nan=False).map(repr)
    if kind is int:
        return st.integers(int(s.lo or 0), int(s.hi or 1000)).map(str)
    if s.choices:
        return st.sampled_from(s.choices)
    if kind == tuple[float, float, float]:
        return st.tuples(st.floats(-90, 90), st.floats(-180, 180), st.floats(-500, 9000)).map(
            lambda t: ",".join(repr(v) for v in t)
        )
    if e.path == "faults":
        return st.sampled_from(["", "dup=0.25", "jitter_ms=40,reorder=0.1"])
    return st.sampled_from(["a.key", "dir/{sysid}.json"])


@settings(max_examples=150, deadline=None)
@given(data=st.data(), count=st.integers(1, 3))
def test_any_option_values_reach_the_config_and_its_json_unchanged(data: st.DataObject, count: int) -> None:
    chosen = data.draw(
        st.lists(st.sampled_from([e for e in SETTINGS if e.kind is not bool]), unique=True, max_size=12),
        label="settings",
    )
    args: list[str] = ["--count", str(count)]
    typed: dict[str, str] = {}
    for e in chosen:
        typed[e.path] = data.draw(_cli_values(e), label=e.setting.option)
        args += [e.setting.option, typed[e.path]]
    for e in SETTINGS:
        if e.kind is bool and data.draw(st.booleans(), label=e.setting.option):
            args.append(e.setting.option)
            typed[e.path] = "true"
    if "limits.thrust_min" in typed and "limits.thrust_max" in typed:
        args += ["--thrust-max", "1.0", "--thrust-min", "0.0"]  # the later option wins: a valid pair
        typed["limits.thrust_min"], typed["limits.thrust_max"] = "0.0", "1.0"
    if "require_signing" in typed:
        args += ["--signing-key-file", "a.key"]
        typed["signing_key_file"] = "a.key"
    if "params_file" in typed:
        typed["params_file"] = "dir/{sysid}.json"
        args += ["--params-file", "dir/{sysid}.json"]
    try:
        cfgs = _configs(*args)
    except click.BadParameter as err:  # only a check across options or vehicles may refuse, naming them
        msg = err.format_message()
        assert re.search(r"--(origin|sysid|seed|thrust-min|thrust-max)", msg), msg
        return
    assert len(cfgs) == count
    for i, c in enumerate(cfgs):
        assert MockConfig.from_json(c.to_json()) == c
        for e in chosen:
            value = c
            for part in e.path.split("."):
                value = getattr(value, part)
            text = typed[e.path]
            if e.kind is float:
                assert value == e.setting.to_field(float(text)), e.path  # bit for bit
            elif e.kind is int:
                assert value == int(text) + (i if e.path in ("sysid", "seed") else 0), e.path
            elif e.kind is str and e.path != "params_file":
                assert value == text, e.path


# -- the serialized form ---------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_any_valid_config_survives_its_json_form_bit_for_bit(data: st.DataObject) -> None:
    values = {}
    for e in entries(MockConfig):
        if not data.draw(st.booleans()):
            continue
        s, kind = e.setting, e.kind
        if kind is float:
            lo, hi = s.to_field(s.lo), s.to_field(s.hi)
            values[e.path] = data.draw(st.floats(lo, hi, allow_nan=False), label=e.path)
        elif kind is int:
            values[e.path] = data.draw(st.integers(int(s.lo), int(s.hi)), label=e.path)
        elif kind is bool:
            values[e.path] = data.draw(st.booleans(), label=e.path)
        elif s.choices:
            values[e.path] = data.draw(st.sampled_from(s.choices), label=e.path)
    values["home"] = data.draw(st.tuples(*[st.floats(-1e6, 1e6)] * 3), label="home")
    if values.get("require_signing"):
        values["signing_key_file"] = "fleet.key"
    lim = ("limits.thrust_min", "limits.thrust_max")
    if values.get(lim[0], 0.0) >= values.get(lim[1], 1.0):
        values.pop(lim[0], None)
        values.pop(lim[1], None)
    cfg = build(MockConfig, values)
    text = cfg.to_json()
    back = MockConfig.from_json(text)
    assert back == cfg and back.to_json() == text
    assert json.loads(text).keys() == {f.name for f in dataclasses.fields(MockConfig)}


BAD_FORMS = [
    ({"bogus": 1}, "unknown field bogus"),
    ({"model": {"a_theta": 8.0, "delay": 0.1}}, "unknown field model.delay"),
    ({"thrust_map": {"hover": 0.4, "slope": None, "tilt": True}}, "unknown field thrust_map.tilt"),
    ({"loss": 1.5}, "loss must be in [0, 0.99], got 1.5"),
    ({"physics_hz": 5}, "physics_hz must be in [10, 2000]"),
    ({"yaw_enu": 7.0}, "yaw_enu must be in [-360, 360] deg, got 7.0 rad"),
    ({"limits": {"max_tilt": 1.56}}, "limits.max_tilt must be in [1, 89] deg"),
    ({"limits": {"thrust_min": 0.6, "thrust_max": 0.5}}, "limits: need 0 <= thrust_min < thrust_max"),
    ({"model": {"mass": "heavy"}}, "model.mass must be a number, got 'heavy'"),
    ({"model": {"mass": 1000.0}}, "model.mass must be in [0.001, 100]"),
    ({"sysid": 2.0}, "sysid must be an integer, got 2.0"),
    ({"sysid": True}, "sysid must be an integer, got True"),
    ({"sysid": 256}, "sysid must be in [1, 255], got 256"),
    ({"sysid": None}, "sysid must not be null"),
    ({"require_signing": 1}, "require_signing must be true or false, got 1"),
    ({"require_signing": True}, "require_signing needs signing_key_file"),
    ({"home": [1.0, 2.0]}, "home must be a list of 3 values"),
    ({"home": [1.0, "x", 0.0]}, "home[1] must be a number"),
    ({"origin": [95.0, 8.0, 400.0]}, "origin: latitude must be in [-90, 90]"),
    ({"autopilot": "betaflight"}, "autopilot must be one of px4, ardupilot, got 'betaflight'"),
    ({"faults": "dup=2"}, "faults: "),
    ({"thrust_map": 0.5}, "thrust_map must be an object, got 0.5"),
    ({"seed": 10**30}, "seed must be in [0, 4294967295]"),
    ({"gust_std": 10**400}, "gust_std must be finite"),
]


@pytest.mark.parametrize("form,needle", BAD_FORMS, ids=[n[:40] for _, n in BAD_FORMS])
def test_an_unknown_or_invalid_field_is_refused_naming_it(form: dict, needle: str) -> None:
    with pytest.raises(SettingError) as info:
        MockConfig.from_json(json.dumps(form))
    assert needle in str(info.value)


@pytest.mark.parametrize(
    "text,needle",
    [
        ('{"yaw_enu": NaN}', "yaw_enu must be finite"),
        ('{"latency_ms": Infinity}', "latency_ms must be finite"),
        ("[1, 2]", "must be a JSON object"),
        ('{"sysid": 3', "not valid JSON"),
        ("", "not valid JSON"),
        ("[" * 100000, "not valid JSON"),
    ],
)
def test_what_is_not_a_config_is_refused(text: str, needle: str) -> None:
    with pytest.raises(SettingError, match=re.escape(needle)):
        MockConfig.from_json(text)


def test_a_python_caller_is_held_to_the_same_ranges() -> None:
    with pytest.raises(SettingError, match=r"latency_ms must be in \[0, 5000\], got -1"):
        MockConfig(latency_ms=-1.0)
    with pytest.raises(SettingError, match=r"model.a_r must be in \[0.01, 1000\]"):
        MockConfig(model=VehicleModel(a_r=0.0))
    with pytest.raises(SettingError, match=r"thrust_map.hover must be in \[0.01, 0.99\]"):
        MockConfig(thrust_map=ThrustMap(hover=1.2))
    with pytest.raises(SettingError, match="home must be three finite numbers"):
        MockConfig(home=(0.0, math.nan, 0.0))
    assert to_json(MockConfig(origin=DEFAULT_ORIGIN)) == MockConfig().to_json()
    assert from_json(MockConfig, "{}") == MockConfig()


# -- what a child process receives -----------------------------------------------------------


def _run_until_ready(cmd: list[str], n: int, timeout: float = 60.0) -> tuple[list[str], str, int]:
    """Start ``cmd``, read ``n`` READY lines, SIGTERM it; (READY lines, stderr, exit code)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline() for _ in range(n)]
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return lines, err, proc.returncode


@pytest.mark.slow
def test_gcs_mock_count_n_children_run_the_options_unchanged() -> None:
    """`gcs mock --count 2 ...`: each child process logs the config it runs; it is the
    one the options describe, bit for bit (floats that decimal text does not hold exactly
    included), and what this test expects from the options alone."""
    base = _free_ports(2)
    args = [
        "--count",
        "2",
        "--base-port",
        str(base),
        "--listen",
        "--sysid",
        "21",
        "--spacing",
        "3",
        "--yaw-enu-deg",
        "33.3",
        "--autopilot",
        "ardupilot",
        "--hover",
        "0.41",
        "--no-tilt-compensation",
        "--a-theta",
        "7.5",
        "--mass",
        "0.031",
        "--max-tilt-deg",
        "30",
        "--latency-ms",
        "12.5",
        "--seed",
        "5",
        "--faults",
        "dup=0.05",
        "--origin",
        "46.1,7.2,500",
        "--offboard-timeout",
        "2.5",
        "--physics-hz",
        "250",
    ]
    lines, err, code = _run_until_ready([sys.executable, "-m", "gcs", "mock", *args], 2)
    assert all(ln.startswith("READY sysid=") for ln in lines), (lines, err[-2000:])
    assert code == 0, err[-2000:]
    tm = dataclasses.replace(PERSONALITIES["ardupilot"].thrust_map, hover=0.41, tilt_compensation=False)
    want = {
        21 + i: MockConfig(
            sysid=21 + i,
            connection=f"udpin:127.0.0.1:{base + i}",
            home=(3.0 * i, 0.0, 0.0),
            yaw_enu=math.radians(33.3),
            origin=(46.1, 7.2, 500.0),
            autopilot="ardupilot",
            model=VehicleModel(a_theta=7.5, mass=0.031),
            thrust_map=tm,
            limits=ProtectionLimits(max_tilt=math.radians(30.0)),
            latency_ms=12.5,
            seed=5 + i,
            faults="dup=0.05",
            offboard_timeout_s=2.5,
            physics_hz=250.0,
        )
        for i in range(2)
    }
    assert _logged(err) == want
    assert want == {c.sysid: c for c in _configs(*args)}


@pytest.mark.slow
def test_dry_run_mocks_run_the_mission_extra_and_per_vehicle_settings_unchanged(tmp_path: Path) -> None:
    """`gcs fly --dry-run`'s mocks (start_dry_run): the mission's model, thrust map, limits,
    origin and heading, ``extra`` for all and ``per_vehicle`` for one arrive in each
    mock process unchanged."""
    from gcs.mission import load_mission
    from gcs.station.dryrun import start_dry_run

    m = load_mission(WAYPOINTS).with_updates(
        {
            "vehicle_defaults": {
                "model": {"a_theta": 7.25, "mass": 0.031},
                "thrust": {"hover": 0.45, "slope": 20.5, "tilt_compensation": False},
                "protection": {"max_tilt_deg": 33.3, "thrust_max": 0.9},
            },
            "origin": {"lat": 45.5, "lon": -73.25, "alt": 30.0},
            "path": {"heading_deg": 20.0},
        }
    )
    log = tmp_path / "mocks.log"
    extra = {"latency_ms": 12.5, "faults": "dup=0.05", "gcs_loss_timeout_s": 3.0}
    per_vehicle = {2: {"yaw_enu": 0.1 + 0.2, "seed": 11, "home": (1.0 / 3.0, -2.0, 0.0), "model.a_r": 4.0}}
    dry = start_dry_run(m, extra=extra, per_vehicle=per_vehicle, log_file=log)
    try:
        assert len(dry.configs) == m.n
    finally:
        codes = dry.stop()
    assert codes == [0] * m.n
    got = _logged(log.read_text())
    assert got == {c.sysid: c for c in dry.configs}
    two = got[next(v.system_id for v in m.vehicles() if v.id == 2)]
    for c in got.values():
        assert c.model == VehicleModel(a_theta=7.25, a_phi=10.0, a_r=4.0 if c.sysid == two.sysid else 5.0, mass=0.031)
        assert c.thrust_map == ThrustMap(hover=0.45, slope=20.5, tilt_compensation=False)
        assert c.limits == m.protection_limits()[0] and c.limits.max_tilt == math.radians(33.3)
        assert c.limits.thrust_max == 0.9
        assert (c.origin, c.latency_ms, c.faults, c.gcs_loss_timeout_s) == ((45.5, -73.25, 30.0), 12.5, "dup=0.05", 3.0)
    assert (two.yaw_enu, two.seed, two.home) == (0.1 + 0.2, 11, (1.0 / 3.0, -2.0, 0.0))
    assert all(c.yaw_enu == math.radians(20.0) for s, c in got.items() if s != two.sysid)


@pytest.mark.slow
@pytest.mark.xdist_group("flights-1")
def test_gcs_fly_dry_run_mocks_run_the_missions_vehicle_settings(tmp_path: Path) -> None:
    """`gcs fly MISSION --dry-run`: the mission's vehicle settings reach each mock process
    (its log, mocks.log, shows the config each runs); stopped with Ctrl-C once all run."""
    from flights import finish, start_gcs, write_mission

    from gcs.mission import load_mission

    mission = write_mission(
        tmp_path,
        {
            "vehicle_defaults": {
                "model": {"a_theta": 7.25, "a_r": 4.5},
                "thrust": {"hover": 0.45, "tilt_compensation": False},
                "protection": {"max_tilt_deg": 33.3, "max_yaw_rate_deg_s": 200.0},
            },
            "origin": {"lat": -33.9, "lon": 151.2, "alt": 40.0},
            "path": {"heading_deg": -30.0},
        },
    )
    m = load_mission(mission)
    out = tmp_path / "flight"
    p = start_gcs("fly", str(mission), "--dry-run", "--out", str(out), cwd=tmp_path)
    got: dict[int, MockConfig] = {}
    try:
        deadline = time.monotonic() + 120
        while len(got) < m.n and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.5)
            if (out / "mocks.log").exists():
                got = _logged((out / "mocks.log").read_text())
        p.send_signal(signal.SIGINT)
        code, text = finish(p, 90)
    finally:
        p.kill()
    assert sorted(got) == sorted(v.system_id for v in m.vehicles()), text[-3000:]
    assert code == 3 and "signal SIGINT" in text, text[-3000:]  # aborted before the hand-over, on the ground
    for c in got.values():
        assert c.model == VehicleModel(a_theta=7.25, a_r=4.5)
        assert c.thrust_map == ThrustMap(hover=0.45, slope=None, tilt_compensation=False)
        assert c.limits == ProtectionLimits(max_tilt=math.radians(33.3), max_yaw_rate=math.radians(200.0))
        assert (c.origin, c.yaw_enu) == ((-33.9, 151.2, 40.0), math.radians(-30.0))
        assert c.connection.startswith("udpout:127.0.0.1:") and c.autopilot == "px4"


@pytest.mark.slow
@pytest.mark.parametrize(
    "form,needle",
    [
        ('{"sysid": 3, "bogus": 1}', "unknown field bogus"),
        ('{"model": {"mass": -1.0}}', "model.mass must be in [0.001, 100], got -1.0"),
        ('{"limits": {"max_tilt": "wide"}}', "limits.max_tilt must be a number"),
        ("sysid=3", "not valid JSON"),
    ],
)
def test_a_child_refuses_a_bad_serialized_config_with_exit_2(form: str, needle: str) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "gcs.cli.mock", "--config-json", form],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert p.returncode == 2, p.stderr
    assert "--config-json" in p.stderr and needle in p.stderr, p.stderr
    assert "READY" not in p.stdout and "Traceback" not in p.stderr


@pytest.mark.slow
def test_config_json_runs_alone() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "gcs.cli.mock", "--config-json", "{}", "--latency-ms", "5"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert p.returncode == 2 and "do not combine it with --latency-ms" in p.stderr, p.stderr
