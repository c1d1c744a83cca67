"""The import graph of the gcs package: no cycles, and every import points down the layers
(docs/architecture.md): core <- sim <- studies <- cli; core <- mavlink <- mock <- station
<- replay <- identification, web <- cli.

The graph is read from the sources with ``ast`` (nothing is imported): every
``import`` and ``from ... import`` of a gcs module anywhere in a file -- at module level,
inside functions and under ``TYPE_CHECKING`` alike -- is an edge, so a lazy or
type-only import cannot hide a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "gcs"


def _modules(root: Path = ROOT) -> dict[str, tuple[Path, list[str]]]:
    """Module name -> (source file, the package its relative imports start from)."""
    out = {}
    for p in sorted(root.rglob("*.py")):
        parts = list(p.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
            package = parts
        else:
            package = parts[:-1]
        out[".".join(parts)] = (p, package)
    return out


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the gcs modules it imports (``from pkg import sub`` counts as ``pkg.sub``
    when ``sub`` is a module, else as ``pkg``)."""
    mods = _modules(root)
    graph: dict[str, set[str]] = {}
    for name, (path, package) in mods.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.Import):
                deps |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[: len(package) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                for a in node.names:
                    deps.add(f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod)
        graph[name] = {d for d in deps if d in mods and d != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_graph_sees_every_kind_of_import(tmp_path):
    """The parser finds module-level, function-level, TYPE_CHECKING and relative imports
    (so that the cycle check below can fail)."""
    pkg = tmp_path / "gcs"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .b import B\n")
    (pkg / "b.py").write_text("def f():\n    from gcs import c\n")
    (pkg / "c.py").write_text("import gcs.sub.d\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "d.py").write_text("from .. import a\nfrom ..b import f\n")
    g = import_graph(pkg)
    assert g["gcs.a"] == {"gcs.b"} and g["gcs.b"] == {"gcs.c"} and g["gcs.c"] == {"gcs.sub.d"}
    assert g["gcs.sub.d"] == {"gcs.a", "gcs.b"}
    assert cycles(g) == [["gcs.a", "gcs.b", "gcs.c", "gcs.sub.d"]]


def test_no_import_cycle():
    g = import_graph()
    assert len(g) > 80 and "gcs.mavlink.link" in g["gcs.mavlink.telemetry"]
    assert cycles(g) == []


LAYERS = {  # layer -> the layers its modules may import
    "core": {"core"},
    "sim": {"core", "sim"},
    "studies": {"core", "sim", "studies"},
    "mavlink": {"core", "mavlink"},
    "mock": {"core", "mavlink", "mock"},
    "station": {"core", "mavlink", "mock", "station"},
    "replay": {"core", "sim", "mavlink", "station", "replay"},
    "identification": {"core", "mavlink", "replay", "identification"},
    "web": {"core", "sim", "mavlink", "station", "replay", "web"},
}
"""The numerical core is every module directly in gcs/; the command line (gcs/cli/ and
gcs/__main__.py) may import every layer."""


def layer(module: str) -> str:
    """The layer of a gcs module: its subpackage, "core" for gcs/*.py, "cli" for the command line."""
    parts = module.split(".")
    if module == "gcs.__main__" or parts[1:2] == ["cli"]:
        return "cli"
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and (ROOT / parts[1]).is_dir()) else "core"


def test_imports_point_down_the_layers():
    g = import_graph()
    layers = {layer(m) for m in g}
    assert layers == set(LAYERS) | {"cli"}, layers
    assert layer("gcs.sim.runs") == "sim" and layer("gcs.planning") == "core" and layer("gcs.cli.main") == "cli"
    bad = sorted(
        f"{m} ({layer(m)}) -> {d} ({layer(d)})"
        for m in g
        if layer(m) != "cli"
        for d in g[m]
        if layer(d) not in LAYERS[layer(m)]
    )
    assert bad == []


def test_only_the_command_line_imports_the_command_line():
    g = import_graph()
    cli = {m for m in g if layer(m) == "cli"}
    assert {"gcs.__main__", "gcs.cli", "gcs.cli.main", "gcs.cli.mock"} <= cli
    bad = sorted(f"{m} -> {d}" for m in g if m not in cli for d in g[m] if d in cli)
    assert bad == []
