"""The results page (docs/results.md): our numbers beside the paper's for each of its
studies, the figures, and one line per conclusion of the paper saying whether it
reproduced and why.

:func:`page_studies` fixes the grids (sized so that ``gcs results`` takes a few
minutes on two cores); :func:`render` turns the finished
:class:`gcs.studies.paper.StudyTable` objects into Markdown; :func:`write_page` writes the
page and its PNGs (under ``img/`` beside the page).
"""

from __future__ import annotations

import math
import os
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeGuard

from ..fileio import write_atomic
from ..mission import Mission
from .paper import (
    DIVERGED_M,
    PAPER_LQR_TATD_M,
    PAPER_OPEN_OVER_CLOSED,
    PAPER_R_DIVERGES_BELOW,
    PAPER_R_OPT,
    PAPER_TABLE_V,
    PAPER_TABLE_VI,
    PAPER_TS10_WITHIN,
    Study,
    StudyTable,
    alpha_study,
    compare_study,
    leader_study,
    r_study,
    ts_study,
)

PAGE_ALPHAS = (0.2, 0.5, 0.8, 0.9, 0.99, 1.0)
PAGE_R_GRID = (1, 100, 500, 1000, 3000, 10000)
PAGE_TS = (0.5, 1, 2, 5, 10, 15, 20)
PAGE_TS_NONLINEAR = (0.5, 2, 10)
PAGE_TABLE_VI_INDEX = (0, 2, 4)


def page_studies(mission: Mission) -> list[Study]:
    """The studies of the page, with grids shrunk to fit a few minutes on two cores
    (the nonlinear plant costs about ten linear runs; of Table VI each row's two ends
    and centre are flown, with the paper's predictor only; ``gcs study R`` flies all)."""
    return [
        leader_study(mission),
        alpha_study(mission, PAGE_ALPHAS),
        r_study(mission, PAGE_R_GRID, aware_on_table_vi=False, table_vi_index=PAGE_TABLE_VI_INDEX),
        ts_study(mission, PAGE_TS, nonlinear_grid=PAGE_TS_NONLINEAR),
        compare_study(mission),
    ]


# --- formatting -----------------------------------------------------------------


def _f(v: Any) -> TypeGuard[float]:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def mm(v: Any, digits: int = 3) -> str:
    """A length in m shown in units of 10^-3 m (as the paper's tables); '—' if missing."""
    if not _f(v):
        return "—"
    x = v * 1e3
    return f"{x:.{digits}f}" if abs(x) < 1e4 else f"{x:.3g}"


def num(v: Any, fmt: str = ".4g") -> str:
    return format(v, fmt) if _f(v) else "—"


def pct(v: Any) -> str:
    """A relative change as a signed percentage (below 0.005 % shown as +0.00 %; beyond
    +1000 % as a factor, e.g. '5,070 times')."""
    if not _f(v):
        return "—"
    if v >= 10:
        return f"{1 + v:,.0f} times"
    return f"{100 * (v if abs(v) >= 5e-5 else 0.0):+.2f} %"


def _status(r: dict) -> str:
    s = r.get("status", "")
    if s == "diverged":
        return f"diverged ({', '.join(r.get('diverged_axes', ''))})" if r.get("diverged_axes") else "diverged"
    return {"plan-error": "refused: unstable sampled loop", "refused": "refused by the schema"}.get(s, s)


def md_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub Markdown table."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _img(table: StudyTable, stem: str, alt: str) -> str:
    return f"![{alt}](img/{stem}.png)"


# --- sections -------------------------------------------------------------------


def graph_classes(mission: Mission) -> list[list[int]]:
    """Drones (1-based) grouped by their sorted hop distances to all others: drones in
    one group sit in equivalent places of the graph (e.g. mirror images on a path)."""
    team = mission.team()
    n = team.n
    dist = [[math.inf] * n for _ in range(n)]
    for i in range(n):
        dist[i][i] = 0
    for a, b in team.edges:
        dist[a][b] = dist[b][a] = 1
    for k in range(n):  # Floyd-Warshall on at most a few dozen drones
        for i in range(n):
            for j in range(n):
                if dist[i][k] + dist[k][j] < dist[i][j]:
                    dist[i][j] = dist[i][k] + dist[k][j]
    groups: dict[tuple, list[int]] = {}
    for i in range(n):
        groups.setdefault(tuple(sorted(dist[i])), []).append(i + 1)
    return sorted(groups.values(), key=lambda g: sum(sorted(dist[g[0] - 1])))


def _leader_section(t: StudyTable, mission: Mission) -> tuple[str, list[str]]:
    rows = [
        [
            r["leader"],
            mm(r["tatd_x_m"]),
            mm(r["paper_tatd_x_m"]),
            mm(r["tatd_3d_m"]),
            mm(r["formation_deviation_m"]),
            _status(r),
        ]
        for r in t.rows
    ]
    s = t.summary
    spread = s["max_over_min_x"]  # (the leader study always reports it)
    by_leader = {r["leader"]: r for r in t.rows}
    classes = [g for g in graph_classes(mission) if all(ld in by_leader for ld in g)]
    text = [
        "## Table V: the choice of leader",
        "",
        "Closed loop, alpha = 0.2 for every drone, R = 1. TATD in 10^-3 m from 5 s.",
        "",
        md_table(["leader", "ours, x only", "paper, x only", "ours, 3-D", "formation deviation", "status"], rows),
        "",
        _img(t, "study-leader", "TATD by leader"),
        "",
    ]

    def group_text(g: list[int], key: str, scale: float = 1e3) -> str:
        return "/".join(f"{by_leader[ld][key] * scale:.3f}" if _f(by_leader[ld].get(key)) else "—" for ld in g)

    paper_spread = max(PAPER_TABLE_V) / min(PAPER_TABLE_V)
    means = [
        sum(by_leader[ld]["tatd_x_m"] for ld in g) / len(g)
        for g in classes
        if all(_f(by_leader[ld]["tatd_x_m"]) for ld in g)
    ]
    rising = len(means) > 1 and all(b > a for a, b in zip(means, means[1:], strict=False))
    within = max(
        (
            max(by_leader[ld]["tatd_x_m"] for ld in g) / min(by_leader[ld]["tatd_x_m"] for ld in g)
            for g in classes
            if len(g) > 1
        ),
        default=math.nan,
    )
    paper_groups = "; ".join(
        f"drones {'/'.join(map(str, g))}: " + "/".join(f"{PAPER_TABLE_V[ld - 1] * 1e3:.3f}" for ld in g)
        for g in classes
        if len(g) > 1 and max(g) <= len(PAPER_TABLE_V)
    )
    lines = [
        "**Table V, exchanging the leader changes little except drone 3 (about 100x):** "
        + (
            "the first half reproduced, the drone 3 outlier not. "
            if _f(spread) and spread < 1.5
            else "not reproduced. "
        )
        + f"Our largest/smallest x-only TATD over the leaders is {num(spread, '.3f')} (the paper's: "
        f"{paper_spread:.0f}). The graph's drones fall into equivalent places "
        + ", ".join("{" + ", ".join(map(str, g)) + "}" for g in classes)
        + " (equal hop distances to the rest; the paper's graph is the path 4-2-1-3-5, mirror-symmetric "
        "about drone 1), and with equal alpha and R the team game only sees the leader's place: ours pair up "
        + "; ".join(f"drones {'/'.join(map(str, g))}: {group_text(g, 'tatd_x_m')}" for g in classes if len(g) > 1)
        + f" (within {100 * (within - 1):.1f} %; the rest is the drones' different offsets and initial states). "
        f"The paper's own pairs ({paper_groups}) agree with that except drone 3, the mirror image of drone 2: "
        "we have no mechanism for its 358.8e-3 and read it as an artefact of the paper's setup.",
        "**Conclusion 2, changing leadership changes formation errors depending on the network's symmetry:** "
        + ("reproduced, small: " if rising else "not reproduced: ")
        + "mean x-only TATD per place in the graph, from the centre outwards: "
        + ", ".join(f"{{{', '.join(map(str, g))}}} {m_ * 1e3:.3f}" for g, m_ in zip(classes, means, strict=False))
        + " x 10^-3 m; leaders in equivalent places give near-equal results"
        + (", a more central leader a lower TATD" if rising else ", with no trend from the centre outwards")
        + f"; the whole effect is {100 * (spread - 1):.1f} % here.",
    ]
    return "\n".join(text), lines


def _alpha_section(t: StudyTable, mission: Mission) -> tuple[str, list[str]]:
    cases = []
    for r in t.rows:
        if r["alpha_leader"] is not None and r["case"] not in cases:
            cases.append(r["case"])
    alphas = sorted({r["alpha_leader"] for r in t.rows if r["alpha_leader"] is not None})
    cell = {(r["alpha_leader"], r["case"]): r for r in t.rows}
    rows = []
    for a in alphas:
        line = [f"{a:g}"]
        for c in cases:
            rc = cell.get((a, c))
            line.append(mm(rc["tatd_x_m"]) if rc and rc["status"] == "ok" else _x_alone_cell(rc) if rc else "—")
        rows.append(line)
    lqr = t.rows[-1]
    s = t.summary
    text = [
        "## Fig. 6: the leader's Pareto weight",
        "",
        "Closed loop; the leader's weight alpha_l, the others share 1 - alpha_l equally; R as in the mission. "
        "TATD x only, in 10^-3 m."
        + (
            " 'sampled design' is the exact sampled-data optimum instead of the paper's emulation (continuous "
            f"design sampled at {mission.spec.controller.command_rate_hz:g} Hz)."
            if any("sampled design" in c for c in cases)
            else ""
        ),
        "",
        md_table(["alpha_l"] + cases, rows),
        "",
        *([_x_alone_note(t, mission), ""] if any(_f(r.get("tatd_x_alone_m")) for r in t.rows) else []),
        f"General optimal control (independent LQR, q = 5 on each drone's own state): ours "
        f"{mm(lqr['tatd_x_m'])} x 10^-3 m (3-D {mm(lqr['tatd_3d_m'])}), paper {PAPER_LQR_TATD_M * 1e3:.1f} x 10^-3 m.",
        "",
        _img(t, "study-alpha", "TATD against the leader's weight"),
        "",
    ]
    n_cmp, n_below = s.get("alphas_compared", 0), s.get("formation_below_path_only", 0)
    falls = s.get("falls", {})
    unstable = s.get("first_unstable", {})
    fp_unstable = unstable.get("formation+path")
    samp_unstable = unstable.get("formation+path, sampled design")
    coop_below, coop_runs = s.get("coop_below_lqr", 0), s.get("coop_runs", 0)
    gaps = [
        cell[(a, "path only")]["tatd_x_m"] / cell[(a, "formation+path")]["tatd_x_m"] - 1
        for a in alphas
        if (a, "path only") in cell
        and (a, "formation+path") in cell
        and cell[(a, "path only")]["status"] == "ok"
        and cell[(a, "formation+path")]["status"] == "ok"
    ]
    lines = [
        "**Fig. 6, tracking formation and path beats tracking the path only:** "
        + ("reproduced" if n_cmp and n_below == n_cmp else "partly reproduced" if n_below else "not reproduced")
        + f": lower at {n_below} of the {n_cmp} weights where both cases are stable; path-only minus "
        f"formation-and-path is {pct(min(gaps, default=math.nan))} to {pct(max(gaps, default=math.nan))} of "
        "the latter, a small effect.",
        "**Fig. 6, TATD falls as the leader's weight grows:** "
        + ("reproduced" if falls.get("path only") and falls.get(cases[0]) else "partly reproduced")
        + f" (monotone: {', '.join(f'{c}: {_yn(v)}' for c, v in falls.items())}); from the smallest to the "
        "largest stable weight TATD falls by "
        + ", ".join(f"{100 * v:.2f} % ({c})" for c, v in _falls_by(cell, alphas, cases).items())
        + ".",
        "**Fig. 6, a leader weight of 100 % is unstable:** "
        + ("reproduced only through the discretization. " if fp_unstable is not None else "not reproduced. ")
        + "alpha_l = 1 leaves the followers with alpha = 0, which "
        f"the mission schema refuses ('{s.get('refusal') or 'alpha must be > 0'}'). "
        + (
            f"With the mission's design the formation-and-path case is refused as unstable from alpha_l = "
            f"{fp_unstable:g} (sampled closed-loop spectral radius >= 1 at "
            f"{mission.spec.controller.command_rate_hz:g} Hz"
            + (
                f" on the {_axes_text(cell.get((fp_unstable, 'formation+path'), {}))}"
                if cell.get((fp_unstable, "formation+path"), {}).get("unstable_axes")
                else ""
            )
            + ": the followers' gains grow as 1/alpha_i, beyond what the sampling supports"
            + (
                f"; the x axis that Fig. 6 measures stays stable there, x-only TATD "
                f"{mm(cell[(fp_unstable, 'formation+path')]['tatd_x_alone_m'])} x 10^-3 m, see the table note"
                if _f(cell.get((fp_unstable, "formation+path"), {}).get("tatd_x_alone_m"))
                else ""
            )
            + ")"
            if fp_unstable is not None
            else "With the mission's design every weight tried was stable"
        )
        + (
            "; the exact sampled design stays stable at every alpha_l tried (up to "
            f"{max(alphas_ok_sampled(cell, alphas), default=math.nan):g}), so the instability is the emulation's "
            "discretization, not the game."
            if samp_unstable is None and "formation+path, sampled design" in cases
            else "."
        ),
        "**Fig. 6 / Conclusion 1, the cooperative game beats general optimal control on TATD:** "
        + (
            "not reproduced: "
            if coop_below < coop_runs / 2
            else "partly reproduced: "
            if coop_below < coop_runs
            else "reproduced: "
        )
        + f"{coop_below} of {coop_runs} stable cooperative runs have a lower x-only TATD than our LQR "
        f"({mm(lqr['tatd_x_m'])} x 10^-3 m; the paper's LQR: {PAPER_LQR_TATD_M * 1e3:.1f}). TATD measures each "
        "drone's absolute tracking, and our LQR weights every drone's absolute error with q = 5 while the "
        "team game puts q on the leader only; the cooperative game wins on formation deviation in "
        f"{s.get('coop_formation_below_lqr', 0)} of {coop_runs} runs (see the comparison below).",
    ]
    return "\n".join(text), lines


def _axes_text(r: dict) -> str:
    """'z axis' / 'y and z axes' from a row's ``unstable_axes`` ('z', 'y,z')."""
    axes = [a for a in (r.get("unstable_axes") or "").split(",") if a]
    if len(axes) < 2:
        return f"{axes[0]} axis" if axes else ""
    return ", ".join(axes[:-1]) + f" and {axes[-1]} axes"


def _x_alone_cell(r: dict) -> str:
    """A refused run's cell: its x-only TATD where only another axis was unstable."""
    if r.get("status") == "plan-error" and _f(r.get("tatd_x_alone_m")):
        return f"{mm(r['tatd_x_alone_m'])} ({_axes_text(r)} unstable)"
    if r.get("status") == "plan-error" and r.get("unstable_axes"):
        return f"refused: unstable sampled loop ({_axes_text(r)})"
    return _status(r)


def _x_alone_note(t: StudyTable, mission: Mission) -> str:
    """How the marked cells of the Fig. 6 table were computed."""
    marked = sorted(
        {(r["alpha_leader"], r["case"], r.get("unstable_axes", "")) for r in t.rows if _f(r.get("tatd_x_alone_m"))}
    )
    where = "; ".join(f"alpha_l = {a:g}, {c}" for a, c, _ in marked)
    return (
        f"Marked cells ({where}): the plan is refused, as the station and `gcs sim` refuse it, because the "
        "sampled closed loop of the named axis is unstable (spectral radius >= 1 at "
        f"{mission.spec.controller.command_rate_hz:g} Hz); the x axis is stable. Model, law and protection "
        "are exactly decoupled by axis on the linear plant (block-diagonal matrices, each input clipped on "
        "its own), so the x-only TATD shown is that of the x axis alone: the same plan flown with the "
        "stability check limited to x (`build_plan(..., check_axes=('x',))`), only its x axis read. It is "
        "left out of the conclusions below, which use fully stable runs only."
    )


def _falls_by(cell: dict, alphas: Sequence[float], cases: Sequence[str]) -> dict[str, float]:
    """Per case: 1 - TATD at the largest stable alpha_l / TATD at the smallest."""
    out = {}
    for c in cases:
        ys = [cell[(a, c)]["tatd_x_m"] for a in sorted(alphas) if (a, c) in cell and cell[(a, c)]["status"] == "ok"]
        if len(ys) > 1:
            out[c] = 1.0 - ys[-1] / ys[0]
    return out


def alphas_ok_sampled(cell: dict, alphas: Sequence[float]) -> list[float]:
    """Leader weights at which the sampled-design case flew ('ok')."""
    return [a for a in alphas if cell.get((a, "formation+path, sampled design"), {}).get("status") == "ok"]


def _x_flew(r: dict) -> bool:
    """The run flew and its x-only TATD stayed bounded (other axes may have diverged)."""
    return r.get("status") in ("ok", "diverged") and "x" not in (r.get("diverged_axes") or "") and _f(r.get("tatd_x_m"))


def _yn(v: Any) -> str:
    return "n/a" if v is None else ("yes" if v else "no")


def _r_section(t: StudyTable, mission: Mission) -> tuple[str, list[str]]:
    s = t.summary
    sweep = [r for r in t.rows if r.get("drone") is not None]
    tv_rows = []
    for d, (vals, paper_vals) in PAPER_TABLE_VI.items():
        for v, p in zip(vals, paper_vals, strict=False):
            r = next((r for r in sweep if r["drone"] == d and r["R_i"] == float(v) and r["tag"] == "unaware"), None)
            tv_rows.append(
                [
                    d,
                    f"{v:g}",
                    mm(p, 1),
                    mm(r["tatd_x_m"], 1) if r else "not flown",
                    mm(r["tatd_3d_m"], 1) if r else "",
                    _status(r) if r else "",
                ]
            )
    grid = sorted({r["R_i"] for r in sweep if not r.get("table_vi")} | set())
    fig_rows = []
    for d in range(1, len(PAPER_R_OPT) + 1):
        line = [f"R_{d}"]
        for g in grid:
            cells = []
            for tag in ("unaware", "aware"):
                r = next((r for r in sweep if r["drone"] == d and r["R_i"] == g and r["tag"] == tag), None)
                ok = r is not None and "x" not in (r.get("diverged_axes") or "") and _f(r.get("tatd_x_m"))
                cells.append(mm(r["tatd_x_m"], 1) if ok and r is not None else ("div." if r else "—"))
            line.append(" / ".join(cells))
        fig_rows.append(line)
    un, aw = s.get("unaware_at_r_opt") or {}, s.get("aware_at_r_opt") or {}
    closed_ref = s.get("closed_mission_R_tatd_x_m")
    text = [
        "## Fig. 9 and Table VI: the control weights R_i",
        "",
        f"Open loop with the inclination protection applied at the plant; one drone's R_i swept, the others at "
        f"the paper's optimized R = {list(PAPER_R_OPT)}. 'unaware' is the paper's predictor (10d-f), which "
        "ignores the protection; 'aware' clips its predicted inputs exactly as the vehicle does (ours). "
        "TATD x only, in 10^-3 m; 'div.' = x-only TATD above "
        f"{DIVERGED_M:g} m.",
        "",
        "Fig. 9, unaware / aware:",
        "",
        md_table(["drone"] + [f"R_i = {g:g}" for g in grid], fig_rows),
        "",
        _img(t, "study-R-unaware", "open loop, unaware predictor"),
        _img(t, "study-R-aware", "open loop, aware predictor"),
        "",
        "Table VI (unaware predictor; 'not flown': left out of this page for time, `gcs study R` flies every "
        "point; the 3-D column shows the z axis, which the unaware predictor loses at every R, see below):",
        "",
        md_table(["drone", "R_i", "paper", "ours, x only", "ours, 3-D", "status"], tv_rows),
        "",
        f"At the optimized R: open loop (unaware) x-only TATD {mm(un.get('tatd_x_m'))} x 10^-3 m, "
        f"3-D {mm(un.get('tatd_3d_m'))}; open loop (aware) {mm(aw.get('tatd_x_m'))}; closed loop with the same R "
        f"{mm(s.get('closed_r_opt_tatd_x_m'))}; closed loop with R = 1 {mm(closed_ref)}.",
        "",
    ]
    thr = s.get("unaware", {}).get("threshold", {})
    highs = {d: v.get("largest_diverged") for d, v in thr.items()}
    stable = {d: v.get("smallest_stable_above") for d, v in thr.items()}
    best = s.get("unaware", {}).get("best", {})
    best_aw = s.get("aware", {}).get("best", {})
    ratio = un.get("over_closed_mission_R")
    tv_spread = max(
        (max(v) / min(v) - 1 for v in _table_vi_values(sweep).values() if v and min(v) > 0), default=math.nan
    )
    r1_rows = [r for r in sweep if r["R_i"] == 1.0 and r["tag"] == "unaware"]
    r1_div = sum(not _x_flew(r) for r in r1_rows)
    aware_rows = [r for r in sweep if r["tag"] == "aware"]
    aware_n = len(aware_rows)
    aware_div = sum(not _x_flew(r) for r in aware_rows)
    differing = len({(b or {}).get("R_i") for b in best.values()}) > 1
    lines = [
        "**Optimization 2, with R = 1 the open loop diverges under the protection:** "
        + (
            "reproduced for the paper's predictor: "
            if r1_div == len(r1_rows) > 0
            else "partly reproduced: "
            if r1_div
            else "not reproduced: "
        )
        + f"with one R_i = 1 (the others at the optimum) the unaware open loop diverges in x in {r1_div} of "
        f"{len(r1_rows)} cases; the aware predictor, which knows the clipping, diverges in x in {aware_div} of "
        f"{aware_n} runs over the whole sweep (on the linear plant it is exact and equals the closed loop). "
        "The companion claim (it converges without the protection) is the next line.",
        f"**Fig. 9, any R_i below {PAPER_R_DIVERGES_BELOW:g} diverges:** "
        + (
            "reproduced in kind, threshold differs: "
            if any(v is not None for v in highs.values())
            else "not reproduced: "
        )
        + "largest diverging / smallest converging R_i on our grid: "
        + ", ".join(f"R_{d} {num(highs[d], 'g')}/{num(stable[d], 'g')}" for d in sorted(highs))
        + f". The highest thresholds belong to {_x_initial_text(mission, highs)}: R_i sets how hard a drone's "
        "initial errors drive its inputs into the pi/4 tilt clip, so where the threshold sits follows the "
        "initial states and, through the model, our assumed inner-loop constants, while the aware/unaware "
        "contrast holds whatever they are.",
        "**Fig. 9, the best R_i differs per drone and need not grow without limit:** "
        + ("reproduced: " if differing else "not reproduced: ")
        + "best R_i on our grid (unaware): "
        + ", ".join(f"R_{d} {num((b or {}).get('R_i'), 'g')}" for d, b in sorted(best.items()))
        + "; (aware): "
        + ", ".join(f"R_{d} {num((b or {}).get('R_i'), 'g')}" for d, b in sorted(best_aw.items()))
        + ". Table VI's sharp minima (TATD changing by up to 50 % for a 0.2 % change of R_i) are not "
        f"reproduced: across each Table VI row our x-only TATD changes by at most {pct(tv_spread)}, smoothly, "
        "as the solution of an LQ problem does in its weights; we have no mechanism for the paper's jumps.",
        f"**Optimized open loop is about {PAPER_OPEN_OVER_CLOSED:g}x the closed-loop (R = 1) TATD:** "
        + (
            f"same direction, larger factor: {num(ratio, '.1f')}x in x. "
            if _f(ratio) and ratio > 1
            else "not reproduced. "
        )
        + "But the factor comes from R alone, not from the open loop: the closed loop with the same optimized R "
        f"gives the same x-only TATD ({mm(s.get('closed_r_opt_tatd_x_m'))} x 10^-3 m). With our exact discrete "
        "predictor the open loop departs from the closed loop only where the protection clips, and at the "
        f"optimized R the only inputs that clip are {un.get('clipped_inputs') or 'none'}"
        + (f", and only until t = {un['last_clip_s']:.2f} s" if _f(un.get("last_clip_s")) else "")
        + ". That early thrust clip is enough to make the unaware open loop diverge on z "
        f"({mm(un.get('tatd_3d_m'))} x 10^-3 m in 3-D at the optimum; on every R of the sweep): the predictor "
        "believes the thrust was delivered, and the velocity error it never sees makes the altitude drift "
        "for the rest of the mission.",
        "**Conclusion 3, the control weight keeps the open loop clear of the protection, but the optimized "
        "open loop stays worse than the closed loop:** first half reproduced (the larger R_i, the fewer x "
        "inputs clip and the unaware open loop converges in x above the thresholds above); second half "
        "reproduced only with the unaware predictor (3-D, through z) or with model mismatch (nonlinear plant, "
        "see Fig. 11). With the aware predictor on the linear plant the open loop equals the closed loop to "
        "rounding at every R.",
        "**Fig. 9, a team-wide R beyond some range makes formation tracking fail:** not tested: like the "
        "paper's figure we sweep one R_i at a time.",
    ]
    return "\n".join(text), lines


def _monotone_until_divergence(rows: Sequence[dict], col: str) -> bool:
    """Non-decreasing in the given order up to and including the first row that is not 'ok'."""
    ys = []
    for r in rows:
        if not _f(r.get(col)):
            break
        ys.append(r[col])
        if r.get("status") != "ok":
            break
    return len(ys) > 1 and all(b >= a * (1 - 1e-9) for a, b in zip(ys, ys[1:], strict=False))


def _x_initial_text(mission: Mission, highs: dict) -> str:
    """The drones with the largest diverging R_i and their initial x-axis states (x, xdot, theta)."""
    vals = {int(d): v for d, v in highs.items() if _f(v)}
    if not vals:
        return "no drone"
    top = max(vals.values())
    drones = sorted(d for d, v in vals.items() if v == top)
    x0 = mission.initial_states()
    if x0 is None:
        return ", ".join(f"drone {d}" for d in drones)
    start_x = mission.spec.path.waypoints[0][0]
    offsets = mission.spec.team.offsets

    def err(d: int) -> str:
        ex = x0[d - 1][0] - (start_x + offsets[d - 1][0])
        return f"drone {d} (x error {ex:g} m, xdot {x0[d - 1][1]:g} m/s, theta {x0[d - 1][2]:g} rad at t = 0)"

    return ", ".join(err(d) for d in drones)


def _table_vi_values(sweep: list[dict]) -> dict[int, list[float]]:
    """Our unaware x-only TATD at each drone's Table VI points (finite values only)."""
    out: dict[int, list[float]] = {}
    for r in sweep:
        if r.get("table_vi") and r["tag"] == "unaware" and _f(r.get("tatd_x_m")):
            out.setdefault(r["drone"], []).append(r["tatd_x_m"])
    return out


def _ts_section(t: StudyTable, mission: Mission) -> tuple[str, list[str]]:
    series = []
    for r in t.rows:
        if r["series"] not in series:
            series.append(r["series"])
    Ts_all = sorted({r["Ts_s"] for r in t.rows if r["Ts_s"] is not None})
    cell = {(r["series"], r["Ts_s"], r["reference"]): r for r in t.rows}
    rows = []
    for label, key in (
        [("closed loop", (None, "closed loop"))]
        + [
            (
                f"Ts = {x:g} s" + (" (one tick)" if any(r.get("one_tick") and r["Ts_s"] == x for r in t.rows) else ""),
                (x, ""),
            )
            for x in Ts_all
        ]
        + [("open loop", (None, "open loop"))]
    ):
        line = [label]
        for sname in series:
            rc = cell.get((sname, key[0], key[1]))
            if rc is None:
                line += ["", "", ""]
                continue
            line += [
                f"{mm(rc['tatd_x_m'])} ({pct(rc.get('over_closed_x'))})",
                f"{mm(rc['tatd_3d_m'])}" + (f" {_status(rc)}" if rc["status"] != "ok" else ""),
                pct(rc.get("max_saturated_share")).lstrip("+"),
            ]
        rows.append(line)
    header = ["period"] + [f"{s}: {k}" for s in series for k in ("x only (vs closed)", "3-D", "clipped")]
    s = t.summary
    text = [
        "## Fig. 11: the semi-open-loop period Ts",
        "",
        f"Semi-open loop with the paper's optimized R = {list(PAPER_R_OPT)} (as the paper does for this study). "
        "TATD in 10^-3 m; in brackets the change against the closed loop of the same plant; 'clipped' is the "
        "largest share of ticks in which a drone had an input on a protection bound. The linear series uses the "
        "paper's predictor (unaware of the protection), the nonlinear series our aware predictor on the "
        "nonlinear rigid body (model mismatch only).",
        "",
        md_table(header, rows),
        "",
        _img(t, "study-Ts", "TATD x only against Ts"),
        _img(t, "study-Ts-3d", "TATD 3-D against Ts"),
        "",
    ]
    lin = s.get("linear plant, unaware predictor", {})
    nl = s.get("nonlinear plant, aware predictor", {})
    lin_name, nl_name = "linear plant, unaware predictor", "nonlinear plant, aware predictor"
    tick = lin.get("one_tick_minus_closed_3d")
    semis = sorted(
        (r for r in t.rows if r["series"] == lin_name and not r["reference"] and not r.get("one_tick")),
        key=lambda r: r["Ts_s"],
    )
    open_lin = cell.get((lin_name, None, "open loop"), {})
    worst = max(semis, key=lambda r: r["tatd_3d_m"] if _f(r["tatd_3d_m"]) else -1, default={})
    nl_first_bad = min(
        (r["Ts_s"] for r in t.rows if r["series"] == nl_name and not r["reference"] and r["status"] != "ok"),
        default=None,
    )
    nl_short = min(
        (r for r in t.rows if r["series"] == nl_name and not r["reference"]), key=lambda r: r["Ts_s"], default={}
    )
    ts10_ok = [v for v in (lin.get("ts10_over_closed_3d"), nl.get("ts10_over_closed_x")) if _f(v)]
    lines = [
        "**Fig. 11, a shorter Ts gives a lower TATD:** "
        + ("reproduced with model mismatch" if nl.get("monotone_x") else "not reproduced with model mismatch")
        + (
            " and in 3-D on the linear plant"
            if lin.get("monotone_3d")
            else " and in 3-D on the linear plant up to its divergence"
            if _monotone_until_divergence(semis, "tatd_3d_m")
            else ""
        )
        + f" (monotone in Ts: nonlinear plant x {_yn(nl.get('monotone_x'))}, linear plant 3-D "
        f"{_yn(lin.get('monotone_3d'))}, linear plant x {_yn(lin.get('monotone_x'))}). On the linear plant the "
        "x axis does not depend on Ts"
        + (
            " at all"
            if lin.get("monotone_x") and _f(lin.get("ts10_over_closed_x")) and abs(lin["ts10_over_closed_x"]) < 1e-9
            else ""
        )
        + f": at the optimized R the inputs that clip in the open loop are {open_lin.get('clipped_inputs') or 'none'}"
        + (f" (until t = {open_lin['last_clip_s']:.2f} s)" if _f(open_lin.get("last_clip_s")) else "")
        + ", so in x the paper's predictor is exact and re-planning has nothing to correct; the effect lives "
        "on z (thrust clipping) and, with model mismatch, on every axis.",
        "**Fig. 11, bounded below by the closed loop and above by the open loop:** "
        + (
            "lower bound reproduced"
            if lin.get("above_closed_x") and nl.get("above_closed_x")
            else "lower bound not reproduced"
        )
        + (
            "; upper bound reproduced"
            if nl.get("below_open_x") and lin.get("below_open_3d")
            else "; upper bound reproduced on the nonlinear plant but not in 3-D on the linear one"
            if nl.get("below_open_x")
            else "; upper bound not reproduced"
        )
        + (
            f": with the unaware predictor a long period does worse than one open-loop plan (3-D "
            f"{mm(worst.get('tatd_3d_m'))} at Ts = {num(worst.get('Ts_s'), 'g')} s against "
            f"{mm(open_lin.get('tatd_3d_m'))} x 10^-3 m; clipped {pct(worst.get('max_saturated_share')).lstrip('+')} "
            f"of the ticks against {pct(open_lin.get('max_saturated_share')).lstrip('+')}). Each re-plan starts "
            "from the error the last one let grow, asks for more thrust than the clip allows, and the predictor, "
            "unaware of the clip, plans on; the error compounds from period to period, where the single open-loop "
            "plan clips once at the start and then only drifts."
            if not lin.get("below_open_3d")
            else "."
        )
        + f" Semi-open with Ts = one tick equals the closed loop (|difference| {num(tick, '.1e')} m in 3-D).",
        f"**Fig. 11 / Conclusion 4, Ts = 10 s within {PAPER_TS10_WITHIN:.0%} of the closed loop:** "
        + ("reproduced" if ts10_ok and all(v <= PAPER_TS10_WITHIN for v in ts10_ok) else "not reproduced")
        + f": against the closed loop, on the linear plant {pct(lin.get('ts10_over_closed_3d'))} in 3-D (x only "
        f"{pct(lin.get('ts10_over_closed_x'))}, trivially, as said above); on the nonlinear plant "
        f"{pct(nl.get('ts10_over_closed_x'))} in x, "
        + (
            f"within 2 % up to Ts = {nl['largest_Ts_within_2pct_x']:g} s"
            if _f(nl.get("largest_Ts_within_2pct_x"))
            else f"beyond 2 % already at the shortest period ({pct(nl_short.get('over_closed_x'))} at Ts = "
            f"{num(nl_short.get('Ts_s'), 'g')} s)"
        )
        + (f" and diverged from Ts = {nl_first_bad:g} s" if nl_first_bad is not None else "")
        + ". The paper does not describe a plant that differs from its design model; ours (full rotation, "
        "thrust along the tilted body axis, drone 3 starting at 3 rad of pitch, far outside the linearization) "
        "makes any prediction stale within seconds, so only short periods work, and the paper's tolerance of "
        "long periods is not reproduced.",
    ]
    return "\n".join(text), lines


def _compare_section(t: StudyTable, mission: Mission) -> tuple[str, list[str]]:
    rows = [
        [
            r["controller"],
            mm(r["tatd_x_m"]),
            pct(r.get("tatd_x_m_vs_coop")),
            mm(r["tatd_3d_m"]),
            mm(r["formation_deviation_m"]),
            pct(r.get("formation_deviation_m_vs_coop")),
            num(r["team_cost"], ".5g"),
            pct(r.get("team_cost_vs_coop")),
            num(r["plan_time_s"], ".1f"),
            _status(r),
        ]
        for r in t.rows
    ]
    best = t.summary.get("best", {})
    text = [
        "## Cooperative game against Nash games and general optimal control",
        "",
        "Closed loop, the paper's mission as given (alpha = 0.2, R = 1). TATD and formation deviation in "
        "10^-3 m; the team cost sum_i alpha_i J_i uses the same weights for every controller.",
        "",
        md_table(
            [
                "controller",
                "TATD x",
                "vs coop.",
                "TATD 3-D",
                "formation dev.",
                "vs coop.",
                "team cost",
                "vs coop.",
                "plan [s]",
                "status",
            ],
            rows,
        ),
        "",
        _img(t, "study-compare", "controllers relative to the cooperative game"),
        "",
    ]
    coop = next((r for r in t.rows if r["strategy"] == "closed"), {})
    nash = [r for r in t.rows if r["strategy"] in ("nash", "open-nash")]
    diffs = [abs(r.get("tatd_x_m_vs_coop", math.nan)) for r in nash if _f(r.get("tatd_x_m_vs_coop"))]
    second_cost = min(
        (r["team_cost_vs_coop"] for r in t.rows if r is not coop and _f(r.get("team_cost_vs_coop"))), default=math.nan
    )
    lines = [
        "**Conclusion 1, the cooperative game is significantly better than non-cooperative games and general "
        "optimal control:** "
        + ("not reproduced: " if best.get("tatd_x_m") != coop.get("controller") else "reproduced on TATD: ")
        + f"lowest x-only TATD: {best.get('tatd_x_m')}; lowest formation deviation: "
        f"{best.get('formation_deviation_m')}; lowest team cost: {best.get('team_cost')}. The Nash games differ "
        f"from the cooperative one by at most {100 * max(diffs, default=math.nan):.1f} % in x-only TATD: at these "
        "weights (R = 1, w = 5, q = 5) the four laws are close to one another, and no difference is "
        "'significant'. "
        + (
            "The cooperative law has the lowest team cost, as the optimum of that cost should"
            + (f" (the runner-up within {100 * second_cost:.3f} %)" if _f(second_cost) else "")
            + "."
            if best.get("team_cost") == coop.get("controller")
            else "The cooperative law minimizes the team cost only without constraints; the protection clips the "
            "inputs at the start of every run, so even its own cost need not come out lowest, and here it does not."
        ),
    ]
    return "\n".join(text), lines


def _unprotected_line(extras: dict[str, Any]) -> str:
    """Figs. 7-8: the open loop with R_i = 1 for every drone, with and without the protection."""
    u = extras.get("unprotected")
    head = "**Figs. 7-8, with R_i = 1 for every drone the open loop converges without the protection:** "
    if not u:
        return head + "not measured on this page (`gcs results` measures it)."
    converges = _f(u.get("open_unbounded_tatd_x_m")) and u["open_unbounded_tatd_x_m"] <= DIVERGED_M
    diverges = not (_f(u.get("open_protected_tatd_x_m")) and u["open_protected_tatd_x_m"] <= DIVERGED_M)
    return (
        head
        + ("reproduced" if converges and diverges else "partly reproduced" if converges else "not reproduced")
        + ", tested (`tests/test_unprotected_open_loop.py`): on the mission as given (R_i = 1, alpha = 0.2), "
        "with the inputs unbounded (`InputBounds.unbounded`, in the predictor and at the plant) the paper's "
        f"open loop gives x-only TATD {mm(u.get('open_unbounded_tatd_x_m'))} x 10^-3 m "
        f"(3-D {mm(u.get('open_unbounded_tatd_3d_m'))}), the unclipped closed loop's "
        f"{mm(u.get('closed_unbounded_tatd_x_m'))} (largest state difference "
        f"{num(u.get('max_state_difference'), '.1e')}: the predictor is the exact plant, so without clipping "
        "the open loop is the closed loop); with the protection the same open loop "
        + ("diverges" if diverges else "stays bounded")
        + f" (x only {mm(u.get('open_protected_tatd_x_m'))} x 10^-3 m)."
    )


def _resolve_line(tables: Sequence[StudyTable], mission: Mission, extras: dict[str, Any]) -> str:
    """The re-solving time: the cooperative plan of the page's mission, timed by
    ``gcs results`` itself (``extras['plan_times_s']``), and the Nash plans of the sweeps."""
    from ..planning import mission_path

    def plans(strategies: tuple[str, ...]) -> list[float]:
        return sorted(
            r["plan_time_s"]
            for t in tables
            for r in t.rows
            if r.get("strategy") in strategies and _f(r.get("plan_time_s")) and r["plan_time_s"] > 0.01
        )

    coop, nash = sorted(extras.get("plan_times_s") or []), plans(("nash", "open-nash"))
    median = coop[len(coop) // 2] if coop else math.nan
    c = mission.spec.controller
    duration = mission_path(mission).duration
    return (
        "**Re-solving on the paper's platform took about 2 s:** "
        + ("faster: " if _f(median) and median < 1.0 else "comparable: " if _f(median) else "not measured: ")
        + f"a cooperative plan ({c.design} design; Riccati and costate sweeps over the {duration:.1f} s mission "
        f"at {c.command_rate_hz:g} Hz, the stability check and the predictor) took {num(median, '.2f')} s "
        f"(median of {len(coop)} calls of `build_plan` on `{mission.source}` after one warm-up, "
        f"{num(coop[0] if coop else math.nan, '.2f')} to {num(coop[-1] if coop else math.nan, '.2f')} s, timed "
        "by `gcs results` in one process on a machine shared with other jobs; `python tools/bench.py` "
        "re-measures it); a Nash plan took "
        + " and ".join(f"{v:.0f} s" for v in nash)
        + " (coupled Riccati ODEs integrated to rtol 1e-9, "
        "timed inside the sweep's worker processes)."
    )


SECTIONS = {
    "leader": _leader_section,
    "alpha": _alpha_section,
    "R": _r_section,
    "Ts": _ts_section,
    "compare": _compare_section,
}


def sitl_section(flights: dict[str, Any] | None) -> list[str]:
    """The ArduCopter SITL flights (``docs/sitl-flights.json`` of ``tools/sitl_flights.py``)
    as a Markdown section; empty without them."""
    if not flights:
        return []
    rows = [
        [
            f["vehicles"],
            f["strategy"],
            "-" if f.get("Ts_s") is None else f"{f['Ts_s']:g} s",
            f["model"],
            f.get("outcome", "-"),
            mm(f.get("tatd_3d_m")),
            mm(f.get("formation_deviation_m")),
            "-" if f.get("within_5ms") is None else f"{100 * f['within_5ms']:.1f} %",
            "-" if f.get("load") is None else f"{f['load']:g}",
        ]
        for f in flights["flights"]
    ]
    guessed = any(f["model"] == "guessed" for f in flights["flights"])
    out = [
        "## ArduCopter SITL flights",
        "",
        "missions/sitl-arducopter.yaml (the path and formation of missions/waypoints.yaml) flown by five "
        "ArduCopter SITL quads (ArduCopter 4.7, `+` frame, about 3 kg), one fleet flown flight after flight, "
        "beside the same mission on mock vehicles and offline. *identified*: the shipped model (`gcs identify --fly`: "
        "attitude loops 6.6 and 7.4 1/s, 35 ms dead time, compensated; hover 0.367, 25 m/s^2 per unit thrust)"
        + (
            "; *guessed*: a_theta = a_phi = 6.7 1/s, a_r = 5 1/s, no dead time, hover 0.365, 22 m/s^2 per unit "
            "thrust, with the same weights, disturbance and velocity-bias estimation"
            if guessed
            else ""
        )
        + ". TATD 3-D and formation deviation in mm; *load*: the machine's 1-minute load average (2 cores) "
        "when the flight started (the station and the simulators run in real time).",
        "",
        md_table(
            [
                "vehicles",
                "strategy",
                "Ts",
                "model",
                "outcome",
                "TATD 3-D",
                "formation dev.",
                "ticks within 5 ms",
                "load",
            ],
            rows,
        ),
        "",
        "![desired (dashed) and flown paths on SITL](img/sitl-paths.png)",
        "",
    ]
    axes = flights.get("closed_identified_error_by_axis")
    ident = [f for f in flights["flights"] if f["vehicles"] == "SITL" and f["model"] == "identified"]
    closed = next((f for f in ident if f["strategy"] == "closed"), None)
    semi = sorted((f for f in ident if f["strategy"] == "semi-open"), key=lambda f: f["Ts_s"])
    windows = ""
    if closed and semi and closed.get("tatd_3d_m"):
        windows = ", ".join(f"{f['tatd_3d_m'] / closed['tatd_3d_m']:.2g}x with Ts {f['Ts_s']:g} s" for f in semi)
        windows = f" (its TATD 3-D against the closed loop's: {windows})"
    if axes:
        out += [
            "What limits tracking on the real autopilot (closed loop, identified model, from its log): the error "
            "per axis, mean (a steady offset) / standard deviation, "
            + ", ".join(f"{k} {v['mean_m'] * 1e3:+.1f} / {v['std_m'] * 1e3:.1f} mm" for k, v in axes.items())
            + ". The mocks fly the planner's own linear model; SITL is a rigid body behind ArduPilot's attitude "
            "controller (input shaping, rate and acceleration limits), which the first-order-plus-dead-time model "
            "only approximates. The semi-open loop flies each window of Ts open loop on that approximation, "
            "so the longer the window the further it drifts" + windows + "; over 2 s each re-plan starts with "
            "a correction that reaches the 30 deg clip.",
            "",
        ]
    return out + [
        f"Re-measure: `{flights.get('command', 'python tools/sitl_flights.py --sitl PATH')}` (about 10 minutes; "
        "a quiet machine gives the best figures: the station runs in real time beside the five simulators).",
        "",
    ]


def render(
    tables: Sequence[StudyTable],
    mission: Mission,
    runs: dict[str, dict[str, Any]] | None = None,
    extras: dict[str, Any] | None = None,
) -> str:
    """The whole page as Markdown; ``runs`` maps a study to the run that computed it
    (wall_s, cpu_s, date, workers, studies); ``extras`` holds the figures measured
    outside the sweeps: ``unprotected`` (:func:`gcs.studies.paper.unprotected_open_loop`) and
    ``plan_times_s`` (:func:`gcs.studies.paper.plan_times`)."""
    extras = extras or {}
    m = mission.spec
    mod = m.vehicle_defaults.model
    seen: dict[tuple, dict[str, Any]] = {}
    for info in (runs or {}).values():
        if "wall_s" in info:
            seen.setdefault((info.get("date"), round(info["wall_s"], 1)), info)
    timing = "; ".join(
        f"{', '.join(i.get('studies', []))} computed on {i.get('date')} in {i['wall_s']:.0f} s wall "
        f"({i.get('cpu_s', math.nan):.0f} s CPU) with {i.get('workers')} worker processes"
        for i in seen.values()
    )
    host = f"{platform.machine()}, {os.cpu_count()} cores, shared with other jobs while it ran"
    head = [
        "# Results: the paper's studies with gcs",
        "",
        f"Generated by `gcs results --mission {mission.source}`"
        + (f"; {timing} ({host})" if timing else "")
        + ". Do not edit by hand: re-run the command.",
        "",
        "What differs from the paper, and why our digits are not its digits:",
        "",
        f"- **Model constants are assumptions.** The paper's identified matrices are lost; we use "
        f"a_theta = a_phi = {mod.a_theta:g} 1/s, a_r = {mod.a_r:g} 1/s, m = {mod.mass:g} kg "
        "([method §2](method.md#2-frames-and-the-per-drone-model), [§9](method.md#9-model-constants)). "
        "The model was not tuned to hit the paper's numbers; orderings and magnitudes are what to compare.",
        "- **Discretization.** "
        + (
            f"The game is solved in continuous time and its law sampled at {m.controller.command_rate_hz:g} Hz "
            "(the paper's 'emulation')"
            if m.controller.design == "continuous"
            else f"The game is solved as the exact sampled-data optimum at {m.controller.command_rate_hz:g} Hz"
        )
        + "; the Nash games are solved in continuous time. Every run flies the exact zero-order-hold plant "
        "(or the nonlinear rigid body where said); a design whose sampled closed loop is unstable is refused, "
        "not flown.",
        "- **Predictor.** Our open-loop predictor is the exact discrete model and can clip its inputs as the "
        "vehicle does ('aware'); the paper's (10d-f) ignores the clipping ('unaware'). With the aware predictor "
        "on the linear plant the open loop reproduces the closed loop exactly, so the paper's open-loop penalty "
        "appears only with the unaware predictor or with model mismatch (the nonlinear rigid-body plant).",
        f"- **What TATD rewards.** eq. (11) over samples from {m.controller.tatd_start_s:g} s, positions only; the "
        "paper's studies use the x component ('x only'), we also give the 3-D value. TATD measures each drone's "
        "absolute tracking, not the formation, so we also report the formation deviation (RMS error on the "
        "graph's edges).",
        "- **Costate equation.** We integrate the full -dp/dt = (A - S s)^T p - Qbar x^d "
        "([method §3.4](method.md#34-the-corrected-affine-equation)); the paper's (9c) drops the A^T p term.",
        f"- A run counts as diverged when a TATD exceeds {DIVERGED_M:g} m; the axes are named.",
        "",
    ]
    body: list[str] = []
    conclusions: list[str] = []
    for t in tables:
        text, lines = SECTIONS[t.name](t, mission)
        if t.name == "R":
            lines = lines[:1] + [_unprotected_line(extras)] + lines[1:]
        body += [text, ""]
        conclusions += lines
    conclusions.append(_resolve_line(tables, mission, extras))
    body += sitl_section(extras.get("sitl_flights"))
    tail = ["## The paper's conclusions, one by one", ""] + [f"- {c}" for c in conclusions] + [""]
    tail += [
        "## Reproduce",
        "",
        "```",
        f"gcs results --mission {mission.source}",
        "gcs study leader|alpha|R|Ts|compare MISSION [--out DIR] [--workers N] [--plant linear|nonlinear]",
        "```",
        "",
        "The studies' CSV and JSON files are written under the cache folder (default `runs/results/study-<name>/`).",
        "",
    ]
    return "\n".join(head + body + tail)


def write_page(
    tables: Sequence[StudyTable],
    mission: Mission,
    out: Path,
    runs: dict[str, dict[str, Any]] | None = None,
    extras: dict[str, Any] | None = None,
) -> Path:
    """Write the page and its figures (``img/`` beside it); ``extras`` as in :func:`render`."""
    from .files import plot_study

    img = out.parent / "img"
    img.mkdir(parents=True, exist_ok=True)
    for t in tables:
        for p in t.plots:
            plot_study(p, img / f"{p.stem}.png")
    text = render(tables, mission, runs, extras)
    write_atomic(out, text)
    return out
