"""Synthetic SMPL-family models and motion clips in the official file layouts.

The models are plausible humanoids (capsules along a T-pose skeleton, smooth skinning
weights, smooth shape/pose/expression/DMPL bases), not noise, and never derived from
licensed data. Everything is deterministic (fixed seeds).

Usage:
    python tests/python/fixtures.py OUT_DIR       # writes the files and OUT_DIR/manifest.json
    from fixtures import generate; fx = generate(out_dir)   # fx.paths[name], fx.models[name]
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import pickle
import shutil
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pickle2 import Ch, Csc, Py2Str, Select, dumps  # noqa: E402

__all__ = ["Model", "Fixtures", "generate", "FILES", "axis_angle_clip"]

ROOT_SENTINEL = 4294967295  # kintree_table stores the root's parent as uint32 -1

# --------------------------------------------------------------------------------------
# Skeletons (SMPL-style T-pose, y-up, metres; +x is the body's left)
# --------------------------------------------------------------------------------------

BODY_NAMES = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
]  # fmt: skip
BODY_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]
BODY_JOINTS = np.array(
    [
        [0.000, -0.220, 0.020], [0.060, -0.310, 0.010], [-0.060, -0.310, 0.010],
        [0.000, -0.110, -0.010], [0.100, -0.690, 0.010], [-0.100, -0.690, 0.010],
        [0.000, 0.030, 0.000], [0.090, -1.090, -0.030], [-0.090, -1.090, -0.030],
        [0.000, 0.080, 0.020], [0.115, -1.150, 0.090], [-0.115, -1.150, 0.090],
        [0.000, 0.290, -0.020], [0.080, 0.190, -0.010], [-0.080, 0.190, -0.010],
        [0.000, 0.360, 0.030], [0.170, 0.230, -0.020], [-0.170, 0.230, -0.020],
        [0.430, 0.210, -0.040], [-0.430, 0.210, -0.040], [0.680, 0.220, -0.040],
        [-0.680, 0.220, -0.040],
    ]
)  # fmt: skip
FINGERS = ["index", "middle", "pinky", "ring", "thumb"]  # file order of the SMPL-H/X/MANO hands
# finger base offset from the wrist (left hand, +x outwards), segment lengths, radius
FINGER_GEOM = {
    "index": ((0.095, 0.000, 0.030), (0.038, 0.025, 0.022), 0.0095),
    "middle": ((0.100, 0.000, 0.008), (0.042, 0.028, 0.024), 0.0098),
    "pinky": ((0.085, -0.003, -0.035), (0.028, 0.019, 0.018), 0.0080),
    "ring": ((0.095, -0.001, -0.014), (0.038, 0.026, 0.022), 0.0090),
    "thumb": ((0.030, -0.012, 0.035), (0.035, 0.030, 0.025), 0.0115),
}
FINGER_DIR = {
    "index": (1.0, 0.0, 0.06),
    "middle": (1.0, 0.0, 0.0),
    "pinky": (1.0, 0.0, -0.10),
    "ring": (1.0, 0.0, -0.05),
    "thumb": (0.6, -0.2, 0.75),
}


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _hand_joints(wrist, side):
    """Finger joints of one hand (15, 3) in file order; side +1 left, -1 right."""
    out = []
    flip = np.array([side, 1.0, 1.0])
    for f in FINGERS:
        base, segs, _ = FINGER_GEOM[f]
        d = _unit(FINGER_DIR[f]) * flip
        p = wrist + np.array(base) * flip
        for i in range(3):
            out.append(p.copy())
            p = p + d * segs[i]
    return np.array(out)


def _finger_tips(wrist, side):
    tips = []
    flip = np.array([side, 1.0, 1.0])
    for f in FINGERS:
        base, segs, _ = FINGER_GEOM[f]
        d = _unit(FINGER_DIR[f]) * flip
        tips.append(wrist + np.array(base) * flip + d * sum(segs))
    return tips


def _hand_parents(wrist_index, first_index):
    parents = []
    for fi in range(5):
        b = first_index + 3 * fi
        parents += [wrist_index, b, b + 1]
    return parents


def skeleton(family):
    """(names, parents, joints (K,3)) of a family's rest skeleton."""
    lw, rw = BODY_JOINTS[20], BODY_JOINTS[21]
    if family == "smpl":
        names = BODY_NAMES + ["left_hand", "right_hand"]
        parents = BODY_PARENTS + [20, 21]
        joints = np.vstack([BODY_JOINTS, lw + [0.085, -0.005, -0.005], rw + [-0.085, -0.005, -0.005]])
    elif family == "smplh":
        names = BODY_NAMES + [f"left_{f}{i}" for f in FINGERS for i in (1, 2, 3)]
        names += [f"right_{f}{i}" for f in FINGERS for i in (1, 2, 3)]
        parents = BODY_PARENTS + _hand_parents(20, 22) + _hand_parents(21, 37)
        joints = np.vstack([BODY_JOINTS, _hand_joints(lw, 1), _hand_joints(rw, -1)])
    elif family == "smplx":
        names = BODY_NAMES + ["jaw", "left_eye_smplhf", "right_eye_smplhf"]
        names += [f"left_{f}{i}" for f in FINGERS for i in (1, 2, 3)]
        names += [f"right_{f}{i}" for f in FINGERS for i in (1, 2, 3)]
        parents = BODY_PARENTS + [15, 15, 15] + _hand_parents(20, 25) + _hand_parents(21, 40)
        face = np.array([[0.0, 0.385, 0.055], [0.032, 0.455, 0.090], [-0.032, 0.455, 0.090]])
        joints = np.vstack([BODY_JOINTS, face, _hand_joints(lw, 1), _hand_joints(rw, -1)])
    elif family == "mano":
        # MANO right hand; the wrist sits a little off the origin as in the released model
        wrist = np.array([0.0957, 0.0064, 0.0062])
        names = ["wrist"] + [f"{f}{i}" for f in FINGERS for i in (1, 2, 3)]
        parents = [-1] + _hand_parents(0, 1)
        joints = np.vstack([wrist, _hand_joints(wrist, -1)])
    else:
        raise ValueError(family)
    return names, parents, joints


# --------------------------------------------------------------------------------------
# Mesh: one capsule per body part
# --------------------------------------------------------------------------------------


@dataclass
class Part:
    p0: np.ndarray
    p1: np.ndarray
    r0: float
    r1: float
    cand: list  # joints whose bones may skin this part
    flat: tuple = (1.0, 1.0)  # cross-section scale along (u, w)
    up: tuple = (0.0, 1.0, 0.0)
    n_seg: int = 0
    n_rings: int = 0


def _parts(family, joints, names):
    J = {n: joints[i] for i, n in enumerate(names)}
    idx = {n: i for i, n in enumerate(names)}
    P = []
    if family == "mano":
        w = J["wrist"]
        P.append(Part(w + [0.05, 0, 0], w + [-0.01, 0, 0], 0.030, 0.032, [0], (1.0, 0.6), (0, 1, 0)))
        firsts = [idx[f"{f}1"] for f in FINGERS]
        P.append(Part(w + [-0.005, 0, 0], w + [-0.085, 0, 0], 0.032, 0.028, [0] + firsts, (1.0, 0.45)))
        tips = _finger_tips(w, -1)
        for fi, f in enumerate(FINGERS):
            b = idx[f"{f}1"]
            P.append(Part(J[f"{f}1"], tips[fi], FINGER_GEOM[f][2], FINGER_GEOM[f][2] * 0.85, [b, b + 1, b + 2, 0]))
        return P

    pel, neck = J["pelvis"], J["neck"]
    torso_c = [idx[n] for n in ("pelvis", "left_hip", "right_hip", "spine1", "spine2", "spine3", "neck",
                                "left_collar", "right_collar", "left_shoulder", "right_shoulder")]  # fmt: skip
    P.append(Part(pel + [0, -0.08, -0.01], neck + [0, -0.04, 0.01], 0.145, 0.150, torso_c, (1.0, 0.62), (0, 0, 1)))
    P.append(Part(neck, J["head"], 0.055, 0.052, [idx["neck"], idx["head"], idx["spine3"]]))
    head_c = [idx["head"], idx["neck"]] + ([idx["jaw"]] if family == "smplx" else [])
    P.append(Part(J["head"] + [0, 0.07, 0.0], J["head"] + [0, 0.16, 0.0], 0.095, 0.090, head_c, (0.85, 1.0), (0, 0, 1)))
    if family == "smplx":
        P.append(Part(J["jaw"], J["jaw"] + [0, -0.01, 0.06], 0.035, 0.025, [idx["jaw"], idx["head"]]))
        for s in ("left", "right"):
            e = J[f"{s}_eye_smplhf"]
            P.append(Part(e - [0, 0, 0.003], e + [0, 0, 0.003], 0.012, 0.012, [idx[f"{s}_eye_smplhf"], idx["head"]]))
    for s, sg in (("left", 1.0), ("right", -1.0)):
        j = lambda n: idx[f"{s}_{n}"]  # noqa: E731
        p = lambda n: J[f"{s}_{n}"]  # noqa: E731
        P.append(Part(p("collar"), p("shoulder"), 0.055, 0.055, [j("collar"), j("shoulder"), idx["spine3"]]))
        P.append(Part(p("shoulder"), p("elbow"), 0.050, 0.040, [j("shoulder"), j("elbow"), j("collar")]))
        P.append(Part(p("elbow"), p("wrist"), 0.040, 0.030, [j("elbow"), j("wrist"), j("shoulder")]))
        wr = p("wrist")
        if family == "smpl":
            palm_c = [j("wrist"), j("hand"), j("elbow")]
            finger_c = lambda fi: [j("hand"), j("wrist")]  # noqa: E731
        else:
            firsts = [j(f"{f}1") for f in FINGERS]
            palm_c = [j("wrist"), j("elbow")] + firsts
            finger_c = lambda fi: [firsts[fi], firsts[fi] + 1, firsts[fi] + 2, j("wrist")]  # noqa: E731
        P.append(Part(wr, wr + [sg * 0.085, 0, 0], 0.030, 0.032, palm_c, (0.45, 1.0), (0, 0, 1)))
        for fi, f in enumerate(FINGERS):
            base = wr + np.array(FINGER_GEOM[f][0]) * [sg, 1, 1]
            tip = _finger_tips(wr, sg)[fi]
            P.append(Part(base, tip, FINGER_GEOM[f][2], FINGER_GEOM[f][2] * 0.85, finger_c(fi)))
        P.append(Part(p("hip"), p("knee"), 0.080, 0.055, [j("hip"), j("knee"), idx["pelvis"]]))
        P.append(Part(p("knee"), p("ankle"), 0.052, 0.036, [j("knee"), j("ankle"), j("hip")]))
        toe = p("foot") + [0, 0.005, 0.075]
        P.append(Part(p("ankle") + [0, -0.02, -0.05], toe, 0.040, 0.032, [j("ankle"), j("foot"), j("knee")], (1.0, 0.6), (0, 1, 0)))
    return P


def _frame(axis, up):
    up = np.asarray(up, dtype=float)
    if abs(np.dot(up, axis)) > 0.9:
        up = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    u = _unit(np.cross(up, axis))
    w = np.cross(axis, u)
    return u, w


def _allocate(parts, n_verts):
    """Choose (n_seg, n_rings) per part so the vertex count is exactly n_verts."""
    areas = []
    for p in parts:
        L = np.linalg.norm(p.p1 - p.p0)
        r = 0.5 * (p.r0 + p.r1)
        areas.append(2 * np.pi * r * (L + p.r0 + p.r1))
    areas = np.array(areas)
    budget = n_verts * areas / areas.sum()
    for p, b in zip(parts[1:], budget[1:]):
        L = np.linalg.norm(p.p1 - p.p0) + p.r0 + p.r1
        ratio = 2 * np.pi * 0.5 * (p.r0 + p.r1) / L  # circumference / length
        p.n_seg = int(max(6, round(np.sqrt(max(b - 2, 12) * ratio))))
        p.n_rings = int(max(3, round((b - 2) / p.n_seg)))
    torso = parts[0]
    L0 = np.linalg.norm(torso.p1 - torso.p0) + torso.r0 + torso.r1
    est = np.sqrt(max(budget[0], 12) * 2 * np.pi * 0.5 * (torso.r0 + torso.r1) / L0)
    lo, hi = max(6, int(0.6 * est)), max(8, int(1.6 * est))
    for bump in range(0, 400):
        rest = n_verts - sum(p.n_seg * p.n_rings + 2 for p in parts[1:]) - 2
        for n_seg in range(lo, hi + 1):
            if rest > 0 and rest % n_seg == 0 and rest // n_seg >= 4:
                torso.n_seg, torso.n_rings = n_seg, rest // n_seg
                return
        victim = parts[1 + bump % (len(parts) - 1)]
        victim.n_rings += 1 if bump % 2 else -1
        victim.n_rings = max(victim.n_rings, 3)
    raise RuntimeError("could not allocate vertices")


@dataclass
class Mesh:
    verts: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    part_of: np.ndarray  # part index of each vertex
    rings: list  # per part: list of (s, vertex index array) plus the axis frame
    uv: np.ndarray
    ft: np.ndarray


def build_mesh(parts, n_verts, n_faces):
    _allocate(parts, n_verts)
    verts, normals, faces, part_of, rings, uvs, fts = [], [], [], [], [], [], []
    base = 0
    uv_base = 0
    n_parts = len(parts)
    for pi, p in enumerate(parts):
        axis_v = p.p1 - p.p0
        L = np.linalg.norm(axis_v)
        a = axis_v / L
        u, w = _frame(a, p.up)
        s_all = np.linspace(-p.r0, L + p.r1, p.n_rings + 2)
        s_ring = s_all[1:-1]
        t = np.clip(s_ring / L, 0, 1)
        rad = np.where(
            s_ring < 0,
            p.r0 * np.sqrt(np.clip(1 - (s_ring / p.r0) ** 2, 0, 1)),
            np.where(s_ring > L, p.r1 * np.sqrt(np.clip(1 - ((s_ring - L) / p.r1) ** 2, 0, 1)), p.r0 + (p.r1 - p.r0) * t),
        )
        ang = np.linspace(0, 2 * np.pi, p.n_seg, endpoint=False) + (0.5 * np.pi / p.n_seg) * (pi % 2)
        cu, cw = np.cos(ang) * p.flat[0], np.sin(ang) * p.flat[1]
        ring_pts = (
            p.p0[None, None, :]
            + s_ring[:, None, None] * a[None, None, :]
            + rad[:, None, None] * (cu[None, :, None] * u + cw[None, :, None] * w)
        ).reshape(-1, 3)
        pts = np.vstack([p.p0 - p.r0 * a, ring_pts, p.p1 + p.r1 * a])
        # outward normal: from the nearest axis point (exact for a round capsule)
        s_proj = np.clip((pts - p.p0) @ a, 0, L)
        nrm = pts - (p.p0 + s_proj[:, None] * a)
        nrm[0], nrm[-1] = -a, a
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        verts.append(pts)
        normals.append(nrm)
        part_of.append(np.full(len(pts), pi))
        ring_idx = base + 1 + np.arange(p.n_rings * p.n_seg).reshape(p.n_rings, p.n_seg)
        rings.append({"s": s_ring, "idx": ring_idx, "p0": p.p0, "a": a, "L": L})
        # faces
        F = []
        j = np.arange(p.n_seg)
        jn = (j + 1) % p.n_seg
        F.append(np.stack([np.full(p.n_seg, base), ring_idx[0, jn], ring_idx[0, j]], 1))
        for r in range(p.n_rings - 1):
            a0, a1 = ring_idx[r, j], ring_idx[r, jn]
            b0, b1 = ring_idx[r + 1, j], ring_idx[r + 1, jn]
            F.append(np.stack([a0, a1, b1], 1))
            F.append(np.stack([a0, b1, b0], 1))
        top = base + len(pts) - 1
        F.append(np.stack([np.full(p.n_seg, top), ring_idx[-1, j], ring_idx[-1, jn]], 1))
        F = np.vstack(F)
        faces.append(F)
        # UVs: a seam column duplicated, poles at the centre top/bottom of the part's tile
        cols = n_parts
        tile_u0 = (pi % 8) / 8.0
        tile_v0 = (pi // 8) / np.ceil(cols / 8.0)
        tw, th = 1 / 8.0, 1 / np.ceil(cols / 8.0)
        uu = np.linspace(0, 1, p.n_seg + 1)
        vv = (np.arange(p.n_rings) + 1) / (p.n_rings + 1)
        grid = np.stack(np.meshgrid(uu, vv), -1).reshape(-1, 2)
        uv = np.vstack([[0.5, 0.0], grid, [0.5, 1.0]]) * [tw * 0.95, th * 0.95] + [tile_u0, tile_v0]
        uvs.append(uv)
        # map each face corner to its uv index (seam faces use the duplicated column)
        uv_ring = lambda r, jj: uv_base + 1 + r * (p.n_seg + 1) + jj  # noqa: E731
        FT = [np.stack([np.full(p.n_seg, uv_base), uv_ring(0, j + 1), uv_ring(0, j)], 1)]
        for r in range(p.n_rings - 1):
            FT.append(np.stack([uv_ring(r, j), uv_ring(r, j + 1), uv_ring(r + 1, j + 1)], 1))
            FT.append(np.stack([uv_ring(r, j), uv_ring(r + 1, j + 1), uv_ring(r + 1, j)], 1))
        uv_top = uv_base + len(uv) - 1
        FT.append(np.stack([np.full(p.n_seg, uv_top), uv_ring(p.n_rings - 1, j), uv_ring(p.n_rings - 1, j + 1)], 1))
        fts.append(np.vstack(FT))
        base += len(pts)
        uv_base += len(uv)
    verts = np.vstack(verts)
    normals = np.vstack(normals)
    faces = np.vstack(faces)
    ft = np.vstack(fts)
    uv = np.vstack(uvs)
    part_of = np.concatenate(part_of)
    assert len(verts) == n_verts, (len(verts), n_verts)
    # orient faces outwards
    cr = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    flip = np.einsum("ij,ij->i", cr, normals[faces].sum(1)) < 0
    faces[flip] = faces[flip][:, ::-1]
    ft[flip] = ft[flip][:, ::-1]
    # match the official face count: bridge neighbouring parts, or open pole fans (holes)
    if len(faces) < n_faces:
        extra, extra_t = [], []
        k = 0
        vt_of_v = np.zeros(n_verts, dtype=np.int64)
        vt_of_v[faces.ravel()] = ft.ravel()
        while len(faces) + len(extra) < n_faces:
            pi = 1 + k % (len(parts) - 1)
            ring0 = rings[pi]["idx"][0]
            a_, b_ = ring0[(k // (len(parts) - 1)) % len(ring0)], ring0[((k // (len(parts) - 1)) + 1) % len(ring0)]
            others = np.flatnonzero(part_of != pi)
            c_ = others[np.argmin(np.linalg.norm(verts[others] - verts[a_], axis=1))]
            extra.append([a_, c_, b_])
            extra_t.append([vt_of_v[a_], vt_of_v[c_], vt_of_v[b_]])
            k += 1
        faces = np.vstack([faces, np.array(extra)])
        ft = np.vstack([ft, np.array(extra_t)])
    elif len(faces) > n_faces:
        keep = np.ones(len(faces), bool)
        drop = len(faces) - n_faces
        # drop whole pole-fan triangles from the last parts (eyes, mouth) first
        poles = [r["idx"][0][0] - 1 for r in rings]
        pole = np.flatnonzero(np.isin(faces, poles).any(axis=1))
        keep[pole[::-1][:drop]] = False
        faces, ft = faces[keep], ft[keep]
    return Mesh(verts, normals, faces.astype(np.int64), part_of, rings, uv, ft.astype(np.int64))


# --------------------------------------------------------------------------------------
# Model quantities
# --------------------------------------------------------------------------------------


def _seg_dist(pts, a, b):
    ab = b - a
    t = np.clip(((pts - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
    return np.linalg.norm(pts - (a + t[:, None] * ab), axis=1)


def skin_weights(mesh, parts, joints, parents):
    K = len(joints)
    V = len(mesh.verts)
    children = [[c for c in range(K) if parents[c] == k] for k in range(K)]
    dist = np.full((V, K), np.inf)
    for k in range(K):
        segs = [(joints[k], joints[c]) for c in children[k]]
        if not segs:
            d = joints[k] - joints[parents[k]] if parents[k] >= 0 else np.array([0, 0.1, 0])
            segs = [(joints[k], joints[k] + 0.6 * d)]
        dist[:, k] = np.min([_seg_dist(mesh.verts, a, b) for a, b in segs], axis=0)
    W = np.zeros((V, K))
    for pi, p in enumerate(parts):
        vs = np.flatnonzero(mesh.part_of == pi)
        cand = np.array(sorted(set(p.cand)))
        d = dist[np.ix_(vs, cand)]
        sigma = 0.45 * 0.5 * (p.r0 + p.r1) + 0.004
        w = np.exp(-0.5 * ((d - d.min(1, keepdims=True)) / sigma) ** 2)
        order = np.argsort(-w, axis=1)
        w[np.arange(len(vs))[:, None], order[:, 6:]] = 0.0  # at most 6 influences
        w[w < 0.02 * w.max(1, keepdims=True)] = 0.0
        W[np.ix_(vs, cand)] = w / w.sum(1, keepdims=True)
    return W


def joint_regressor(mesh, joints):
    """Rows average the ring(s) around each joint: sparse, rows sum to 1."""
    K = len(joints)
    V = len(mesh.verts)
    R = np.zeros((K, V))
    for k in range(K):
        best = None
        for r in mesh.rings:
            s = (joints[k] - r["p0"]) @ r["a"]
            off = np.linalg.norm(joints[k] - (r["p0"] + np.clip(s, 0, r["L"]) * r["a"]))
            inside = r["s"][0] <= s <= r["s"][-1]
            score = off + (0 if inside else 1.0)
            if best is None or score < best[0]:
                best = (score, r, s)
        _, r, s = best
        i = int(np.clip(np.searchsorted(r["s"], s) - 1, 0, len(r["s"]) - 2))
        t = float(np.clip((s - r["s"][i]) / (r["s"][i + 1] - r["s"][i]), 0, 1))
        n = r["idx"].shape[1]
        R[k, r["idx"][i]] += (1 - t) / n
        R[k, r["idx"][i + 1]] += t / n
    return R


def _fields(rng, pos, n, freq=(2.0, 7.0), n_base=48):
    """n smooth scalar fields over positions: random mixes of low-frequency sinusoids."""
    dirs = rng.normal(size=(n_base, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    omega = dirs * rng.uniform(*freq, size=(n_base, 1))
    phase = rng.uniform(0, 2 * np.pi, size=n_base)
    base = np.sin(pos @ omega.T + phase)
    mix = rng.normal(size=(n_base, n)) / np.sqrt(n_base)
    return base @ mix


def shape_basis(rng, mesh, n, amp=0.005, mask=None, structured=True):
    """(V, 3, n) smooth shape directions; ±3 gives cm-level changes."""
    V = len(mesh.verts)
    pos, nrm = mesh.verts, mesh.normals
    f = _fields(rng, pos, n)
    scale = amp / (1.0 + 0.04 * np.arange(n))
    tang = rng.normal(size=(n, 3)) * 0.25
    B = (f * scale)[:, None, :] * (nrm[:, :, None] + tang.T[None, :, :])
    if structured and n >= 2:
        y0 = pos[:, 1].mean()
        B[:, :, 0] = 0.0
        B[:, 1, 0] = (pos[:, 1] - y0) * 0.012  # stature
        B[:, :, 1] = nrm * 0.008  # girth
    if mask is not None:
        B *= mask[:, None, None]
    assert B.shape == (V, 3, n)
    return B


def pose_basis(rng, mesh, W, parents):
    """(V, 3, 9(K-1)) small smooth correctives near each joint (mm–cm per unit feature)."""
    K = W.shape[1]
    P = 9 * (K - 1)
    region = np.zeros((len(mesh.verts), P))
    for j in range(1, K):
        r = W[:, j] + 0.5 * W[:, parents[j]]
        region[:, 9 * (j - 1) : 9 * j] = r[:, None]
    f = _fields(rng, mesh.verts, P, freq=(3.0, 10.0)) * region * 0.006
    mix = rng.normal(size=(P, 3)) * 0.3
    return f[:, None, :] * (mesh.normals[:, :, None] + mix.T[None, :, :])


def hand_pca(rng, side):
    q, r = np.linalg.qr(rng.normal(size=(45, 45)))
    q = q * np.sign(np.diag(r))[None, :]
    comps = q.T * np.linspace(1.2, 0.2, 45)[:, None]  # rows are components, decreasing variance
    mean = np.zeros((15, 3))
    mean[:, 2] = np.tile([0.15, 0.25, 0.12], 5) * side  # a relaxed curl
    mean[:, 0] = 0.05
    mean[12:, :] = [[0.3, 0.1 * side, -0.2 * side], [0.1, 0.0, 0.05 * side], [0.05, 0.0, 0.02]]
    return comps, mean.ravel()


def mirror_indices(mesh, parts):
    """vert_sym_idxs: index of each vertex's left/right mirror."""
    from scipy.spatial import cKDTree

    _, sym = cKDTree(mesh.verts).query(mesh.verts * [-1, 1, 1])
    return sym


# --------------------------------------------------------------------------------------
# A model in memory (exactly the values written, after any dtype rounding)
# --------------------------------------------------------------------------------------


@dataclass
class Model:
    """Arrays of one model as written (dense), for reference computations."""

    family: str
    v_template: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    shapedirs: np.ndarray  # (V, 3, S) incl. expression columns for SMPL-X
    posedirs: np.ndarray  # (V, 3, P)
    J_regressor: np.ndarray  # dense (K, V)
    parents: list
    joint_names: list
    n_betas: int
    n_expr: int = 0
    hands_mean: np.ndarray | None = None  # (2*45,) l then r, or (45,) for MANO
    extra: dict = field(default_factory=dict)


DIMS = {"smpl": (6890, 13776), "smplh": (6890, 13776), "smplx": (10475, 20908), "mano": (778, 1538)}


def _build_base(family, seed):
    rng = np.random.default_rng(seed)
    names, parents, joints = skeleton(family)
    parts = _parts(family, joints, names)
    V, F = DIMS[family]
    mesh = build_mesh(parts, V, F)
    W = skin_weights(mesh, parts, joints, parents)
    R = joint_regressor(mesh, joints)
    return rng, names, parents, mesh, W, R, parts


_BASE_CACHE: dict = {}


def _base(family, seed):
    key = (family, seed)
    if key not in _BASE_CACHE:
        _BASE_CACHE[key] = _build_base(family, seed)
    return _BASE_CACHE[key]


def make_model(family, n_betas, n_expr=0, seed=0, dtype=np.float64, gender_offset=0.0):
    """A Model with its mesh; `gender_offset` widens the hips/shoulders a little (female/male variants)."""
    _, names, parents, mesh, W, R, parts = _base(family, 0)
    rng = np.random.default_rng(1000 + seed)
    v = mesh.verts.copy()
    if gender_offset:
        v[:, 0] *= 1.0 + gender_offset * np.exp(-((v[:, 1] + 0.3) ** 2) / 0.02)
    B = shape_basis(rng, mesh, n_betas)
    if n_expr:
        head = W[:, names.index("head")] + (W[:, names.index("jaw")] if "jaw" in names else 0)
        B = np.concatenate([B, shape_basis(rng, mesh, n_expr, amp=0.003, mask=head, structured=False)], axis=2)
    Pd = pose_basis(rng, mesh, W, parents)
    cast = lambda a: np.asarray(a, dtype=dtype).astype(np.float64)  # noqa: E731
    m = Model(
        family=family,
        v_template=v,
        faces=mesh.faces,
        weights=W,
        shapedirs=cast(B),
        posedirs=cast(Pd),
        J_regressor=R,
        parents=parents,
        joint_names=names,
        n_betas=n_betas,
        n_expr=n_expr,
    )
    m.extra["mesh"] = mesh
    m.extra["parts"] = parts
    m.extra["dtype"] = dtype
    return m


# --------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------


def _kintree(parents, dtype=np.int64):
    K = len(parents)
    kt = np.zeros((2, K), dtype=dtype)
    kt[0] = [ROOT_SENTINEL if p < 0 else p for p in parents]
    kt[1] = np.arange(K)
    return kt


def _csc(dense):
    from scipy.sparse import csc_matrix

    c = csc_matrix(dense)
    c.sort_indices()
    return Csc(c.shape, c.data.astype(np.float64), c.indices.astype(np.int32), c.indptr.astype(np.int32))


def _pkl_dict(m: Model, style: str):
    J = m.J_regressor @ m.v_template
    t = (lambda s: Py2Str(s.encode())) if style == "py2" else (lambda s: s)
    d = {
        t("J_regressor_prior"): _csc(np.where(m.J_regressor > 0, 1.0, 0.0) / np.maximum((m.J_regressor > 0).sum(1, keepdims=True), 1)),
        t("f"): m.faces.astype(np.uint32),
        t("J_regressor"): _csc(m.J_regressor),
        t("kintree_table"): _kintree(m.parents),
        t("J"): J,
        t("weights_prior"): m.weights.copy(),
        t("weights"): m.weights,
        t("vert_sym_idxs"): mirror_indices(m.extra["mesh"], m.extra["parts"]).astype(np.int64),
        t("posedirs"): m.posedirs,
        t("pose_training_info"): {t("lambda_w"): 1.0, t("lambda_jr"): 10.0, t("n_poses"): 1786},
        t("bs_style"): t("lbs"),
        t("bs_type"): t("lrotmin"),
        t("v_template"): m.v_template,
        t("shapedirs"): Ch(m.shapedirs),
    }
    return d


def write_smpl_pkl(path, m: Model, style):
    path.write_bytes(dumps(_pkl_dict(m, style), style))


def write_smplh_pkl(path, m: Model, style, rng):
    d = _pkl_dict(m, style)
    t = (lambda s: Py2Str(s.encode())) if style == "py2" else (lambda s: s)
    for side, sg in (("l", 1), ("r", -1)):
        comps, mean = hand_pca(rng, sg)
        d[t(f"hands_components{side}")] = comps
        d[t(f"hands_mean{side}")] = mean
        d[t(f"hands_coeffs{side}")] = rng.normal(size=(128, 45)) * 0.3
    m.hands_mean = np.concatenate([d[t("hands_meanl")], d[t("hands_meanr")]])
    path.write_bytes(dumps(d, style))


def _npz_common(m: Model, dtype=np.float64):
    return {
        "J_regressor": m.J_regressor,
        "J": m.J_regressor @ m.v_template,
        "f": m.faces.astype(np.int32),
        "kintree_table": _kintree(m.parents),
        "weights": m.weights,
        "v_template": m.v_template,
        "shapedirs": m.shapedirs.astype(dtype),
        "posedirs": m.posedirs.astype(dtype),
    }


def write_npz(path, arrays, compressed=False):
    with open(path, "wb") as fh:
        (np.savez_compressed if compressed else np.savez)(fh, **arrays)


def _obj_scalar(value):
    a = np.empty((), dtype=object)
    a[()] = value
    return a


def write_smplh_npz(path, m: Model, rng):
    d = _npz_common(m)
    for side, sg in (("l", 1), ("r", -1)):
        comps, mean = hand_pca(rng, sg)
        d[f"hands_components{side}"] = comps
        d[f"hands_mean{side}"] = mean
    d["bs_style"] = np.array("lbs")
    d["bs_type"] = np.array("lrotmin")
    m.hands_mean = np.concatenate([d["hands_meanl"], d["hands_meanr"]])
    write_npz(path, d)


def write_amass_model(path, m: Model):
    d = _npz_common(m)
    d["bs_style"] = np.array("lbs")
    d["bs_type"] = np.array("lrotmin")
    d["gender"] = np.array("male")
    write_npz(path, d)


def write_smplx_npz(path, m: Model, rng, dtype, compressed=False):
    d = _npz_common(m, dtype=dtype)
    for side, sg in (("l", 1), ("r", -1)):
        comps, mean = hand_pca(rng, sg)
        d[f"hands_components{side}"] = comps.astype(dtype)
        d[f"hands_mean{side}"] = mean.astype(dtype)
    m.hands_mean = np.concatenate([d["hands_meanl"], d["hands_meanr"]]).astype(np.float64)
    mesh = m.extra["mesh"]
    d["vt"] = mesh.uv
    d["ft"] = mesh.ft.astype(np.int64)
    F = len(m.faces)
    d["lmk_faces_idx"] = rng.integers(0, F, size=51).astype(np.int64)
    bc = rng.uniform(0.05, 1.0, size=(51, 3))
    d["lmk_bary_coords"] = bc / bc.sum(1, keepdims=True)
    d["dynamic_lmk_faces_idx"] = rng.integers(0, F, size=(79, 17)).astype(np.int64)
    bc = rng.uniform(0.05, 1.0, size=(79, 17, 3))
    d["dynamic_lmk_bary_coords"] = bc / bc.sum(2, keepdims=True)
    d["joint2num"] = _obj_scalar({n: i for i, n in enumerate(m.joint_names)})
    parts = {"global": 0, "head": 15, "leftEye": 23, "rightEye": 24, "jaw": 22, "leftHand": 20, "rightHand": 21}
    d["part2num"] = _obj_scalar(parts)
    write_npz(path, d, compressed=compressed)


def write_mano_pkl(path, m: Model, rng, style="py2"):
    t = (lambda s: Py2Str(s.encode())) if style == "py2" else (lambda s: s)
    V, _, S = m.shapedirs.shape
    a = np.ascontiguousarray(m.shapedirs.transpose(2, 0, 1))  # stored (S, V, 3); Select puts it back
    v, c, s = np.meshgrid(np.arange(V), np.arange(3), np.arange(S), indexing="ij")
    idxs = (s * V * 3 + v * 3 + c).ravel().astype(np.int64)
    comps, mean = hand_pca(rng, -1)
    m.hands_mean = mean
    d = {
        t("hands_components"): comps,
        t("f"): m.faces.astype(np.uint32),
        t("J_regressor"): _csc(m.J_regressor),
        t("kintree_table"): _kintree(m.parents),
        t("J"): m.J_regressor @ m.v_template,
        t("bs_style"): t("lbs"),
        t("hands_coeffs"): rng.normal(size=(1554, 45)) * 0.4,
        t("weights"): m.weights,
        t("posedirs"): m.posedirs,
        t("hands_mean"): mean,
        t("v_template"): m.v_template,
        t("shapedirs"): Select(Ch(a), idxs, (V, 3, S)),
        t("bs_type"): t("lrotmin"),
    }
    path.write_bytes(dumps(d, style))


# --------------------------------------------------------------------------------------
# Motion
# --------------------------------------------------------------------------------------


def _rotvec_compose(r1, r2):
    """Axis-angle of R(r1) @ R(r2), frame-wise, via quaternions."""

    def q(r):
        ang = np.linalg.norm(r, axis=-1, keepdims=True)
        ax = np.where(ang > 0, r / np.maximum(ang, 1e-300), 0)
        return np.concatenate([np.cos(ang / 2), ax * np.sin(ang / 2)], -1)

    a, b = q(r1), q(r2)
    w = a[..., :1] * b[..., :1] - np.sum(a[..., 1:] * b[..., 1:], -1, keepdims=True)
    xyz = a[..., :1] * b[..., 1:] + b[..., :1] * a[..., 1:] + np.cross(a[..., 1:], b[..., 1:])
    sgn = np.where(w < 0, -1.0, 1.0)
    w, xyz = w * sgn, xyz * sgn
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    ang = 2 * np.arctan2(s, w)
    return np.where(s > 0, xyz / np.maximum(s, 1e-300) * ang, 0)


def axis_angle_clip(family, n_frames=240, fps=120.0, seed=7):
    """Smooth walking-like motion: (poses (T, 3K), trans (T, 3)) in AMASS axes (z-up)."""
    names, _, _ = skeleton(family)
    K = len(names)
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fps
    ph = 2 * np.pi * 1.0 * t  # one stride per second
    pose = np.zeros((n_frames, K, 3))
    idx = {n: i for i, n in enumerate(names)}

    def setj(name, axis, values):
        if name in idx:
            pose[:, idx[name], axis] += values

    for s, sg in (("left", 1.0), ("right", -1.0)):
        setj(f"{s}_hip", 0, 0.45 * np.sin(ph if sg > 0 else ph + np.pi) - 0.05)
        setj(f"{s}_knee", 0, 0.55 * (1 + np.sin((ph if sg > 0 else ph + np.pi) - 1.2)))
        setj(f"{s}_ankle", 0, 0.15 * np.sin(ph - 0.5 + (0 if sg > 0 else np.pi)))
        setj(f"{s}_shoulder", 2, -sg * (1.15 + 0.05 * np.sin(0.5 * ph)))  # arms down from the T-pose
        setj(f"{s}_shoulder", 1, 0.35 * np.sin(ph + (np.pi if sg > 0 else 0)))
        setj(f"{s}_elbow", 1, sg * (0.4 + 0.2 * np.sin(ph)))
        setj(f"{s}_wrist", 2, 0.1 * np.sin(0.7 * ph))
        for f in FINGERS:
            for i in (1, 2, 3):
                setj(f"{s}_{f}{i}", 2, sg * (0.35 + 0.3 * np.sin(0.3 * ph + i)))
    setj("spine1", 1, 0.08 * np.sin(ph))
    setj("spine3", 1, -0.06 * np.sin(ph))
    setj("neck", 0, 0.05 * np.sin(0.5 * ph))
    setj("head", 1, 0.2 * np.sin(0.25 * ph))
    setj("jaw", 0, 0.15 * (1 + np.sin(1.7 * ph)))
    setj("left_eye_smplhf", 1, 0.1 * np.sin(0.9 * ph))
    setj("right_eye_smplhf", 1, 0.1 * np.sin(0.9 * ph))
    pose[:, 1:, :] += 0.01 * np.sin(np.outer(t, rng.uniform(0.5, 2.0, K - 1)))[:, :, None]
    # root: the AMASS z-up frame (+90° about x), a slow turn and a little sway
    turn = np.stack([np.zeros_like(t), 0.3 * np.sin(0.2 * ph), 0.03 * np.sin(ph)], -1)
    pose[:, 0, :] = _rotvec_compose(np.tile([np.pi / 2, 0, 0], (n_frames, 1)), turn)
    trans = np.stack([0.02 * np.sin(ph), -1.3 * t, 0.92 + 0.02 * np.cos(2 * ph)], -1)
    return pose.reshape(n_frames, -1), trans


def write_amass_smplh_clip(path, n_frames, gender, marker_labels_obj=False, seed=7):
    poses, trans = axis_angle_clip("smplh", n_frames, seed=seed)
    rng = np.random.default_rng(seed + 1)
    t = np.arange(n_frames) / 120.0
    d = {
        "trans": trans,
        "gender": gender,
        "mocap_framerate": np.array(120.00004577636719),
        "betas": rng.normal(size=16) * 0.8,
        "dmpls": 0.8 * np.sin(np.outer(t, rng.uniform(2, 9, 8)) + rng.uniform(0, 6, 8)),
        "poses": poses,
        "marker_data": np.repeat(trans[:, None, :], 41, 1) + rng.normal(size=(1, 41, 3)) * 0.2,
    }
    labels = [f"M{i:02d}" for i in range(41)]
    d["marker_labels"] = np.array(labels, dtype=object) if marker_labels_obj else np.array(labels)
    write_npz(path, d, compressed=True)
    return d


def write_amass_smplx_clip(path, n_frames, per_part=False, seed=11):
    poses, trans = axis_angle_clip("smplx", n_frames, seed=seed)
    rng = np.random.default_rng(seed + 1)
    t = np.arange(n_frames) / 120.0
    d = {
        "gender": np.array("neutral"),
        "surface_model_type": np.array("smplx"),
        "mocap_frame_rate": np.array(120.0),
        "mocap_time_length": np.array(n_frames / 120.0),
        "markers_latent": rng.normal(size=(53, 3)),
        "latent_labels": np.array([f"L{i}" for i in range(53)]),
        "trans": trans,
        "betas": rng.normal(size=16) * 0.8,
        "num_betas": np.array(16),
        "expression": 0.7 * np.sin(np.outer(t, rng.uniform(1, 6, 10))),
    }
    if per_part:
        d.update(
            root_orient=poses[:, 0:3],
            pose_body=poses[:, 3:66],
            pose_jaw=poses[:, 66:69],
            pose_eye=poses[:, 69:75],
            pose_hand=poses[:, 75:165],
        )
    else:
        d["poses"] = poses
    write_npz(path, d, compressed=True)
    return d


# --------------------------------------------------------------------------------------
# Everything
# --------------------------------------------------------------------------------------

FILES = {
    "smpl_pkl_py2": "smpl/basicModel_f_lbs_10_207_0_v1.0.0.pkl",
    "smpl_pkl_py3": "smpl/SMPL_MALE_py3_300.pkl",
    "smpl_npz": "smpl/SMPL_NEUTRAL.npz",
    "smplh_npz": "smplh/SMPLH_FEMALE.npz",
    "smplh_pkl": "smplh/SMPLH_MALE.pkl",
    "amass_smplh_model": "amass/smplh/male/model.npz",
    "amass_dmpls": "amass/dmpls/male/dmpls.npz",
    "smplx_npz": "smplx/SMPLX_NEUTRAL.npz",
    "smplx_npz_v10": "smplx/SMPLX_MALE_10_10.npz",
    "mano_pkl": "mano/MANO_RIGHT.pkl",
    "clip_smplh": "motion/amass_smplh_walk_poses.npz",
    "clip_smplh_bytes": "motion/amass_smplh_bytes_gender_poses.npz",
    "clip_smplx": "motion/amass_smplx_G_stageii.npz",
    "clip_smplx_parts": "motion/amass_smplx_G_parts_stageii.npz",
}


@dataclass
class Fixtures:
    """Paths of the written files and the in-memory models behind them."""

    root: Path
    paths: dict
    models: Mapping
    clips: dict
    seconds: float


CLIP_FILES = ("clip_smplh", "clip_smplh_bytes", "clip_smplx", "clip_smplx_parts")
MODEL_FILES = tuple(k for k in FILES if k not in CLIP_FILES)


def generate(out_dir, n_frames=240) -> Fixtures:
    """Write every fixture under out_dir; returns paths, models and clip contents.

    The model files do not depend on n_frames and take most of the time (about 30 s), so they
    are written once into a cache (`model_cache`) and copied from there; the clips are written
    here. BODYPORT_FIXTURE_CACHE=off writes everything afresh."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    paths = {k: out / v for k, v in FILES.items()}
    for p in paths.values():
        p.parent.mkdir(parents=True, exist_ok=True)
    cache = model_cache()
    if cache is None:
        models = _write_models(paths)
    else:
        for k in MODEL_FILES:  # copies, not links: a test may rewrite a file it was given
            shutil.copyfile(cache / FILES[k], paths[k])
        models = _CachedModels(cache / "models.pickle")
    g = np.array("female")
    clips = {
        "clip_smplh": write_amass_smplh_clip(paths["clip_smplh"], n_frames, g),
        "clip_smplh_bytes": write_amass_smplh_clip(paths["clip_smplh_bytes"], n_frames, np.array(b"female"), True, seed=8),
        "clip_smplx": write_amass_smplx_clip(paths["clip_smplx"], n_frames),
        "clip_smplx_parts": write_amass_smplx_clip(paths["clip_smplx_parts"], n_frames, per_part=True),
    }
    seconds = time.perf_counter() - t0
    manifest = {k: str(v.relative_to(out)) for k, v in paths.items()}
    (out / "manifest.json").write_text(json.dumps({"files": manifest, "seconds": round(seconds, 2)}, indent=1) + "\n")
    return Fixtures(out, paths, models, clips, seconds)


def _write_models(paths) -> dict:
    """Write the model files of FILES into `paths`; returns the in-memory models."""
    rng = np.random.default_rng(2024)
    models = {}

    m = make_model("smpl", 10, seed=1, gender_offset=0.04)
    write_smpl_pkl(paths["smpl_pkl_py2"], m, "py2")
    models["smpl_pkl_py2"] = m
    m = make_model("smpl", 300, seed=2, gender_offset=-0.02)
    write_smpl_pkl(paths["smpl_pkl_py3"], m, "py3")
    models["smpl_pkl_py3"] = m
    m = make_model("smpl", 10, seed=3)
    write_npz(paths["smpl_npz"], _npz_common(m))
    models["smpl_npz"] = m

    m = make_model("smplh", 16, seed=4, gender_offset=0.04)
    write_smplh_npz(paths["smplh_npz"], m, rng)
    models["smplh_npz"] = m
    m = make_model("smplh", 10, seed=5, gender_offset=-0.02)
    write_smplh_pkl(paths["smplh_pkl"], m, "py2", rng)
    models["smplh_pkl"] = m
    m = make_model("smplh", 16, seed=6, gender_offset=-0.02)
    write_amass_model(paths["amass_smplh_model"], m)
    models["amass_smplh_model"] = m
    mesh = m.extra["mesh"]
    soft = m.weights[:, [0, 1, 2, 3, 6, 9]].sum(1)  # belly, hips, chest
    eigvec = shape_basis(np.random.default_rng(77), mesh, 8, amp=0.006, mask=soft, structured=False)
    write_npz(paths["amass_dmpls"], {"eigvec": eigvec}, compressed=True)
    models["amass_dmpls"] = eigvec

    m = make_model("smplx", 300, n_expr=100, seed=8, dtype=np.float32)
    write_smplx_npz(paths["smplx_npz"], m, rng, np.float32)
    models["smplx_npz"] = m
    m = make_model("smplx", 10, n_expr=10, seed=9)
    write_smplx_npz(paths["smplx_npz_v10"], m, rng, np.float64)
    models["smplx_npz_v10"] = m

    m = make_model("mano", 10, seed=10)
    write_mano_pkl(paths["mano_pkl"], m, rng)
    models["mano_pkl"] = m
    return models


def model_cache():
    """The directory holding the model files (and the pickled in-memory models), written once
    per version of this generator and of numpy: ${BODYPORT_CACHE:-~/.cache/bodyport}/
    fixtures-<hash>. Built under a lock in a temporary directory, renamed when complete, so
    concurrent sessions and an interrupted build never see half of it. None when
    BODYPORT_FIXTURE_CACHE=off. The pickle is this generator's own output, read back only by
    these tests (model files under test are never unpickled by Python's pickle here)."""
    if os.environ.get("BODYPORT_FIXTURE_CACHE", "").lower() in ("off", "0", "no"):
        return None
    here = Path(__file__).resolve().parent
    h = hashlib.sha256(np.__version__.encode())
    for name in ("fixtures.py", "pickle2.py"):
        h.update((here / name).read_bytes())
    root = Path(os.environ.get("BODYPORT_CACHE") or Path.home() / ".cache" / "bodyport")
    cache = root / f"fixtures-{h.hexdigest()[:12]}"
    if (cache / "models.pickle").is_file():
        return cache
    root.mkdir(parents=True, exist_ok=True)
    with open(root / "fixtures.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (cache / "models.pickle").is_file():
            tmp = Path(tempfile.mkdtemp(prefix=cache.name + ".", dir=root))
            paths = {k: tmp / FILES[k] for k in MODEL_FILES}
            for p in paths.values():
                p.parent.mkdir(parents=True, exist_ok=True)
            models = _write_models(paths)
            with open(tmp / "models.pickle", "wb") as f:
                pickle.dump(models, f, protocol=pickle.HIGHEST_PROTOCOL)
            shutil.rmtree(cache, ignore_errors=True)
            os.rename(tmp, cache)
    return cache


class _ThisModule(pickle.Unpickler):
    """Resolves the generator's classes to this module whatever name wrote them (`fixtures`, or
    `__main__` when run as a script); only numpy and this module's classes are allowed."""

    def find_class(self, module, name):
        if module in ("fixtures", "__main__", __name__):
            return getattr(sys.modules[__name__], name)
        if module.split(".")[0] in ("numpy", "builtins", "copyreg", "collections"):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"fixture cache models.pickle: unexpected class {module}.{name}")


class _CachedModels(Mapping):
    """fx.models from the cache's pickle, loaded on first use (most suites need only files)."""

    def __init__(self, path):
        self._path, self._models = path, None

    def _load(self):
        if self._models is None:
            with open(self._path, "rb") as f:
                self._models = _ThisModule(f).load()
        return self._models

    def __getitem__(self, key):
        return self._load()[key]

    def __iter__(self):
        return iter(self._load())

    def __len__(self):
        return len(self._load())


def main(argv):
    if len(argv) != 2:
        print("usage: fixtures.py OUT_DIR", file=sys.stderr)
        return 2
    fx = generate(argv[1])
    for k, p in fx.paths.items():
        print(f"{k:20s} {p}  ({p.stat().st_size / 1e6:.1f} MB)")
    print(f"generated in {fx.seconds:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
