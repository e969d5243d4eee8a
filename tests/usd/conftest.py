"""USD suite fixtures: synthetic models (tests/python/fixtures.py), the bodyport binary, usd-core.

Missing tools FAIL (never skip): the binary, usd-core (pxr) and Blender's bpy are requirements.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "python"))
sys.path.insert(0, str(HERE))

import bodyport_cli  # noqa: E402
import fixtures  # noqa: E402


def _require(module: str, hint: str):
    try:
        __import__(module)
    except ImportError as e:
        pytest.fail(f"{module} is required for the USD tests ({hint}): {e}", pytrace=False)


@pytest.fixture(scope="session", autouse=True)
def usd_core():
    """usd-core must import; a missing one fails every test."""
    _require("pxr.Usd", "pip install usd-core==26.11")
    _require("pxr.UsdValidation", "usd-core 26.x has pxr.UsdValidation")


@pytest.fixture(scope="session")
def fx(tmp_path_factory):
    """All fixture files (official layouts) and the in-memory models behind them."""
    return fixtures.generate(tmp_path_factory.mktemp("fixtures"), n_frames=96)


@pytest.fixture(scope="session")
def bodyport():
    """Path of the bodyport binary. Missing binary FAILS the test (never a skip)."""
    path = bodyport_cli.bin_path()
    if not path.is_file():
        pytest.fail(
            f"bodyport binary not found at {path} (set BODYPORT_BIN or run `cargo build --release`)",
            pytrace=False,
        )
    return path
