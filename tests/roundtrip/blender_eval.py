"""Skinned vertex positions of glTF files as Blender's importer sees them (bpy 5.0.1 wheel).

One process for many cases, since importing bpy costs seconds:

    python blender_eval.py CASES.json [REPORT.json]

CASES.json is a list of {"glb": path, "out_npy": path, "frame": optional Blender frame,
"keyframes": optional list of key indices of an animation, "animation": which animation (index,
default 0), "fps": optional scene rate set before import (default 24), "widen_sliders": optional,
default true}. For each case: a fresh empty scene, `import_scene.gltf`, every shape key's slider range widened to
-10..10 and its value set to the file's default morph weight (node.weights, else mesh.weights),
the mesh evaluated through the depsgraph and written to out_npy as (N, 3) float64 points in
glTF scene axes (Blender's (x, y, z) -> glTF's (x, z, -y)), one row per glTF vertex in glTF order.
The bodyport_root conversion (up axis, units) is left in: the comparer undoes it from the file.
Rows of vertices that no triangle uses are NaN (Blender's importer drops those vertices).
With "keyframes", out_npy is (len(keyframes), N, 3): the scene is set to frame t * fps of each
key, where Blender's component-wise quaternion lerp is exact; the widened slider ranges let the
shape-key F-curves reach values outside 0..1, which is checked against the file's weight track.
Another animation than the first is made active the way the importer's own animation switcher
does it: the action and slot of the NLA track named after it, on every animated data-block.
With "widen_sliders": false the importer's slider ranges are kept (it widens them from the first
key only): the report then records how far the evaluated values fall from the weight track
instead of failing, so a test can show that the widening is needed.

Before mapping, the harness checks its vertex-order assumption: the imported mesh's own
(undeformed) coordinates must equal POSITION at the sorted unique indices of the index buffer.
REPORT.json (optional) records per case what the importer did with shape-key values and ranges,
or the case's error. A failed case does not stop the others; any failure exits 1.
"""

from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gltf_io  # noqa: E402
from tolerance import tolerance  # noqa: E402

SLIDER = 10.0
ORDER_TOL = tolerance("vertex_m")  # POSITION is float32; Blender stores float32 too


def _find_mesh(bpy):
    """The imported skinned mesh object, skipping the bone-shape icosphere in glTF_not_exported."""
    hidden = bpy.data.collections.get("glTF_not_exported")
    skip = set(hidden.all_objects) if hidden else set()
    meshes = [ob for ob in bpy.context.scene.objects if ob.type == "MESH" and ob not in skip]
    if len(meshes) != 1:
        raise RuntimeError(f"expected one imported mesh object, found {[ob.name for ob in meshes]}")
    return meshes[0]


def _evaluated_points(bpy, ob, path, used) -> np.ndarray:
    """World positions of the evaluated mesh, glTF axes, Blender vertex order."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    ev = ob.evaluated_get(depsgraph)
    tm = ev.to_mesh()
    try:
        if len(tm.vertices) != len(used):
            raise RuntimeError(f"{path}: evaluated mesh has {len(tm.vertices)} vertices, expected {len(used)}")
        co = np.empty(len(tm.vertices) * 3)
        tm.vertices.foreach_get("co", co)
        mw = np.array(ev.matrix_world, dtype=np.float64)
    finally:
        ev.to_mesh_clear()
    return gltf_io.gltf_from_blender(co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3])


def _animation_times_and_weights(doc, index=0):
    """Key times of animation `index` and its morph-weight track (keys, targets) or None."""
    anims = doc.json.get("animations", [])
    if not index < len(anims):
        raise RuntimeError(f"{doc.path}: keyframes of animation {index} asked for, but the file has {len(anims)}")
    anim = anims[index]
    mesh_node = doc.skinned_mesh_node()
    times, track = None, None
    for ch in anim["channels"]:
        sampler = anim["samplers"][ch["sampler"]]
        t = doc.accessor(sampler["input"])[:, 0]
        if times is None:
            times = t
        elif len(t) != len(times) or np.abs(t - times).max() > 0:
            raise RuntimeError(f"{doc.path}: channels with different key times")
        if ch["target"].get("node") == mesh_node and ch["target"]["path"] == "weights":
            track = doc.accessor(sampler["output"])[:, 0].reshape(len(t), -1)
    return times, track


def _activate_animation(bpy, doc, index) -> int:
    """Make animation `index` the active one; returns how many data-blocks got its action."""
    # the importer names each animation's NLA tracks after it (made unique as Blender's own "Anim_i")
    seen, names = set(), []
    for i, anim in enumerate(doc.json.get("animations", [])):
        name = (anim.get("name") or f"Anim_{i}")[:63]
        base, n = name, 0
        while name in seen:
            n += 1
            name = f"{base}.{n:03d}"
        seen.add(name)
        names.append(name)
    want = names[index]
    hits = 0
    for block in [*bpy.data.objects, *bpy.data.shape_keys]:
        ad = getattr(block, "animation_data", None)
        if ad is None:
            continue
        track = next((t for t in ad.nla_tracks if t.name == want and t.strips), None)
        if track is None:
            if ad.action is not None:
                ad.action_slot = None
            ad.action = None
            continue
        ad.action = track.strips[0].action
        ad.action_slot = track.strips[0].action_slot
        hits += 1
    if hits == 0:
        raise RuntimeError(f"{doc.path}: no NLA track named {want!r} for animation {index}")
    return hits


def _eval_case(bpy, case) -> dict:
    path = Path(case["glb"])
    doc = gltf_io.load(path)
    prim = doc.primitive()
    n_gltf = len(doc.accessor(prim["attributes"]["POSITION"]))
    if "indices" in prim:
        used = np.unique(doc.accessor(prim["indices"])[:, 0])
    else:
        used = np.arange(n_gltf)
    names = doc.json["meshes"][doc.json["nodes"][doc.skinned_mesh_node()]["mesh"]].get("extras", {}).get("targetNames")
    weights = doc.default_weights()

    bpy.ops.wm.read_factory_settings(use_empty=True)
    if case.get("fps"):
        # the importer turns key times into frames at the scene rate
        bpy.context.scene.render.fps = int(case["fps"])
        bpy.context.scene.render.fps_base = 1.0
    result = bpy.ops.import_scene.gltf(filepath=str(path))
    if "FINISHED" not in result:
        raise RuntimeError(f"{path}: import_scene.gltf returned {result}")
    ob = _find_mesh(bpy)
    me = ob.data
    info = {"glb": str(path), "object": ob.name, "parent": ob.parent.type if ob.parent else None}

    # vertex order: Blender's vertex i is glTF vertex used[i]
    if len(me.vertices) != len(used):
        raise RuntimeError(f"{path}: Blender has {len(me.vertices)} vertices, the index buffer uses {len(used)}")
    rest_b = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", rest_b)
    rest = gltf_io.gltf_from_blender(rest_b.reshape(-1, 3))
    position = doc.accessor(prim["attributes"]["POSITION"])
    order_err = float(np.abs(rest - position[used]).max()) if len(used) else 0.0
    if not order_err <= ORDER_TOL:
        raise RuntimeError(f"{path}: Blender's vertex order is not the sorted index-buffer order (max diff {order_err:.3e})")
    info["order_max_diff"] = order_err
    info["dropped_vertices"] = int(n_gltf - len(used))

    # shape keys: widen ranges, re-apply the intended weights
    n_targets = len(weights)
    keys = me.shape_keys.key_blocks if me.shape_keys else []
    blocks = [kb for kb in keys if kb != me.shape_keys.reference_key] if n_targets else []
    if len(blocks) != n_targets:
        raise RuntimeError(f"{path}: {len(blocks)} shape keys for {n_targets} morph targets")
    if names is not None and [kb.name for kb in blocks] != list(names):
        mismatch = [(kb.name, n) for kb, n in zip(blocks, names) if kb.name != n][:3]
        raise RuntimeError(f"{path}: shape keys not named from targetNames in order, e.g. {mismatch}")
    imported = [(kb.value, kb.slider_min, kb.slider_max) for kb in blocks]
    clamped = [i for i, (v, _, _) in enumerate(imported) if abs(v - weights[i]) > tolerance("f32_rel")]
    info["import_values_differ"] = len(clamped)
    info["import_examples"] = [
        {"target": i, "file": float(weights[i]), "imported": imported[i][0], "slider": imported[i][1:]} for i in clamped[:5]
    ]
    info["import_slider_ranges"] = sorted({(round(lo, 6), round(hi, 6)) for _, lo, hi in imported})
    widen = case.get("widen_sliders", True)
    info["widened"] = bool(widen)
    for kb, w in zip(blocks, weights):
        if not widen:
            break
        if abs(w) > SLIDER:
            raise RuntimeError(f"{path}: morph weight {w} outside the widened slider range ±{SLIDER}")
        kb.slider_min, kb.slider_max = -SLIDER, SLIDER
        kb.value = float(w)
    readback = np.array([kb.value for kb in blocks])
    if widen and n_targets and np.abs(readback - weights).max() > tolerance("f32_rel"):
        raise RuntimeError(f"{path}: shape-key values did not take the file's weights")

    scene = bpy.context.scene
    if case.get("keyframes") is not None:
        index = int(case.get("animation", 0))
        times, track = _animation_times_and_weights(doc, index)
        info["animation"] = index
        info["activated_blocks"] = _activate_animation(bpy, doc, index)
        if track is not None and widen and np.abs(track).max() > SLIDER:
            raise RuntimeError(f"{path}: weight track reaches {np.abs(track).max()}, beyond the widened range ±{SLIDER}")
        info["frames"], info["max_key_value_minus_track"] = [], 0.0
        stack = []
        # the importer puts a key at t * fps * fps_base (not / fps_base): the same here
        rate = scene.render.fps * scene.render.fps_base
        for i in case["keyframes"]:
            f = float(times[i]) * rate
            whole = int(np.floor(f + tolerance("f32_rel")))
            scene.frame_set(whole, subframe=max(0.0, f - whole))
            info["frames"].append(f)
            if track is not None and n_targets:
                diff = float(np.abs(np.array([kb.value for kb in blocks]) - track[i]).max())
                info["max_key_value_minus_track"] = max(info["max_key_value_minus_track"], diff)
                if widen and diff > tolerance("morph_weight"):
                    raise RuntimeError(f"{path}: key {i}: shape-key values differ from the weight track by {diff:.3e}")
            out_k = np.full((n_gltf, 3), np.nan)
            out_k[used] = _evaluated_points(bpy, ob, path, used)
            stack.append(out_k)
        out = np.stack(stack)
    else:
        if case.get("frame") is not None:
            scene.frame_set(int(case["frame"]))
        out = np.full((n_gltf, 3), np.nan)
        out[used] = _evaluated_points(bpy, ob, path, used)
    np.save(case["out_npy"], out)
    return info


def main(argv) -> int:
    if len(argv) not in (2, 3):
        print("usage: blender_eval.py CASES.json [REPORT.json]", file=sys.stderr)
        return 2
    failed = 0
    try:
        import bpy

        cases = json.loads(Path(argv[1]).read_text())
        report = []
        for case in cases:
            # one bad case must not hide the others: record it, go on, exit 1 at the end
            try:
                report.append(_eval_case(bpy, case))
                print(f"blender_eval: {case['glb']} -> {case['out_npy']}", flush=True)
            except Exception:  # noqa: BLE001
                failed += 1
                report.append({"glb": str(case.get("glb")), "error": traceback.format_exc()})
                print(f"blender_eval: {case.get('glb')} FAILED\n{traceback.format_exc()}", file=sys.stderr, flush=True)
        if len(argv) == 3:
            Path(argv[2]).write_text(json.dumps(report, indent=1) + "\n")
    except Exception:  # noqa: BLE001 - any failure must become exit 1 with the traceback
        traceback.print_exc()
        return 1
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
