"""Reading bodyport's UsdSkel exports back through usd-core: validation and skinned points.

Everything here goes through UsdSkel's own queries (no re-implementation of the skinning),
so a wrong file shows up as wrong points, not as a matching mistake in our own maths.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt
from tolerance import tolerance

ROOT, SKELETON, MESH = "/Body", "/Body/Skeleton", "/Body/Mesh"

__all__ = ["open_stage", "validation_errors", "skel_checks", "time_codes", "skinned_points",
           "baked_points", "model_from_file", "ROOT", "SKELETON", "MESH"]  # fmt: skip


def open_stage(path) -> Usd.Stage:
    stage = Usd.Stage.Open(str(path))
    assert stage, f"usd-core could not open {path}"
    return stage


def validation_errors(stage) -> list[str]:
    """Every error and warning of all registered UsdValidation validators, as text."""
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert len(validators) >= 20, f"only {len(validators)} validators registered: is usd-core complete?"
    names = {v.GetMetadata().name for v in validators}
    for needed in ("usdSkelValidators:SkelBindingApiAppliedValidator", "usdSkelValidators:SkelBindingApiValidator",
                   "usdGeomValidators:StageMetadataChecker", "usdUtilsValidators:UsdzPackageValidator"):  # fmt: skip
        assert needed in names, f"validator {needed} is not registered (have {sorted(names)})"
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return [f"{e.GetName()} [{e.GetType()}]: {e.GetMessage()}" for e in errors]


def _queries(stage, predicate=Usd.PrimDefaultPredicate):
    root = UsdSkel.Root(stage.GetPrimAtPath(ROOT))
    assert root, f"{ROOT} is not a SkelRoot"
    cache = UsdSkel.Cache()
    assert cache.Populate(root, predicate)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(SKELETON))
    assert skel, f"{SKELETON} is not a Skeleton"
    skel_query = cache.GetSkelQuery(skel)
    assert skel_query, f"no valid skeleton query for {SKELETON}"
    mesh = stage.GetPrimAtPath(MESH)
    skinning = cache.GetSkinningQuery(mesh)
    assert skinning, f"no valid skinning query for {MESH}"
    return root, cache, skel_query, mesh, skinning


def skel_checks(stage) -> dict:
    """UsdSkel's own checks: topology, joint indices, blend-shape point indices, bindings."""
    root, cache, skel_query, mesh, skinning = _queries(stage)
    skel = skel_query.GetSkeleton()
    joints = skel.GetJointsAttr().Get()
    ok, why = UsdSkel.Topology(joints).Validate()
    assert ok, f"skeleton topology: {why}"
    ok, why = skel_query.GetTopology().Validate()
    assert ok, f"skeleton query topology: {why}"
    assert skel_query.HasBindPose() and skel_query.HasRestPose()
    n_joints = len(joints)
    assert len(skel.GetBindTransformsAttr().Get()) == n_joints
    assert len(skel.GetRestTransformsAttr().Get()) == n_joints

    binding = UsdSkel.BindingAPI(mesh)
    indices = binding.GetJointIndicesPrimvar()
    weights = binding.GetJointWeightsPrimvar()
    n = indices.GetElementSize()
    assert n == weights.GetElementSize() >= 1
    assert indices.GetInterpolation() == weights.GetInterpolation() == UsdGeom.Tokens.vertex
    ok, why = UsdSkel.BindingAPI.ValidateJointIndices(indices.Get(), n_joints)
    assert ok, f"joint indices: {why}"
    n_points = len(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
    w = np.asarray(weights.Get(), dtype=np.float64).reshape(n_points, n)
    assert np.all(w >= 0), "negative skinning weight"
    assert np.abs(w.sum(1) - 1).max() < tolerance("f32_rel"), "skinning weights do not sum to 1"
    assert skinning.GetNumInfluencesPerComponent() == n
    assert skinning.GetGeomBindTransform() == Gf.Matrix4d(1)

    bindings = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    assert len(bindings) == 1, f"{len(bindings)} skeleton bindings under {ROOT}"
    targets = [q.GetPrim().GetPath() for q in bindings[0].GetSkinningTargets()]
    assert targets == [mesh.GetPath()], f"skinning targets {targets}"

    shapes = binding.GetBlendShapesAttr().Get() or []
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    assert len(shapes) == len(targets)
    sparse = 0
    for target in targets:
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(target))
        assert bs, f"{target} is not a BlendShape"
        offsets = bs.GetOffsetsAttr().Get()
        idx = bs.GetPointIndicesAttr().Get()
        if idx is not None and len(idx):
            sparse += 1
            ok, why = UsdSkel.BlendShape.ValidatePointIndices(idx, n_points)
            assert ok, f"{target}: {why}"
            assert len(idx) == len(offsets), f"{target}: {len(idx)} indices for {len(offsets)} offsets"
        else:
            assert len(offsets) == n_points, f"{target}: dense offsets for {len(offsets)} of {n_points} points"
    anim = skel_query.GetAnimQuery()
    if anim:
        assert list(anim.GetJointOrder()) == list(joints), "animation joint order differs from the skeleton"
        if shapes:
            assert list(anim.GetBlendShapeOrder()) == list(shapes), "animation blend shapes differ from the mesh"
    return {"joints": n_joints, "influences": n, "points": n_points, "blend_shapes": len(shapes),
            "sparse": sparse, "animated": bool(anim)}  # fmt: skip


def time_codes(stage) -> list:
    """The time codes to evaluate: every authored sample of the animation, else the default time."""
    _, _, skel_query, _, _ = _queries(stage)
    anim = skel_query.GetAnimQuery()
    samples = sorted(set(anim.GetJointTransformTimeSamples()) | set(anim.GetBlendShapeWeightTimeSamples())) if anim else []
    return [Usd.TimeCode(t) for t in samples] or [Usd.TimeCode.Default()]


def skinned_points(stage, times, blend_shapes=True) -> np.ndarray:
    """(T, V, 3) world-space points: blend shapes (BlendShapeQuery), then LBS (SkinningQuery)."""
    _, _, skel_query, mesh, skinning = _queries(stage)
    rest = UsdGeom.Mesh(mesh).GetPointsAttr().Get()
    shapes = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(mesh))
    point_indices = shapes.ComputeBlendShapePointIndices()
    offsets = shapes.ComputeSubShapePointOffsets()
    anim = skel_query.GetAnimQuery()
    xf = UsdGeom.Xformable(skel_query.GetPrim())
    out = []
    for t in times:
        pts = Vt.Vec3fArray(rest)
        if blend_shapes and skinning.HasBlendShapes() and anim:
            weights = anim.ComputeBlendShapeWeights(t)
            mapper = skinning.GetBlendShapeMapper()
            if mapper is not None and not mapper.IsNull():
                weights = mapper.Remap(weights)
            sub_w, bs_idx, sub_idx = shapes.ComputeSubShapeWeights(weights)
            assert shapes.ComputeDeformedPoints(sub_w, bs_idx, sub_idx, point_indices, offsets, pts)
        assert skinning.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(t), pts, t)
        # Skinned points live in skeleton space; the Skeleton's world transform places them.
        out.append(_transform(np.asarray(pts, dtype=np.float64), xf.ComputeLocalToWorldTransform(t)))
    return np.stack(out)


def baked_points(stage, times) -> np.ndarray:
    """(T, V, 3) world-space points after UsdSkel.BakeSkinning (modifies `stage` in memory)."""
    root = UsdSkel.Root(stage.GetPrimAtPath(ROOT))
    codes = [t.GetValue() for t in times if not t.IsDefault()]
    interval = Gf.Interval(min(codes), max(codes)) if codes else Gf.Interval(0, 0)
    assert UsdSkel.BakeSkinning(root, interval), "UsdSkel.BakeSkinning failed"
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(MESH))
    out = []
    for t in times:
        # A posed stage bakes one untimed value; read at time 0 then.
        code = Usd.TimeCode(0) if t.IsDefault() else t
        pts = np.asarray(mesh.GetPointsAttr().Get(code), dtype=np.float64)
        out.append(_transform(pts, mesh.ComputeLocalToWorldTransform(code)))
    return np.stack(out)


def _transform(p, m: Gf.Matrix4d) -> np.ndarray:
    """Row-vector points times a USD matrix."""
    m = np.array(m, dtype=np.float64).reshape(4, 4)
    return p @ m[:3, :3] + m[3, :3]


def model_from_file(p, up="y", units="m", world_up="y") -> np.ndarray:
    """Undo the file's axis/unit conversion (computed here, not read from the file)."""
    p = np.asarray(p, dtype=np.float64) / {"m": 1.0, "cm": 100.0}[units]
    if (world_up, up) == ("y", "z"):
        # Y-up content in a Z-up file: the file's (x, y, z) is the model's (x, z, -y)
        p = np.stack([p[..., 0], p[..., 2], -p[..., 1]], -1)
    if (world_up, up) == ("z", "y"):
        # Z-up content (AMASS) in a Y-up file: the file's (x, y, z) is the model's (x, -z, y)
        p = np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1)
    return p
