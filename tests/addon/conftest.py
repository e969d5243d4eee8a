"""The add-on suite: io/ unit tests (plain pytest) and the headless-Blender acceptance tests."""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(REPO / "addons"))
sys.path.insert(0, str(REPO / "tests" / "roundtrip"))
