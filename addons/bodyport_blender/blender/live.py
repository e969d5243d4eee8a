"""Live pose correctives: one simple-expression driver per corrective shape key."""

from __future__ import annotations

import bpy

from ..io import drivers
from . import anim
from . import avatar as av


def set_live_correctives(arm, on: bool) -> None:
    """Drivers on: every corrective follows its bone's R − I at once. Off: the drivers go; a
    keyed track (the file's animation, or bake_correctives) plays, else the value is 0."""
    arm = av.armature_of(arm)
    m = av.body_map(arm)
    if m.basis is not None and on:
        # Each basis weight is a linear form in all joints' R − I (hundreds of terms), longer than
        # a Blender simple expression may be: basis targets play from their keyed weights (the
        # file's animation, or a clip loaded with this add-on) and are not driven live.
        print(f"bodyport: {arm.name} carries a corrective basis of {len(m.basis.targets)} targets: "
              "its weights play from keys, not live drivers")
    blocks = av.key_blocks(arm, m)
    key = av.mesh_of(arm).data.shape_keys
    for target, joint, row, col in m.correctives:
        kb = blocks[target]
        path = f'key_blocks["{kb.name}"].value'
        key.driver_remove(path)
        _mute_animation(key, path, on)
        if not on:
            kb.value = 0.0
            continue
        fc = key.driver_add(path)
        for mod in list(fc.modifiers):
            fc.modifiers.remove(mod)
        drv = fc.driver
        drv.type = "SCRIPTED"
        expr, used = drivers.corrective_expression(row, col)
        for name in used:
            var = drv.variables.new()
            var.name = name
            var.type = "TRANSFORMS"
            t = var.targets[0]
            t.id = arm
            t.bone_target = m.joints[joint]
            t.transform_type = drivers.CHANNEL[name]
            t.transform_space = "LOCAL_SPACE"
            t.rotation_mode = "QUATERNION"
        drv.expression = expr
    arm[av.LIVE_KEY] = bool(on)
    bpy.context.view_layer.update()


def _mute_animation(key, path, live):
    """A corrective's keyed track (the file's, or a bake's) is muted while live (the driver
    gives the value) and plays again when live is off (no track: the value stays 0)."""
    ad = key.animation_data
    if ad is None or ad.action is None:
        return
    for fc in anim.fcurves(ad):
        if fc.data_path == path:
            fc.mute = bool(live)


def bake_correctives(arm, frame_start: int, frame_end: int) -> None:
    """Key every corrective's value at each frame (then drivers off), so any exporter keeps them."""
    arm = av.armature_of(arm)
    m = av.body_map(arm)
    blocks = av.key_blocks(arm, m)
    scene = bpy.context.scene
    was = scene.frame_current
    values = []
    for f in range(int(frame_start), int(frame_end) + 1):
        scene.frame_set(f)
        values.append(_evaluated_values(arm, [blocks[t].name for t, *_ in m.correctives]))
    set_live_correctives(arm, False)
    key = av.mesh_of(arm).data.shape_keys
    ad = key.animation_data
    if ad is not None and ad.action is not None:
        paths = {f'key_blocks["{blocks[t].name}"].value' for t, *_ in m.correctives}
        for fc in anim.fcurves(ad):
            if fc.data_path in paths:
                anim.remove(ad, fc)
    for i, f in enumerate(range(int(frame_start), int(frame_end) + 1)):
        for (t, *_), v in zip(m.correctives, values[i]):
            kb = blocks[t]
            kb.value = v
            kb.keyframe_insert("value", frame=f)
    for fc in anim.fcurves(key.animation_data):
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"
    scene.frame_set(was)


def _evaluated_values(arm, names):
    key = av.mesh_of(arm).data.shape_keys
    ev = key.evaluated_get(bpy.context.evaluated_depsgraph_get())
    return [ev.key_blocks[n].value for n in names]
