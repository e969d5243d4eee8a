"""`bodyport fit` against `scipy.optimize.least_squares` with the body-models forward pass,
on the synthetic fixtures (tests/python/fixtures.py), same machine, same targets.

    ~/.cache/bodyport/venv-*/bin/python benches/fit_scipy_bench.py [--fixtures DIR]
        [--frames 240] [--scipy-frames 3] [--bin target/release/bodyport] [--json OUT]

Targets: a smooth motion (every joint swinging, the root turning and travelling, 30 fps),
random β held over the sequence, SMPL-X expression varying per frame, posed by body-models.

- bodyport: `fit` on the SMPL fixture with the shape fixed (`--shape fixed --betas ...`,
  warm-started frames), and on the SMPL-X fixture with one shared β (the default);
  the solve time is the report's `seconds` (model loading and file writing excluded),
  the wall time of the whole command is printed next to it.
- scipy: the same per-frame problem (θ, t and, for SMPL-X, ψ free; β held at the truth),
  `least_squares(method="lm")` with a batched central-difference Jacobian of body-models'
  vectorised forward pass, each frame warm-started from the previous solution (the first
  from the truth, an advantage to scipy), on the first `--scipy-frames` frames. A joint
  shared-β problem over 240 frames (~43,000 unknowns, 7.5 M residuals) is out of reach
  of a dense least_squares, so its time is the per-frame time times the frame count
  (a lower bound).

Prints frames per second of each and the ratio. Fixtures are generated into DIR (or a
temporary folder) when DIR has none.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "python"))
import bm_ref  # noqa: E402
import fixtures  # noqa: E402
import scipy.optimize  # noqa: E402

FPS = 30.0  # not a tolerance: frame rate of the bench motion


def fixture_paths(d: Path) -> dict:
    man = d / "manifest.json"
    if not man.is_file():
        print(f"generating the fixtures in {d} ...", file=sys.stderr)
        fixtures.generate(d)
    files = json.loads(man.read_text())["files"]
    return {k: d / v for k, v in files.items()}


def motion(k: int, frames: int, rng, n_expr: int):
    """Poses (F, K, 3), translations (F, 3), expression (F, n_expr) of a smooth motion."""
    amp = rng.uniform(-0.4, 0.4, size=(k, 3))
    t = np.arange(frames) / FPS
    ph = 2 * np.pi * t
    pose = amp[None] * np.sin(ph[:, None, None] + np.arange(k)[None, :, None])
    pose[:, 0] = np.stack([0.2 * np.sin(0.2 * ph), 0.5 * t, 0 * t], axis=1)
    trans = np.stack([0.02 * np.sin(ph), 0 * t, 1.3 * t], axis=1)
    expr = 0.5 * np.sin(ph[:, None] * 0.5 + np.arange(n_expr)[None]) if n_expr else None
    return pose, trans, expr


def run_fit(binary, model, target, out_dir: Path, *extra):
    out, rep = out_dir / "fit.npz", out_dir / "fit.json"
    t0 = time.perf_counter()
    r = subprocess.run(
        [str(binary), "fit", str(model), "--target", str(target), "--fps", str(FPS), "-o", str(out), "--report", str(rep), *extra],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        sys.exit(f"bodyport fit failed:\n{r.stderr}")
    report = json.loads(rep.read_text())
    return report, wall


def scipy_fit(family, path, targets, pose, trans, betas, expr, n_frames):
    """Per-frame least_squares, warm-started; returns (seconds per frame, max vertex error)."""
    model = bm_ref.bm_model(family, str(path), True)
    k = pose.shape[1]
    ne = 0 if expr is None else expr.shape[1]

    def forward(x):
        x = np.atleast_2d(x)
        p = x[:, : 3 * k].reshape(-1, k, 3)
        kw = {
            "shape": np.broadcast_to(betas, (len(x), len(betas))),
            "pelvis_rotation": p[:, 0],
            "global_translation": x[:, 3 * k : 3 * k + 3],
        }
        if family == "smplx":
            kw["expression"] = x[:, 3 * k + 3 : 3 * k + 3 + ne]
            v = model.forward_vertices(p[:, 1:22], p[:, 22:25], p[:, 25:55], **kw)
        else:
            v = model.forward_vertices(p[:, 1:24], **kw)
        return np.asarray(v, dtype=np.float64)

    def jac_of(target):
        def jac(x):
            h = 1e-6  # not a tolerance: finite-difference step
            xs = np.repeat(x[None], 2 * x.size, 0)
            xs[np.arange(x.size), np.arange(x.size)] += h
            xs[x.size + np.arange(x.size), np.arange(x.size)] -= h
            v = forward(xs).reshape(2 * x.size, -1)
            return ((v[: x.size] - v[x.size :]) / (2 * h)).T

        return jac

    x = np.concatenate([pose[0].ravel(), trans[0], expr[0] if ne else []])
    worst = 0.0
    t0 = time.perf_counter()
    for f in range(n_frames):
        tgt = targets[f]
        res = scipy.optimize.least_squares(
            lambda x: (forward(x)[0] - tgt).ravel(),
            x,
            jac=jac_of(tgt),
            method="lm",
            xtol=1e-10,  # not a tolerance: solver stopping rule
            ftol=1e-10,  # not a tolerance: solver stopping rule
        )
        x = res.x
        worst = max(worst, float(np.abs(forward(x)[0] - tgt).max()))
    return (time.perf_counter() - t0) / n_frames, worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fixtures", type=Path)
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--scipy-frames", type=int, default=3)
    ap.add_argument("--bin", type=Path, default=Path(os.environ.get("BODYPORT_BIN", REPO / "target/release/bodyport")))
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    fdir = a.fixtures or Path(tmp.name) / "fixtures"
    fdir.mkdir(parents=True, exist_ok=True)
    paths = fixture_paths(fdir)
    work = Path(tmp.name)
    rng = np.random.default_rng(13)
    results = {"load_average": os.getloadavg(), "cpus": os.cpu_count(), "frames": a.frames}
    cases = [
        ("smpl", paths["smpl_npz"], 24, 0, "fixed"),
        ("smplx", paths["smplx_npz"], 55, 10, "shared"),
    ]
    for family, path, k, ne, shape in cases:
        pose, trans, expr = motion(k, a.frames, rng, ne)
        betas = np.clip(rng.normal(size=10), -2, 2)
        targets = bm_ref.bm_forward(family, path, pose, betas, trans, expr)[0]
        tpath = work / f"{family}.npy"
        np.save(tpath, targets)
        extra = ["--num-betas", "10"]
        if shape == "fixed":
            extra += ["--shape", "fixed", "--betas=" + ",".join(f"{b:.17g}" for b in betas)]
        if ne:
            extra += ["--num-expression", str(ne)]
        report, wall = run_fit(a.bin, path, tpath, work, *extra)
        bp_fps = a.frames / report["seconds"]
        s_frame, s_err = scipy_fit(family, path, targets, pose, trans, betas, expr, a.scipy_frames)
        row = {
            "bodyport_seconds": report["seconds"],
            "bodyport_wall_seconds": wall,
            "bodyport_frames_per_second": bp_fps,
            "bodyport_max_m": report["max_m"],
            "shape": shape,
            "scipy_seconds_per_frame": s_frame,
            "scipy_frames": a.scipy_frames,
            "scipy_max_m": s_err,
            "speedup": s_frame * bp_fps,
        }
        results[family] = row
        print(
            f"{family}: {a.frames} frames, shape {shape}: bodyport {report['seconds']:.2f} s "
            f"({bp_fps:.1f} frames/s, whole command {wall:.2f} s, max error {report['max_m']:.1e} m); "
            f"scipy least_squares + body-models {s_frame:.2f} s/frame on {a.scipy_frames} frames "
            f"(max error {s_err:.1e} m; {a.frames} frames ≈ {s_frame * a.frames:.0f} s): "
            f"bodyport {row['speedup']:.0f}x faster"
        )
    print(f"load average {results['load_average']}, {results['cpus']} CPUs")
    if a.json:
        a.json.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
