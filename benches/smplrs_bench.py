"""bodyport against smpl-rs 0.9.0 (Meshcapade's Rust SMPL suite, through its
Python wheel): a 240-frame animated SMPL-X glb, whole processes.

    cargo build --release
    ~/.cache/bodyport/venv-*/bin/python benches/smplrs_bench.py

The first run creates its own venv, ~/.cache/bodyport/smplrs-0.9.0/, and
installs `smpl-rs[gloss]==0.9.0` and numpy into it (the test suites never
do). Both tools get the same files:

- the synthetic SMPL-X model (tests/python/fixtures.py, 300 shape + 100
  expression components, deflated npz) in the layout smpl-rs accepts: its
  npz reader takes every float member as `<f4` only, `f` and `ft` as `<u4`
  and the other integer members as `<i4` (it aborts the process on `<f8`,
  `<i8`); bodyport reads that copy as well;
- a 240-frame AMASS-style SMPL-X clip (poses (240, 165), trans, betas,
  120 fps).

smpl-rs is driven the way its `smpl_gltf_export.py` example does it: a
gloss `ViewerDummy` scene (no window, no GPU), one entity with SmplParams
(SMPL-X, pose correctives on), Betas, Animation.from_npz and GlossInterop,
an SmplCache with the model, SmplPlugin run once, then
`GltfCodec.from_scene(...).save(path)`: a skinned glb with the 240-frame
animation (joint rotations, translations, morph weights). bodyport runs
`bodyport export MODEL --motion CLIP -o out.glb`. Wall time and peak RSS
of each whole process (GNU time), median of RUNS.
"""

import json
import os
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "python"))
import fixtures  # noqa: E402

# BODYPORT_BIN picks another build (e.g. the previous one, for a before/after run).
BIN = Path(os.environ.get("BODYPORT_BIN", REPO / "target" / "release" / "bodyport"))
VENV = Path.home() / ".cache" / "bodyport" / "smplrs-0.9.0"
RUNS = int(os.environ.get("RUNS", "3"))
FRAMES = 240

SMPLRS_EXPORT = r'''
import sys
from gloss import ViewerDummy
from smpl_rs import SmplCache
from smpl_rs.plugins import SmplPlugin
from smpl_rs.codec import GltfCodec
from smpl_rs.types import SmplType, Gender, AnimWrap, AngleType, UpAxis, GltfCompatibilityMode
from smpl_rs.components import SmplParams, Betas, Animation, GlossInterop

model, clip, out = sys.argv[1:4]
viewer = ViewerDummy()
body = viewer.get_or_create_entity("body")
body.insert(SmplParams(SmplType.SmplX, Gender.Neutral, enable_pose_corrective=True))
body.insert(Betas.default())
body.insert(Animation.from_npz(clip, 120.0, wrap_behaviour=AnimWrap.Clamp,
                               angle_type=AngleType.AxisAngle, up_axis=UpAxis.Y,
                               smpl_type=SmplType.SmplX))
body.insert(GlossInterop(with_uv=True))
cache = SmplCache.default()
cache.set_lazy_loading(SmplType.SmplX, Gender.Neutral, model)
viewer.add_resource(cache)
viewer.insert_plugin(SmplPlugin(autorun=False))
viewer.run_manual_plugins()
GltfCodec.from_scene(viewer.get_scene().ptr_idx(), False, True).save(
    out, GltfCompatibilityMode.Smpl, None)
'''


def venv_python():
    py = VENV / "bin" / "python"
    marker = VENV / ".bodyport-install-ok"
    if not marker.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        subprocess.run([str(py), "-m", "pip", "install", "-q", "smpl-rs[gloss]==0.9.0", "numpy"],
                       check=True)
        marker.touch()
    return py


def smplrs_layout(src, dst):
    """Copy of `src` with the dtypes smpl-rs's npz reader takes."""
    with np.load(src, allow_pickle=True) as d:
        out = {}
        for k in d.files:
            a = d[k]
            if a.dtype == np.float64:
                a = a.astype(np.float32)
            elif a.dtype.kind in "iu":
                a = a.astype(np.uint32 if k in ("f", "ft") else np.int32)
            out[k] = a
    np.savez_compressed(dst, **out)


def timed(cmd):
    """Wall seconds and peak RSS (MiB) of one whole process."""
    t = time.perf_counter()
    p = subprocess.run(["/usr/bin/time", "-f", "maxrss_kib=%M", *map(str, cmd)],
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed:\n{p.stderr[-3000:]}")
    kib = int(p.stderr.rsplit("maxrss_kib=", 1)[1].split()[0])
    return wall, kib / 1024.0


def glb_summary(path):
    """Frames of the first animation, morph targets and vertices of the glb."""
    b = Path(path).read_bytes()
    n = struct.unpack("<I", b[12:16])[0]
    j = json.loads(b[20:20 + n])
    anim = j["animations"][0]
    frames = max(j["accessors"][s["input"]]["count"] for s in anim["samplers"])
    prim = j["meshes"][0]["primitives"][0]
    verts = j["accessors"][prim["attributes"]["POSITION"]]["count"]
    return f"{frames} frames, {len(prim.get('targets', []))} morph targets, {verts} vertices, {len(b) / 1e6:.1f} MB"


def median(xs):
    return sorted(xs)[len(xs) // 2]


def main():
    if not BIN.exists():
        raise SystemExit(f"{BIN} is missing: run `cargo build --release` first")
    py = venv_python()
    tmp = Path(tempfile.mkdtemp(prefix="bodyport-smplrs-"))
    m = fixtures.make_model("smplx", 300, n_expr=100, seed=8, dtype=np.float32)
    fixtures.write_smplx_npz(tmp / "official.npz", m, np.random.default_rng(8), np.float32,
                             compressed=True)
    model = tmp / "SMPLX_NEUTRAL_f4.npz"
    smplrs_layout(tmp / "official.npz", model)
    clip = tmp / "clip.npz"
    fixtures.write_amass_smplx_clip(clip, FRAMES)
    script = tmp / "smplrs_export.py"
    script.write_text(SMPLRS_EXPORT)
    runs = {
        "bodyport": [BIN, "export", model, "--motion", clip, "-o", tmp / "bodyport.glb"],
        "smpl-rs": [py, script, model, clip, tmp / "smplrs.glb"],
    }
    res = {}
    for name, cmd in runs.items():
        out = Path(cmd[-1])
        timed(cmd)  # warm the page cache (and, for smpl-rs, Python's imports)
        out.unlink()
        samples = []
        for _ in range(RUNS):
            # Neither tool fsyncs its output: each timed run starts with the
            # earlier runs' writes on the disk (outside the timer).
            os.sync()
            samples.append(timed(cmd))
            summary = glb_summary(out)
            out.unlink()
        res[name] = (median([w for w, _ in samples]), median([r for _, r in samples]))
        print(f"{name}: median {res[name][0]:.2f} s, peak RSS {res[name][1]:.0f} MiB ({summary})")
    print(f"ratio: {res['smpl-rs'][0] / res['bodyport'][0]:.1f}x "
          f"(load average {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
