"""Finding and running the bodyport binary (model files in, glTF out)."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

MODEL_SUFFIXES = (".pkl", ".npz")


class BodyportError(RuntimeError):
    """The binary is missing or a bodyport command failed; the message says which and why."""


def find_binary(preference: str = "") -> Path:
    """BODYPORT_BIN, else the add-on preference, else `bodyport` on PATH."""
    for source, value in (("BODYPORT_BIN", os.environ.get("BODYPORT_BIN", "")), ("the add-on preference", preference)):
        if value:
            p = Path(value).expanduser()
            if not p.is_file():
                raise BodyportError(f"bodyport binary from {source} not found: {p}")
            return p
    found = shutil.which("bodyport")
    if found is None:
        raise BodyportError(
            "bodyport binary not found: set BODYPORT_BIN, the add-on preference 'bodyport binary', "
            "or put bodyport on PATH (cargo install --path .)"
        )
    return Path(found)


def run(binary: Path, args: list, what: str) -> str:
    """Run `bodyport ARGS`; its stdout, or BodyportError with its message."""
    cmd = [str(binary), *[str(a) for a in args]]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    except OSError as e:
        raise BodyportError(f"{what}: cannot run {binary}: {e.strerror}") from None
    if proc.returncode != 0:
        msg = (proc.stderr.strip() or proc.stdout.strip()).splitlines()
        raise BodyportError(f"{what} failed: {msg[-1] if msg else f'exit {proc.returncode}'}")
    return proc.stdout


def avatar_args(model, dmpl_file=None, has_expression=False) -> list:
    """`export` options for an avatar the add-on drives: every shape, expression and DMPL target."""
    args = ["export", str(model), "--shape-morphs", "all"]
    if has_expression:
        args += ["--expression-morphs", "all"]
    if dmpl_file:
        args += ["--dmpl", str(dmpl_file)]
    return args


def clip_args(model, clip, dmpl_file=None, fps=None, frames=None, has_expression=False) -> list:
    """`export` options whose animation carries the clip's resampled parameters, in model space:
    rotations and the root translation on a fixed skeleton (no offsets to undo), coefficients
    as weights; bodyport's resampling rules apply (one definition, in the CLI)."""
    args = ["export", str(model), "--motion", str(clip), "--correctives", "none", "--skeleton", "fixed",
            "--world-up", "y", "--up", "y", "--units", "m"]  # fmt: skip
    if has_expression:
        args += ["--expression-morphs", "all"]
    if dmpl_file:
        args += ["--dmpl", str(dmpl_file)]
    if fps is not None:
        args += [f"--fps={float(fps)!r}"]
    if frames is not None:
        a, b = frames
        args += ["--frames", f"{int(a)}:{int(b)}"]
    return args


def info(binary: Path, model) -> dict:
    import json

    return json.loads(run(binary, ["info", str(model), "--json"], f"bodyport info {model}"))


def export_to_temp(binary: Path, args: list, what: str) -> Path:
    """Run an export into a fresh temporary .glb; the caller deletes its folder."""
    folder = Path(tempfile.mkdtemp(prefix="bodyport_blender_"))
    out = folder / "avatar.glb"
    run(binary, [*args, "-o", out], what)
    return out
