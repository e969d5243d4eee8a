"""The one approximate-compare helper: tolerances come from tests/tolerances.json."""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

TOLERANCES_JSON = Path(__file__).resolve().parents[1] / "tolerances.json"

__all__ = ["tolerance", "assert_close", "max_abs_error"]


@lru_cache(maxsize=None)
def _table() -> dict:
    """The numeric keys of tests/tolerances.json; each must say why it differs (in `_why`)."""
    raw = json.loads(TOLERANCES_JSON.read_text())
    why = raw.get("_why", {})
    table = {k: v for k, v in raw.items() if not k.startswith("_")}
    undocumented = sorted(set(table) - set(why))
    if undocumented:
        raise KeyError(f"{TOLERANCES_JSON}: tolerances without a `_why` entry: {undocumented}")
    return table


def tolerance(key: str = "vertex_m") -> float:
    """The tolerance named `key` in tests/tolerances.json (its unit and reason are in `_why`)."""
    table = _table()
    if key not in table:
        raise KeyError(f"{TOLERANCES_JSON}: no tolerance {key!r} (have {sorted(table)})")
    return float(table[key])


def max_abs_error(actual, expected):
    """(max |a - e|, index of the worst element as a tuple)."""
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


def assert_close(actual, expected, what: str, key: str = "vertex_m") -> float:
    """Fail unless every element is within the shared tolerance; returns the max error."""
    tol = tolerance(key)
    a = np.asarray(actual)
    e = np.asarray(expected)
    if a.shape != e.shape:
        raise AssertionError(f"{what}: shape {a.shape} != expected {e.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise AssertionError(f"{what}: non-finite value at {tuple(bad)}")
    err, where = max_abs_error(a, e)
    if not err <= tol:
        n_bad = int(np.sum(np.abs(a.astype(np.float64) - e.astype(np.float64)) > tol))
        raise AssertionError(
            f"{what}: max abs error {err:.3e} > {key}={tol:.1e} at index {where} "
            f"(actual {a[where]!r}, expected {e[where]!r}; {n_bad} of {a.size} elements out of tolerance)"
        )
    return err
