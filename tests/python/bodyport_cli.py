"""Running the bodyport binary from tests: `bodyport pose ...` and its outputs."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]

__all__ = ["bin_path", "run", "pose", "numbers"]


def bin_path() -> Path:
    """env BODYPORT_BIN, else <repo>/target/release/bodyport."""
    env = os.environ.get("BODYPORT_BIN")
    return Path(env) if env else REPO / "target" / "release" / "bodyport"


def run(args, timeout=600) -> subprocess.CompletedProcess:
    """Run bodyport with `args`; never raises on a non-zero exit."""
    return subprocess.run(
        [str(bin_path()), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def numbers(values) -> str:
    """Comma-separated full-precision numbers for --betas and friends."""
    return ",".join(repr(float(v)) for v in np.ravel(values))


def pose(model, out_dir, *, pose=None, betas=None, expression=None, dmpl=None, dmpl_coeffs=None,
         trans=None, motion=None, frames=None, fps=None, hand_mean=None, tag="run"):  # fmt: skip
    """Run `bodyport pose`; returns (vertices (F,V,3), joints (F,K,3)) as float64 arrays."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{tag}_verts.npy"
    joints = out_dir / f"{tag}_joints.npy"
    args = ["pose", model]
    if pose is not None:
        pose_file = out_dir / f"{tag}_pose.npy"
        np.save(pose_file, np.asarray(pose, dtype=np.float64))
        args += ["--pose", pose_file]
    # `--opt=value` so that negative numbers are not taken for flags
    if betas is not None:
        args.append(f"--betas={numbers(betas)}")
    if expression is not None:
        args.append(f"--expression={numbers(expression)}")
    if dmpl is not None:
        args += ["--dmpl", dmpl]
    if dmpl_coeffs is not None:
        args.append(f"--dmpl-coeffs={numbers(dmpl_coeffs)}")
    if trans is not None:
        args.append(f"--trans={numbers(trans)}")
    if motion is not None:
        args += ["--motion", motion]
    if frames is not None:
        args += ["--frames", frames]
    if fps is not None:
        args += ["--fps", fps]
    if hand_mean is not None:
        args += ["--hand-mean", hand_mean]
    args += ["-o", out, "--joints", joints]
    proc = run(args)
    cmd = " ".join(map(str, args))
    assert proc.returncode == 0, f"bodyport {cmd}\nexit {proc.returncode}\nstderr:\n{proc.stderr}"
    v = np.load(out)
    j = np.load(joints)
    assert v.dtype == np.float32, f"{out}: dtype {v.dtype}, expected float32"
    assert j.dtype == np.float32, f"{joints}: dtype {j.dtype}, expected float32"
    return v.astype(np.float64), j.astype(np.float64)
