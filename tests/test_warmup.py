"""The kernel warm-up (gcs.warmup): eager signatures that are the plan's own, a plan that
is bit-equal with and without it (a fresh install's: the numpy twins while a child process
compiles), and failures that stay inside it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs import warmup

ROOT = Path(__file__).resolve().parents[1]

_PLAN = """
import sys, numpy as np
from gcs import warmup
from gcs.mission import load_mission
from gcs.planning import build_plan
from gcs.strategy import predict
m = load_mission(sys.argv[1])
w = warmup.start_for(m, parallel=True) if sys.argv[3] == "warm-up" else None  # the child path, whatever the load
if w is not None:
    assert w.wait(600) and w.error is None, w.error
plan = build_plan(m)
pr = predict(plan, 0, plan.ref[0], plan.n_ticks, True)
out = {"u": np.asarray(pr.u), "x": np.asarray(pr.x)}
for ax, law in plan.law.laws.items():
    out[ax + ".g"], out[ax + ".G_tail"], out[ax + ".G_steady"] = law.g, law.G_tail, law.G_steady
# cold: the plan ran the twins (nothing compiled here but the predictor, loaded from the
# child's cache once it had compiled it); the child fills the cache with every kernel
counts = {n: len(warmup.KERNELS[n][0]().signatures) for n in warmup.kernels_for("sampled", m.n)}
print(counts, w.child_names if w else None)
if w is not None:
    assert w.child_names == ["predict", "sampled3", "sampled2"], w.child_names
    assert counts["sampled3"] == counts["sampled2"] == 0 and counts["predict"] <= 1, counts
    assert w.child.wait(600) == 0
    assert w.done.wait(60) and w.reloaded == ["predict"], w.reloaded
    assert all(warmup.is_cached(n) for n in w.child_names)
np.savez(sys.argv[2], **out)
"""


def _plan(tmp: Path, how: str, cache: Path | None) -> dict[str, np.ndarray]:
    env = dict(os.environ)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    out = tmp / f"{how}.npz"
    done = subprocess.run(
        [sys.executable, "-c", _PLAN, str(ROOT / "missions" / "waypoints.yaml"), str(out), how],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.slow
def test_a_plan_after_a_cold_warm_up_is_bit_equal_to_a_lazy_one(tmp_path):
    """A fresh install (empty numba cache): the plan runs the numpy twins while a child process
    compiles the kernels into the cache; it equals, bit for bit, the plan of a process that
    compiled lazily (the project's own cache)."""
    warm = _plan(tmp_path, "warm-up", tmp_path / "empty-cache")
    lazy = _plan(tmp_path, "lazy", None)
    assert warm.keys() == lazy.keys()
    for k in warm:
        assert np.array_equal(warm[k], lazy[k]), k
    for name in ("sampled_kernel_2x1", "sampled_kernel_3x1", "_predict_kernel"):  # the kernels went to that cache
        assert list((tmp_path / "empty-cache").rglob(f"*{name}*.nbc")), name


def test_signatures_are_the_ones_the_plan_calls(mission_waypoints_plan):
    """After a plan, each kernel a sampled plan calls has its eager signature among its
    compiled ones (a warm-up for another signature would be work for nothing)."""
    for name in warmup.kernels_for("sampled", 5):
        disp = warmup.KERNELS[name][0]()
        assert warmup.signature(warmup.KERNELS[name][1]) in disp.overloads, name
        assert warmup.is_cached(name)


def test_continuous_and_large_teams_name_their_kernels():
    assert warmup.kernels_for("continuous", 5) == ["continuous", "predict"]
    assert warmup.kernels_for("sampled", 1000)[-1] == "modal_run"


def test_a_failing_warm_up_never_raises_and_ends():
    """An unknown kernel (any error inside the thread): recorded, logged, wait() returns."""
    w = warmup.Warmup()
    warmup._run(w, "no-such-design", 5, True)
    assert w.error is not None and w.wait(1.0)
    assert warmup.main(["no-such-kernel"]) == 2


def test_a_warm_up_thread_ends_and_a_plan_after_it_is_the_same(tmp_path):
    """In-process (cache filled): start(), wait(), then the same plan as before it."""
    from gcs.mission import load_mission
    from gcs.planning import build_plan

    m = load_mission(ROOT / "missions" / "waypoints.yaml")
    before = build_plan(m)
    w = warmup.start_for(m, parallel=True)
    assert w.wait(300) and w.error is None
    assert set(w.names) == {"sampled3", "sampled2", "predict"} and w.child_names == []  # all cached: no child
    after = build_plan(m)
    for ax in before.law.laws:
        assert np.array_equal(before.law.laws[ax].g, after.law.laws[ax].g)


@pytest.fixture(scope="module")
def mission_waypoints_plan():
    from gcs.mission import load_mission
    from gcs.planning import build_plan
    from gcs.strategy import predict

    plan = build_plan(load_mission(ROOT / "missions" / "waypoints.yaml"))
    predict(plan, 0, plan.ref[0], 10, True)
    return plan


def test_the_child_fills_the_cache_at_low_priority_after_what_its_command_loads():
    """``--background``: the predictor (which the command loads) at the niceness it started
    with, every later kernel at BACKGROUND_NICE; without it the niceness is left alone."""
    probe = (
        "import os, sys\n"
        "from gcs import warmup\n"
        "seen = []\n"
        "real = warmup.compile_kernels\n"
        "warmup.compile_kernels = lambda names: (seen.append((list(names), os.nice(0))), real(names))[1]\n"
        "assert warmup.main(sys.argv[1:]) == 0\n"
        "print(seen)\n"
    )
    base = os.nice(0)  # the child starts at this process's niceness
    for args, expected in (
        (["--background", "predict", "sampled3"], [(["predict"], base), (["sampled3"], warmup.BACKGROUND_NICE)]),
        (["predict", "sampled3"], [(["predict"], base), (["sampled3"], base)]),
    ):
        done = subprocess.run(
            [sys.executable, "-c", probe, *args], cwd=ROOT, capture_output=True, text=True, timeout=300
        )
        assert done.returncode == 0, done.stderr[-2000:]
        assert done.stdout.strip().splitlines()[-1] == repr(expected), done.stdout
