"""Runs a list of add-on tasks in one headless Blender (bpy) process and saves what it
evaluates, for tests/addon/test_blender.py to compare with `bodyport pose`.

    python blender_worker.py TASKS.json REPORT.json

TASKS.json: {"addon": "path" (sys.path entry holding bodyport_blender) | "zip" | "none",
"zip": path, "user_dir": path, "tasks": [{"op": ..., ...}]}. Every evaluation is written as
.npy in the model's frame (metres, the model's vertex order). A failing task stops the list;
the report has its traceback and the process exits 1.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import sys
import traceback
from pathlib import Path

import numpy as np

B_FROM_MODEL = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def main(argv):
    spec = json.loads(Path(argv[1]).read_text())
    report = {"tasks": []}
    code = 0
    try:
        if spec.get("user_dir"):
            os.environ["BLENDER_USER_RESOURCES"] = spec["user_dir"]
        import bpy

        api = _load_addon(bpy, spec, report)
        ctx = {}
        import time

        for task in spec["tasks"]:
            t0 = time.perf_counter()
            out = OPS[task["op"]](bpy, api, ctx, task) or {}
            report["tasks"].append({"op": task["op"], **out, "seconds": round(time.perf_counter() - t0, 2)})
    except Exception:  # noqa: BLE001 - every failure becomes exit 1 with the traceback
        report["error"] = traceback.format_exc()
        print(report["error"], file=sys.stderr)
        code = 1
    Path(argv[2]).write_text(json.dumps(report, indent=1, default=float) + "\n")
    return code


def _load_addon(bpy, spec, report):
    mode = spec["addon"]
    if mode == "none":
        report["addon"] = None
        return None
    if mode == "zip":
        bpy.ops.wm.read_factory_settings(use_empty=True)  # the clean user_dir's preferences
        result = bpy.ops.extensions.package_install_files(filepath=spec["zip"], repo="user_default", enable_on_install=True)
        if "FINISHED" not in result:
            raise RuntimeError(f"installing {spec['zip']}: {result}")
        name = "bl_ext.user_default.bodyport_blender"
        if name not in bpy.context.preferences.addons:
            raise RuntimeError(f"{name} not enabled after install; enabled: {list(bpy.context.preferences.addons.keys())}")
        report["addon"] = name
        report["addon_file"] = sys.modules[name].__file__
        return importlib.import_module(name + ".api")
    sys.path.insert(0, mode)
    import bodyport_blender

    bodyport_blender.register()
    report["addon"] = bodyport_blender.__file__
    return importlib.import_module("bodyport_blender.api")


# --- operations ---------------------------------------------------------------------------


def _new_scene(bpy):
    """An empty scene; preferences (and so an installed add-on) stay as they are."""
    bpy.ops.wm.read_homefile(use_empty=True)


def op_reset(bpy, api, ctx, t):
    _new_scene(bpy)
    ctx.clear()


def op_import(bpy, api, ctx, t):
    arm = api.import_avatar(t["path"], dmpl_file=t.get("dmpl"), live_correctives=t.get("live", True))
    ctx[t["id"]] = arm.name
    mesh = arm["bodyport_mesh"]
    blocks = mesh.data.shape_keys.key_blocks[1:] if mesh.data.shape_keys else []
    sc = bpy.context.scene
    return {
        "bones": [b.name for b in arm.data.bones], "mesh_parent": mesh.parent.name if mesh.parent else None,
        "id": t["id"], "arm": arm.name, "has_map": "bodyport_map" in arm, "n_keys": len(blocks),
        "slider_ranges": sorted({(round(k.slider_min, 6), round(k.slider_max, 6)) for k in blocks}),
        "fps": sc.render.fps, "fps_base": sc.render.fps_base, "frame_range": [sc.frame_start, sc.frame_end],
        "basis_scale": json.loads(arm.get("bodyport_basis_scale", "{}")),
    }  # fmt: skip


def op_plain_import(bpy, api, ctx, t):
    """Blender's own glTF import, nothing repaired (test 7's counter-case)."""
    _new_scene(bpy)
    sc = bpy.context.scene
    sc.render.fps, sc.render.fps_base = t["fps"], 1.0
    bpy.ops.import_scene.gltf(filepath=t["path"])
    hidden = bpy.data.collections.get("glTF_not_exported")
    skip = set(hidden.all_objects) if hidden else set()
    ctx[t["id"]] = ("plain", next(o.name for o in bpy.data.objects if o.type == "MESH" and o not in skip))


def _arm(bpy, ctx, key):
    return bpy.data.objects[ctx[key]]


def op_set_pose(bpy, api, ctx, t):
    api.set_pose(_arm(bpy, ctx, t["id"]), np.load(t["pose"]), t.get("trans"))


def op_hand_pose(bpy, api, ctx, t):
    """The same rotations typed into the pose bones, as a hand edit would (no add-on call)."""
    from mathutils import Quaternion

    arm = bpy.data.objects[ctx[t["id"]]] if t["id"] in ctx else bpy.data.objects[t["arm"]]
    names = t["joints"]
    pose = np.load(t["pose"]).reshape(len(names), 3)
    for name, r in zip(names, pose):
        pb = arm.pose.bones[name]
        pb.rotation_mode = "QUATERNION"
        angle = float(np.linalg.norm(r))
        pb.rotation_quaternion = Quaternion((r / angle) if angle > 0 else (1.0, 0, 0), angle)
        pb.location = (0.0, 0.0, 0.0)
    pb = arm.pose.bones[names[0]]
    pb.location = tuple(t.get("trans") or (0.0, 0.0, 0.0))
    bpy.context.view_layer.update()


def op_live(bpy, api, ctx, t):
    api.set_live_correctives(_arm(bpy, ctx, t["id"]), t["on"])


def op_set_shape(bpy, api, ctx, t):
    api.set_shape(_arm(bpy, ctx, t["id"]), t.get("betas"), expression=t.get("expression"), dmpl=t.get("dmpl"))


def op_load_clip(bpy, api, ctx, t):
    frames = tuple(t["frames"]) if t.get("frames") else None
    arm = _arm(bpy, ctx, t["id"])
    api.load_clip(arm, t["clip"], fps=t.get("fps"), frames=frames, world_up=t.get("world_up", "auto"))
    sc = bpy.context.scene
    mesh = arm["bodyport_mesh"]
    dg = bpy.context.evaluated_depsgraph_get()
    ev = mesh.evaluated_get(dg)
    z = np.array([(ev.matrix_world @ v.co).z for v in ev.data.vertices])
    head = np.array(arm.matrix_world @ arm.pose.bones[t["head"]].head) if t.get("head") else None
    feet = [np.array(arm.matrix_world @ arm.pose.bones[b].head) for b in t.get("feet", [])]
    return {"fps": sc.render.fps, "fps_base": sc.render.fps_base, "frame_range": [sc.frame_start, sc.frame_end],
            "world_up": arm.get("bodyport_world_up"), "height_z": float(z.max() - z.min()),
            "head_z": None if head is None else float(head[2]), "feet_z": [float(f[2]) for f in feet]}  # fmt: skip


def op_eval(bpy, api, ctx, t):
    """Vertices (and joints) now, or at each scene frame in t["frames"] (relative to frame_start)."""
    sc = bpy.context.scene
    frames = t.get("frames")
    verts, joints = [], []
    for f in frames if frames is not None else [None]:
        if f is not None:
            sc.frame_set(sc.frame_start + f)
        if isinstance(ctx[t["id"]], tuple):
            verts.append(_plain_points(bpy, ctx[t["id"]][1]))
            continue
        arm = _arm(bpy, ctx, t["id"])
        if api is not None:
            verts.append(api.evaluated_vertices(arm))
            joints.append(api.evaluated_joints(arm))
        else:
            verts.append(_points_no_addon(bpy, arm, t["n_verts"]))
    np.save(t["out"], np.stack(verts))
    if joints:
        np.save(t["out"].replace(".npy", ".joints.npy"), np.stack(joints))


def _plain_points(bpy, mesh_name):
    ob = bpy.data.objects[mesh_name]
    dg = bpy.context.evaluated_depsgraph_get()
    ev = ob.evaluated_get(dg)
    me = ev.to_mesh()
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    mw = np.array(ev.matrix_world)
    ev.to_mesh_clear()
    return (co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]) @ B_FROM_MODEL


def _points_no_addon(bpy, arm, n_verts):
    mesh = next(o for o in bpy.data.objects if o.type == "MESH" and o.parent is arm)
    return _plain_points(bpy, mesh.name)[:n_verts]


def op_operators(bpy, api, ctx, t):
    """The panel's operators, run as the UI runs them."""
    _new_scene(bpy)
    out = {"import": list(bpy.ops.bodyport.import_avatar(filepath=t["path"]))}
    arm = bpy.context.view_layer.objects.active
    out["active"] = arm.name if arm else None
    out["live_off"] = list(bpy.ops.bodyport.live_correctives(on=False))
    out["live_flag"] = bool(arm.get("bodyport_live"))
    out["menu"] = hasattr(bpy.types, "BODYPORT_PT_panel")
    return out


def op_save(bpy, api, ctx, t):
    bpy.ops.wm.save_as_mainfile(filepath=t["path"])


def op_open(bpy, api, ctx, t):
    """Open a .blend with script auto-run off (and the add-on absent in this process)."""
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    bpy.ops.wm.open_mainfile(filepath=t["path"], load_ui=False, use_scripts=False)
    ctx[t["id"]] = t["arm"]
    loaded = [m for m in sys.modules if m.startswith("bodyport_blender") or ".bodyport_blender" in m]
    return {"addon_modules": loaded, "auto_exec": bpy.context.preferences.filepaths.use_scripts_auto_execute}


def op_drivers(bpy, api, ctx, t):
    arm = bpy.data.objects[ctx[t["id"]]]
    mesh = next(o for o in bpy.data.objects if o.type == "MESH" and o.parent is arm)
    ad = mesh.data.shape_keys.animation_data
    drv = list(ad.drivers) if ad else []
    return {
        "props": sorted(k for k in mesh.data.shape_keys.keys() if k.startswith("bodyport_")),
        "count": len(drv), "simple": sum(bool(fc.driver.is_simple_expression) for fc in drv),
        "valid": sum(bool(fc.driver.is_valid) for fc in drv), "max_len": max((len(fc.driver.expression) for fc in drv), default=0),
    }  # fmt: skip


def op_export_fbx(bpy, api, ctx, t):
    api.export_fbx(_arm(bpy, ctx, t["id"]), t["path"], preset=t["preset"])


def _fbx_double(path, name):
    """A double property of a binary FBX's GlobalSettings (P: name, type, label, flags, value)."""
    import struct

    data = Path(path).read_bytes()
    at = data.find(name.encode())
    if at < 0:
        raise RuntimeError(f"{path}: no {name}")
    pos = at + len(name)
    for _ in range(3):  # the type, label and flags strings
        if data[pos : pos + 1] != b"S":
            raise RuntimeError(f"{path}: unexpected record after {name}")
        (n,) = struct.unpack_from("<I", data, pos + 1)
        pos += 5 + n
    if data[pos : pos + 1] != b"D":
        raise RuntimeError(f"{path}: {name} is not a double")
    return struct.unpack_from("<d", data, pos + 1)[0]


def op_import_fbx(bpy, api, ctx, t):
    """A fresh scene, Blender's FBX importer; report names, rate, scale; evaluate frames."""
    _new_scene(bpy)
    bpy.ops.import_scene.fbx(filepath=t["path"])
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    mesh = next(o for o in bpy.data.objects if o.type == "MESH")
    sc = bpy.context.scene
    info = {"bones": [b.name for b in arm.data.bones], "fps": sc.render.fps / sc.render.fps_base,
            "arm_scale": list(arm.matrix_world.to_scale()), "frame_range": [sc.frame_start, sc.frame_end],
            "n_keys": len(mesh.data.shape_keys.key_blocks) - 1 if mesh.data.shape_keys else 0,
            "unit_scale_factor": _fbx_double(t["path"], "UnitScaleFactor")}  # fmt: skip
    # Blender 5.0.1 re-imports the baked range one frame later than it was exported (measured):
    # output frame 0 is the action's first key
    start = int(round(arm.animation_data.action.frame_range[0]))
    info["first_key_frame"] = start
    info["key_range"] = list(arm.animation_data.action.frame_range)
    verts = []
    for f in t["frames"]:
        sc.frame_set(start + f)
        verts.append(_plain_points(bpy, mesh.name)[: t["n_verts"]])
    np.save(t["out"], np.stack(verts))
    return info


def op_time_evals(bpy, api, ctx, t):
    """Depsgraph evaluations per second while a bone turns (the mesh is evaluated each time)."""
    import time

    arm = _arm(bpy, ctx, t["id"])
    mesh = arm["bodyport_mesh"]
    pbs = list(arm.pose.bones)
    dg = bpy.context.evaluated_depsgraph_get()
    n = int(t["n"])
    t0 = time.perf_counter()
    for i in range(n):
        pbs[1 + i % (len(pbs) - 1)].rotation_quaternion = (math.cos(0.01 * i), math.sin(0.01 * i), 0.0, 0.0)
        dg.update()
        mesh.evaluated_get(dg)
    dt = time.perf_counter() - t0
    return {"evals_per_s": n / dt, "n": n, "seconds": dt}


OPS = {k[3:]: v for k, v in globals().items() if k.startswith("op_")}

if __name__ == "__main__":
    sys.exit(main(sys.argv))
