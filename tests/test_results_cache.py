"""`gcs results` and its cache: a second run reuses the studies' JSON, and a change to
any module the studies load (found from the import graph) makes them stale.

The mission is the paper's team on a short 3-waypoint path at 10 Hz (sampled design),
so that the page's 70 plans take seconds, not minutes.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import gcs
from gcs.mission import load_mission
from gcs.studies.files import cached_table, source_fingerprint, study_fingerprint, study_modules
from gcs.studies.results_page import page_studies

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ("leader", "alpha", "R", "Ts", "compare")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    d = yaml.safe_load((ROOT / "missions" / "paper.yaml").read_text())
    d["name"] = "tiny"
    d["path"]["waypoints"] = [[0, 0, 1], [0.5, 0, 1], [0.5, 0.5, 1.5]]
    d["path"]["speed"] = 0.1
    d["controller"]["command_rate_hz"] = 10
    d["controller"]["design"] = "sampled"
    p = tmp_path_factory.mktemp("mission") / "tiny.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def _results(mission: Path, work: Path) -> subprocess.CompletedProcess:
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs",
            "results",
            "--mission",
            str(mission),
            "--out",
            str(work / "docs" / "results.md"),
            "--cache",
            str(work / "cache"),
            "--workers",
            "2",
            "--no-progress",
        ],
        cwd=work,
        capture_output=True,
        text=True,
        timeout=280,
    )
    assert p.returncode == 0, p.stderr
    return p


def _jsons(work: Path) -> dict[str, Path]:
    return {s: work / "cache" / f"study-{s}" / f"{s}.json" for s in STUDIES}


def _copy_sources(dest: Path) -> Path:
    """A copy of the imported gcs package's sources (no bytecode)."""
    root = dest / "gcs"
    shutil.copytree(Path(gcs.__file__).parent, root, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return root


def test_study_modules_follow_the_imports():
    mods = study_modules()
    # the modules the hand-kept list used to miss
    for name in ("recurrences", "modal", "law", "reference", "predictor", "types", "games", "sim.simulate"):
        assert f"gcs.{name}" in mods, name
    assert "gcs" in mods  # the package's __init__ runs too
    assert not [m for m in mods if m.startswith(("gcs.cli", "gcs.web", "gcs.station", "gcs.mavlink"))]
    assert all(p.is_file() for p in mods.values())


@pytest.mark.slow
def test_results_reuses_cache_until_a_study_module_changes(tiny, tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    first = _results(tiny, work)
    assert "(5 studies run, 0 from" in first.stdout, first.stdout
    page = (work / "docs" / "results.md").read_text()
    assert "gcs results --mission" in page
    jsons = _jsons(work)
    before = {s: (p.read_bytes(), p.stat().st_mtime_ns) for s, p in jsons.items()}

    # (a) nothing changed: every study comes from the cache, the JSON files are untouched
    second = _results(tiny, work)
    assert "(0 studies run, 5 from" in second.stdout, second.stdout
    assert "running" not in second.stderr
    assert {s: (p.read_bytes(), p.stat().st_mtime_ns) for s, p in jsons.items()} == before
    assert (work / "docs" / "results.md").stat().st_size > 0.9 * len(page)

    # The cached key is recomputed from a copy of the sources: same bytes, same key.
    mission = load_mission(tiny)
    studies = {s.name: s for s in page_studies(mission)}
    copy = _copy_sources(tmp_path / "src")
    src = source_fingerprint(copy)
    assert src == source_fingerprint()
    keys = {s: study_fingerprint(studies[s], src) for s in STUDIES}
    for s, p in jsons.items():
        assert json.loads(p.read_text())["fingerprint"] == keys[s]
        assert cached_table(p, keys[s]) is not None

    # (b) a module the studies load (one the old list missed) changes: every study is stale
    with (copy / "recurrences.py").open("a") as f:
        f.write("\n# a change\n")
    changed = source_fingerprint(copy)
    assert changed != src
    for s, p in jsons.items():
        assert cached_table(p, study_fingerprint(studies[s], changed)) is None
    # ... while a module they do not load (the web view) leaves the key alone
    (copy / "recurrences.py").write_bytes((Path(gcs.__file__).parent / "recurrences.py").read_bytes())
    with (copy / "web" / "server.py").open("a") as f:
        f.write("\n# a change\n")
    assert source_fingerprint(copy) == src

    # A study whose JSON was made by other code is run again, the others are reused.
    data = json.loads(jsons["leader"].read_text())
    data["fingerprint"] = study_fingerprint(studies["leader"], changed)
    jsons["leader"].write_text(json.dumps(data))
    third = _results(tiny, work)
    assert "running leader (" in third.stderr, third.stderr
    assert "(1 studies run, 4 from" in third.stdout, third.stdout
    assert json.loads(jsons["leader"].read_text())["fingerprint"] == keys["leader"]
    assert {s: p.stat().st_mtime_ns for s, p in jsons.items() if s != "leader"} == {
        s: before[s][1] for s in STUDIES if s != "leader"
    }
