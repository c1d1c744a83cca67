"""The one atomic writer and the one JSON sanitizer (gcs.fileio); the size-limit case of
the writer is in tests/test_nothing_lost.py."""

from __future__ import annotations

import json
import math

import numpy as np

from gcs.fileio import json_safe, write_atomic, write_json_atomic


def test_json_safe_makes_strict_json_of_what_the_code_produces() -> None:
    data = {
        1: (np.float32(0.5), np.int64(3), np.bool_(True)),
        "a": np.array([[1.0, np.nan], [np.inf, -np.inf]]),
        "b": [math.nan, {"c": float("-inf"), "d": np.float64(2.25)}],
        "e": None,
        "f": "text",
        "g": 7,
    }
    out = json_safe(data)
    assert out == {
        "1": [0.5, 3, True],
        "a": [[1.0, None], [None, None]],
        "b": [None, {"c": None, "d": 2.25}],
        "e": None,
        "f": "text",
        "g": 7,
    }
    assert type(out["b"][1]["d"]) is float and type(out["1"][1]) is int
    json.dumps(out, allow_nan=False)  # strict: raises on any NaN left


def test_write_atomic_replaces_whole_and_leaves_no_temporary(tmp_path) -> None:
    p = tmp_path / "f.json"
    p.write_text("old")
    write_atomic(p, "new text é")
    assert p.read_text(encoding="utf-8") == "new text é"
    write_atomic(p, b"\x00\x01", durable=False)
    assert p.read_bytes() == b"\x00\x01"
    write_json_atomic(tmp_path / "sub" / "m.json", {"b": 1, "a": [1.5]})
    assert (tmp_path / "sub" / "m.json").read_text() == '{\n  "a": [\n    1.5\n  ],\n  "b": 1\n}'
    assert sorted(x.name for x in tmp_path.rglob("*")) == ["f.json", "m.json", "sub"]
