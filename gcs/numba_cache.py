"""A numba cache that always has somewhere to go.

``@njit(cache=True)`` looks for a writable cache folder when the function is decorated: the
package's own ``__pycache__``, else the user's cache folder (``~/.cache/numba``). A read-only
install (site-packages owned by root) run by a user without a writable home has neither,
and numba then raises at import, so nothing of gcs would load. :func:`ensure_locator`,
called by each compiled module before its decorators, points numba at a per-user folder
under the system's temporary folder in that case only (``NUMBA_CACHE_DIR`` still wins).
"""

from __future__ import annotations

import os
import tempfile
from typing import Any


def ensure_locator(py_file: str) -> None:
    """Make sure numba can cache the functions of the module ``py_file`` (see above)."""
    from numba.core import caching, config

    if getattr(config, "CACHE_DIR", ""):
        return
    locators: list[Any] = list(caching.CacheImpl._locator_classes)
    for locator in locators:
        try:
            if locator.from_function(ensure_locator, py_file) is not None:
                return
        except Exception:  # noqa: BLE001 - a locator that cannot tell: try the next
            continue
    uid = getattr(os, "getuid", lambda: "user")()
    cfg: Any = config  # numba.core.config sets its attributes at run time
    cfg.CACHE_DIR = os.path.join(tempfile.gettempdir(), f"gcs-numba-cache-{uid}")
