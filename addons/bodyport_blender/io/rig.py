"""Rig maths shared by set_pose, set_shape and load_clip (model space, metres).

Bones rest in the model's axes, so a pose bone's local rotation is the joint's θ as a
quaternion. When coefficients (shape, expression, DMPL) move the joints away from the rest
skeleton, a bone's location carries the offset that keeps skinning exact: with
d_k = J_rest_k − J_k, loc_k = (R_k − I)·d_k, and the root adds the translation.
"""

from __future__ import annotations

import numpy as np


def quat_from_axis_angle(rotvecs) -> np.ndarray:
    """(K, 3) axis-angle -> (K, 4) unit quaternions (w, x, y, z)."""
    r = np.asarray(rotvecs, dtype=np.float64).reshape(-1, 3)
    angle = np.linalg.norm(r, axis=1)
    half = 0.5 * angle
    # sin(a/2)/a, with its limit 1/2 at a = 0
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 1e-12, angle, 1.0), 0.5 - angle**2 / 48.0)
    return np.concatenate([np.cos(half)[:, None], r * s[:, None]], axis=1)


def matrix_from_quat(q) -> np.ndarray:
    """(K, 4) quaternions (w, x, y, z), normalised first -> (K, 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def bone_locations(rotations, trans, d) -> np.ndarray:
    """(K, 3) pose-bone locations: (R_k − I)·d_k, plus trans on the root (joint 0).

    rotations (K, 3, 3) local joint rotations, trans (3,), d (K, 3) = J_rest − J_frame."""
    rotations = np.asarray(rotations, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    loc = np.einsum("kij,kj->ki", rotations, d) - d
    loc[0] += np.asarray(trans, dtype=np.float64)
    return loc


def corrective_weights(rotations, correctives) -> np.ndarray:
    """Weights of the corrective targets [(target, joint, row, col)] for (K, 3, 3) rotations."""
    rotations = np.asarray(rotations)
    return np.array([rotations[j, r, c] - (1.0 if r == c else 0.0) for _, j, r, c in correctives])


def slider_range(values, lo=0.0, hi=1.0, limit=10.0) -> tuple:
    """A shape-key slider range holding every value (never a clamp); Blender's sliders stop at ±limit."""
    values = np.asarray(values, dtype=np.float64).ravel()
    if values.size:
        lo, hi = min(lo, float(values.min())), max(hi, float(values.max()))
    if lo < -limit or hi > limit:
        raise ValueError(f"a shape-key value of {lo if lo < -limit else hi:g} is outside Blender's slider limit ±{limit:g}")
    return lo, hi


def _best_rotation(m):
    """(..., 3, 3) blocks M -> (R, value): the rotation maximising ⟨M, R⟩ = tr(Mᵀ R) over SO(3)
    and that maximum (M = U S Vᵀ: R = U diag(1, 1, d) Vᵀ, value s1 + s2 + d·s3, d = det(U Vᵀ))."""
    u, s, vt = np.linalg.svd(m)
    d = np.where(np.linalg.det(u @ vt) < 0, -1.0, 1.0)
    r = u @ (np.eye(3) * np.stack([np.ones_like(d), np.ones_like(d), d], -1)[..., None, :]) @ vt
    return r, s[..., 0] + s[..., 1] + d * s[..., 2]


def basis_weight_range(matrix) -> tuple:
    """(lo, hi) per row of a corrective basis A (rows, 9·J): the exact range of w = A f over
    every pose, f the joints' R − I (row-major per joint). The joints rotate independently, so
    each bound is a sum over joints of max ⟨±M_j, R⟩ − tr(M_j) (M_j the row's 3×3 block)."""
    a = np.asarray(matrix, dtype=np.float64)
    blocks = a.reshape(a.shape[0], -1, 3, 3)
    tr = np.trace(blocks, axis1=2, axis2=3)
    _, top = _best_rotation(blocks)
    _, bottom = _best_rotation(-blocks)
    return (-bottom - tr).sum(1), (top - tr).sum(1)


def basis_extreme_rotations(matrix, row: int, sign: float = 1.0) -> np.ndarray:
    """(J, 3, 3) joint rotations at which basis weight `row` reaches its upper (sign +1) or
    lower (sign −1) bound of basis_weight_range."""
    a = np.asarray(matrix, dtype=np.float64)
    r, _ = _best_rotation(sign * a[row].reshape(-1, 3, 3))
    return r


def slider_scale(bound: float, limit: float = 10.0) -> float:
    """The power of two s ≥ 1 with bound / s ≤ limit: a basis target whose weight can exceed
    Blender's slider limit is stored s times larger and driven by w / s (exact in binary)."""
    s = 1.0
    while bound / s > limit:
        s *= 2.0
    return s
