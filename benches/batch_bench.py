"""Batch benchmark: 100 AMASS-style SMPL-H clips (300 frames at 120 fps,
resampled to 30) exported to glTF with one `bodyport export --motion DIR`
on the synthetic SMPL-sized fixture model. Prints wall time and peak RSS.

    ~/.cache/bodyport/venv-*/bin/python benches/batch_bench.py
"""

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "python"))
import fixtures  # noqa: E402


def main():
    tmp = Path(tempfile.mkdtemp(prefix="bodyport-batch-"))
    model = tmp / "SMPL_NEUTRAL.npz"
    fixtures.write_npz(model, fixtures._npz_common(fixtures.make_model("smpl", 10)))
    clips = tmp / "clips"
    clips.mkdir()
    rng = np.random.default_rng(0)
    for i in range(100):
        t = np.arange(300)[:, None] / 120.0
        poses = 0.4 * np.sin(2 * np.pi * 0.8 * t + rng.uniform(0, 6.3, 156))
        np.savez(clips / f"clip_{i:03d}.npz", poses=poses, trans=np.c_[t, 0.9 + 0 * t, 0 * t],
                 betas=np.zeros(16), mocap_framerate=np.array(120.0), gender=np.array("male"))  # fmt: skip
    binary = REPO / "target" / "release" / "bodyport"
    start = time.perf_counter()
    subprocess.run([binary, "export", model, "--motion", clips, "--fps", "30", "-o", tmp / "out"], check=True)
    wall = time.perf_counter() - start
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    size = sum(p.stat().st_size for p in (tmp / "out").glob("*.glb")) / 1e6
    print(f"batch: 100 clips x 75 output frames -> glTF in {wall:.2f} s wall, peak RSS {rss:.0f} MB, {size:.0f} MB written")


if __name__ == "__main__":
    main()
