"""Whole-process figures for streaming `pose` / `bake`, as a user times them:

1. `bodyport pose SMPL.npz --motion clip.npz -o v.npy` on a 1000-frame clip
   (wall time of the process: load, evaluate, convert, write), against
   body-models' forward pass alone on the same model file and poses.
2. Peak RSS of `pose -o v.npy` and `bake -o v.exr` on a 10,000-frame clip
   (the kernel's maxrss of the child process).

    cargo build --release
    ~/.cache/bodyport/venv-*/bin/python benches/stream_bench.py

Runs in the test venv (numpy, scipy, body-models); the model is the
synthetic SMPL-sized fixture in the official layout (tests/python/fixtures.py).
"""

import os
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

# BODYPORT_BIN picks another build (e.g. the previous one, for a before/after run).
BIN = Path(os.environ.get("BODYPORT_BIN", REPO / "target" / "release" / "bodyport"))
RUNS = int(os.environ.get("RUNS", "5"))


def clip(path, frames, rng):
    pose = rng.normal(scale=0.3, size=(frames, 24, 3))
    trans = rng.normal(scale=0.1, size=(frames, 3))
    betas = rng.normal(size=10)
    np.savez(path, poses=pose.reshape(frames, 72), trans=trans, betas=betas,
             mocap_framerate=np.array(30.0))
    return pose, trans, betas


def run(args):
    """Wall seconds and peak RSS (MiB) of one bodyport process, measured by
    GNU time (a child forked from this Python process would count Python's
    own pages in its maxrss)."""
    t = time.perf_counter()
    p = subprocess.run(["/usr/bin/time", "-f", "maxrss_kib=%M cpu=%U+%S", str(BIN), *map(str, args)],
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"bodyport {' '.join(map(str, args))} failed: {p.stderr}")
    tail = p.stderr.rsplit("maxrss_kib=", 1)[1].split()
    user, sys_ = tail[1].removeprefix("cpu=").split("+")
    run.cpu = float(user) + float(sys_)  # CPU seconds of the last run (user + system)
    return wall, int(tail[0]) / 1024.0


def median(xs):
    return sorted(xs)[len(xs) // 2]


def main():
    if not BIN.exists():
        raise SystemExit(f"{BIN} is missing: run `cargo build --release` first")
    tmp = Path(tempfile.mkdtemp(prefix="bodyport-stream-bench-"))
    model_path = tmp / "SMPL_NEUTRAL.npz"
    m = fixtures.make_model("smpl", 10)
    fixtures.write_npz(model_path, fixtures._npz_common(m))
    rng = np.random.default_rng(0)

    # 10,000 frames: peak memory of pose and bake.
    clip10k = tmp / "clip10000.npz"
    clip(clip10k, 10000, rng)
    for name, args in [
        ("pose -> .npy", ["pose", model_path, "--motion", clip10k, "-o", tmp / "v10k.npy"]),
        ("bake -> .exr", ["bake", model_path, "--motion", clip10k, "-o", tmp / "v10k.exr"]),
        ("bake -> .exr --normals --precision f16", ["bake", model_path, "--motion", clip10k,
                                                    "--normals", "--precision", "f16", "-o", tmp / "n10k.exr"]),
    ]:
        wall, rss = run(args)
        print(f"{name}, 10,000 SMPL frames: {wall:.1f} s, peak RSS {rss:.0f} MiB")
        for p in tmp.glob("*10k*"):
            p.unlink()

    if "--memory-only" in sys.argv:
        return
    # 1000 frames: bodyport whole process vs body-models' forward alone.
    clip1k = tmp / "clip1000.npz"
    pose, trans, betas = clip(clip1k, 1000, rng)
    run(["pose", model_path, "--motion", clip1k, "-o", tmp / "warm.npy"])  # warm the page cache
    # bodyport does not fsync its outputs, so the gigabytes the 10,000-frame
    # runs above wrote would still be going to the disk during the timing;
    # each timed run starts with the earlier runs' writes on the disk
    # (os.sync outside the timer), as a user's run on a quiet machine does.
    # Each timed run writes a new file, as a user's first run does: replacing
    # an 82 MB file makes the rename wait for its old blocks to be discarded
    # on a filesystem mounted with `discard` (20-76 ms here), a cost of the
    # filesystem, not of the run. The files are removed after the timing.
    bp, bp_cpu = [], []
    for i in range(RUNS):
        os.sync()
        bp.append(run(["pose", model_path, "--motion", clip1k, "-o", tmp / f"v{i}.npy"]))
        bp_cpu.append(run.cpu)
    for p in tmp.glob("*.npy"):
        p.unlink()
    bp_wall = median([w for w, _ in bp])
    model = bm_model("smpl", str(model_path), True)
    shape = np.tile(betas, (1000, 1))
    model.forward_vertices(pose[:10, 1:], pelvis_rotation=pose[:10, 0], shape=shape[:10])
    times, cpu = [], []
    for _ in range(RUNS):
        t, c = time.perf_counter(), time.process_time()
        model.forward_vertices(pose[:, 1:], pelvis_rotation=pose[:, 0], shape=shape, global_translation=trans)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    bm = median(times)
    print(f"pose, 1000 SMPL frames -> .npy, whole process: median {bp_wall * 1e3:.0f} ms "
          f"(peak RSS {median([r for _, r in bp]):.0f} MiB)")
    print(f"body-models forward alone, same model and poses: median {bm * 1e3:.0f} ms")
    print(f"ratio: {bm / bp_wall:.1f}x")
    print(f"CPU seconds (user + system, all threads): bodyport process {median(bp_cpu):.2f} s, "
          f"body-models forward {median(cpu):.2f} s, ratio {median(cpu) / median(bp_cpu):.1f}x "
          f"(load average {os.getloadavg()[0]:.1f})")



if __name__ == "__main__":
    if os.environ.get("OPENBLAS_CORETYPE") or os.environ.get("OPENBLAS_L2_SIZE"):
        env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")}
        os.execve(sys.executable, [sys.executable, *sys.argv], env)
    main()
