"""A small glTF 2.0 reader (GLB or .gltf with data URIs / side files) for the round-trip harness.

No bpy here: blender_eval.py and the tests both use it, and it stays testable without Blender.
It reads the JSON, accessors (strided, normalised, sparse) and the node transforms the
comparison needs; it is not a general-purpose loader.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Gltf", "load", "node_matrix", "quat_to_matrix", "gltf_from_blender", "undo_root"]

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM_DIV = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}


@dataclass
class Gltf:
    """Parsed document: `json` is the glTF JSON, `buffers` the raw bytes of each buffer."""

    path: Path
    json: dict
    buffers: list

    def accessor(self, index: int) -> np.ndarray:
        """Accessor `index` as float64 (normalised ints scaled) or int64, shape (count, ncomp)."""
        acc = self.json["accessors"][index]
        dtype = _COMPONENT[acc["componentType"]]
        n = _NCOMP[acc["type"]]
        count = acc["count"]
        if "bufferView" in acc:
            out = self._view(acc["bufferView"], acc.get("byteOffset", 0), dtype, n, count)
        else:
            out = np.zeros((count, n), dtype=dtype)  # sparse with no bufferView: zero base
        sparse = acc.get("sparse")
        if sparse:
            idx = sparse["indices"]
            ids = self._view(idx["bufferView"], idx.get("byteOffset", 0), _COMPONENT[idx["componentType"]], 1, sparse["count"])
            val = sparse["values"]
            vals = self._view(val["bufferView"], val.get("byteOffset", 0), dtype, n, sparse["count"])
            out = out.copy()
            out[ids[:, 0].astype(np.int64)] = vals
        if dtype is np.float32:
            return out.astype(np.float64)
        if acc.get("normalized"):
            return np.maximum(out.astype(np.float64) / _NORM_DIV[dtype], -1.0)
        return out.astype(np.int64)

    def _view(self, view_index, offset, dtype, n, count):
        view = self.json["bufferViews"][view_index]
        data = self.buffers[view["buffer"]]
        itemsize = np.dtype(dtype).itemsize
        elem = itemsize * n
        stride = view.get("byteStride", elem)
        start = view.get("byteOffset", 0) + offset
        if count == 0:
            return np.zeros((0, n), dtype=dtype)
        end = start + stride * (count - 1) + elem
        if end > view.get("byteOffset", 0) + view["byteLength"] or end > len(data):
            raise ValueError(f"{self.path}: bufferView {view_index} too short for {count} elements")
        raw = np.frombuffer(data, dtype=np.uint8, count=end - start, offset=start)
        if stride == elem:
            return raw.view(dtype).reshape(count, n).copy()
        rows = np.lib.stride_tricks.as_strided(raw, shape=(count, elem), strides=(stride, 1))
        return rows.copy().view(dtype).reshape(count, n)

    # --- bodyport conventions -----------------------------------------------------------

    def skinned_mesh_node(self) -> int:
        """Index of the one node that has both a mesh and a skin."""
        hits = [i for i, n in enumerate(self.json.get("nodes", [])) if "mesh" in n and "skin" in n]
        if len(hits) != 1:
            raise ValueError(f"{self.path}: expected one skinned mesh node, found {len(hits)}")
        return hits[0]

    def primitive(self) -> dict:
        """The single primitive of the skinned mesh (the harness assumes one)."""
        mesh = self.json["meshes"][self.json["nodes"][self.skinned_mesh_node()]["mesh"]]
        if len(mesh["primitives"]) != 1:
            raise ValueError(f"{self.path}: expected one primitive, found {len(mesh['primitives'])}")
        return mesh["primitives"][0]

    def bodyport(self) -> dict:
        """mesh.extras.bodyport of the skinned mesh."""
        mesh = self.json["meshes"][self.json["nodes"][self.skinned_mesh_node()]["mesh"]]
        try:
            return mesh["extras"]["bodyport"]
        except KeyError:
            raise ValueError(f"{self.path}: mesh has no extras.bodyport") from None

    def default_weights(self) -> np.ndarray:
        """The morph weights a client must start from: node.weights, else mesh.weights, else 0."""
        node = self.json["nodes"][self.skinned_mesh_node()]
        mesh = self.json["meshes"][node["mesh"]]
        n_targets = len(self.primitive().get("targets", []))
        w = node.get("weights", mesh.get("weights", [0.0] * n_targets))
        if len(w) != n_targets:
            raise ValueError(f"{self.path}: {len(w)} default weights for {n_targets} morph targets")
        return np.asarray(w, dtype=np.float64)

    def root_node(self) -> int:
        """Index of the node named bodyport_root."""
        hits = [i for i, n in enumerate(self.json.get("nodes", [])) if n.get("name") == "bodyport_root"]
        if len(hits) != 1:
            raise ValueError(f"{self.path}: expected one node named bodyport_root, found {len(hits)}")
        return hits[0]


def load(path) -> Gltf:
    """Read a .glb or .gltf file."""
    path = Path(path)
    data = path.read_bytes()
    if data[:4] == b"glTF":
        version, length = struct.unpack_from("<II", data, 4)
        if version != 2 or length != len(data):
            raise ValueError(f"{path}: GLB header version {version}, length {length} (file {len(data)})")
        off, doc, bin_chunk = 12, None, None
        while off < length:
            clen, ctype = struct.unpack_from("<II", data, off)
            chunk = data[off + 8 : off + 8 + clen]
            if ctype == 0x4E4F534A:
                doc = json.loads(chunk.decode("utf-8"))
            elif ctype == 0x004E4942:
                bin_chunk = chunk
            off += 8 + clen
        if doc is None:
            raise ValueError(f"{path}: GLB without a JSON chunk")
    else:
        doc, bin_chunk = json.loads(data.decode("utf-8")), None
    buffers = []
    for i, buf in enumerate(doc.get("buffers", [])):
        uri = buf.get("uri")
        if uri is None:
            if bin_chunk is None:
                raise ValueError(f"{path}: buffer {i} has no uri and there is no BIN chunk")
            raw = bytes(bin_chunk)
        elif uri.startswith("data:"):
            raw = base64.b64decode(uri.split(",", 1)[1])
        else:
            raw = (path.parent / uri).read_bytes()
        if len(raw) < buf["byteLength"]:
            raise ValueError(f"{path}: buffer {i} holds {len(raw)} bytes, byteLength {buf['byteLength']}")
        buffers.append(raw)
    return Gltf(path, doc, buffers)


def quat_to_matrix(q) -> np.ndarray:
    """3×3 rotation of a unit quaternion (x, y, z, w), glTF order."""
    x, y, z, w = (float(c) for c in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def node_matrix(node: dict) -> np.ndarray:
    """4×4 local transform of a node (matrix, or T·R·S)."""
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T  # column-major
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(node.get("rotation", [0, 0, 0, 1])) * np.asarray(node.get("scale", [1, 1, 1]))[None, :]
    m[:3, 3] = node.get("translation", [0, 0, 0])
    return m


def gltf_from_blender(points) -> np.ndarray:
    """Blender world axes back to glTF axes: (x, y, z)_blender -> (x, z, -y)_gltf."""
    p = np.asarray(points, dtype=np.float64)
    return np.stack([p[:, 0], p[:, 2], -p[:, 1]], axis=1)


def undo_root(doc: Gltf, points) -> np.ndarray:
    """Map glTF scene points back into the model frame by inverting the bodyport_root node."""
    root = doc.json["nodes"][doc.root_node()]
    inv = np.linalg.inv(node_matrix(root))
    p = np.asarray(points, dtype=np.float64)
    return p @ inv[:3, :3].T + inv[:3, 3]
