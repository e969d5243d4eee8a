"""A tiny float64 forward pass written straight from docs/FORMATS.md §1.

It is the harness's own check: fixtures evaluated with it must agree with body-models,
which proves the written files hold the arrays the generator meant.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rodrigues", "forward"]


def rodrigues(r: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 3, 3) rotation; the zero angle is guarded."""
    r = np.asarray(r, dtype=np.float64)
    ang = np.linalg.norm(r, axis=-1, keepdims=True)
    safe = np.where(ang > 1e-12, ang, 1.0)
    k = np.where(ang > 1e-12, r / safe, 0.0)
    K = np.zeros(r.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    s = np.sin(ang)[..., None]
    c = np.cos(ang)[..., None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def forward(model, pose, coeffs, trans=None, hand_mean=None):
    """Posed vertices (F, V, 3) and joints (F, K, 3).

    pose: (F, K, 3) axis-angle; coeffs: (F, S') or (S',) coefficients for the first S'
    columns of model.shapedirs (β, then ψ / DMPL if the basis was concatenated);
    hand_mean: optional (K, 3) added to the pose (finger joints), as smplx does.
    """
    pose = np.asarray(pose, dtype=np.float64)
    F, K, _ = pose.shape
    if hand_mean is not None:
        pose = pose + hand_mean[None]
    coeffs = np.broadcast_to(np.asarray(coeffs, dtype=np.float64), (F, np.shape(coeffs)[-1]))
    S = coeffs.shape[1]
    V = model.v_template.shape[0]
    # 1. shape (and expression / DMPL) blend
    v_shaped = model.v_template[None] + np.einsum("vcs,fs->fvc", model.shapedirs[:, :, :S], coeffs)
    # 2. joints from the shaped mesh
    J = np.einsum("kv,fvc->fkc", model.J_regressor, v_shaped)
    # 3. rotations
    R = rodrigues(pose)
    # 4. pose feature, row-major (R_k - I) for k >= 1
    feat = (R[:, 1:] - np.eye(3)).reshape(F, -1)
    P = model.posedirs.reshape(V * 3, -1)
    v_posed = v_shaped + (feat @ P.T).reshape(F, V, 3)
    # 5. chain
    G = np.zeros((F, K, 4, 4))
    for k in range(K):
        p = model.parents[k]
        T = np.zeros((F, 4, 4))
        T[:, :3, :3] = R[:, k]
        T[:, :3, 3] = J[:, k] - (J[:, p] if p >= 0 else 0.0)
        T[:, 3, 3] = 1.0
        G[:, k] = T if p < 0 else G[:, p] @ T
    A = G.copy()
    A[:, :, :3, 3] -= np.einsum("fkij,fkj->fki", G[:, :, :3, :3], J)
    # 6. skinning
    Ablend = np.einsum("vk,fkij->fvij", model.weights, A[:, :, :3, :])
    verts = np.einsum("fvij,fvj->fvi", Ablend[..., :3], v_posed) + Ablend[..., 3]
    joints = G[:, :, :3, 3].copy()
    if trans is not None:
        t = np.broadcast_to(np.asarray(trans, dtype=np.float64), (F, 3))
        verts += t[:, None]
        joints += t[:, None]
    return verts, joints
