"""A clip's resampled parameters, read back from the animation `bodyport export` wrote for it
(see cli.clip_args): the CLI owns the resampling rules; this only unpacks its output."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import bodymap, rates
from .gltf import Document, GltfError


@dataclass
class ClipKeys:
    times: np.ndarray  # (F,) seconds, output frame i at i / rate
    rate: float
    quats: np.ndarray  # (F, K, 4) local joint rotations (w, x, y, z)
    trans: np.ndarray  # (F, 3) root translation, model space
    coeffs: dict  # kind -> (F, n) absolute coefficients per frame (expression, dmpl)
    betas: np.ndarray  # the clip's shape, absolute
    joints: list


def read(doc: Document, fps=None) -> ClipKeys:
    m = bodymap.read(doc)
    anims = doc.animations()
    if len(anims) != 1:
        raise GltfError(f"{doc.path}: expected one animation, found {len(anims)}")
    anim = anims[0]
    times = np.asarray(anim["times"], dtype=np.float64)
    n, k = len(times), len(m.joints)
    nodes = doc.extras()["bodyport"]["jointNodes"]
    tracks = anim["tracks"]
    quats = np.zeros((n, k, 4))
    quats[..., 0] = 1.0
    for j, node in enumerate(nodes):
        q = tracks.get((node, "rotation"))
        if q is None:
            q = np.asarray(doc.json["nodes"][node].get("rotation", [0, 0, 0, 1]), float)[None].repeat(n, 0)
        if len(q) != n:
            raise GltfError(f"{doc.path}: joint {m.joints[j]} has {len(q)} rotation keys, expected {n}")
        quats[:, j] = q[:, [3, 0, 1, 2]]  # glTF stores (x, y, z, w)
    root = tracks.get((nodes[0], "translation"))
    if root is None:
        root = np.asarray(doc.json["nodes"][nodes[0]].get("translation", [0, 0, 0]), float)[None].repeat(n, 0)
    # fixed skeleton: the root node sits at J_bind_0 + trans
    trans = root - m.bind_joints[0]
    weights = tracks.get((doc.skinned_mesh_node(), "weights"))
    if weights is not None:
        weights = weights.reshape(n, -1)
    coeffs = {}
    for kind in ("expression", "dmpl"):
        targets = m.coeff_targets.get(kind, [])
        if not targets:
            continue
        baked = np.zeros(len(targets))
        b = m.baked.get(kind) or []
        baked[: len(b)] = b[: len(targets)]
        w = np.zeros((n, len(targets))) if weights is None else weights[:, [t.target for t in targets]]
        coeffs[kind] = baked[None] + w
    rate = float(fps) if fps is not None else rates.rate_of_times(times)
    return ClipKeys(times, rate, quats, trans, coeffs, np.asarray(m.baked.get("shape", []), float), m.joints)


def content_up(root_quat) -> str:
    """"z" when a root rotation (w, x, y, z) stands the Y-up body along +Z (AMASS), else "y"."""
    from .rig import matrix_from_quat

    up = matrix_from_quat(np.asarray(root_quat)[None])[0][:, 1]  # where the body's +Y goes
    return "z" if up[2] > abs(up[1]) else "y"
