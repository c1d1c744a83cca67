"""Array type aliases used across the numerical core (one place, as in PyDiffGame)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
"""Any float64 array."""

BoolArray = npt.NDArray[np.bool_]
"""Any bool array (masks)."""

Vector = FloatArray
"""A 1-D float array."""

Matrix = FloatArray
"""A 2-D float array."""

TimeGrid = FloatArray
"""Strictly increasing sample times in seconds, shape (K+1,)."""
