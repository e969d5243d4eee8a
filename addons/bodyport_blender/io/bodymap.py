"""The corrective map of a bodyport glTF (`mesh.extras.bodyport`, schema in docs/GUIDE.md),
read into one checked structure."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from .gltf import Document, GltfError

SUPPORTED_VERSIONS = (1, 2, 3)
KINDS = ("shape", "expression", "dmpl")


@dataclass
class CoeffTarget:
    """A morph target driven by one shape-basis coefficient (relative to the baked value)."""

    target: int
    component: int
    joint_offsets: np.ndarray | None  # (K, 3) model space per unit of the coefficient; None in version 1 files


@dataclass
class CorrectiveBasis:
    """The basis form of the correctives (map version 3): weights w = A f, f the pose features
    (R − I of each joint in feature_joints, row-major)."""

    targets: list  # morph target of each row of A
    feature_joints: list  # joint of each block of 9 columns
    matrix: np.ndarray  # A, (rows, 9 * len(feature_joints))
    error: dict  # maxMetres, rmsMetres, poseSet, poses: the error against the full correctives

    def weights(self, rotations) -> np.ndarray:
        """w = A f for (K, 3, 3) local rotations."""
        rotations = np.asarray(rotations, dtype=np.float64)
        f = (rotations[self.feature_joints] - np.eye(3)).reshape(-1)
        return self.matrix @ f


@dataclass
class BodyMap:
    family: str
    joints: list
    parents: list
    target_names: list
    correctives: list  # (target, joint, row, col)
    coeff_targets: dict  # kind -> [CoeffTarget]
    baked: dict  # kind -> baked coefficients (betas, expression; DMPL is never baked)
    up: str
    units: str
    world_up: str
    model_vertices: int
    seam_sources: list
    version: int
    bind_joints: np.ndarray = field(default=None)  # (K, 3) model space, from the inverse binds
    basis: CorrectiveBasis | None = None  # version 3 basis form (then `correctives` is empty)

    def to_json(self) -> str:
        """The map as stored on the Blender object (a string property)."""
        return json.dumps(
            {
                "version": self.version, "family": self.family, "joints": self.joints, "parents": self.parents,
                "targetNames": self.target_names, "correctives": self.correctives,
                "coeffTargets": {
                    k: [[t.target, t.component, None if t.joint_offsets is None else t.joint_offsets.ravel().tolist()] for t in v]
                    for k, v in self.coeff_targets.items()
                },
                "baked": self.baked, "up": self.up, "units": self.units, "worldUp": self.world_up,
                "modelVertices": self.model_vertices, "seamSources": self.seam_sources,
                "bindJoints": self.bind_joints.ravel().tolist(),
                "basis": None if self.basis is None else {
                    "targets": self.basis.targets, "featureJoints": self.basis.feature_joints,
                    "matrix": self.basis.matrix.tolist(), "error": self.basis.error,
                },
            }
        )  # fmt: skip

    @staticmethod
    def from_json(text: str) -> "BodyMap":
        d = json.loads(text)
        k = len(d["joints"])
        return BodyMap(
            family=d["family"], joints=d["joints"], parents=d["parents"], target_names=d["targetNames"],
            correctives=[tuple(c) for c in d["correctives"]],
            coeff_targets={
                kind: [CoeffTarget(t, c, None if o is None else np.asarray(o, float).reshape(k, 3)) for t, c, o in v]
                for kind, v in d["coeffTargets"].items()
            },
            baked=d["baked"], up=d["up"], units=d["units"], world_up=d["worldUp"], model_vertices=d["modelVertices"],
            seam_sources=d["seamSources"], version=d["version"], bind_joints=np.asarray(d["bindJoints"], float).reshape(k, 3),
            basis=None if d.get("basis") is None else CorrectiveBasis(
                d["basis"]["targets"], d["basis"]["featureJoints"], np.asarray(d["basis"]["matrix"], float), d["basis"]["error"]),
        )  # fmt: skip

    def components(self, kind: str) -> int:
        """How many coefficients of `kind` the file has targets for (components 0..n-1)."""
        return len(self.coeff_targets.get(kind, []))

    def joint_delta(self, deltas: dict) -> np.ndarray:
        """(K, 3) joint displacement of coefficient changes {kind: (n,) relative to the rest}."""
        out = np.zeros((len(self.joints), 3))
        for kind, delta in deltas.items():
            delta = np.asarray(delta, dtype=np.float64)
            targets = self.coeff_targets.get(kind, [])
            if len(delta) > len(targets):
                raise ValueError(f"{len(delta)} {kind} coefficients given, the avatar has targets for {len(targets)}")
            for t, d in zip(targets, delta):
                if d == 0.0:
                    continue
                if t.joint_offsets is None:
                    raise ValueError(
                        f"the avatar's file (map version {self.version}) has no joint offsets for {kind} components: "
                        "re-export it with this bodyport (map version 2) so the joints can follow"
                    )
                out += d * t.joint_offsets
        return out


def read(doc: Document) -> BodyMap:
    """The checked map of a bodyport document; errors name the file and the key."""
    extras = doc.extras()
    m = extras["bodyport"]
    where = f"{doc.path}: mesh.extras.bodyport"

    def need(key, kind):
        if key not in m or not isinstance(m[key], kind):
            raise GltfError(f"{where}.{key}: missing or not a {kind.__name__}")
        return m[key]

    version = need("version", int)
    if version not in SUPPORTED_VERSIONS:
        raise GltfError(f"{where}.version is {version}; this add-on reads versions {SUPPORTED_VERSIONS}")
    joints = need("joints", list)
    k = len(joints)
    parents = need("parents", list)
    if len(parents) != k:
        raise GltfError(f"{where}.parents: {len(parents)} entries for {k} joints")
    names = extras.get("targetNames", [])
    n_targets = len(doc.mesh()["primitives"][0].get("targets", []))
    if len(names) != n_targets:
        raise GltfError(f"{doc.path}: mesh.extras.targetNames has {len(names)} names for {n_targets} morph targets")
    correctives = [(int(e["target"]), int(e["joint"]), int(e["row"]), int(e["col"])) for e in m.get("correctives", {}).get("targets", [])]
    sources = {"shape": m.get("shape", {}).get("targets", []), "expression": m.get("expression_targets", []),
               "dmpl": m.get("dmpl", {}).get("targets", [])}  # fmt: skip
    coeff_targets = {}
    for kind, entries in sources.items():
        out = []
        for i, e in enumerate(sorted(entries, key=lambda e: e["component"])):
            if e["component"] != i:
                raise GltfError(f"{where}: {kind} targets are not components 0..n-1 (component {e['component']} at {i})")
            off = e.get("jointOffsets")
            if off is not None:
                off = np.asarray(off, dtype=np.float64)
                if off.size != 3 * k:
                    raise GltfError(f"{where}: {kind} component {i} jointOffsets has {off.size} numbers, expected {3 * k}")
                off = off.reshape(k, 3)
            out.append(CoeffTarget(int(e["target"]), i, off))
        coeff_targets[kind] = out
    for t, *_ in correctives:
        if not 0 <= t < n_targets:
            raise GltfError(f"{where}.correctives: target {t} out of range ({n_targets} targets)")
    basis = _basis(m.get("correctives", {}), where, k, n_targets)
    ibm = doc.inverse_binds()
    if len(ibm) != k:
        raise GltfError(f"{doc.path}: skin has {len(ibm)} joints, the map {k}")
    bind = -ibm[:, :3, 3]
    return BodyMap(
        family=need("family", str), joints=joints, parents=[int(p) for p in parents], target_names=list(names),
        correctives=correctives, coeff_targets=coeff_targets,
        baked={"shape": list(m.get("betas", [])), "expression": list(m.get("expression", [])), "dmpl": []},
        up=m.get("up", "y"), units=m.get("units", "m"), world_up=m.get("worldUp", "y"),
        model_vertices=int(m.get("modelVertices", 0)), seam_sources=list(m.get("seamSources", [])),
        version=version, bind_joints=bind, basis=basis,
    )  # fmt: skip


def _basis(c: dict, where: str, k: int, n_targets: int) -> CorrectiveBasis | None:
    """The checked basis form of `correctives`, or None for the per-joint form."""
    if c.get("form") != "basis":
        return None
    b = c.get("basis")
    if not isinstance(b, dict):
        raise GltfError(f"{where}.correctives.basis: missing (form is 'basis')")
    targets = [int(t) for t in b.get("targets", [])]
    joints = [int(j) for j in b.get("featureJoints", [])]
    a = np.asarray(b.get("matrix", []), dtype=np.float64)
    cols = 9 * len(joints)
    if int(b.get("cols", -1)) != cols or a.size != len(targets) * cols:
        raise GltfError(f"{where}.correctives.basis: {a.size} matrix values for {len(targets)} rows of {cols} columns")
    if any(not 0 < j < k for j in joints):
        raise GltfError(f"{where}.correctives.basis.featureJoints: a joint outside 1..{k - 1}")
    if any(not 0 <= t < n_targets for t in targets):
        raise GltfError(f"{where}.correctives.basis.targets: a target outside 0..{n_targets - 1}")
    return CorrectiveBasis(targets, joints, a.reshape(len(targets), cols), dict(b.get("error", {})))
