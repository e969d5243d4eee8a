"""The shared approximate compare of tests/python/tolerance.py (one helper,
one table: tests/tolerances.json), loaded by path so the round-trip venv
needs no package install."""

from __future__ import annotations

import importlib.util
from pathlib import Path

_SHARED = Path(__file__).resolve().parents[1] / "python" / "tolerance.py"
_spec = importlib.util.spec_from_file_location("bodyport_shared_tolerance", _SHARED)
_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_mod)

tolerance = _mod.tolerance
max_abs_error = _mod.max_abs_error
assert_close = _mod.assert_close

__all__ = ["tolerance", "max_abs_error", "assert_close"]
