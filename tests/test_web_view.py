"""The web view in a real browser (headless Chromium over the DevTools protocol) during
a real dry run (`gcs fly missions/waypoints.yaml --dry-run --web`) and on its replay:
five vehicles that move, a status table that is the station's, commands refused
without the token, Land-all landing the team; the replay's page playing the log.

Set GCS_WEB_SCREENSHOT=PATH to save the live page (mid-mission) as a PNG, as
docs/img/web-view.png was made."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import urllib.error
import urllib.request
from collections import Counter
from pathlib import Path

import aiohttp
import pytest
from browser import Browser, chromium_path
from flights import WAYPOINTS, finish, start_gcs, summary, wait_for_line

pytestmark = [
    pytest.mark.slow,
    pytest.mark.xdist_group("flights-1"),
    pytest.mark.skipif(chromium_path() is None, reason="no Chromium installed (apt-get install chromium)"),
]

HANDOVER = "formation controller in command"

DOTS = (
    "[...document.querySelectorAll('#top circle.drone')].filter(c => c.getAttribute('visibility') !== 'hidden')"
    ".map(c => [+c.getAttribute('cx'), +c.getAttribute('cy')])"
)
TABLE = (
    "[...document.querySelectorAll('#vehicles tbody tr')].map(r => ({name: r.cells[0].textContent, "
    "mode: r.querySelector('.mode').textContent, armed: r.querySelector('.armed').textContent}))"
)


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def post(url: str, body: dict, headers: dict | None = None) -> int:
    req = urllib.request.Request(
        url,
        data=json.dumps(body).encode(),
        method="POST",
        headers={"Content-Type": "application/json", **(headers or {})},
    )
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as err:
        return err.code


def get_json(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.loads(r.read())


def moved(a: list, b: list, px: float = 2.0) -> int:
    """How many of the dots moved by more than ``px`` pixels."""
    return sum(abs(p[0] - q[0]) + abs(p[1] - q[1]) > px for p, q in zip(a, b, strict=True))


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """One dry run watched and landed from the browser; what was seen."""
    tmp = tmp_path_factory.mktemp("web")
    out = tmp / "flight"
    port = free_tcp_port()
    p = start_gcs("fly", str(WAYPOINTS), "--dry-run", "--web", f"127.0.0.1:{port}", "--out", str(out), cwd=tmp)
    seen: dict = {"out": out, "lines": []}
    try:
        seen["lines"] += wait_for_line(p, "gcs: web view: http", 120)
        url = re.search(r"(http://\S+)", seen["lines"][-1]).group(1)
        base = url.split("#")[0]
        seen["url"], seen["base"] = url, base
        seen["refused"] = [
            post(base + "api/command", {"command": "land"}),
            post(base + "api/command", {"command": "land"}, {"X-GCS-Token": "not-the-token"}),
        ]
        seen["lines"] += wait_for_line(p, HANDOVER, 120)

        async def browse() -> None:
            async with Browser(url) as b:
                await b.until("document.querySelectorAll('#vehicles tbody tr').length === 5")
                await b.until("document.getElementById('phase').textContent === 'mission'")
                await b.until(f"{DOTS}.length === 5")
                seen["dots1"] = await b.js(DOTS)
                for _ in range(40):  # the team moves at 0.25 m/s: some 20 px/s (a loaded machine: later)
                    await asyncio.sleep(0.5)
                    seen["dots2"] = await b.js(DOTS)
                    if moved(seen["dots1"], seen["dots2"]) == 5:
                        break
                seen["table"] = await b.js(TABLE)
                seen["status"] = get_json(base + "api/status")
                seen["table_after"] = await b.js(TABLE)
                seen["buttons"] = await b.js(
                    "[document.getElementById('hold').disabled, document.getElementById('land').disabled]"
                )
                # long enough for the figures (they count from tatd_start_s = 5 s) before the hold
                await b.until("parseFloat(document.getElementById('mtime').textContent) > 8", 60)
                shot = os.environ.get("GCS_WEB_SCREENSHOT")
                if shot:
                    await b.until("parseFloat(document.getElementById('mtime').textContent) > 22", 60)
                    await b.screenshot(Path(shot))
                await b.js("document.getElementById('hold').click()")
                seen["hold_note"] = await b.until(
                    "(t => t.includes('holds') && t)(document.getElementById('cmdnote').textContent)", 20
                )
                await b.until("document.getElementById('phase').textContent === 'operator-hold'", 30)
                seen["hold_modes"] = await b.until(f"(t => t.every(r => r.mode === 'AUTO.LOITER') && t)({TABLE})", 30)
                await asyncio.sleep(2.0)  # the vehicles stop from 0.25 m/s
                seen["hold1"] = await b.js(DOTS)
                await asyncio.sleep(2.0)
                seen["hold2"] = await b.js(DOTS)
                await b.js("document.getElementById('land').click()")
                seen["note"] = await b.until(
                    "(t => t.includes('then lands') && t)(document.getElementById('cmdnote').textContent)", 20
                )
                seen["ended"] = await b.until(
                    "(t => t.startsWith('flight ended') && t)(document.getElementById('cmdnote').textContent)", 120
                )

        asyncio.run(browse())
        code, rest = finish(p, 120)
        seen["code"], seen["text"] = code, "".join(seen["lines"]) + rest
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(30)
    return seen


def test_page_shows_five_vehicles_that_move(live):
    assert len(live["dots1"]) == 5 and len(live["dots2"]) == 5
    assert moved(live["dots1"], live["dots2"]) == 5, (live["dots1"], live["dots2"])


def test_status_table_is_the_stations(live):
    s = summary(live["out"])
    names = [f"drone {v['drone']} (sysid {v['sysid']})" for v in s["vehicles"]]
    assert [r["name"] for r in live["table"]] == names
    st = live["status"]
    want = [
        {"name": v["name"], "mode": v["mode"], "armed": "ARMED" if v["armed"] else "disarmed"} for v in st["vehicles"]
    ]
    assert live["table"] == want or live["table_after"] == want
    assert {r["mode"] for r in live["table"]} == {"OFFBOARD"} and {r["armed"] for r in live["table"]} == {"ARMED"}
    assert live["buttons"] == [False, False]  # the page opened with the token may command


def test_requests_without_the_token_are_refused_and_logged(live):
    assert live["refused"] == [403, 403]
    refused = [e for e in summary(live["out"])["events"] if e["kind"] == "web-refused"]
    assert len(refused) == 2 and "no token" in refused[0]["detail"] and "wrong token" in refused[1]["detail"]


def test_hold_all_holds_until_land_all_lands_the_team(live):
    """Hold all: the formation controller stops, every vehicle switches to its hold mode
    and stays; Land all then lands the team and the flight ends (outcome aborted)."""
    assert live["code"] == 3, live["text"][-3000:]
    assert moved(live["hold1"], live["hold2"], px=3.0) == 0  # 3 px: about 4 cm, (live["hold1"], live["hold2"])
    s = summary(live["out"])
    assert s["outcome"] == "aborted" and "hold all" in s["error"]
    ev = [(e["kind"], e["detail"]) for e in s["events"]]
    kinds = [k for k, _ in ev]
    i_hold = kinds.index("operator")
    assert "hold-all" in ev[i_hold][1]
    assert ev[i_hold + 1][0] == "failsafe" and "holds until land-all" in ev[i_hold + 1][1]
    i_land = kinds.index("operator", i_hold + 1)
    assert "land-all" in ev[i_land][1]
    assert ev[i_land + 1][0] == "failsafe" and "land all: every vehicle lands" in ev[i_land + 1][1]
    assert kinds[-1] == "landed" and "every vehicle landed and disarmed" in ev[-1][1]
    assert live["ended"] == "flight ended: aborted"


def test_plain_output_without_a_terminal(live):
    """stdout is a pipe here: plain lines, no escapes, each event once, the clock counting."""
    text = live["text"]
    assert "\x1b" not in text and "Traceback" not in text
    events = summary(live["out"])["events"]
    assert len(events) >= 6
    lines = Counter(f"gcs: {e['kind']}: {e['detail']}\n" for e in events)
    for line, n in lines.items():  # every event of the flight printed exactly once
        assert text.count(line) == n, (line, n)
    assert text.count("gcs: ") - text.count("gcs: web view") < len(events) + 12  # no other copies
    assert "gcs.station WARNING" not in text and "gcs.mock" not in text
    heads = [float(t) for t in re.findall(r"^\[\w+\] T\+ *([\d.]+) s", text, re.M)]
    assert len(heads) >= 3 and heads == sorted(heads) and heads[-1] > heads[0]


def test_replay_page_plays_the_log(live, tmp_path):
    port = free_tcp_port()
    p = start_gcs("replay", str(live["out"] / "flight.tlog"), "--web", f"127.0.0.1:{port}", cwd=tmp_path)
    try:
        wait_for_line(p, "gcs: replay web view:", 120)

        async def browse() -> dict:
            async with aiohttp.ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{port}/ws", max_msg_size=0) as ws:
                hello = json.loads((await ws.receive(timeout=60)).data)
            async with Browser(f"http://127.0.0.1:{port}/") as b:
                await b.until("+document.getElementById('slider').max > 1")
                r = {
                    "buttons": await b.js(
                        "[document.getElementById('hold').disabled, document.getElementById('land').disabled]"
                    ),
                    "hidden": await b.js("document.getElementById('replay').hidden"),
                }
                await b.until(f"{DOTS}.length === 5")
                r["dots1"] = await b.js(DOTS)
                await b.js("document.getElementById('speed').value = '5'; document.getElementById('play').click()")
                await b.until("+document.getElementById('slider').value > 3")  # the log has > 8 s
                r["dots2"] = await b.js(DOTS)
                r["t"] = await b.js("+document.getElementById('slider').value")
                r["table"] = await b.js(TABLE)
                r["hello"] = hello
                return r

        r = asyncio.run(browse())
    finally:
        p.send_signal(signal.SIGINT)
        code, _ = finish(p, 30)
    assert code == 0
    assert r["buttons"] == [True, True] and r["hidden"] is False  # no commands in a replay
    assert r["t"] > 2.0 and moved(r["dots1"], r["dots2"]) == 5
    assert {row["mode"] for row in r["table"]} == {"OFFBOARD"}
    # the replay's figures are the flight's own, rebuilt from the log: within 2 % or 50 um
    # (this flight's TATD is sub-millimetre: a CI run rebuilt 0.40 mm for the station's
    # 0.42 mm); the page gets them rounded to 10 um
    last = r["hello"]["frames"][-1]
    fig = summary(live["out"])["figures"]
    assert last["tatd_m"] == pytest.approx(fig["tatd_3d_m"], rel=0.02, abs=5e-5)
    assert last["formation_dev_m"] == pytest.approx(fig["formation_deviation_m"], rel=0.02, abs=5e-5)
