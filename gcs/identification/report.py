"""Identification results as text, as a mission-file YAML block, and merged into a
mission (pure: results in, strings and dicts out).

The block holds ``vehicle_defaults`` (model and thrust: the team's median of each
identified constant over the vehicles whose fit is not much worse than the best's, and
``model.delay_s``, the attitude loops' dead time from the command's send time, which
the station compensates) and, under ``vehicles``, an entry for each vehicle whose own
estimate differs from the median (the median outside its 95 % interval and more than
:data:`DIFFERS_REL` apart), with only what differs. Parameters that no vehicle's log
could determine are left out with a comment (the mission's value stays, when the
mission is known).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import yaml

from .fit import Estimate
from .vehicle import VehicleIdentification

__all__ = [
    "UNEXPLAINED_FACTOR",
    "UNEXPLAINED_SLACK",
    "team_members",
    "DELAY_DIFFERS_S",
    "DELAY_KEY",
    "DIFFERS_REL",
    "MODEL_KEYS",
    "THRUST_KEYS",
    "block_yaml",
    "identification_block",
    "merge_into_mission",
    "not_identified",
    "summary_text",
]

MODEL_KEYS = ("a_theta", "a_phi", "a_r")
"""Constants of the mission's ``model`` section that are identified (and must be)."""
DELAY_KEY = "delay_s"
"""The mission's dead time (``model.delay_s``), written where the tilt loops gave one."""
DELAY_DIFFERS_S = 0.005
"""Absolute difference from the team's median delay above which a vehicle gets its own."""
THRUST_KEYS = ("hover", "slope")
"""Constants of the mission's ``thrust`` section that are identified."""
DIFFERS_REL = 0.03
"""Relative difference from the team median above which a vehicle gets its own entry."""

_DIGITS = 4


def _round(v: float) -> float:
    return float(f"{v:.{_DIGITS}g}") if abs(v) >= 1e-4 else 0.0


def not_identified(results: list[VehicleIdentification]) -> list[str]:
    """``"vehicle S: NAME (reason)"`` for every model constant that is not identifiable."""
    out = []
    for r in results:
        est = r.estimates()
        for k in (*MODEL_KEYS, *THRUST_KEYS):
            if not est[k].identified:
                out.append(f"vehicle {r.sysid}: {k} ({est[k].reason})")
    return out


UNEXPLAINED_FACTOR = 3.0
"""A vehicle's fit counts towards the team value only if its unexplained variance
(1 - VAF) is at most this many times the team's best plus :data:`UNEXPLAINED_SLACK`:
a log that a stalled vehicle or station corrupted fits worse than its teammates'."""
UNEXPLAINED_SLACK = 0.005


def _fit_vaf(r: VehicleIdentification, key: str) -> float:
    """VAF of the fit that gives ``key``."""
    if key in THRUST_KEYS:
        return r.thrust.vaf
    if key == "a_r":
        return r.heading.vaf
    if key == "a_phi":
        return r.roll.vaf
    if key == "a_theta":
        return r.pitch.vaf
    return min(r.pitch.vaf, r.roll.vaf)  # delay_s


def team_members(results: list[VehicleIdentification], key: str) -> tuple[list[VehicleIdentification], list[int]]:
    """The vehicles whose ``key`` counts towards the team value, and the system ids of
    those left out for a fit much worse than the best (see :data:`UNEXPLAINED_FACTOR`)."""
    ok = [r for r in results if r.estimates()[key].identified]
    if not ok:
        return [], []
    unexplained = {r.sysid: 1.0 - _fit_vaf(r, key) if math.isfinite(_fit_vaf(r, key)) else math.inf for r in ok}
    limit = UNEXPLAINED_FACTOR * min(unexplained.values()) + UNEXPLAINED_SLACK
    used = [r for r in ok if unexplained[r.sysid] <= limit]
    return used, [r.sysid for r in ok if unexplained[r.sysid] > limit]


def _medians(results: list[VehicleIdentification]) -> dict[str, float]:
    med = {}
    for k in (*MODEL_KEYS, DELAY_KEY, *THRUST_KEYS):
        used, _ = team_members(results, k)
        if used:
            med[k] = float(np.median([r.estimates()[k].value for r in used]))
    return med


def _differs(e: Estimate, median: float) -> bool:
    if e.value is None:
        return False
    lo, hi = e.ci95 if e.ci95 is not None else (e.value, e.value)
    floor = DELAY_DIFFERS_S if e.name == DELAY_KEY else 0.0
    return not lo <= median <= hi and abs(e.value - median) > max(DIFFERS_REL * abs(median), floor)


def identification_block(
    results: list[VehicleIdentification],
    drone_of: dict[int, int] | None = None,
    *,
    base: dict | None = None,
    tilt_compensation: bool | None = None,
) -> dict:
    """The mission-file block (module doc) as a dict. ``drone_of`` maps system id to the
    mission's drone id (default: the same number). ``base`` (``{"model": {...},
    "thrust": {...}}``, the mission's ``vehicle_defaults``) supplies every field that is
    not identified (the mass always: the log cannot tell it), so that each section is
    complete: a vehicle's own ``model`` or ``thrust`` replaces the defaults' as a whole.
    ``tilt_compensation`` (what the thrust fit assumed) is written when given."""
    med = _medians(results)
    keys = (*MODEL_KEYS, DELAY_KEY)
    base = base or {}
    model = {**base.get("model", {}), **{k: _round(med[k]) for k in keys if k in med}}
    thrust: dict = {**base.get("thrust", {}), **{k: _round(med[k]) for k in THRUST_KEYS if k in med}}
    if tilt_compensation is not None:
        thrust["tilt_compensation"] = tilt_compensation
    block: dict = {"vehicle_defaults": {"model": model, "thrust": thrust}}
    vehicles = []
    members = {k: {m.sysid for m in team_members(results, k)[0]} for k in (*keys, *THRUST_KEYS)}
    for r in sorted(results, key=lambda r: r.sysid):
        est = r.estimates()

        def own(k: str) -> bool:  # a poorly fitted value is printed, never written
            return k in med and r.sysid in members[k] and _differs(est[k], med[k])  # noqa: B023 - used in this pass

        own_m = {k: _round(val) for k in keys if own(k) and (val := est[k].value) is not None}
        own_t = {k: _round(val) for k in THRUST_KEYS if own(k) and (val := est[k].value) is not None}
        if own_m or own_t:
            entry: dict = {"id": (drone_of or {}).get(r.sysid, r.sysid)}
            if own_m:
                entry["model"] = {**model, **own_m}
            if own_t:
                entry["thrust"] = {**thrust, **own_t}
            vehicles.append(entry)
    if vehicles:
        block["vehicles"] = vehicles
    return block


def block_yaml(block: dict, results: list[VehicleIdentification]) -> str:
    """The block as YAML text with a comment header (what was fitted, what was not)."""
    lines = [
        "# gcs identify: paste into a mission file (vehicle_defaults replaces the mission's;",
        "# merge each `vehicles` entry into the vehicle with the same id; a vehicle's model or",
        "# thrust replaces the defaults' as a whole, so each is written complete).",
    ]
    fitted = set(_medians(results))
    for k in (*MODEL_KEYS, DELAY_KEY, *THRUST_KEYS):
        if k in fitted:
            continue
        sec = "thrust" if k in THRUST_KEYS else "model"
        kept = block["vehicle_defaults"][sec].get(k)
        lines.append(
            f"# {k}: not identifiable on any vehicle; "
            + (f"the mission's {kept:g} kept" if kept is not None else "the mission's value applies")
        )
    for line in not_identified(results):
        lines.append(f"# not identifiable: {line}")
    for k in (*MODEL_KEYS, DELAY_KEY, *THRUST_KEYS):
        out = team_members(results, k)[1]
        if out:
            lines.append(
                f"# {k}: team value without vehicle(s) {', '.join(map(str, out))} (fits much worse "
                "than the best: their own values are printed, not used)"
            )
    return "\n".join(lines) + "\n" + yaml.safe_dump(block, sort_keys=False, default_flow_style=None)


def merge_into_mission(mission_data: dict, block: dict) -> dict:
    """A copy of a mission file's data (as loaded from YAML) with the block applied:
    ``vehicle_defaults.model`` and ``.thrust`` updated key by key (what the block
    lacks keeps the mission's value) and each vehicle entry's overrides merged into the
    mission's vehicle of that id."""
    out = copy.deepcopy(mission_data)
    vd = out.setdefault("vehicle_defaults", {}) or {}
    out["vehicle_defaults"] = vd
    for sec in ("model", "thrust"):
        vd[sec] = {**(vd.get(sec) or {}), **block["vehicle_defaults"].get(sec, {})}
    by_id = {v["id"]: v for v in out.get("vehicles", [])}
    for entry in block.get("vehicles", []):
        v = by_id.get(entry["id"])
        if v is None:
            continue
        for sec in ("model", "thrust"):
            if sec in entry:
                v[sec] = {**vd[sec], **(v.get(sec) or {}), **entry[sec]}
    return out


def summary_text(results: list[VehicleIdentification]) -> str:
    """The per-vehicle table: each constant with its 95 % interval, and the fit quality."""
    lines = []
    for r in sorted(results, key=lambda r: r.sysid):
        lines.append(
            f"vehicle {r.sysid}: {r.duration_s:.1f} s of flight, vehicle clock mapped by {r.clock}, "
            f"tilt in {r.tilt_frame} axes, thrust {'with' if r.tilt_compensated else 'without'} "
            "the station's tilt compensation"
        )
        rows: list[tuple[str, Estimate, Estimate | None, float | None, float | None, str]] = [
            ("pitch  a_theta", r.pitch.a, r.pitch.delay, r.pitch.rms, r.pitch.vaf, "rad"),
            ("roll   a_phi", r.roll.a, r.roll.delay, r.roll.rms, r.roll.vaf, "rad"),
            ("yaw    a_r", r.heading.a, r.heading.delay, r.heading.rms, r.heading.vaf, "rad/s"),
            ("thrust hover", r.thrust.hover, r.thrust.delay, r.thrust.rms, r.thrust.vaf, "m/s"),
            ("thrust slope", r.thrust.slope, None, None, None, ""),
        ]
        for name, e, d, rms, vaf, unit in rows:
            q = ""
            if rms is not None and vaf is not None and math.isfinite(rms):
                q = f"  rms {rms:.3g} {unit}, VAF {100 * vaf:.2f} %"
            dl = ""
            if d is not None and d.value is not None:  # identified
                lo, hi = d.ci95 if d.ci95 is not None else (d.value, d.value)
                dl = f"  delay {1e3 * d.value:.1f} [{1e3 * lo:.1f}, {1e3 * hi:.1f}] ms"
            lines.append(f"  {name:15s} {e.text()}{dl}{q}")
        if r.heading.gain is not None and r.heading.gain.identified:
            lines.append(f"  {'yaw    gain':15s} {r.heading.gain.text()} (heading error -> yaw-rate demand)")
        dead = r.delay()
        a = r.pitch.a.value
        if dead is not None and a is not None:
            lines.append(
                f"  dead time {1e3 * dead:.1f} ms = {dead * a:.2f} x the pitch time constant 1/a_theta "
                f"({1e3 / a:.0f} ms): {'matters for the controller' if dead * a > 0.1 else 'small'}"
            )
    return "\n".join(lines)
