"""Compact-glTF figures (issue 11): file sizes per --compress mode, the error against
`bodyport pose` as three.js (GLTFLoader + MeshoptDecoder) computes it at every animation key, and
the Khronos validator's verdict.

One command (after tests/roundtrip/setup.sh has built its cache):

    eval "$(bash tests/roundtrip/setup.sh --env)"
    "$BODYPORT_RT_PYTHON" benches/compress_figures.py [--bin target/release/bodyport] [--out DIR]

Fixtures (synthetic, never real SMPL-family files): tests/python/fixtures.py's SMPL-X and SMPL
models (a body-like mesh of the official vertex counts, 10475 / 6890 vertices, with smooth,
joint-local corrective fields; real correctives are sparser and compress better than dense
random noise, these sit between) and its AMASS-style 240-frame SMPL-X clip at 120 fps; and
the bundled samples/makehuman.npz with its 162 learned correctives. Prints a Markdown table
with the machine and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "python"))
sys.path.insert(0, str(REPO / "tests" / "roundtrip"))
import fixtures  # noqa: E402
import gltf_io  # noqa: E402


def run(cmd):
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"failed: {' '.join(map(str, cmd))}\n{p.stdout}\n{p.stderr}")
    return p


def json_of(path: Path) -> dict:
    data = path.read_bytes()
    n = int.from_bytes(data[12:16], "little")
    return json.loads(data[20 : 20 + n])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(REPO / "target" / "release" / "bodyport"))
    ap.add_argument("--out", default=None)
    ap.add_argument("--frames", type=int, default=240)
    a = ap.parse_args()
    work = Path(a.out or tempfile.mkdtemp(prefix="bodyport-compress-"))
    work.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    smplx = work / "smplx.npz"
    fixtures.write_smplx_npz(smplx, fixtures.make_model("smplx", 10, n_expr=10, seed=9), rng, np.float64)
    smpl = work / "smpl.npz"
    fixtures.write_npz(smpl, fixtures._npz_common(fixtures.make_model("smpl", 10, seed=3)))
    clip = work / "clip.npz"
    fixtures.write_amass_smplx_clip(clip, a.frames)
    node = os.environ.get("BODYPORT_NODE", "node")
    rows = []
    pose = work / "smpl_pose.npy"
    np.save(pose, np.load(clip)["poses"][a.frames // 2, :72])
    jobs = [
        ("SMPL-X, 240-frame clip, 486 correctives", [smplx, "--motion", clip], True),
        ("SMPL avatar, 207 correctives (posed)", [smpl, "--pose", pose], False),
        ("samples/makehuman.npz (162 learned correctives)", [], False),
    ]
    for name, args, animated in jobs:
        sizes = {}
        for mode in ("none", "quantize", "meshopt"):
            out = work / f"{re.sub('[^a-z0-9]+', '_', name.lower())[:24]}_{mode}.glb"
            p = run([a.bin, "export", *args, "--compress", mode, "-o", out])
            m = re.search(r"within ([0-9.]+) mm .* over (\d+) state\(s\) \(bound ([0-9.]+) mm", p.stderr)
            sizes[mode] = (out, out.stat().st_size, m.groups() if m else None)
        out = sizes["meshopt"][0]
        # three.js at every key (or the pose) against bodyport pose
        ref = work / "ref.npy"
        pose_args = [x for x in args]
        run([a.bin, "pose", *pose_args, "-o", ref])
        reference = np.load(ref).astype(np.float64)
        plain = gltf_io.load(sizes["none"][0])
        case = {"glb": str(out), "out_npy": str(work / "three.npy")}
        if animated:
            case["times"] = [float(t) for t in plain.accessor(plain.json["animations"][0]["samplers"][0]["input"])[:, 0]]
        (work / "three.json").write_text(json.dumps([case]))
        run([node, REPO / "tests" / "roundtrip" / "three_eval.mjs", work / "three.json"])
        pts = np.load(work / "three.npy")
        doc = json_of(out)
        n_model = doc["meshes"][0]["extras"]["bodyport"]["modelVertices"]
        shim = gltf_io.Gltf(out, doc, [])
        pts = pts if pts.ndim == 3 else pts[None]
        got = np.stack([gltf_io.undo_root(shim, p)[:n_model] for p in pts])
        three_err = float(np.linalg.norm(got - reference[: len(got)], axis=-1).max())
        v = subprocess.run([node, REPO / "tests" / "roundtrip" / "validate.mjs", out], capture_output=True, text=True)
        verdict = re.search(r"(\d+) errors, (\d+) warnings", v.stdout)
        rows.append((name, sizes, three_err, verdict.groups() if verdict else ("?", "?"), len(got)))
    load = os.getloadavg()
    print(f"\nMachine: {platform.machine()}, {os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}\n")
    print("| file | none | quantize | meshopt | writer's measured max error (meshopt) | three.js vs `bodyport pose` (states) | validator |")
    print("|---|---|---|---|---|---|---|")
    for name, sizes, err, (ne, nw), states in rows:
        mb = lambda m: f"{sizes[m][1] / 1e6:.2f} MB"  # noqa: E731
        meas = sizes["meshopt"][2]
        print(f"| {name} | {mb('none')} | {mb('quantize')} | {mb('meshopt')} | {meas[0] if meas else '?'} mm |"
              f" {err * 1e3:.4f} mm ({states}) | {ne} errors, {nw} warnings |")  # fmt: skip


if __name__ == "__main__":
    main()
