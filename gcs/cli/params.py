"""Shared parameter checks of the ``gcs`` commands: click types for numeric options
that refuse NaN, infinities and out-of-range values (naming the option and the
allowed range), ranges taken from the mission schema where an option overrides a
mission field, and the check that an output folder can be written before a long run.

Light on purpose: imported before any mission is read, it needs only click and the
schema (no numba, scipy or matplotlib).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import click

from ..errors import GcsError


class FiniteRange(click.FloatRange):
    """A float option within ``[min, max]`` (open ends with ``min_open`` / ``max_open``)
    that also refuses NaN and infinities, which :class:`click.FloatRange` lets through."""

    name = "float"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, float) and math.isfinite(value):
            return super().convert(value, param, ctx)
        try:
            v = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(v):
            self.fail(f"{value!r} is not a finite number; allowed: {self._describe_range()}", param, ctx)
        return super().convert(v, param, ctx)


POSITIVE = FiniteRange(min=0.0, min_open=True)
"""A finite float > 0 (the shared type of every "positive number" option)."""
NON_NEGATIVE = FiniteRange(min=0.0)
"""A finite float >= 0."""


def schema_range(loc: str) -> FiniteRange:
    """The option type of a command-line override of mission field ``loc`` (e.g.
    ``"controller.Ts"``): the schema's own range, so file and option agree."""
    from ..mission import field_bounds

    b = field_bounds(loc)
    if not b:
        raise ValueError(f"mission field {loc} has no numeric range")
    lo = b.get("gt", b.get("ge"))
    hi = b.get("lt", b.get("le"))
    return FiniteRange(min=lo, max=hi, min_open="gt" in b, max_open="lt" in b)


def ensure_writable_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Create ``path`` (with its parents) and prove it can be written by creating and
    removing a probe file, before a long run spends its time; raise :class:`GcsError`
    naming ``option`` and the folder otherwise."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise GcsError(f"{option} {p}: is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise GcsError(f"{option} {p}: a file is in the way of this folder") from None
    except OSError as err:
        raise GcsError(f"{option} {p}: cannot create the folder ({err.strerror or err})") from None
    try:
        fd, probe = tempfile.mkstemp(prefix=".gcs-write-probe-", dir=p)
        try:
            os.write(fd, b"probe")
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as err:
        raise GcsError(f"{option} {p}: cannot write there ({err.strerror or err}); give a writable folder") from None
    return p
