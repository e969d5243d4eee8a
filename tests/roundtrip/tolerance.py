"""The shared approximate compare: tests/python/tolerance.py when present, else the same rule here.

Both read tests/tolerances.json, so the round trip and the reference suite agree on "vertex_m".
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

_TESTS = Path(__file__).resolve().parents[1]
_SHARED = _TESTS / "python" / "tolerance.py"

__all__ = ["tolerance", "max_abs_error"]

if _SHARED.is_file():
    _spec = importlib.util.spec_from_file_location("bodyport_shared_tolerance", _SHARED)
    _mod = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(_mod)
    tolerance = _mod.tolerance
    max_abs_error = _mod.max_abs_error
else:

    def tolerance(key: str = "vertex_m") -> float:
        """Absolute tolerance named `key` in tests/tolerances.json."""
        table = json.loads((_TESTS / "tolerances.json").read_text())
        if key not in table:
            raise KeyError(f"{_TESTS / 'tolerances.json'}: no tolerance {key!r} (have {sorted(table)})")
        return float(table[key])

    def max_abs_error(actual, expected):
        """(max |a - e|, index of the worst element as a tuple); NaN counts as infinitely wrong."""
        a = np.asarray(actual, dtype=np.float64)
        e = np.asarray(expected, dtype=np.float64)
        if a.shape != e.shape:
            raise AssertionError(f"shape {a.shape} != expected {e.shape}")
        if a.size == 0:
            return 0.0, ()
        err = np.abs(a - e)
        err = np.where(np.isnan(err), np.inf, err)
        where = np.unravel_index(int(np.argmax(err)), err.shape)
        return float(err[where]), tuple(int(i) for i in where)
