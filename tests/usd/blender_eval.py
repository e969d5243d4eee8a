"""Import a USD file with Blender's importer and write the evaluated mesh at given frames.

Run in its own process (bpy bundles its own USD libraries, which must not meet usd-core's):
    python blender_eval.py IN.usd OUT.npz FRAME [FRAME ...]
OUT.npz holds `widened` (T, V, 3) world-space points after widening every shape key's slider
range to [-10, 10], `as_imported` (T, V, 3) with the importer's ranges left alone, and `info`
(JSON text: objects, scene frame range and rate, slider ranges, shape key count). Exit 1 on failure.
"""

from __future__ import annotations

import json
import sys
import traceback


def evaluate(mesh_ob, frames, np, bpy):
    scene = bpy.context.scene
    out = []
    for f in frames:
        scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        ev = mesh_ob.evaluated_get(dg)
        me = ev.to_mesh()
        co = np.empty(len(me.vertices) * 3)
        me.vertices.foreach_get("co", co)
        m = np.array(ev.matrix_world, dtype=np.float64)  # column-vector convention
        ev.to_mesh_clear()
        co = co.reshape(-1, 3)
        out.append(co @ m[:3, :3].T + m[:3, 3])
    return np.stack(out)


def main(argv):
    src, dst, frames = argv[1], argv[2], [int(f) for f in argv[3:]]
    import bpy
    import numpy as np

    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.wm.usd_import(filepath=src)
    if result != {"FINISHED"}:
        raise RuntimeError(f"usd_import returned {result}")
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    if len(meshes) != 1:
        raise RuntimeError(f"expected one mesh object, got {[o.name for o in meshes]}")
    mesh = meshes[0]
    keys = mesh.data.shape_keys
    blocks = list(keys.key_blocks) if keys else []
    scene = bpy.context.scene
    info = {
        "objects": {o.name: {"type": o.type, "parent": o.parent.name if o.parent else None,
                             "modifiers": [m.type for m in o.modifiers]} for o in bpy.data.objects},  # fmt: skip
        "scene_fps": scene.render.fps / scene.render.fps_base,
        "frame_start": scene.frame_start,
        "frame_end": scene.frame_end,
        "shape_keys": len(blocks),
        "slider_ranges": sorted({(b.slider_min, b.slider_max) for b in blocks[1:]}),
        "vertex_groups": len(mesh.vertex_groups),
        "shape_keys_animated": bool(keys and keys.animation_data and keys.animation_data.action),
    }
    as_imported = evaluate(mesh, frames, np, bpy)
    for b in blocks:
        b.slider_min, b.slider_max = -10.0, 10.0
    widened = evaluate(mesh, frames, np, bpy)
    np.savez(dst, widened=widened, as_imported=as_imported, info=np.array(json.dumps(info)))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv))
    except Exception:
        traceback.print_exc()
        sys.exit(1)
