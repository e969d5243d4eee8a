"""A small glTF 2.0 reader for bodyport files: JSON, accessors (strided, normalised,
sparse), animation tracks. Enough to read what bodyport writes; not a general loader."""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}


class GltfError(ValueError):
    """A file that is not a readable bodyport glTF; the message names the file."""


class Document:
    """A parsed .glb / .gltf: `json` and the bytes of each buffer."""

    def __init__(self, path: Path, doc: dict, buffers: list):
        self.path = Path(path)
        self.json = doc
        self.buffers = buffers

    # --- accessors ----------------------------------------------------------------------

    def accessor(self, index: int) -> np.ndarray:
        """Accessor `index` as (count, width): float64 for floats and normalised ints, else int64."""
        acc = self.json["accessors"][index]
        dtype = _COMPONENT[acc["componentType"]]
        width = _WIDTH[acc["type"]]
        count = acc["count"]
        if "bufferView" in acc:
            out = self._view(acc["bufferView"], acc.get("byteOffset", 0), dtype, width, count)
        else:
            out = np.zeros((count, width), dtype=dtype)
        sparse = acc.get("sparse")
        if sparse:
            idx, val = sparse["indices"], sparse["values"]
            ids = self._view(idx["bufferView"], idx.get("byteOffset", 0), _COMPONENT[idx["componentType"]], 1, sparse["count"])
            vals = self._view(val["bufferView"], val.get("byteOffset", 0), dtype, width, sparse["count"])
            out = out.copy()
            out[ids[:, 0].astype(np.int64)] = vals
        if dtype is np.float32:
            return out.astype(np.float64)
        if acc.get("normalized"):
            return np.maximum(out.astype(np.float64) / _NORM[dtype], -1.0)
        return out.astype(np.int64)

    def _view(self, view_index, offset, dtype, width, count):
        view = self.json["bufferViews"][view_index]
        data = self.buffers[view["buffer"]]
        elem = np.dtype(dtype).itemsize * width
        stride = view.get("byteStride", elem)
        start = view.get("byteOffset", 0) + offset
        if count == 0:
            return np.zeros((0, width), dtype=dtype)
        end = start + stride * (count - 1) + elem
        if end > view.get("byteOffset", 0) + view["byteLength"] or end > len(data):
            raise GltfError(f"{self.path}: bufferView {view_index} is too short for {count} elements")
        raw = np.frombuffer(data, dtype=np.uint8, count=end - start, offset=start)
        if stride == elem:
            return raw.view(dtype).reshape(count, width).copy()
        rows = np.lib.stride_tricks.as_strided(raw, shape=(count, elem), strides=(stride, 1))
        return rows.copy().view(dtype).reshape(count, width)

    # --- bodyport layout ----------------------------------------------------------------

    def skinned_mesh_node(self) -> int:
        hits = [i for i, n in enumerate(self.json.get("nodes", [])) if "mesh" in n and "skin" in n]
        if len(hits) != 1:
            raise GltfError(f"{self.path}: expected one skinned mesh node, found {len(hits)}")
        return hits[0]

    def mesh(self) -> dict:
        return self.json["meshes"][self.json["nodes"][self.skinned_mesh_node()]["mesh"]]

    def extras(self) -> dict:
        """mesh.extras (targetNames and the bodyport map)."""
        extras = self.mesh().get("extras")
        if not isinstance(extras, dict) or "bodyport" not in extras:
            raise GltfError(f"{self.path}: mesh.extras.bodyport missing: not a bodyport export")
        return extras

    def inverse_binds(self) -> np.ndarray:
        """(K, 4, 4) inverse bind matrices (row-major numpy from the column-major file)."""
        skin = self.json["skins"][self.json["nodes"][self.skinned_mesh_node()]["skin"]]
        return self.accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)

    def default_weights(self) -> np.ndarray:
        node = self.json["nodes"][self.skinned_mesh_node()]
        mesh = self.mesh()
        n = len(mesh["primitives"][0].get("targets", []))
        return np.asarray(node.get("weights", mesh.get("weights", [0.0] * n)), dtype=np.float64)

    def animations(self) -> list:
        """Per animation: {"name", "times", "tracks": {(node, path): (keys, width)}}."""
        out = []
        for i, anim in enumerate(self.json.get("animations", [])):
            tracks, times = {}, None
            for ch in anim["channels"]:
                sampler = anim["samplers"][ch["sampler"]]
                t = self.accessor(sampler["input"])[:, 0]
                v = self.accessor(sampler["output"])
                if times is None or len(t) > len(times):
                    times = t
                tracks[(ch["target"]["node"], ch["target"]["path"])] = v.reshape(len(t), -1)
            out.append({"name": anim.get("name") or f"Anim_{i}", "times": times, "tracks": tracks})
        return out


def load(path) -> Document:
    """Read a .glb or a .gltf (data URIs or files next to it)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise GltfError(f"{path}: cannot read: {e.strerror}") from None
    if data[:4] == b"glTF":
        if len(data) < 20:
            raise GltfError(f"{path}: truncated GLB header")
        _, _, length = struct.unpack_from("<III", data, 0)
        pos, doc, binary = 12, None, None
        while pos + 8 <= min(length, len(data)):
            size, kind = struct.unpack_from("<II", data, pos)
            chunk = data[pos + 8 : pos + 8 + size]
            if kind == 0x4E4F534A:
                doc = json.loads(chunk.decode("utf-8"))
            elif kind == 0x004E4942:
                binary = chunk
            pos += 8 + size
        if doc is None:
            raise GltfError(f"{path}: GLB without a JSON chunk")
        buffers = []
        for b in doc.get("buffers", []):
            buffers.append(binary if "uri" not in b else _uri(path, b["uri"]))
        return Document(path, doc, buffers)
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise GltfError(f"{path}: neither GLB nor glTF JSON ({e})") from None
    return Document(path, doc, [_uri(path, b["uri"]) for b in doc.get("buffers", [])])


def _uri(path: Path, uri: str) -> bytes:
    if uri.startswith("data:"):
        return base64.b64decode(uri.split(",", 1)[1])
    return (path.parent / uri).read_bytes()
