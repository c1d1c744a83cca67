"""The offline simulator: a strategy flying the plant, tick by tick.

The plant is integrated exactly between command ticks (the linear plant's exact
ZOH transition) or by RK4 for the nonlinear rigid body (:mod:`gcs.sim.rigid_body`);
every command passes the inclination protection. Pure numpy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..model import VehicleModel
from ..strategy import Plan, Strategy
from ..types import BoolArray, FloatArray
from .rigid_body import RigidBodyTeam

PlantKind = Literal["linear", "nonlinear"]


@dataclass
class SimResult:
    """Trajectories of one run on the command grid."""

    t: FloatArray
    """Tick times in s, (K+1,)."""
    x: FloatArray
    """True states, (K+1, N, 10)."""
    xd: FloatArray
    """Desired states, (K+1, N, 10)."""
    u: FloatArray
    """Applied (protected) inputs, (K, N, 4)."""
    saturated: BoolArray
    """Where an input sat on a protection bound, (K, N, 4) bool."""
    strategy: str
    replans: list[int] = field(default_factory=list)
    """Ticks at which the strategy re-predicted."""


def simulate(
    plan: Plan,
    strategy: Strategy,
    x0: FloatArray,
    plant: PlantKind = "linear",
    models: list[VehicleModel] | None = None,
    noise_std: float = 0.0,
    seed: int = 0,
) -> SimResult:
    """Fly ``strategy`` from x0 (N, 10) over the plan's whole grid.

    ``noise_std`` (m, m/s, rad) adds white measurement noise to what the strategy
    sees; the nonlinear plant needs the vehicles' ``models``.
    """
    K = plan.n_ticks
    n = plan.law.n
    xs = np.empty((K + 1, n, 10))
    us = np.empty((K, n, 4))
    x = np.array(x0, dtype=float)
    body = None
    if plant == "nonlinear":
        if models is None:
            raise ValueError("the nonlinear plant needs the vehicle models")
        body = RigidBodyTeam(models, x)
    rng = np.random.default_rng(seed)
    xs[0] = x
    for k in range(K):
        seen = x + rng.normal(0.0, noise_std, x.shape) if noise_std > 0 else x
        u = strategy.command(k, seen)
        us[k] = u
        if body is None:
            x = plan.plant.step(x, u)
        else:
            body.step(u, plan.h)
            x = body.state()
        xs[k + 1] = x
    lo, hi = plan.bounds.lower, plan.bounds.upper
    sat = (us <= lo + 1e-12) | (us >= hi - 1e-12)
    return SimResult(plan.t, xs, plan.ref, us, sat, strategy.name, list(getattr(strategy, "replans", [])))
