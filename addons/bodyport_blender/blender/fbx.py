"""export_fbx: Blender's FBX exporter with the settings each engine needs.

| preset  | axes (forward, up) | scale                                  | space transform | for |
|---------|--------------------|----------------------------------------|-----------------|-----|
| unreal  | -Y, Z              | centimetres (UnitScaleFactor 1)        | off             | Unreal (Z up, centimetres) |
| unity   | -Z, Y              | metres (UnitScaleFactor 100)           | baked           | Unity (Y up, import scale 1, no 90° root) |
| blender | -Z, Y              | centimetres (UnitScaleFactor 1)        | off             | re-import into Blender |

Every preset: armature + mesh only, deform bones only, shape keys with the scene range baked
(one key per frame, no simplification), correctives baked first when they are live.
"""

from __future__ import annotations

from pathlib import Path

import bpy

from . import avatar as av
from . import live

_COMMON = dict(
    object_types={"ARMATURE", "MESH"}, use_selection=True, add_leaf_bones=False, use_armature_deform_only=True,
    bake_anim=True, bake_anim_use_all_bones=True, bake_anim_use_nla_strips=False, bake_anim_use_all_actions=False,
    bake_anim_force_startend_keying=True, bake_anim_step=1.0, bake_anim_simplify_factor=0.0,
    primary_bone_axis="Y", secondary_bone_axis="X", use_mesh_modifiers=False, mesh_smooth_type="FACE",
)  # fmt: skip

PRESETS = {
    "unreal": dict(global_scale=1.0, apply_unit_scale=True, apply_scale_options="FBX_SCALE_NONE",
                   axis_forward="-Y", axis_up="Z", bake_space_transform=False),
    "unity": dict(global_scale=1.0, apply_unit_scale=True, apply_scale_options="FBX_SCALE_UNITS",
                  axis_forward="-Z", axis_up="Y", bake_space_transform=True),
    "blender": dict(global_scale=1.0, apply_unit_scale=True, apply_scale_options="FBX_SCALE_NONE",
                    axis_forward="-Z", axis_up="Y", bake_space_transform=False),
}  # fmt: skip


def export_fbx(arm, path, *, preset="unreal"):
    """Write the avatar (and its animation over the scene's frame range) as FBX."""
    arm = av.armature_of(arm)
    if preset not in PRESETS:
        raise av.AvatarError(f"export_fbx: preset {preset!r}; choose one of {sorted(PRESETS)}")
    path = Path(path)
    scene = bpy.context.scene
    was_live = bool(arm.get(av.LIVE_KEY))
    if was_live:
        # the FBX exporter samples shape-key values; keyed values survive any exporter
        live.bake_correctives(arm, scene.frame_start, scene.frame_end)
    ob = av.mesh_of(arm)
    view = bpy.context.view_layer
    prev = [o for o in view.objects if o.select_get()], view.objects.active
    for o in prev[0]:
        o.select_set(False)
    arm.select_set(True)
    ob.select_set(True)
    view.objects.active = arm
    try:
        result = bpy.ops.export_scene.fbx(filepath=str(path), **_COMMON, **PRESETS[preset])
    finally:
        arm.select_set(False)
        ob.select_set(False)
        for o in prev[0]:
            o.select_set(True)
        view.objects.active = prev[1]
        if was_live:
            live.set_live_correctives(arm, True)
    if "FINISHED" not in result:
        raise av.AvatarError(f"{path}: Blender's FBX exporter returned {result}")
    return path
