"""Session fixtures: synthetic models generated once per pytest session in a temp dir."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bodyport_cli  # noqa: E402
import fixtures  # noqa: E402


@pytest.fixture(scope="session")
def fx(tmp_path_factory):
    """All fixture files (official layouts) and the in-memory models behind them."""
    return fixtures.generate(tmp_path_factory.mktemp("fixtures"))


@pytest.fixture(scope="session")
def ref_dir(tmp_path_factory):
    """Reference-only derived files (DMPL-extended, padded SMPL-X)."""
    return tmp_path_factory.mktemp("reference")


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
