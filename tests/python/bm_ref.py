"""Reference evaluation through the `body-models` package (NumPy backend).

Traps handled here (docs/FORMATS.md §1): `flat_hand_mean` is always passed explicitly;
`pelvis_rotation` is θ_0 (not `global_rotation`); DMPL is emulated by appending `eigvec`
to `shapedirs` (see `with_dmpl_basis`); body-models splits SMPL-X shapedirs at column 300,
so a 10+10 SMPL-X file is padded to 400 columns first (see `padded_smplx`).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ["bm_model", "bm_forward", "with_dmpl_basis", "padded_smplx"]


@lru_cache(maxsize=8)
def bm_model(family: str, path: str, flat_hand_mean: bool):
    """A loaded body-models model (cached: loading SMPL-X takes ~1 s)."""
    if family == "smpl":
        from body_models.smpl.numpy import SMPL

        return SMPL(model_path=path)
    if family == "smplh":
        from body_models.smplh.numpy import SMPLH

        return SMPLH(model_path=path, flat_hand_mean=flat_hand_mean)
    if family == "smplx":
        from body_models.smplx.numpy import SMPLX

        return SMPLX(model_path=path, flat_hand_mean=flat_hand_mean)
    if family == "mano":
        from body_models.mano.numpy import MANO

        return MANO(model_path=path, flat_hand_mean=flat_hand_mean)
    raise ValueError(f"unknown family {family!r}")


def bm_forward(family, path, pose, shape, trans=None, expression=None, flat_hand_mean=True):
    """Vertices (F, V, 3) and joint positions (F, K, 3) from body-models, float64 inputs.

    pose: (F, K, 3) axis-angle in file joint order; shape: (F, S) or (S,);
    expression: (F, E) or (E,) for SMPL-X (zeros(10) when None).
    """
    pose = np.asarray(pose, dtype=np.float64)
    F = pose.shape[0]
    model = bm_model(family, str(path), bool(flat_hand_mean))
    shape = np.broadcast_to(np.asarray(shape, dtype=np.float64), (F, np.shape(shape)[-1]))
    kw = {"shape": shape}
    if trans is not None:
        kw["global_translation"] = np.broadcast_to(np.asarray(trans, dtype=np.float64), (F, 3))
    if family == "smpl":
        args = (pose[:, 1:24],)
        kw["pelvis_rotation"] = pose[:, 0]
    elif family == "smplh":
        args = (pose[:, 1:22], pose[:, 22:52])
        kw["pelvis_rotation"] = pose[:, 0]
    elif family == "smplx":
        args = (pose[:, 1:22], pose[:, 22:25], pose[:, 25:55])
        kw["pelvis_rotation"] = pose[:, 0]
        e = np.zeros(10) if expression is None else np.asarray(expression, dtype=np.float64)
        kw["expression"] = np.broadcast_to(e, (F, e.shape[-1]))
    elif family == "mano":
        args = (pose[:, 1:16],)
        kw["wrist_rotation"] = pose[:, 0]
    else:
        raise ValueError(family)
    verts = model.forward_vertices(*args, **kw)
    skel = model.forward_skeleton(*args, **kw)
    return np.asarray(verts, dtype=np.float64), np.asarray(skel[..., :3, 3], dtype=np.float64)


def _copy_npz(src: Path, dst: Path, change) -> Path:
    with np.load(src, allow_pickle=True) as z:
        d = {k: z[k] for k in z.files}
    change(d)
    with open(dst, "wb") as fh:
        np.savez(fh, **d)
    return dst


def with_dmpl_basis(model_npz: Path, dmpls_npz: Path, dst: Path) -> Path:
    """Reference-only copy of an AMASS model with DMPL `eigvec` appended to `shapedirs`."""
    with np.load(dmpls_npz) as z:
        eig = z["eigvec"]

    def change(d):
        d["shapedirs"] = np.concatenate([d["shapedirs"], eig.astype(d["shapedirs"].dtype)], axis=2)

    return _copy_npz(model_npz, dst, change)


def padded_smplx(model_npz: Path, n_shape: int, dst: Path) -> Path:
    """Reference-only copy of an old SMPL-X file (β then ψ columns) with ψ moved to column 300."""

    def change(d):
        sd = d["shapedirs"]
        out = np.zeros(sd.shape[:2] + (400,), dtype=sd.dtype)
        out[:, :, :n_shape] = sd[:, :, :n_shape]
        n_expr = sd.shape[2] - n_shape
        out[:, :, 300 : 300 + n_expr] = sd[:, :, n_shape:]
        d["shapedirs"] = out

    return _copy_npz(model_npz, dst, change)
