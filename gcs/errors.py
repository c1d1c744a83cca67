"""Typed exceptions of gcs. The CLI maps :class:`GcsError` to exit code 2."""

from __future__ import annotations


class GcsError(Exception):
    """Base class of every error that gcs reports to the operator without a traceback."""


class MissionError(GcsError):
    """A mission file is missing, unreadable or invalid.

    The message names the file, the field and what is allowed.
    """


class PathError(GcsError):
    """Waypoints cannot form a flyable path (too few, all coincident, bad speed)."""


class PlanError(GcsError):
    """A controller plan cannot be built or would not be safe to fly
    (for example its sampled closed loop is unstable)."""


class ShapeError(GcsError, ValueError):
    """An array argument has the wrong shape."""
