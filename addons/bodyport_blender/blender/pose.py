"""Posing (set_pose), reshaping with the joints following (set_shape), and reading the
evaluated result back in the model's frame."""

from __future__ import annotations

import json

import bpy
import numpy as np

from ..io import rig
from . import avatar as av


def _apply_pose(arm, m, quats, trans, coeffs=None):
    """Pose bones from (K, 4) quaternions and a translation (model frame); bone locations keep
    skinning exact for coefficients that differ from the rest skeleton's."""
    coeffs = coeffs if coeffs is not None else av.current_coeffs(arm, m)
    rest = av.rest_coeffs(arm)
    delta = {k: np.asarray(coeffs[k]) - _padded(rest.get(k), len(coeffs[k])) for k in coeffs}
    d = -m.joint_delta(delta)
    loc = rig.bone_locations(rig.matrix_from_quat(quats), trans, d)
    for j, name in enumerate(m.joints):
        pb = arm.pose.bones[name]
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = quats[j]
        pb.location = loc[j]
    return loc


def _padded(values, n):
    out = np.zeros(n)
    values = list(values or [])[:n]
    out[: len(values)] = values
    return out


def set_pose(arm, pose, trans=None) -> None:
    """Axis-angle (K, 3) in the model's joint frames and a translation in the model's frame
    (as `bodyport pose --pose --trans`), set on the pose bones."""
    arm = av.armature_of(arm)
    m = av.body_map(arm)
    pose = np.asarray(pose, dtype=np.float64)
    k = len(m.joints)
    if pose.size != 3 * k:
        raise av.AvatarError(f"set_pose: {pose.size} numbers for {k} joints × 3 (axis-angle)")
    trans = np.zeros(3) if trans is None else np.asarray(trans, dtype=np.float64).reshape(3)
    _apply_pose(arm, m, rig.quat_from_axis_angle(pose.reshape(k, 3)), trans)
    bpy.context.view_layer.update()


def set_shape(arm, betas=None, *, expression=None, dmpl=None) -> None:
    """New coefficients (absolute; None keeps a kind as it is): the shape keys take them and the
    rest skeleton moves to J of the new coefficients, so the body is exact LBS of the new shape."""
    arm = av.armature_of(arm)
    m = av.body_map(arm)
    coeffs = av.current_coeffs(arm, m)
    for kind, given in (("shape", betas), ("expression", expression), ("dmpl", dmpl)):
        if given is None:
            continue
        given = np.asarray(given, dtype=np.float64).ravel()
        n = m.components(kind)
        baked = _padded(m.baked.get(kind), max(n, len(given)))
        if len(given) > n and np.any(given[n:] != baked[n:len(given)]):
            raise av.AvatarError(
                f"set_shape: {len(given)} {kind} coefficients, the avatar has targets for {n} "
                "(import the model file, or export with --shape-morphs/--expression-morphs all)"
            )
        full = _padded(coeffs.get(kind), n)
        full[: min(n, len(given))] = given[:n]
        coeffs[kind] = full.tolist()
    blocks = av.key_blocks(arm, m)
    for kind, targets in m.coeff_targets.items():
        baked = _padded(m.baked.get(kind), len(targets))
        for t, c, b in zip(targets, coeffs[kind], baked):
            blocks[t.target].value = c - b
    delta = {k: np.asarray(v) - _padded(m.baked.get(k), len(v)) for k, v in coeffs.items()}
    joints = m.bind_joints + m.joint_delta(delta)
    _move_rest(arm, m, joints)
    arm[av.REST_KEY] = json.dumps(coeffs)
    # the pose keeps its rotations and translation; offsets are now relative to the new rest
    quats = np.array([arm.pose.bones[n].rotation_quaternion for n in m.joints])
    trans = _current_trans(arm, m)
    _apply_pose(arm, m, quats, trans, coeffs)
    bpy.context.view_layer.update()


def _current_trans(arm, m):
    return np.array(arm.pose.bones[m.joints[0]].location)


def _move_rest(arm, m, joints):
    """Edit the rest skeleton: bone heads to `joints` (model frame), orientations kept."""
    to_arm = np.linalg.inv(av.model_from_armature(arm))
    view = bpy.context.view_layer
    prev_active, prev_mode = view.objects.active, arm.mode
    view.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        for j, name in enumerate(m.joints):
            eb = arm.data.edit_bones[name]
            head = to_arm @ joints[j]
            shift = head - np.array(eb.head)
            eb.head = head
            eb.tail = np.array(eb.tail) + shift
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        view.objects.active = prev_active
        if prev_mode != "OBJECT" and prev_active is arm:
            bpy.ops.object.mode_set(mode=prev_mode)


def evaluated_vertices(arm) -> np.ndarray:
    """(V, 3) evaluated model vertices (in model vertex order, the model's frame and units)."""
    arm = av.armature_of(arm)
    m = av.body_map(arm)
    ob = av.mesh_of(arm)
    dg = bpy.context.evaluated_depsgraph_get()
    ev = ob.evaluated_get(dg)
    me = ev.to_mesh()
    try:
        co = np.empty(len(me.vertices) * 3)
        me.vertices.foreach_get("co", co)
        mw = np.array(ev.matrix_world)
    finally:
        ev.to_mesh_clear()
    world = co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]
    return _model_from_world(arm, world)[: m.model_vertices]


def evaluated_joints(arm) -> np.ndarray:
    """(K, 3) posed joints in the model's frame. Where coefficients move the joints away from
    the rest skeleton, a bone head sits off its joint by the offset its location carries; the
    joint is head + R_bone · (J_frame − J_rest)."""
    arm = av.armature_of(arm)
    m = av.body_map(arm)
    dg = bpy.context.evaluated_depsgraph_get()
    key = av.mesh_of(arm).data.shape_keys
    blocks = key.evaluated_get(dg).key_blocks if key else None
    rest = av.rest_coeffs(arm)
    delta = {}
    for kind, targets in m.coeff_targets.items():
        baked = _padded(m.baked.get(kind), len(targets))
        now = baked + np.array([blocks[m.target_names[t.target]].value for t in targets])
        delta[kind] = now - _padded(rest.get(kind), len(targets))
    shift = m.joint_delta(delta)  # J_frame − J_rest, model frame (= bone-local axes)
    ev = arm.evaluated_get(dg)
    mw = np.array(ev.matrix_world)
    out = []
    for j, name in enumerate(m.joints):
        pm = np.array(ev.pose.bones[name].matrix)
        out.append(pm[:3, 3] + pm[:3, :3] @ shift[j])
    pts = np.array(out) @ mw[:3, :3].T + mw[:3, 3]
    return _model_from_world(arm, pts)


def _model_from_world(arm, pts):
    mw = np.array(arm.matrix_world)
    local = (pts - mw[:3, 3]) @ np.linalg.inv(mw[:3, :3]).T
    return local @ av.model_from_armature(arm).T
