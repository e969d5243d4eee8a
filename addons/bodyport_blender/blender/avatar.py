"""Importing a bodyport avatar and finding its parts again (armature, mesh, map)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ..io import bodymap, cli, gltf, rates, rig
from . import anim

MAP_KEY = "bodyport_map"  # the corrective map (JSON) on the armature object
REST_KEY = "bodyport_rest"  # coefficients the rest skeleton is at (JSON {kind: [...]})
MESH_KEY = "bodyport_mesh"  # pointer to the skinned mesh object
LIVE_KEY = "bodyport_live"
MODEL_KEY, DMPL_KEY = "bodyport_model", "bodyport_dmpl"
BASIS_SCALE_KEY = "bodyport_basis_scale"  # {target: s}: basis shape keys stored s× larger (JSON)
WORLD_UP_KEY = "bodyport_world_up"  # the content's up axis the armature object turned upright
CORRECTIVE_RANGE = (-2.0, 1.0)  # every entry of R − I lies here
COEFF_LIMIT = 10.0  # Blender's slider limit; coefficient keys get all of it

# Blender's axes from the model's (glTF) axes: (x, y, z) -> (x, -z, y)
BLENDER_FROM_MODEL = Matrix(((1, 0, 0), (0, 0, -1), (0, 1, 0)))
_B = np.array(BLENDER_FROM_MODEL)


class AvatarError(ValueError):
    """An object that is not a bodyport avatar, or an input the avatar cannot take."""


def preference_binary() -> str:
    addon = bpy.context.preferences.addons.get(__package__.rsplit(".", 1)[0])
    return getattr(getattr(addon, "preferences", None), "bodyport_binary", "") if addon else ""


_MAPS = {}  # parsed maps by their text (a map with joint offsets is up to a few MB of JSON)


def body_map(arm) -> bodymap.BodyMap:
    arm = armature_of(arm)
    text = arm[MAP_KEY]
    key = hash(text)
    if key not in _MAPS:
        if len(_MAPS) > 16:
            _MAPS.clear()
        _MAPS[key] = bodymap.BodyMap.from_json(text)
    return _MAPS[key]


def armature_of(ob):
    """The avatar's armature from the armature or its mesh."""
    if ob is not None and ob.type == "MESH" and ob.parent is not None and MAP_KEY in ob.parent:
        ob = ob.parent
    if ob is None or ob.type != "ARMATURE" or MAP_KEY not in ob:
        raise AvatarError(f"{getattr(ob, 'name', ob)!r} is not a bodyport avatar (import it with bodyport_blender.api.import_avatar)")
    return ob


def mesh_of(arm):
    ob = arm.get(MESH_KEY)
    if ob is None or ob.type != "MESH":
        raise AvatarError(f"{arm.name}: its mesh is missing")
    return ob


def rest_coeffs(arm) -> dict:
    return json.loads(arm[REST_KEY])


def key_blocks(arm, m=None):
    """Shape keys of the avatar's mesh, one per morph target in target order."""
    m = m or body_map(arm)
    me = mesh_of(arm).data
    keys = me.shape_keys.key_blocks if me.shape_keys else []
    blocks = [keys.get(n) for n in m.target_names]
    if any(b is None for b in blocks):
        missing = [n for n, b in zip(m.target_names, blocks) if b is None][:3]
        raise AvatarError(f"{arm.name}: shape keys missing for targets {missing}")
    return blocks


def current_coeffs(arm, m=None) -> dict:
    """Absolute coefficients the shape keys hold now, per kind."""
    m = m or body_map(arm)
    blocks = key_blocks(arm, m)
    out = {}
    for kind, targets in m.coeff_targets.items():
        baked = np.zeros(len(targets))
        b = m.baked.get(kind) or []
        baked[: min(len(b), len(targets))] = b[: len(targets)]
        out[kind] = (baked + np.array([blocks[t.target].value for t in targets])).tolist()
    return out


def model_from_armature(arm) -> np.ndarray:
    """3×3 taking armature-space vectors to model space (bones rest in Blender's axes)."""
    return _B.T


def import_avatar(path, *, dmpl_file=None, live_correctives=True):
    """Import a bodyport .glb/.gltf, or a model file (.pkl/.npz) exported through the bodyport
    binary with all shape, expression (and DMPL) targets. Returns the armature object."""
    path = Path(path)
    temp = None
    model = None
    if path.suffix.lower() in cli.MODEL_SUFFIXES:
        binary = cli.find_binary(preference_binary())
        info = cli.info(binary, path)
        has_expr = int(info.get("expression_dims", 0) or 0) > 0
        glb = cli.export_to_temp(binary, cli.avatar_args(path, dmpl_file, has_expr), f"bodyport export {path.name}")
        temp, model = glb.parent, path
    elif path.suffix.lower() in (".glb", ".gltf"):
        if dmpl_file is not None:
            raise AvatarError(f"{path}: dmpl_file applies to model files; a .glb carries its DMPL targets")
        glb = path
    else:
        raise AvatarError(f"{path}: expected a bodyport .glb/.gltf or a model .pkl/.npz")
    try:
        return _import_glb(glb, live_correctives, model, dmpl_file)
    finally:
        if temp is not None:
            shutil.rmtree(temp, ignore_errors=True)


def _import_glb(glb: Path, live, model, dmpl_file):
    doc = gltf.load(glb)
    m = bodymap.read(doc)
    anims = doc.animations()
    scene = bpy.context.scene
    rate = None
    if anims and len(anims[0]["times"]) > 1:
        rate = rates.rate_of_times(anims[0]["times"])
        # the importer puts a key at t · fps · fps_base: a base of 1 keeps key i on frame i
        scene.render.fps, scene.render.fps_base = max(1, round(rate)), 1.0
    before = set(bpy.data.objects)
    actions_before = set(bpy.data.actions)
    result = bpy.ops.import_scene.gltf(filepath=str(glb), bone_heuristic="BLENDER", guess_original_bind_pose=False)
    if "FINISHED" not in result:
        raise AvatarError(f"{glb}: Blender's glTF importer returned {result}")
    new = [ob for ob in bpy.data.objects if ob not in before]
    hidden = bpy.data.collections.get("glTF_not_exported")
    skip = set(hidden.all_objects) if hidden else set()
    arms = [ob for ob in new if ob.type == "ARMATURE"]
    meshes = [ob for ob in new if ob.type == "MESH" and ob not in skip]
    if len(arms) != 1 or len(meshes) != 1:
        raise AvatarError(f"{glb}: expected one armature and one mesh, the importer made {[o.name for o in new]}")
    arm, ob = arms[0], meshes[0]
    names = [b.name for b in arm.data.bones]
    if sorted(names) != sorted(m.joints):
        raise AvatarError(f"{glb}: bones {names[:4]}... are not the map's joints {m.joints[:4]}...")
    _check_rest_frames(arm, m, glb)
    # the mesh follows the armature directly (the importer parents an animated mesh to an empty)
    mw = ob.matrix_world.copy()
    ob.parent = arm
    ob.matrix_parent_inverse = arm.matrix_world.inverted()
    ob.matrix_world = mw
    mods = [md for md in ob.modifiers if md.type == "ARMATURE"]
    if not mods:
        mods = [ob.modifiers.new("Armature", "ARMATURE")]
    mods[0].object = arm
    for pb in arm.pose.bones:
        pb.rotation_mode = "QUATERNION"
    arm[MESH_KEY] = ob
    scales, basis_ranges = _scale_basis_into_sliders(arm, ob, m)
    arm[MAP_KEY] = m.to_json()
    arm[REST_KEY] = json.dumps({k: list(v) for k, v in m.baked.items()})
    arm[LIVE_KEY] = False
    if model is not None:
        arm[MODEL_KEY] = str(Path(model).resolve())
        if dmpl_file:
            arm[DMPL_KEY] = str(Path(dmpl_file).resolve())
    _repair_sliders(arm, m, doc, anims, scales, basis_ranges)
    if rate is not None:
        fps, base = rates.scene_rate(rate)
        if base != 1.0:
            _retime([a for a in bpy.data.actions if a not in actions_before], rate / scene.render.fps)
        scene.render.fps, scene.render.fps_base = fps, base
        scene.frame_start, scene.frame_end = 0, len(anims[0]["times"]) - 1
    if live:
        from . import live as live_mod

        live_mod.set_live_correctives(arm, True)
    return arm


def _retime(actions, factor):
    """The importer keyed t · round(rate); a fractional rate (fps / fps_base) needs key i on frame i."""
    from . import anim

    for action in actions:
        for fc in anim.all_fcurves(action):
            for kp in fc.keyframe_points:
                kp.co.x *= factor
                kp.handle_left.x *= factor
                kp.handle_right.x *= factor
            fc.update()


def _check_rest_frames(arm, m, glb):
    """Every bone must rest in the model's axes at its joint: then a pose bone's local
    quaternion is the joint rotation θ and the corrective drivers stay short."""
    to_model = model_from_armature(arm)
    for j, name in enumerate(m.joints):
        b = arm.data.bones[name]
        rot = np.array(b.matrix_local.to_3x3())
        if np.abs(to_model @ rot - np.eye(3)).max() > 1e-5:
            raise AvatarError(f"{glb}: bone {name} does not rest in the model's axes (importer bone_heuristic changed?)")
        head = to_model @ np.array(b.head_local)
        if np.abs(head - m.bind_joints[j]).max() > 1e-5:
            raise AvatarError(f"{glb}: bone {name} head {head} is not at its joint {m.bind_joints[j]}")


def _scale_basis_into_sliders(arm, ob, m) -> tuple:
    """A corrective-basis weight w = A f can reach beyond Blender's ±10 slider limit on some
    pose (io.rig.basis_weight_range gives its exact range), where Blender would clamp it. Such a
    target's shape key is stored s times larger (a power of two, io.rig.slider_scale) and its
    row of A (in the armature's map), the file's keyed values and so every driver use w / s:
    the mesh is the same, no value is clamped. Returns ({target: s} for the scaled targets,
    {target: (lo, hi)}: each basis weight's range as the shape key now holds it, w / s)."""
    if m.basis is None:
        return {}, {}
    lo, hi = rig.basis_weight_range(m.basis.matrix)
    scales, ranges = {}, {}
    blocks = key_blocks(arm, m)
    for i, t in enumerate(m.basis.targets):
        s = rig.slider_scale(max(-lo[i], hi[i]), COEFF_LIMIT)
        ranges[t] = (lo[i] / s, hi[i] / s)  # the range is linear in the row: exact
        if s == 1.0:
            continue
        kb = blocks[t]
        ref = np.empty(3 * len(kb.data))
        co = np.empty(3 * len(kb.data))
        kb.relative_key.data.foreach_get("co", ref)
        kb.data.foreach_get("co", co)
        kb.data.foreach_set("co", ref + s * (co - ref))
        m.basis.matrix[i] /= s
        ad = ob.data.shape_keys.animation_data
        path = f'key_blocks["{kb.name}"].value'
        for fc in anim.fcurves(ad) if ad is not None else []:
            if fc.data_path == path:
                for kp in fc.keyframe_points:
                    for v in (kp.co, kp.handle_left, kp.handle_right):
                        v[1] /= s
                fc.update()
        scales[t] = s
    if scales:
        arm[BASIS_SCALE_KEY] = json.dumps({str(t): s for t, s in scales.items()})
    ob.data.update()
    return scales, ranges


def _repair_sliders(arm, m, doc, anims, scales, basis):
    """Slider ranges that hold every value: R − I entries lie in [−2, 1]; a basis weight in its
    exact range over every pose (after _scale_basis_into_sliders); coefficients get Blender's
    whole ±10 (a value beyond it is an error, never a clamp)."""
    blocks = key_blocks(arm, m)
    values = [doc.default_weights()]
    mesh_node = doc.skinned_mesh_node()
    for a in anims:
        w = a["tracks"].get((mesh_node, "weights"))
        if w is not None:
            values.append(w.reshape(-1, len(blocks)))
    values = np.concatenate([v.reshape(-1, len(blocks)) for v in values]) if blocks else np.zeros((0, 0))
    corrective = {t for t, *_ in m.correctives}
    for i, kb in enumerate(blocks):
        if i in corrective:
            lo, hi = rig.slider_range(values[:, i], *CORRECTIVE_RANGE)
        elif i in basis:
            lo, hi = rig.slider_range(values[:, i] / scales.get(i, 1.0), *basis[i], COEFF_LIMIT + 1e-9)
        else:
            lo, hi = rig.slider_range(values[:, i], -COEFF_LIMIT, COEFF_LIMIT, COEFF_LIMIT)
        kb.slider_min, kb.slider_max = lo, hi
    # re-evaluate the shape-key F-curves now that the ranges are wide (the importer set
    # values while they were narrow)
    bpy.context.scene.frame_set(bpy.context.scene.frame_current)
