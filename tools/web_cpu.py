"""CPU that one headless Chromium (its whole process tree) spends drawing the web view.

    gcs fly missions/waypoints.yaml --dry-run --web 127.0.0.1:8770 &
    python tools/web_cpu.py http://127.0.0.1:8770/ 15      # once the mission runs

Opens URL in a headless Chromium (tests/browser.py: Debian's ``chromium``, driven over
the DevTools protocol), waits 3 s, then prints the browser's CPU (user + system, its
process tree, from /proc) over SECONDS as a share of one core, and the frame rate the
page shows. ``--js EXPR`` runs EXPR in the page first (e.g. start a replay playing).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from browser import Browser


def tree_cpu_s(root: int) -> float:
    """CPU seconds of process ``root`` and all its descendants (incl. reaped children)."""
    tck = os.sysconf("SC_CLK_TCK")
    info: dict[int, tuple[int, float]] = {}
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                st = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            info[int(p)] = (int(st[1]), sum(int(x) for x in st[11:15]) / tck)
    keep, grew = {root}, True
    while grew:
        grew = False
        for pid, (ppid, _) in info.items():
            if ppid in keep and pid not in keep:
                keep.add(pid)
                grew = True
    return sum(info[p][1] for p in keep if p in info)


async def measure(url: str, seconds: float, js: str | None) -> None:
    async with Browser(url) as b:
        await asyncio.sleep(3.0)
        if js:
            await b.js(js)
        c0, t0 = tree_cpu_s(b.proc.pid), time.monotonic()
        await asyncio.sleep(seconds)
        c1, t1 = tree_cpu_s(b.proc.pid), time.monotonic()
        rate = await b.js("document.getElementById('rate').textContent")
        print(
            f"chromium CPU {100 * (c1 - c0) / (t1 - t0):.1f} % of a core over {t1 - t0:.0f} s; "
            f"page receives {rate or '-'}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url")
    ap.add_argument("seconds", type=float, nargs="?", default=15.0)
    ap.add_argument("--js", default=None)
    a = ap.parse_args()
    asyncio.run(measure(a.url, a.seconds, a.js))


if __name__ == "__main__":
    main()
