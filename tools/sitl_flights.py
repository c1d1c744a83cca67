"""ArduCopter SITL flights of missions/sitl-arducopter.yaml beside the mock and `gcs sim`.

    python tools/sitl_flights.py --sitl PATH/TO/arducopter        # -> docs/sitl-flights.json, docs/img/sitl-paths.png

Starts one fleet of five SITL instances (as `gcs fly --sitl` does) and flies it, one
flight after the other: the closed loop and the semi-open loop (the mission's Ts, and
the longer of Ts = 0.5 s and 2 s) with the shipped (identified) model, and both loops with the guessed model
it replaced; then the same mission as a dry run on mocks and offline (`gcs sim`).
Writes every flight's TATD 3-D and formation deviation, and the machine's load, to a
JSON file that `gcs results` renders in docs/results.md, and a plot of desired against
flown paths (top view) of the identified closed-loop flight. Takes about 12 minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.mission import load_mission  # noqa: E402
from gcs.sim.plots import plot_xy  # noqa: E402
from gcs.station.sitl import sitl_vehicles, start_sitl  # noqa: E402

SITL_MISSION = ROOT / "missions" / "sitl-arducopter.yaml"
GUESSED = {
    "model": {"a_theta": 6.7, "a_phi": 6.7, "a_r": 5.0, "mass": 3.0, "delay_s": 0.0},
    "thrust": {"hover": 0.365, "slope": 22.0, "tilt_compensation": False},
}
"""The model first guessed for the SITL quad: a_theta from a 0.15 s input time constant,
no dead time, hover and thrust slope from MOT_THST_HOVER and a linear curve."""


def _gcs(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gcs", *args], cwd=cwd, capture_output=True, text=True, timeout=900)


def _figures(folder: Path, p: subprocess.CompletedProcess[str]) -> dict:
    """The flight's figures from its summary; none (and its output shown) when `gcs` failed."""
    if p.returncode != 0:
        print(f"{folder.name}: exit {p.returncode}\n{(p.stdout + p.stderr)[-1500:]}", file=sys.stderr, flush=True)
        return {"outcome": "failed"}
    s = json.loads((folder / "summary.json").read_text())
    f = s.get("figures", {})
    return {
        "outcome": s["outcome"],
        "tatd_3d_m": f.get("tatd_3d_m"),
        "formation_deviation_m": f.get("formation_deviation_m"),
        "within_5ms": s.get("command_ticks", {}).get("share_within_5ms"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sitl", required=True, help="ArduCopter SITL binary")
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "sitl-flights.json")
    ap.add_argument("--plot", type=Path, default=ROOT / "docs" / "img" / "sitl-paths.png")
    ap.add_argument("--out", type=Path, default=None, help="keep the flight folders here (default: a temp folder)")
    a = ap.parse_args()
    work = a.out or Path(tempfile.mkdtemp(prefix="sitl-flights-"))
    if work.exists() and any(work.iterdir()):
        ap.error(f"--out {work}: not empty (the flights would not overwrite earlier ones)")
    work.mkdir(parents=True, exist_ok=True)
    base = load_mission(SITL_MISSION)
    Ts = base.spec.controller.Ts
    fleet = start_sitl(base, Path(a.sitl), work / "fleet")
    rows = []
    try:
        vehicles = {"vehicles": sitl_vehicles(base, fleet.connections)}
        identified = work / "identified.yaml"
        guessed = work / "guessed.yaml"
        for path, upd in ((identified, vehicles), (guessed, {**vehicles, "vehicle_defaults": GUESSED})):
            path.write_text(yaml.safe_dump(base.with_updates(upd).spec.model_dump(mode="json"), sort_keys=False))
        runs = [
            ("closed", "identified", identified, Ts),
            ("semi-open", "identified", identified, Ts),
            *(("semi-open", "identified", identified, longer) for longer in (0.5, 2.0) if longer > Ts),
            ("closed", "guessed", guessed, Ts),
            ("semi-open", "guessed", guessed, Ts),
        ]
        for strategy, model, mission, ts in runs:
            out = work / f"sitl-{strategy}-{model}-Ts{ts:g}"
            load = os.getloadavg()[0]
            p = _gcs("fly", str(mission), "--strategy", strategy, "--Ts", str(ts), "--out", str(out), cwd=work)
            print(f"SITL {strategy} Ts {ts:g} {model}: exit {p.returncode}", flush=True)
            rows.append(
                {
                    "vehicles": "SITL",
                    "strategy": strategy,
                    "Ts_s": ts,
                    "model": model,
                    "exit": p.returncode,
                    "load": round(load, 1),
                    **_figures(out, p),
                }
            )
    finally:
        fleet.stop()
    for strategy in ("closed", "semi-open"):
        out = work / f"mock-{strategy}"
        p = _gcs("fly", str(SITL_MISSION), "--dry-run", "--strategy", strategy, "--out", str(out), cwd=work)
        rows.append(
            {
                "vehicles": "mock",
                "strategy": strategy,
                "Ts_s": Ts,
                "model": "identified",
                "exit": p.returncode,
                **_figures(out, p),
            }
        )
    sim = work / "sim"
    p = _gcs("sim", str(SITL_MISSION), "--strategy", "closed", "--out", str(sim), cwd=work)
    met = json.loads((sim / "metrics.json").read_text()) if (sim / "metrics.json").exists() else {}
    rows.append(
        {
            "vehicles": "gcs sim (linear model)",
            "strategy": "closed",
            "Ts_s": Ts,
            "model": "identified",
            "exit": p.returncode,
            "outcome": "completed" if p.returncode == 0 else "failed",
            "tatd_3d_m": met.get("tatd_3d_m"),
            "formation_deviation_m": met.get("formation_deviation_m"),
        }
    )
    npz = np.load(work / f"sitl-closed-identified-Ts{Ts:g}" / "flight.npz")
    ok = np.all(np.isfinite(npz["x"][:, :, 0]), axis=1)
    t0 = base.spec.controller.tatd_start_s
    sel = ok & (npz["t"][: len(ok)] >= t0)
    err = (npz["x"] - npz["ref"][: len(npz["x"])])[sel]
    axes = {
        name: {"mean_m": float(np.mean(err[:, :, i])), "std_m": float(np.std(err[:, :, i]))}
        for name, i in (("x", 0), ("y", 3), ("z", 6))
    }
    a.json.write_text(
        json.dumps(
            {
                "command": "python tools/sitl_flights.py --sitl PATH",
                "flights": rows,
                "closed_identified_error_by_axis": axes,
            },
            indent=2,
        )
        + "\n"
    )
    plot_xy(npz["x"][ok], npz["ref"][ok], a.plot, "ArduCopter SITL, closed loop, identified model")
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
