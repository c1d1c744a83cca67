"""Every bad input gets one clear error (file or option, field, allowed range), exit
code 2 and no traceback; never a hang or a memory blow-up.

The bulk runs in-process through the validation functions themselves (the mission
loader, the click option types via ``make_context``, which parses a command line
without running it, the ``--set`` parser, the summary.json check); a representative
sample runs the real ``gcs`` command in a subprocess under a memory limit
(RLIMIT_AS) and a timeout (marked slow).
"""

from __future__ import annotations

import copy
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import click
import pytest
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

from gcs.cli.main import cli
from gcs.cli.params import FiniteRange, ensure_writable_dir
from gcs.cli.replay import check_summary, parse_sets
from gcs.errors import GcsError, MissionError, PlanError
from gcs.mission import MAX_FILE_BYTES, field_bounds, load_mission

ROOT = Path(__file__).resolve().parents[1]
WAYPOINTS = ROOT / "missions" / "waypoints.yaml"
PAPER = ROOT / "missions" / "paper.yaml"
VALID_TEXT = WAYPOINTS.read_text(encoding="utf-8")
VALID = yaml.safe_load(VALID_TEXT)
FUZZ = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)


def _write(tmp: Path, data: Any, name: str = "m.yaml") -> Path:
    f = tmp / name
    f.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return f


def _mutated(path: tuple, value: Any) -> dict:
    d = copy.deepcopy(VALID)
    node = d
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return d


def _dotted(loc: tuple) -> str:
    return ".".join(f"[{p}]" if isinstance(p, int) else str(p) for p in loc).replace(".[", "[")


def _load_error(f: Path) -> str | None:
    """The MissionError message of loading ``f`` (None if it loads); any other exception fails the test."""
    try:
        load_mission(f)
    except MissionError as err:
        msg = str(err)
        assert msg.startswith(f"{f}"), msg
        assert "Traceback" not in msg
        return msg
    return None


# -- mission file text: every failure is a MissionError naming the file ---------------------

YAML_CASES = {
    "impossible timestamp": (VALID_TEXT.replace("name: waypoints", "name: 2001-02-30"), "line 21"),
    "5000-digit integer": (VALID_TEXT.replace("q: 5", "q: " + "9" * 5000), "a value cannot be read"),
    "python tag": ("!!python/object/apply:os.system ['true']\n", "not valid YAML"),
    "bad base64": ("name: !!binary 'zz%%'\n", "not valid YAML"),
    "deep lists": ("[" * 20000 + "]" * 20000, "nested"),
    "deep mappings": ("{a: " * 3000 + "1" + "}" * 3000, "nested"),
    "billion laughs": (
        "a: &a [x,x,x,x,x,x,x,x,x,x]\n"
        + "".join(f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n" for p, c in zip("abcdefg", "bcdefgh", strict=True)),
        "aliases",
    ),
    "self reference": ("name: x\nteam: &t {offsets: *t}\n", "refers to itself"),
    "duplicate key": (VALID_TEXT.replace("  speed: 0.25\n", "  speed: 0.25\n  speed: 20\n"), "duplicate key"),
    "NUL bytes": ("name: \x00\x01", "not valid YAML"),
    "empty": ("", "mapping at the top level"),
    "a list": ("[1, 2, 3]\n", "mapping at the top level"),
    "a number": ("42\n", "mapping at the top level"),
    "integer keys": ("1: 2\n", "[1]: Keys should be strings"),
}


@pytest.mark.parametrize("text,needle", YAML_CASES.values(), ids=list(YAML_CASES))
def test_bad_yaml_is_one_clear_mission_error(tmp_path: Path, text: str, needle: str) -> None:
    t = time.process_time()  # CPU time: the bound is on the work (no runaway), not the machine's load
    msg = _load_error(_write(tmp_path, text))
    assert msg is not None and needle in msg, msg
    assert len(msg) < 2000
    assert time.process_time() - t < 10


def test_binary_garbage_huge_files_and_folders(tmp_path: Path) -> None:
    f = tmp_path / "bin.yaml"
    f.write_bytes(bytes(range(256)) * 10)
    assert "UTF-8" in _load_error(f)
    big = tmp_path / "big.yaml"
    big.write_bytes(b"# x\n" * (MAX_FILE_BYTES // 4 + 1))
    assert "larger than" in _load_error(big)
    assert "is a folder" in _load_error(tmp_path)


@FUZZ
@given(data=st.one_of(st.binary(max_size=400), st.text(max_size=400)))
def test_random_bytes_and_text_never_escape_as_another_exception(tmp_path: Path, data: bytes | str) -> None:
    f = tmp_path / "fuzz.yaml"
    f.write_bytes(data if isinstance(data, bytes) else data.encode("utf-8"))
    assert _load_error(f) is not None  # nothing this short is a mission


@FUZZ
@given(
    pos=st.integers(0, len(VALID_TEXT)),
    cut=st.integers(0, 40),
    junk=st.text(alphabet=st.sampled_from(list("{}[]:,-&*!|>'\"#%@` \n\t0123456789.eE+x~")), max_size=12),
)
def test_edited_mission_text_is_valid_or_a_mission_error(tmp_path: Path, pos: int, cut: int, junk: str) -> None:
    """Characters cut and YAML syntax spliced in anywhere: the file loads (then it is a
    valid mission) or fails with one MissionError, in bounded time."""
    text = VALID_TEXT[:pos] + junk + VALID_TEXT[pos + cut :]
    t = time.perf_counter()
    _load_error(_write(tmp_path, text))
    assert time.perf_counter() - t < 10


# -- mission structure: numbers the numerics cannot take are refused by range -----------------


def _numeric_nodes(data: Any, at: tuple = ()) -> list[tuple]:
    out = []
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for k, v in items:
        if isinstance(v, bool):
            continue
        if isinstance(v, int | float):
            out.append(at + (k,))
        out.extend(_numeric_nodes(v, at + (k,)))
    return out


NUMERIC = [loc for loc in _numeric_nodes(VALID) if loc[0] not in ("vehicles",) or loc[2] != "id"]
EXTREME = st.one_of(
    st.sampled_from([math.inf, -math.inf, math.nan, 1e308, -1e308, 1e-300, -1e-300, 0.0, 1e12, -1e12, 10**30]),
    st.floats(allow_nan=True, allow_infinity=True),
)


def _within(b: dict, v: float) -> bool:
    return (
        math.isfinite(v)
        and ("gt" not in b or v > b["gt"])
        and ("ge" not in b or v >= b["ge"])
        and ("lt" not in b or v < b["lt"])
        and ("le" not in b or v <= b["le"])
    )


def test_every_number_of_the_schema_has_a_finite_range() -> None:
    missing = [
        _dotted(loc)
        for loc in NUMERIC
        if not ({"gt", "ge"} & set(field_bounds(loc)) and {"lt", "le"} & set(field_bounds(loc)))
    ]
    assert not missing, f"no lower and upper bound: {missing}"


@pytest.mark.slow
@FUZZ
@given(loc=st.sampled_from(NUMERIC), value=EXTREME)
def test_extreme_numbers_are_refused_naming_the_field_and_its_range(tmp_path: Path, loc: tuple, value: float) -> None:
    msg = _load_error(_write(tmp_path, _mutated(loc, value)))
    b = field_bounds(loc)
    if not _within(b, float(value)):
        assert msg is not None, f"{_dotted(loc)} = {value!r} was accepted"
        line = next(ln for ln in msg.splitlines() if ln.strip().startswith(_dotted(loc) + ":"))
        assert "allowed:" in line or "greater" in line or "less" in line, line


def test_the_mission_must_outlast_tatd_start(tmp_path: Path) -> None:
    msg = _load_error(_write(tmp_path, _mutated(("controller", "tatd_start_s"), 600)))
    assert "controller.tatd_start_s: 600 s is not shorter than the mission (41.07 s" in msg


def test_a_plan_too_large_is_refused_with_its_figures_before_allocating(tmp_path: Path) -> None:
    d = _mutated(("controller", "command_rate_hz"), 2000)
    d["path"]["speed"], d["path"]["hold_s"] = 0.01, 600
    t = time.perf_counter()
    msg = _load_error(_write(tmp_path, d))
    assert time.perf_counter() - t < 5
    line = next(ln for ln in msg.splitlines() if "controller.command_rate_hz:" in ln)
    assert "command ticks x 5 drones" in line and "GiB" in line and "path.speed" in line


def test_the_planner_refuses_an_oversized_override_too() -> None:
    from gcs.planning import build_plan

    m = load_mission(WAYPOINTS).with_updates({"path": {"hold_s": 600.0}})
    t = time.perf_counter()
    with pytest.raises(PlanError, match="plan too large: .* command ticks x 5 drones"):
        build_plan(m, rate_hz=2000.0)  # 641 s x 2000 Hz: several GiB
    assert time.perf_counter() - t < 5


BAD_CONNECTIONS = [
    "garbage",
    "udpin:0.0.0.0:99999",
    "udpin:h:" + "9" * 200,
    "udpin:14550",
    "tcp:host:",
    "udpout:a b:1",
    "tcp::5760",
    "/etc/passwd;rm",
    "http://x:1",
]
GOOD_CONNECTIONS = [
    "mock",
    "udpin:0.0.0.0:14550",
    "udpout:127.0.0.1:14551",
    "tcp:10.0.0.2:5760",
    "tcpin:0.0.0.0:5760",
    "udp:localhost:14550",
    "/dev/ttyUSB0,57600",
    "/dev/ttyACM0",
    "COM3,115200",
]


@pytest.mark.parametrize("url", BAD_CONNECTIONS)
def test_bad_connection_strings_name_the_vehicle_field(tmp_path: Path, url: str) -> None:
    msg = _load_error(_write(tmp_path, _mutated(("vehicles", 2, "connection"), url)))
    assert msg is not None and "vehicles[2].connection:" in msg, msg


@pytest.mark.parametrize("url", GOOD_CONNECTIONS)
def test_good_connection_strings_load(tmp_path: Path, url: str) -> None:
    assert _load_error(_write(tmp_path, _mutated(("vehicles", 2, "connection"), url))) is None


@settings(max_examples=300, deadline=None)
@given(
    url=st.one_of(st.text(max_size=60), st.from_regex(r"(udpin|udpout|tcp|udp):[^:]{0,10}:[0-9]{0,8}", fullmatch=True))
)
def test_any_connection_string_is_accepted_or_explained(url: str) -> None:
    from gcs.mission import connection_problem

    problem = connection_problem(url)
    assert problem is None or (isinstance(problem, str) and problem)


# -- the min-height check for flights ----------------------------------------------------------


def test_a_path_below_the_minimum_height_is_refused_for_flight_only() -> None:
    from gcs.planning import build_plan, check_min_height

    paper = load_mission(PAPER)
    plan = build_plan(paper)  # offline runs may fly it (the paper's study file)
    with pytest.raises(PlanError, match=r"failsafe.min_height_m: drone 5's desired altitude falls to -3 m"):
        check_min_height(paper, plan)
    ok = load_mission(WAYPOINTS)
    check_min_height(ok, build_plan(ok))  # lowest drone 1.2 m above its home
    high = ok.with_updates({"failsafe": {"min_height_m": 1.5}})
    with pytest.raises(PlanError, match="drone [45]'s desired altitude falls to 1.2 m"):
        check_min_height(high, build_plan(high))


# -- every numeric option of every command --------------------------------------------------


def _commands(group: click.Group = cli, prefix: tuple = ()) -> list[tuple[tuple, click.Command]]:
    out = []
    ctx = click.Context(group)
    for name in group.list_commands(ctx):  # the command line imports its commands when used: every one
        cmd = group.get_command(ctx, name)
        assert cmd is not None, name
        if isinstance(cmd, click.Group):
            out.extend(_commands(cmd, prefix + (name,)))
        else:
            out.append((prefix + (name,), cmd))
    return out


COMMANDS = _commands()
NUMERIC_OPTIONS = [
    (path, cmd, opt)
    for path, cmd in COMMANDS
    for opt in cmd.params
    if isinstance(opt, click.Option) and isinstance(opt.type, click.types.FloatParamType | click.FloatRange)
]


def _args(path: tuple) -> list[str]:
    """Arguments a command needs besides the option under test."""
    if path == ("study",):
        return ["Ts", str(WAYPOINTS)]
    if path in (("fly",), ("sim",), ("tune",), ("sweep",)):
        return [str(WAYPOINTS)]
    if path == ("replay",):
        return ["x.tlog"]
    return []


def test_every_float_option_refuses_nan_and_infinity_by_type() -> None:
    assert {p[0] for p, _, _ in NUMERIC_OPTIONS} >= {"fly", "sim", "study", "tune", "replay", "mock", "bench", "sweep"}
    plain = [f"{' '.join(p)} {o.opts[0]}" for p, _, o in NUMERIC_OPTIONS if not isinstance(o.type, FiniteRange)]
    assert not plain, f"float options without FiniteRange: {plain}"


def test_every_integer_option_has_a_bounded_range() -> None:
    ints = [
        (p, o)
        for p, c in COMMANDS
        for o in c.params
        if isinstance(o, click.Option) and isinstance(o.type, click.types.IntParamType)
    ]
    assert len(ints) >= 8
    open_ended = [
        f"{' '.join(p)} {o.opts[0]}"
        for p, o in ints
        if not (isinstance(o.type, click.IntRange) and o.type.min is not None and o.type.max is not None)
    ]
    assert not open_ended, f"integer options without a bounded IntRange: {open_ended}"
    for p, o in ints:
        cmd = dict(COMMANDS)[p]
        with pytest.raises(click.BadParameter):
            cmd.make_context(p[-1], _args(p) + [o.opts[0], str(o.type.max + 1)])


@settings(max_examples=300, deadline=None)
@given(
    case=st.sampled_from(NUMERIC_OPTIONS),
    bad=st.sampled_from(["nan", "inf", "-inf", "NaN", "1e999", "-1e999", "0", "-1", "-1e-9", "1e12", "x", ""]),
)
def test_bad_numbers_on_the_command_line_name_the_option(case, bad: str) -> None:
    path, cmd, opt = case
    t = opt.type
    try:
        v = float(bad)
    except ValueError:
        v = math.nan
    lo_ok = t.min is None or (v > t.min if t.min_open else v >= t.min)
    hi_ok = t.max is None or (v < t.max if t.max_open else v <= t.max)
    args = _args(path) + [opt.opts[0]] + ([bad, "1e4"] if opt.nargs == 2 else [bad])
    if math.isfinite(v) and lo_ok and hi_ok and opt.nargs == 1:
        cmd.make_context(path[-1], args)  # parses: a value in range is accepted
        return
    with pytest.raises(click.BadParameter) as info:
        cmd.make_context(path[-1], args)
    msg = info.value.format_message()
    assert opt.opts[0] in (info.value.param_hint or "") or (info.value.param and opt.name == info.value.param.name)
    assert "finite" in msg or "range" in msg or "not a number" in msg, msg


# -- --set values ------------------------------------------------------------------------------


@pytest.mark.slow
@FUZZ
@given(
    key=st.one_of(
        st.sampled_from(["team.R", "controller.Ts", "path.speed", "team.alpha", "x..y", ".a", "a.", "team.R.x", "9a"]),
        st.text(max_size=15),
    ),
    value=st.one_of(
        st.sampled_from(
            [
                "nan",
                ".inf",
                "-.inf",
                "1e400",
                "2001-02-30",
                "[1, 2",
                "!!python/name:os",
                "0",
                "-5",
                "[0,0,0,0,0]",
                "&a [*a]",
            ]
        ),
        st.text(max_size=20),
    ),
)
def test_set_values_are_parsed_and_checked_by_the_mission_schema(key: str, value: str) -> None:
    m = load_mission(WAYPOINTS)
    try:
        updates = parse_sets((f"{key}={value}",))
    except GcsError as err:
        assert "--set" in str(err)
        return
    try:
        m.with_updates(updates)
    except MissionError as err:
        assert str(err).startswith(f"{WAYPOINTS}: ") and "Traceback" not in str(err)


def test_set_nan_names_the_mission_field() -> None:
    m = load_mission(WAYPOINTS)
    with pytest.raises(MissionError, match=r"controller.Ts: Input should be a finite number; allowed: 0.0005 <= value"):
        m.with_updates(parse_sets(("controller.Ts=.nan",)))


# -- summary.json beside a log ----------------------------------------------------------------

SUMMARY = {
    "mission": "waypoints",
    "mission_file": str(WAYPOINTS),
    "mission_start_unix": 1.7e9,
    "position_source": "local",
    "parameters": {
        "strategy": "closed",
        "design": "sampled",
        "Ts_s": 2.0,
        "command_rate_hz": 50.0,
        "predictor_knows_protection": True,
        "alpha": [0.2] * 5,
        "R": [1.0] * 5,
        "leader": 1,
    },
    "figures": {"tatd_3d_m": 0.1},
    "replans": [{"measured_tick": 1, "switch_tick": 2, "compute_ms": 1.0}],
    "events": [],
    "command_ticks": {"p50_ms": 0.5},
    "vehicles": [{"drone": i, "sysid": i} for i in range(1, 6)],
}

SUMMARY_CASES = {
    "not JSON": ("{", "not valid JSON"),
    "a list": ("[]", "JSON object"),
    "latin-1": (b'{"mission": "caf\xe9"}', "not UTF-8"),
    "Ts NaN": (dict(SUMMARY, parameters=dict(SUMMARY["parameters"], Ts_s=float("nan"))), "parameters.Ts_s"),
    "rate text": (
        dict(SUMMARY, parameters=dict(SUMMARY["parameters"], command_rate_hz="fast")),
        "parameters.command_rate_hz",
    ),
    "rate zero": (dict(SUMMARY, parameters=dict(SUMMARY["parameters"], command_rate_hz=0)), "allowed: 1 <= value"),
    "strategy": (dict(SUMMARY, parameters=dict(SUMMARY["parameters"], strategy="fast")), "parameters.strategy"),
    "start inf": (dict(SUMMARY, mission_start_unix=float("inf")), "mission_start_unix"),
    "replan tick": (
        dict(SUMMARY, replans=[{"measured_tick": -1, "switch_tick": "x", "compute_ms": 1}]),
        "replans[0].measured_tick",
    ),
    "replan keys": (dict(SUMMARY, replans=[{}]), "replans[0].compute_ms"),
    "events": (dict(SUMMARY, events="none"), "events"),
    "source": (dict(SUMMARY, position_source="gps"), "position_source"),
}


@pytest.mark.parametrize("content,needle", SUMMARY_CASES.values(), ids=list(SUMMARY_CASES))
def test_corrupt_summary_names_the_file_and_field(tmp_path: Path, content: Any, needle: str) -> None:
    f = tmp_path / "summary.json"
    if isinstance(content, bytes):
        f.write_bytes(content)
    else:
        f.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(GcsError) as info:
        check_summary(tmp_path / "flight.tlog")
    assert str(info.value).startswith(str(f)) and needle in str(info.value), str(info.value)


def test_a_valid_summary_passes(tmp_path: Path) -> None:
    (tmp_path / "summary.json").write_text(json.dumps(SUMMARY))
    assert check_summary(tmp_path / "flight.tlog")["mission"] == "waypoints"
    assert check_summary(tmp_path / "other" / "flight.tlog") is None


@FUZZ
@given(
    key=st.sampled_from(sorted(SUMMARY)),
    value=st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(10**20), 10**20),
        st.floats(),
        st.text(max_size=10),
        st.lists(st.integers(), max_size=3),
        st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
    ),
)
def test_any_summary_edit_is_accepted_or_names_its_field(tmp_path: Path, key: str, value: Any) -> None:
    (tmp_path / "summary.json").write_text(json.dumps(dict(SUMMARY, **{key: value})))
    try:
        check_summary(tmp_path / "flight.tlog")
    except GcsError as err:
        assert str(err).startswith(str(tmp_path / "summary.json")) and key in str(err), str(err)


# -- output folders and the flight log --------------------------------------------------------


def test_an_output_folder_that_cannot_be_written_is_refused_up_front(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(GcsError, match="--out .*file: is a file"):
        ensure_writable_dir(tmp_path / "file")
    with pytest.raises(GcsError, match="--out .*a file is in the way"):
        ensure_writable_dir(tmp_path / "file" / "sub")
    with pytest.raises(GcsError, match="cannot create the folder"):
        ensure_writable_dir("/proc/gcs-no-such-folder")
    assert ensure_writable_dir(tmp_path / "a" / "b").is_dir()
    assert list((tmp_path / "a" / "b").iterdir()) == []  # the probe is gone


def test_the_flight_log_is_never_appended_to() -> None:
    import tempfile

    from gcs.mavlink.tlog import TlogWriter

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "flight.tlog"
        with TlogWriter(p, exclusive=True) as w:
            w.write(b"\xfd" + bytes(20), 1.0)
        with pytest.raises(FileExistsError):
            TlogWriter(p, exclusive=True)
        size = p.stat().st_size
        with TlogWriter(p, truncate=True) as w:
            pass
        assert size > 0 and p.stat().st_size == 0


def test_a_folder_holding_a_flight_is_refused_unless_overwrite(tmp_path: Path) -> None:
    from gcs.cli.fly import flight_folder

    out = tmp_path / "f"
    out.mkdir()
    (out / "flight.tlog").write_bytes(b"old")
    with pytest.raises(GcsError, match=r"already holds a flight \(flight.tlog\).*--overwrite"):
        flight_folder(str(out), "m", overwrite=False)
    assert flight_folder(str(out), "m", overwrite=True) == out
    assert (out / "flight.tlog").read_bytes() == b"old"  # removed only once the plan is accepted


# -- the real command in a subprocess: a representative sample (slow) --------------------------

MEMORY_LIMIT = 2 * 2**30


def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


def _gcs(*args: str, cwd: Path, timeout: float = 60, limit: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=_limit if limit else None,
    )


def _refused(p: subprocess.CompletedProcess, needle: str) -> None:
    assert p.returncode == 2, p.stdout[-2000:] + p.stderr[-2000:]
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    assert needle in p.stderr, p.stderr[-2000:]


@pytest.mark.slow
def test_bad_file_fails_before_the_heavy_imports(tmp_path: Path) -> None:
    f = _write(tmp_path, VALID_TEXT.replace("name: waypoints", "name: 2001-02-30"))
    p = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "gcs", "fly", str(f), "--dry-run"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "a value cannot be read (line 21" in p.stderr
    imported = {ln.split("|")[-1].strip() for ln in p.stderr.splitlines() if ln.startswith("import time:")}
    heavy = {m for m in imported if m.split(".")[0] in ("numba", "scipy", "matplotlib", "pymavlink")}
    assert not heavy, sorted(heavy)[:10]


SUBPROCESS_CASES = [
    (["fly", "{m}", "--dry-run", "--Ts", "nan"], "--Ts"),
    (["fly", "{paper}"], "vehicles[0].connection: 'mock' names no real vehicle"),
    (["sim", "{m}", "--rate", "inf"], "--rate"),
    (["study", "Ts", "{m}", "--values", "1,nan"], "--values"),
    (["tune", "{m}", "--r-range", "10", "1"], "--r-range"),
    (["replay", "{tmp}/none.tlog"], "no such file"),
    (["mock", "--spacing", "nan"], "--spacing"),
    (["bench", "scale", "--sizes", "0"], "--sizes"),
    (["sim", "{long}"], "controller.command_rate_hz"),
    (["sim", "{m}", "--out", "{tmp}/file/sub"], "a file is in the way"),
]


@pytest.mark.slow
@pytest.mark.parametrize("args,needle", SUBPROCESS_CASES, ids=[" ".join(a[:2]) + " " + n for a, n in SUBPROCESS_CASES])
def test_the_command_refuses_with_exit_2_in_bounded_time_and_memory(
    tmp_path: Path, args: list[str], needle: str
) -> None:
    (tmp_path / "file").write_text("x")
    long = _mutated(("controller", "command_rate_hz"), 2000)
    long["path"]["hold_s"] = 600
    subs = {
        "m": str(WAYPOINTS),
        "paper": str(PAPER),
        "tmp": str(tmp_path),
        "long": str(_write(tmp_path, long, "long.yaml")),
    }
    _refused(_gcs(*[a.format(**subs) for a in args], cwd=tmp_path), needle)


@pytest.mark.slow
@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(loc=st.sampled_from(NUMERIC), value=st.sampled_from([math.nan, math.inf, 1e300, -1e300]))
def test_the_command_refuses_a_fuzzed_mission_naming_the_field(tmp_path: Path, loc: tuple, value: float) -> None:
    f = _write(tmp_path, _mutated(loc, value))
    _refused(_gcs("sim", str(f), "--out", str(tmp_path / "o"), cwd=tmp_path), _dotted(loc))


@pytest.mark.slow
def test_fly_refuses_the_papers_below_ground_drone_before_any_vehicle(tmp_path: Path) -> None:
    out = tmp_path / "f"
    p = _gcs("fly", str(PAPER), "--dry-run", "--out", str(out), cwd=tmp_path, timeout=120, limit=False)
    _refused(p, "failsafe.min_height_m: drone 5")
    assert "starting" not in p.stdout and not (out / "flight.tlog").exists()


@pytest.mark.slow
def test_fly_refuses_a_folder_that_holds_a_flight(tmp_path: Path) -> None:
    out = tmp_path / "f"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    p = _gcs("fly", str(WAYPOINTS), "--dry-run", "--out", str(out), cwd=tmp_path)
    _refused(p, "already holds a flight (summary.json)")
    assert "starting" not in p.stdout and (out / "summary.json").read_text() == "{}"


@pytest.mark.slow
def test_replay_refuses_a_corrupt_summary(tmp_path: Path) -> None:
    (tmp_path / "flight.tlog").write_bytes(os.urandom(1000))
    (tmp_path / "summary.json").write_text(json.dumps(dict(SUMMARY, replans=[{"measured_tick": "soon"}])))
    _refused(_gcs("replay", str(tmp_path / "flight.tlog"), cwd=tmp_path), "replans[0].measured_tick")


@pytest.mark.slow
def test_replay_against_the_wrong_mission_warns_what_differs(tmp_path: Path) -> None:
    """A synthetic one-lap log (tools/make_big_tlog.py, 10 Hz telemetry), its summary.json
    removed, replayed against a mission with another sysid for drone 5 and twice the rate."""
    out = tmp_path / "log"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tools" / "make_big_tlog.py"),
            "--out",
            str(out),
            "--loops",
            "1",
            "--telemetry-hz",
            "10",
        ],
        capture_output=True,
        text=True,
        timeout=400,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (out / "summary.json").unlink()
    d = yaml.safe_load((out / "mission.yaml").read_text())
    d["vehicles"][4]["sysid"] = 9
    d["controller"]["command_rate_hz"] = 100
    wrong = _write(tmp_path, d, "wrong.yaml")
    p = _gcs(
        "replay",
        str(out / "flight.tlog"),
        "--mission",
        str(wrong),
        "--no-identify",
        "--out",
        str(tmp_path / "r"),
        cwd=tmp_path,
        timeout=400,
        limit=False,
    )
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    warn = [ln for ln in p.stderr.splitlines() if ln.startswith(f"gcs: warning: {wrong} does not match the log")]
    assert any("system ids [1, 2, 3, 4, 5], the mission's [1, 2, 3, 4, 9]" in ln for ln in warn), p.stderr[-3000:]
    assert any("commands come at about 50 Hz, the mission's rate is 100 Hz" in ln for ln in warn), p.stderr[-3000:]


@pytest.mark.slow
def test_tune_exits_non_zero_when_every_run_failed(tmp_path: Path) -> None:
    # the continuous (emulation) design at 5 Hz is unstable for every alpha and R: each run is refused
    d = _mutated(("controller", "design"), "continuous")
    d["controller"].update({"strategy": "closed", "command_rate_hz": 5})
    f = _write(tmp_path, d)
    p = _gcs(
        "tune",
        str(f),
        "--budget",
        "6",
        "--workers",
        "1",
        "--no-progress",
        "--out",
        str(tmp_path / "t"),
        cwd=tmp_path,
        timeout=300,
        limit=False,
    )
    _refused(p, "every one of the")
