"""gcs.numba_cache: numba's cache=True always finds a folder (a read-only install run by a
user without a writable home would otherwise fail at import)."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

_PROBE = """
import sys
from numba.core import config
from gcs.numba_cache import ensure_locator
ensure_locator(sys.argv[1])
print(repr(config.CACHE_DIR))
"""


def _cache_dir(py_file: str, home: str) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env["HOME"] = home
    done = subprocess.run([sys.executable, "-c", _PROBE, py_file], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return eval(done.stdout.strip())


def test_no_writable_folder_falls_back_to_a_temporary_one(tmp_path):
    # /proc/self: no __pycache__ can be made there, nor a ~/.cache/numba under it (root too)
    got = _cache_dir("/proc/self/status", "/proc/self")
    assert got.startswith(tempfile.gettempdir()) and "gcs-numba-cache" in got


def test_a_writable_package_or_home_keeps_numbas_own_choice(tmp_path):
    src = tmp_path / "mod.py"
    src.write_text("")
    assert _cache_dir(str(src), str(tmp_path)) == ""  # the module's own __pycache__
    assert _cache_dir("/proc/self/status", str(tmp_path)) == ""  # the user's cache folder
