"""A study's files and the cache of ``gcs results``: ``<name>.csv``, ``<name>.json``
and the PNG figures of a :class:`gcs.studies.paper.StudyTable`, read back from the JSON, and
the fingerprints that say whether a cached JSON is still fresh.

Freshness: :func:`study_fingerprint` hashes a study's mission, its points (grids,
variants) and :func:`source_fingerprint`, a SHA-256 over the source of every gcs
module the studies load. That set is not a hand-kept list: :func:`study_modules`
walks the import graph from :data:`STUDY_ROOTS` by parsing the sources (``ast``; every
``import`` and ``from ... import`` of a ``gcs`` module, at module level, in functions
and under ``TYPE_CHECKING`` alike, plus the packages' ``__init__``), so a module the
studies start to use is covered the day it is imported. Nothing is imported or run to
compute it, and the result depends only on the files' bytes (modules in name order).
"""

from __future__ import annotations

import ast
import csv
import hashlib
import importlib.util
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..fileio import json_safe
from ..mission import Mission

PACKAGE = "gcs"
"""The top-level package whose modules the fingerprint covers."""

STUDY_ROOTS = ("gcs.studies.paper",)
"""The modules that define and evaluate the studies (the workers run
:func:`gcs.studies.paper.evaluate_point`); the fingerprint covers them and everything they import."""


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    return str(v)


def write_csv(path: Path, columns: list[str], rows: list[dict]) -> None:
    """Rows as CSV: the table's columns first, then every other key in first-seen order."""
    keys = list(columns)
    for r in rows:
        keys += [k for k in r if k not in keys]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(keys)
        for r in rows:
            w.writerow([_csv_cell(r.get(k)) for k in keys])


def plot_study(spec, path: Path) -> Path:
    """Draw a :class:`gcs.studies.paper.PlotSpec` (lines with their own x values, or grouped bars) to PNG."""
    import matplotlib.pyplot as plt
    import numpy as np

    from ..sim import plots  # noqa: F401  (selects the Agg backend)

    fig, ax = plt.subplots(figsize=(7, 4.3))
    if spec.kind == "bars":
        names = list(spec.lines)
        width = 0.8 / max(len(names), 1)
        for j, name in enumerate(names):
            xs, ys = spec.lines[name]
            ax.bar(np.asarray(xs) + (j - (len(names) - 1) / 2) * width, ys, width, label=name)
        ax.set_xticks(range(len(spec.categories)), spec.categories, rotation=12, fontsize=8)
        ax.axhline(0.0, color="k", lw=0.8)
    else:
        for name, (xs, ys) in spec.lines.items():
            ax.plot(xs, [np.nan if y is None else y for y in ys], "o-", lw=1.2, ms=4, label=name)
        styles = ["--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1))]
        for j, (name, y) in enumerate(spec.hlines.items()):
            if y is not None and math.isfinite(y) and (not spec.logy or y > 0):
                ax.axhline(
                    y,
                    ls=styles[j % len(styles)],
                    lw=1.0,
                    color=f"C{(j + len(spec.lines)) % 10}",
                    label=f"{name} ({y:.3g})",
                )
    if spec.logx:
        ax.set_xscale("log")
    if spec.logy:
        ax.set_yscale("log")
    ax.set_xlabel(spec.xlabel)
    ax.set_ylabel(spec.ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title(spec.title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def table_to_json(table, mission: Mission, extra: dict[str, Any]) -> dict[str, Any]:
    """Everything of a :class:`gcs.studies.paper.StudyTable`, JSON-ready."""
    return json_safe(
        {
            "study": table.name,
            "title": table.title,
            "mission": mission.spec.name,
            "source": mission.source,
            "columns": table.columns,
            "rows": table.rows,
            "paper": table.paper,
            "summary": table.summary,
            "notes": table.notes,
            "params": table.params,
            "plots": [asdict(p) for p in table.plots],
            **extra,
        }
    )


def table_from_json(data: dict[str, Any]):
    """Rebuild a :class:`gcs.studies.paper.StudyTable` from :func:`table_to_json` output (None stays None)."""
    from .paper import PlotSpec, StudyTable

    def nan(v: Any) -> Any:
        return math.nan if v is None else v

    rows = [dict(r) for r in data["rows"]]
    for r in rows:
        for k in ("tatd_x_m", "tatd_y_m", "tatd_z_m", "tatd_3d_m", "formation_deviation_m", "team_cost"):
            if k in r:
                r[k] = nan(r[k])
    plots = []
    for p in data["plots"]:
        p = dict(p)
        p["lines"] = {k: (list(v[0]), [nan(y) for y in v[1]]) for k, v in p["lines"].items()}
        p["hlines"] = {k: nan(v) for k, v in p["hlines"].items()}
        plots.append(PlotSpec(**p))
    return StudyTable(
        name=data["study"],
        title=data["title"],
        columns=data["columns"],
        rows=rows,
        plots=plots,
        paper=data["paper"],
        summary=data["summary"],
        notes=data["notes"],
        params=data["params"],
    )


def write_study(table, mission: Mission, out: Path, extra: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write ``<name>.csv``, ``<name>.json`` and the PNGs of a study into ``out``."""
    from ..fileio import write_json_atomic

    out.mkdir(parents=True, exist_ok=True)
    files = {"csv": out / f"{table.name}.csv", "json": out / f"{table.name}.json"}
    write_csv(files["csv"], table.columns, table.rows)
    for p in table.plots:
        files[p.stem] = plot_study(p, out / f"{p.stem}.png")
    write_json_atomic(files["json"], table_to_json(table, mission, extra or {}))
    return files


# --- freshness --------------------------------------------------------------------


def _package_root() -> Path:
    """The folder of the ``gcs`` package that is imported (its ``__init__.py``'s folder)."""
    spec = importlib.util.find_spec(PACKAGE)
    assert spec is not None and spec.origin is not None
    return Path(spec.origin).resolve().parent


def _module_file(root: Path, name: str) -> Path | None:
    """The source file of module ``name`` (``gcs.a.b``) under package folder ``root``, or None."""
    parts = name.split(".")[1:]
    base = root.joinpath(*parts)
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


def _imports_of(root: Path, name: str, path: Path) -> set[str]:
    """The ``gcs`` modules that module ``name`` (source ``path``) imports anywhere in its
    body: absolute and relative imports, ``from pkg import submodule`` resolved to the
    submodule when there is one."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_bytes(), filename=str(path))):
        targets: list[tuple[str, str | None]]
        if isinstance(node, ast.Import):
            targets = [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [(mod, a.name) for a in node.names]
        else:
            continue
        for mod, attr in targets:
            if mod != PACKAGE and not mod.startswith(PACKAGE + "."):
                continue
            if attr is not None and _module_file(root, f"{mod}.{attr}") is not None:
                found.add(f"{mod}.{attr}")
            if _module_file(root, mod) is not None:
                found.add(mod)
    return found


def study_modules(root: Path | None = None, roots: tuple[str, ...] = STUDY_ROOTS) -> dict[str, Path]:
    """Every ``gcs`` module the studies load, name -> source file under ``root`` (default:
    this package): the closure of ``roots`` under imports, with every enclosing package."""
    root = _package_root() if root is None else Path(root)
    todo, seen = list(roots), {}
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _module_file(root, name)
        if path is None:
            raise FileNotFoundError(f"module {name} has no source under {root}")
        seen[name] = path
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]
        todo += sorted(_imports_of(root, name, path) - seen.keys())
    return dict(sorted(seen.items()))


def source_fingerprint(root: Path | None = None, roots: tuple[str, ...] = STUDY_ROOTS) -> str:
    """SHA-256 (hex) over the name and bytes of every module of :func:`study_modules`
    (in name order): the code that produces the studies' numbers."""
    h = hashlib.sha256()
    for name, path in study_modules(root, roots).items():
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def study_fingerprint(study, source: str) -> str:
    """Key of a study's inputs: its mission, its points (grids, variants) and the code."""
    payload = json.dumps(
        {
            "mission": study.mission.spec.model_dump(mode="json"),
            "points": [asdict(p) for p in study.points],
            "source": source,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(payload.encode()).hexdigest()


def cached_table(path: Path, fingerprint: str):
    """The :class:`gcs.studies.paper.StudyTable` and its ``run`` record from a study JSON
    written by :func:`write_study` if its fingerprint is ``fingerprint``, else None
    (missing file, other mission, grid or code)."""
    if not path.is_file():
        return None
    data = json.loads(path.read_text(encoding="utf-8"))
    if data.get("fingerprint") != fingerprint:
        return None
    return table_from_json(data), dict(data.get("run", {}))
