"""The numpy twins of the compiled kernels (gcs.numpy_kernels): plans and predictions made with
them are bit-equal to the compiled kernels' (the same arithmetic in the same order)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from gcs import numpy_kernels as nk, warmup
from gcs.strategy import Plan, predict

ROOT = Path(__file__).resolve().parents[1]


@contextmanager
def twins() -> Iterator[None]:
    """Every kernel with a twin runs as its twin inside the block, compiled or not."""
    for name in warmup.TWINS:
        nk.use_twin(warmup.KERNELS[name][0](), warmup._twin(name), always=True)
    try:
        yield
    finally:
        nk.clear_twins()


def _bits(a: np.ndarray) -> np.ndarray:
    """The array's bits (so that 0.0 and -0.0, equal as numbers, differ)."""
    a = np.ascontiguousarray(a)
    return a.view(np.uint64) if a.dtype == np.float64 else a


def _assert_bit_equal(a: np.ndarray, b: np.ndarray, what: str) -> None:
    assert a.shape == b.shape, what
    assert np.array_equal(_bits(a), _bits(b)), f"{what}: max |diff| {np.max(np.abs(a - b)):.3g}"


def _assert_plans_bit_equal(a: Plan, b: Plan) -> None:
    for axis, law in a.law.laws.items():
        other = b.law.laws[axis]
        assert law.k_steady == other.k_steady, axis
        for name in ("G_steady", "G_tail", "g"):
            _assert_bit_equal(getattr(law, name), getattr(other, name), f"{axis}.{name}")


def _waypoints() -> Plan:
    from gcs.mission import load_mission
    from gcs.planning import build_plan

    return build_plan(load_mission(ROOT / "missions" / "waypoints.yaml"))


def _paper_sampled() -> Plan:
    from gcs.mission import load_mission
    from gcs.planning import build_plan

    return build_plan(load_mission(ROOT / "missions" / "paper.yaml"), design="sampled", rate_hz=50.0)


def _random_heterogeneous() -> Plan:
    """Heterogeneous weights on a random graph: modes that settle early, late and never."""
    from gcs.studies.scale import team_plan

    return team_plan(12, "random", True, hold_s=0.5)


def _batched() -> Plan:
    """A team large enough for the batched modal predictor (``_modal_run``)."""
    from gcs.predictor import BATCHED_MIN_N
    from gcs.studies.scale import team_plan

    return team_plan(BATCHED_MIN_N + 6, "tree", True, hold_s=0.5)


def _mixed_models() -> Plan:
    """Drones with different models: the dense (several-input) axes run the compiled kernel
    inside the twin, the modal ones the twin itself."""
    from gcs.model import GRAVITY
    from gcs.path import CentralPath
    from gcs.planning import plan_team
    from gcs.protection import InputBounds, ProtectionLimits, ThrustMap
    from gcs.studies.scale import R_MIN, SPEED, WAYPOINTS, team_of

    team, models = team_of(3, "chain")
    models = [models[0], dataclasses.replace(models[1], a_theta=8.0, a_phi=7.0), models[2]]
    bounds = InputBounds.from_limits(
        [ProtectionLimits()] * 3, [ThrustMap(hover=0.5)] * 3, [m.mass for m in models], GRAVITY
    )
    path = CentralPath(np.array(WAYPOINTS), SPEED, R_MIN, hold_s=0.5)
    return plan_team(team, models, path, 0.0, bounds, 50.0, "pareto", "sampled")


PLANS = {
    "waypoints": _waypoints,
    "paper-sampled": _paper_sampled,
    "random-heterogeneous": _random_heterogeneous,
    "batched": _batched,
    "mixed-models": _mixed_models,
}


@pytest.mark.parametrize("case", list(PLANS))
def test_plans_and_predictions_with_the_twins_are_bit_equal(case):
    """The plan (every axis's gains and feed-forward, its settle tick) and predictions from
    a measured start that clips (protection known and not), twins against compiled kernels."""
    compiled = PLANS[case]()
    with twins():
        twinned = PLANS[case]()
    _assert_plans_bit_equal(compiled, twinned)
    rng = np.random.default_rng(7)
    clipped = False
    for k0, kick in ((0, 1.0), (compiled.n_ticks // 2, 0.05), (compiled.n_ticks - 40, 0.3)):
        x0 = compiled.ref[k0] + rng.normal(scale=kick, size=compiled.ref[k0].shape)
        x0[: max(1, compiled.law.n // 3), [2, 5]] += 3 * kick  # pitched and rolled: those drones clip
        for knows in (True, False):
            a = predict(compiled, k0, x0, 60, knows)
            with twins():
                b = predict(compiled, k0, x0, 60, knows)
            _assert_bit_equal(np.asarray(a.u), np.asarray(b.u), f"u from {k0}, knows {knows}")
            _assert_bit_equal(np.asarray(a.x), np.asarray(b.x), f"x from {k0}, knows {knows}")
            lo, hi = compiled.bounds.lower, compiled.bounds.upper
            clipped |= bool(np.any((np.asarray(a.u) == lo) | (np.asarray(a.u) == hi)))
    assert clipped


def test_shared_groups_and_several_references_are_bit_equal():
    """Blocks with equal problems share a Riccati pass, several references share it too
    (members that are not the groups): the twin gives the kernel's laws."""
    from gcs.lq import BlockProblem, sampled_laws
    from gcs.modal import per_drone_basis
    from gcs.model import VehicleModel, axis_drone_matrices

    n, k = 6, 3
    a, b = axis_drone_matrices([VehicleModel()] * n, "x")
    Q = np.repeat(np.diag([5.0, 1.0, 0.5])[None], n, 0)
    Q[4] *= 2.0  # two distinct problems among the six blocks
    pr = BlockProblem(a, b, Q, np.ones((n, 1, 1)), Q.copy())
    basis = per_drone_basis(n, k)
    t = np.linspace(0.0, 8.0, 401)[:, None]
    refs = [np.sin(t * (1 + s) + np.arange(n * k)).reshape(401, n, k) for s in (0.0, 0.5)]
    laws, P0 = sampled_laws(pr, 0.02, refs, basis)
    with twins():
        laws_t, P0_t = sampled_laws(pr, 0.02, refs, basis)
    _assert_bit_equal(P0, P0_t, "P0")
    for law, law_t in zip(laws, laws_t, strict=True):
        assert law.k_steady == law_t.k_steady
        for name in ("G_steady", "G_tail", "g"):
            _assert_bit_equal(getattr(law, name), getattr(law_t, name), name)


def test_a_singular_step_is_refused_by_the_twin_as_by_the_kernel():
    """R = 0 with B^T P B = 0 at the terminal tick (Q_T = 0): both give a PlanError."""
    from gcs.errors import PlanError
    from gcs.lq import BlockProblem, sampled_laws
    from gcs.modal import per_drone_basis
    from gcs.model import VehicleModel, axis_drone_matrices

    a, b = axis_drone_matrices([VehicleModel()] * 2, "z")
    pr = BlockProblem(a, b, np.zeros((2, 2, 2)), np.zeros((2, 1, 1)), np.zeros((2, 2, 2)))
    ref = np.zeros((11, 2, 2))
    with pytest.raises(PlanError):
        sampled_laws(pr, 0.02, [ref], per_drone_basis(2, 2))
    with twins(), pytest.raises(PlanError):
        sampled_laws(pr, 0.02, [ref], per_drone_basis(2, 2))


def test_resolve_gives_the_compiled_kernel_once_compiled():
    """A twin registered until compiled gives way to a compiled kernel; cleared, none is used."""
    from gcs.predictor import _predict_kernel

    plan = _waypoints()
    predict(plan, 0, plan.ref[0], 5, True)  # compiles (or loads) the predictor in this process
    assert _predict_kernel.overloads
    nk.use_twin(_predict_kernel, nk.predict_kernel)
    try:
        assert nk.resolve(_predict_kernel) is _predict_kernel
        nk.use_twin(_predict_kernel, nk.predict_kernel, always=True)
        assert nk.resolve(_predict_kernel) is nk.predict_kernel
    finally:
        nk.clear_twins()
    assert nk.resolve(_predict_kernel) is _predict_kernel
