"""Hand-made glTF files with bodyport's structure, and their posed vertices computed here in NumPy.

They test the harness itself (blender_eval.py, three_eval.mjs, the comparison), independently
of the writer: a joint chain along +y, a tube of quads around it, UV-seam duplicates appended
after the model vertices, one vertex no triangle uses, a shape morph and two pose correctives
(one with a default weight of -0.7, outside Blender's slider range).

    python synthetic_gltf.py OUT_DIR     # writes a few .glb files and <name>.expected.npy
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import numpy as np

__all__ = ["write", "rotvec_to_matrix", "matrix_to_quat", "CASES"]


def rotvec_to_matrix(r) -> np.ndarray:
    r = np.asarray(r, dtype=np.float64)
    a = np.linalg.norm(r)
    if a < 1e-12:
        return np.eye(3)
    k = r / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def matrix_to_quat(R) -> np.ndarray:
    """(x, y, z, w) of a rotation matrix, w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    w = np.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2
    y = np.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2
    z = np.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2
    x = np.copysign(x, R[2, 1] - R[1, 2])
    y = np.copysign(y, R[0, 2] - R[2, 0])
    z = np.copysign(z, R[1, 0] - R[0, 1])
    q = np.array([x, y, z, w])
    return q / np.linalg.norm(q)


def _model(n_joints, n_influences, seed):
    """Rest joints (K,3), parents, rest vertices, faces, weights (V,K), uv, with V model vertices."""
    rng = np.random.default_rng(seed)
    K = n_joints
    J = np.array([[0.02, 0.9 + 0.25 * k, 0.01 * k] for k in range(K)])
    parents = [-1] + list(range(K - 1))
    n_ring, seg = 2 * K + 1, 6
    ys = np.linspace(J[0, 1] - 0.1, J[-1, 1] + 0.2, n_ring)
    ang = np.arange(seg) * 2 * np.pi / seg
    verts = np.array([[0.08 * np.cos(a), y, 0.06 * np.sin(a)] for y in ys for a in ang])
    verts = np.vstack([verts, [[0.3, 1.0, 0.3]]])  # no triangle uses this one
    V = len(verts)
    faces = []
    for r in range(n_ring - 1):
        for j in range(seg):
            a, b = r * seg + j, r * seg + (j + 1) % seg
            c, d = a + seg, b + seg
            faces += [[a, b, d], [a, d, c]]
    # smooth weights over the nearest n_influences joints
    d = np.abs(verts[:, 1:2] - J[None, :, 1])
    W = np.exp(-((d / 0.2) ** 2)) + 1e-3 * rng.random((V, K))
    order = np.argsort(-W, axis=1)
    W[np.arange(V)[:, None], order[:, n_influences:]] = 0
    W /= W.sum(1, keepdims=True)
    uv = np.stack([np.tile(ang / (2 * np.pi), n_ring), np.repeat(np.linspace(0, 1, n_ring), seg)], 1)
    uv = np.vstack([uv, [[0.5, 0.5]]])
    return J, parents, verts, np.array(faces), W, uv


def _quantised_weights(W, n_sets):
    """Joint ids and weights in sets of 4, sums exactly 1 in float32 as the validator wants."""
    V, K = W.shape
    n = 4 * n_sets
    if K < n:
        W = np.hstack([W, np.zeros((V, n - K))])
    order = np.argsort(-W, axis=1, kind="stable")[:, :n]
    w = np.take_along_axis(W, order, 1).astype(np.float32)
    w[:, 0] = np.float32(1) - w[:, 1:].sum(1, dtype=np.float32)
    ids = np.where(w > 0, order, 0).astype(np.uint8)
    return ids, w


class _Bin:
    def __init__(self):
        self.data = bytearray()
        self.views, self.accessors = [], []

    def add(self, arr, type_, target=None, minmax=False, normalized=False):
        arr = np.ascontiguousarray(arr)
        while len(self.data) % 4:
            self.data.append(0)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": arr.nbytes}
        if target:
            view["target"] = target
        self.data += arr.tobytes()
        self.views.append(view)
        ctype = {np.float32: 5126, np.uint8: 5121, np.uint16: 5123, np.uint32: 5125}[arr.dtype.type]
        acc = {"bufferView": len(self.views) - 1, "componentType": ctype, "count": len(arr), "type": type_}
        if normalized:
            acc["normalized"] = True
        if minmax:
            acc["min"] = arr.min(0).tolist()
            acc["max"] = arr.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def write(path, *, up="y", units="m", n_joints=3, n_influences=3, rotvecs=None, trans=(0, 0, 0),
          shape_weight=0.0, weights_on="node", stale_correctives=False, bad_weight_sum=False, seed=0):  # fmt: skip
    """Write a GLB; returns (expected posed model-frame points (N_gltf, 3), gltf-to-model map).

    stale_correctives writes 0 as the correctives' default weights while the expected points
    use R - I: only a client that drives them from the joint rotations gets it right.
    bad_weight_sum scales the skin weights by 0.9 (the validator must reject the file).
    """
    J, parents, verts, faces, W, uv = _model(n_joints, n_influences, seed)
    V, K = len(verts), len(J)
    rng = np.random.default_rng(seed + 1)
    rotvecs = np.zeros((K, 3)) if rotvecs is None else np.asarray(rotvecs, dtype=np.float64)
    R = [rotvec_to_matrix(r) for r in rotvecs]
    # morphs: one shape direction, two correctives of joint 1 (R-I entries (0,0) and (0,2))
    shape_dir = 0.01 * rng.normal(size=(V, 3))
    corr = [(1, 0, 0), (1, 0, 2)]
    corr_dirs = [0.02 * rng.normal(size=(V, 3)) for _ in corr]
    corr_w = [R[k][r, c] - (1.0 if r == c else 0.0) for k, r, c in corr]
    # seam duplicates: the first ring's seam column gets a second uv
    seam_src = np.arange(0, 6 * (2 * K + 1), 6)
    dup = V + np.arange(len(seam_src))
    faces = faces.copy()
    for s, dv in zip(seam_src, dup):
        # triangles that wrap around (use the last column of the ring and this one) take the duplicate
        wrap = np.isin(faces, [s]).any(1) & np.isin(faces % 6, [5]).any(1)
        faces[wrap] = np.where(faces[wrap] == s, dv, faces[wrap])
    src = np.concatenate([np.arange(V), seam_src])
    uv_all = np.vstack([uv, uv[seam_src] + [1.0, 0.0]])
    pos = verts[src]
    # expected: morphs, then LBS (local T_k = [R_k | J_k - J_p], root J_0 + trans)
    v = verts + shape_weight * shape_dir + sum(w * d for w, d in zip(corr_w, corr_dirs))
    G = []
    for k in range(K):
        T = np.eye(4)
        T[:3, :3] = R[k]
        T[:3, 3] = J[k] - (J[parents[k]] if parents[k] >= 0 else -np.asarray(trans, dtype=np.float64))
        G.append(T if parents[k] < 0 else G[parents[k]] @ T)
    A = [g @ np.block([[np.eye(3), -J[k][:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]) for k, g in enumerate(G)]
    vh = np.hstack([v, np.ones((V, 1))])
    posed = sum(W[:, k : k + 1] * (vh @ A[k].T) for k in range(K))[:, :3]
    expected = posed[src]

    n_sets = (n_influences + 3) // 4
    ids, wq = _quantised_weights(W[src], n_sets)
    if bad_weight_sum:
        wq = (wq * np.float32(0.9)).astype(np.float32)
    b = _Bin()
    attrs = {
        "POSITION": b.add(pos.astype(np.float32), "VEC3", 34962, minmax=True),
        "TEXCOORD_0": b.add(uv_all.astype(np.float32), "VEC2", 34962),
    }
    for s in range(n_sets):
        attrs[f"JOINTS_{s}"] = b.add(ids[:, 4 * s : 4 * s + 4].copy(), "VEC4", 34962)
        attrs[f"WEIGHTS_{s}"] = b.add(wq[:, 4 * s : 4 * s + 4].copy(), "VEC4", 34962)
    targets = []
    for d in [shape_dir] + corr_dirs:
        dd = d[src].astype(np.float32)
        targets.append({"POSITION": b.add(dd, "VEC3", 34962, minmax=True)})
    indices = b.add(faces.astype(np.uint32).ravel(), "SCALAR", 34963)
    ibm = np.zeros((K, 16), dtype=np.float32)
    for k in range(K):
        m = np.eye(4)
        m[:3, 3] = -J[k]
        ibm[k] = m.T.ravel()  # column-major
    ibm_acc = b.add(ibm, "MAT4")
    weights = [float(shape_weight)] + [0.0 if stale_correctives else float(w) for w in corr_w]

    root = {"name": "bodyport_root", "children": [1]}
    if up == "z":
        root["rotation"] = [float(np.sin(np.pi / 4)), 0.0, 0.0, float(np.cos(np.pi / 4))]
    if units == "cm":
        root["scale"] = [100.0, 100.0, 100.0]
    nodes = [root]
    for k in range(K):
        node = {"name": f"joint{k}", "translation": (J[k] - J[parents[k]] if k else J[0] + trans).tolist()}
        if np.any(rotvecs[k]):
            node["rotation"] = matrix_to_quat(R[k]).tolist()
        children = [1 + c for c in range(K) if parents[c] == k]
        if children:
            node["children"] = children
        nodes.append(node)
    mesh_node = {"name": "body", "mesh": 0, "skin": 0}
    mesh = {
        "name": "body",
        "primitives": [{"attributes": attrs, "indices": indices, "targets": targets, "mode": 4}],
        "extras": {
            "targetNames": ["shape_000", "pose_joint1_r0c0", "pose_joint1_r0c2"],
            "bodyport": {
                "version": 1, "family": "synthetic", "joints": [f"joint{k}" for k in range(K)],
                "jointNodes": list(range(1, K + 1)), "betas": [], "up": up, "units": units,
                "correctives": {"feature": "R - I of the joint's local rotation, row-major",
                                "targets": [{"target": 1 + i, "joint": k, "row": r, "col": c}
                                            for i, (k, r, c) in enumerate(corr)]},
                "dmpl": {"targets": []}, "shape": {"targets": [0]},
                "seamSources": seam_src.tolist(),
            },
        },
    }  # fmt: skip
    if weights_on == "node":
        mesh_node["weights"] = weights
    else:
        mesh["weights"] = weights
    nodes.append(mesh_node)
    doc = {
        "asset": {"version": "2.0", "generator": "bodyport roundtrip synthetic_gltf.py"},
        "scene": 0,
        "scenes": [{"nodes": [0, K + 1]}],
        "nodes": nodes,
        "meshes": [mesh],
        "skins": [{"joints": list(range(1, K + 1)), "inverseBindMatrices": ibm_acc, "skeleton": 1}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": len(b.data)}],
    }
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    bin_ = bytes(b.data) + b"\0" * (-len(b.data) % 4)
    total = 12 + 8 + len(js) + 8 + len(bin_)
    out = struct.pack("<III", 0x46546C67, 2, total)
    out += struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(bin_), 0x004E4942) + bin_
    Path(path).write_bytes(out)
    return expected, src


CASES = {
    # name: keyword arguments of write()
    "rest": dict(),
    "posed": dict(rotvecs=[[0.1, 0.2, -0.1], [0.0, 1.266, 0.0], [0.4, 0.0, 0.3]], trans=(0.1, -0.05, 0.2), shape_weight=0.5),
    "posed_mesh_weights": dict(rotvecs=[[0.0, 0.0, 0.3], [0.0, 1.266, 0.0], [0.0, 0.5, 0.0]], weights_on="mesh"),
    "up_z_cm": dict(up="z", units="cm", rotvecs=[[0.2, 0, 0], [0.5, 1.0, 0.0], [0, 0, 0.7]], shape_weight=-1.5),
    "stale_correctives": dict(rotvecs=[[0, 0, 0], [0.3, 1.266, 0.0], [0, 0, 0]], stale_correctives=True),
    "six_influences": dict(n_joints=7, n_influences=6, rotvecs=[[0, 0, 0]] + [[0.2, 0.3 * k, 0.1] for k in range(6)]),
}  # fmt: skip


def main(argv):
    out = Path(argv[1])
    out.mkdir(parents=True, exist_ok=True)
    for name, kw in CASES.items():
        exp, _ = write(out / f"{name}.glb", **kw)
        np.save(out / f"{name}.expected.npy", exp)
        print(out / f"{name}.glb")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
