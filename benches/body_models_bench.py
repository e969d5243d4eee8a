"""Reference timing: body-models (NumPy) evaluating a 1000-frame clip on the
synthetic SMPL-sized fixture, then bodyport's `cargo bench --bench eval` on
the very same model file. Prints both medians and their ratio.

    ~/.cache/bodyport/venv-*/bin/python benches/body_models_bench.py

Runs in the test venv (numpy, scipy, body-models). OPENBLAS_CORETYPE and
OPENBLAS_L2_SIZE are unset for the NumPy run when present (they slow a
current numpy on some processors; see the machine notes).
"""

import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "python"))
import fixtures  # noqa: E402
from bm_ref import bm_model  # noqa: E402

FRAMES = 1000
RUNS = 5


def main():
    tmp = Path(tempfile.mkdtemp(prefix="bodyport-bench-"))
    model_path = tmp / "SMPL_NEUTRAL.npz"
    m = fixtures.make_model("smpl", 10)
    fixtures.write_npz(model_path, fixtures._npz_common(m))

    rng = np.random.default_rng(0)
    pose = rng.normal(scale=0.3, size=(FRAMES, 24, 3))
    shape = np.tile(rng.normal(size=10), (FRAMES, 1))
    trans = rng.normal(scale=0.1, size=(FRAMES, 3))
    model = bm_model("smpl", str(model_path), True)
    model.forward_vertices(pose[:10, 1:], pelvis_rotation=pose[:10, 0], shape=shape[:10])
    times = []
    for _ in range(RUNS):
        t = time.perf_counter()
        model.forward_vertices(pose[:, 1:], pelvis_rotation=pose[:, 0], shape=shape, global_translation=trans)
        times.append(time.perf_counter() - t)
    bm = sorted(times)[RUNS // 2]
    print(f"body-models 0.26.2 NumPy: {FRAMES} frames, median {bm * 1e3:.0f} ms per clip, {bm * 1e3 / FRAMES:.3f} ms per frame")

    out = subprocess.run(
        ["cargo", "bench", "--quiet", "--bench", "eval", "--", str(model_path)],
        cwd=REPO, check=True, capture_output=True, text=True,
    ).stdout
    print(out.strip())
    ms = float(re.search(r"median ([0-9.]+) ms per clip", out).group(1))
    print(f"ratio: bodyport is {bm * 1e3 / ms:.1f}x faster per frame")


if __name__ == "__main__":
    if os.environ.get("OPENBLAS_CORETYPE") or os.environ.get("OPENBLAS_L2_SIZE"):
        env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")}
        os.execve(sys.executable, [sys.executable, *sys.argv], env)
    main()
