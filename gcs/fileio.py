"""Writing files that readers and crashes never see half-written, and strict JSON.

:func:`write_atomic` replaces a file in one step: the whole content goes to a
temporary file in the same folder, is ``fsync``-ed, renamed over the final name with
``os.replace`` and the folder is ``fsync``-ed, so a reader (or a crash, SIGKILL, a
full disk) sees either the previous file or the complete new one. :func:`json_safe`
turns what the code produces (numpy scalars and arrays, tuples, NaN and infinities)
into values every JSON reader accepts (non-finite numbers become ``null``).
:func:`write_json_atomic` is the two together for the results folders.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["json_safe", "write_atomic", "write_json_atomic"]


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot fsync a directory; the rename is still atomic
    finally:
        os.close(fd)


def write_atomic(path: Path | str, data: bytes | str, *, durable: bool = True) -> None:
    """Replace ``path`` with ``data`` (str as UTF-8) atomically (module docstring).

    ``durable`` False skips both ``fsync`` calls: the replacement is still atomic for
    readers, but a power loss may keep the previous file (for files rewritten often
    from a loop that must not wait on the disk, as the mock's parameters). Raises
    :class:`OSError` if the file cannot be written completely; the previous file (if
    any) is then left as it was and no temporary file stays behind.
    """
    path = Path(path)
    view = memoryview(data.encode("utf-8") if isinstance(data, str) else data)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        while view:
            n = os.write(fd, view)  # a short write at a size limit; the next one raises
            view = view[n:]
        if durable:
            os.fsync(fd)
        os.close(fd)
        fd = -1
        os.replace(tmp, path)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        Path(tmp).unlink(missing_ok=True)
        raise
    if durable:
        _fsync_dir(path.parent)


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays as Python values, tuples as lists, keys as
    strings and non-finite floats as None, recursively."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json_atomic(path: Path, data: Any) -> None:
    """``data`` as JSON (indented, sorted keys) with :func:`write_atomic`, creating the
    folder. Written as given: pass :func:`json_safe` of it for strict JSON."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(data, indent=2, sort_keys=True))
