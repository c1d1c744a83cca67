"""A study by name and grid: what ``gcs study NAME`` runs.

:func:`study_name` accepts a name in any case, :func:`check_study_values` refuses grid
values a study cannot run, :func:`build_study` builds the :class:`gcs.studies.paper.Study`.
Refusals raise :class:`StudyValueError` with the allowed range; the command line adds
the name of its option.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..errors import GcsError
from ..mission import ALPHA_MIN, Mission, field_bounds

if TYPE_CHECKING:
    from ..sim.simulate import PlantKind
    from .paper import Study  # not at run time: the command line imports this module before any check

STUDY_NAMES = ("leader", "alpha", "R", "Ts", "compare")


class StudyValueError(GcsError, ValueError):
    """A study name or grid value a study cannot run (the message gives the allowed ones)."""


def study_name(name: str) -> str:
    """The study of ``name`` in :data:`STUDY_NAMES`, case-insensitively."""
    for s in STUDY_NAMES:
        if s.lower() == name.lower():
            return s
    raise StudyValueError(f"unknown study {name!r}; allowed: {', '.join(STUDY_NAMES)}")


def check_study_values(name: str, mission: Mission, values: list[float] | None) -> None:
    """Refuse grid values a study cannot run, with the allowed range: leaders are drone
    numbers 1..N, leader alphas in [ALPHA_MIN, 1], R and Ts within the mission schema's
    ranges of team.R and controller.Ts."""
    if not values:
        return
    if name == "leader":
        ok = lambda v: v == int(v) and 1 <= v <= mission.n  # noqa: E731
        allowed = f"drone numbers 1..{mission.n}"
    elif name == "alpha":
        ok, allowed = (lambda v: ALPHA_MIN <= v <= 1), f"{ALPHA_MIN:g} <= value <= 1"
    elif name in ("R", "Ts"):
        b = field_bounds("team.R[0]" if name == "R" else "controller.Ts")
        lo, hi = b.get("ge", b.get("gt")), b.get("le", b.get("lt"))
        ok, allowed = (lambda v: lo <= v <= hi), f"{lo:g} <= value <= {hi:g}"
    else:
        return
    bad = [v for v in values if not ok(v)]
    if bad:
        raise StudyValueError(f"{bad[0]:g} is not allowed for study {name}; allowed: {allowed}")


def build_study(
    name: str,
    mission: Mission,
    plant: PlantKind | None,
    values: list[float] | None,
    nonlinear_values: list[float] | None = None,
    table_vi: bool = True,
) -> Study:
    """The :class:`gcs.studies.paper.Study` ``name`` on ``mission``: ``values`` is its grid
    (leaders, leader alphas, R or Ts values in s; None: the study's own), ``plant`` the
    plant of every run (None: linear, and for Ts both series)."""
    from . import paper as st

    p = plant or "linear"
    if name == "leader":
        return st.leader_study(mission, [int(v) for v in values] if values else None, plant=p)
    if name == "alpha":
        return st.alpha_study(mission, values, plant=p)
    if name == "R":
        return st.r_study(mission, values, table_vi=table_vi, plant=p)
    if name == "Ts":
        plants = ("linear", "nonlinear") if plant is None else (plant,)
        return st.ts_study(mission, values, plants=plants, nonlinear_grid=nonlinear_values)
    if name == "compare":
        return st.compare_study(mission, plant=p)
    raise StudyValueError(f"unknown study {name!r}; allowed: {', '.join(STUDY_NAMES)}")
