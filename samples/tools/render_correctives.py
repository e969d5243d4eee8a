"""Render the corrective figures of samples/README.md headless with Blender (bpy).

    python samples/tools/render_correctives.py MESH_DIR OUT_DIR

MESH_DIR holds {forearm,knee}_{lbs,target,corrected}.obj written by
`cargo run --release --example correctives_figure`. Each figure shows LBS,
the dual-quaternion target and LBS + learned correctives side by side
(Workbench, orthographic), cropped to the region LBS gets wrong and
coloured by each vertex's distance from the target: grey 0, red at the
figure's scale (5 mm forearm, 2 cm knee) or more. Writes
OUT_DIR/correctives-<pose>.png.
"""

import sys
from pathlib import Path

import bpy
import numpy as np

def read_obj(path):
    v, f = [], []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            v.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            f.append([int(x) - 1 for x in line.split()[1:4]])
    v = np.array(v)
    # Model axes (Y-up, facing +Z) to Blender's (Z-up, facing -Y).
    return np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1), f


def add_mesh(name, verts, faces, err, scale):
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts.tolist(), [], faces)
    me.update()
    attr = me.color_attributes.new("err", "FLOAT_COLOR", "POINT")
    t = np.clip(err / scale, 0.0, 1.0)
    grey = np.array([0.75, 0.75, 0.75])
    red = np.array([0.85, 0.05, 0.02])
    cols = (1 - t)[:, None] * grey + t[:, None] * red
    rgba = np.concatenate([cols, np.ones((len(cols), 1))], axis=1)
    attr.data.foreach_set("color", rgba.ravel())
    for p in me.polygons:
        p.use_smooth = True
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def render(mesh_dir, out_dir, pose, view, scale):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    meshes = {k: read_obj(Path(mesh_dir) / f"{pose}_{k}.obj") for k in ("lbs", "target", "corrected")}
    target = meshes["target"][0]
    errs = {k: np.linalg.norm(v - target, axis=1) for k, (v, _) in meshes.items()}
    # Frame the region the LBS error touches (1 mm or more), with a margin.
    roi = target[errs["lbs"] > 1e-3]
    lo, hi = roi.min(axis=0) - 0.05, roi.max(axis=0) + 0.05
    centre = (lo + hi) / 2
    # Keep only the faces inside the box (the rest of the body would overlap
    # the copy beside it).
    inside = np.all((target >= lo) & (target <= hi), axis=1)
    # Screen axes: `side` runs left to right, `up` is Blender Z.
    side = np.array([1.0, 0.0, 0.0]) if view == "front" else np.array([0.0, 1.0, 0.0])
    look = np.array([0.0, 1.0, 0.0]) if view == "front" else np.array([-1.0, 0.0, 0.0])
    width = float(np.dot(hi - lo, np.abs(side)))
    height = float(hi[2] - lo[2])
    gap = width * 1.15
    for i, k in enumerate(("lbs", "target", "corrected")):
        v, f = meshes[k]
        kept = [t for t in f if inside[t].all()]
        add_mesh(k, v + side * gap * (i - 1), kept, errs[k], scale)
    cam_data = bpy.data.cameras.new("cam")
    cam_data.type = "ORTHO"
    vis_w, vis_h = 3 * gap, height * 1.2
    cam_data.ortho_scale = max(vis_w, vis_h)
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    cam.location = centre - look * 5.0
    cam.rotation_mode = "QUATERNION"
    from mathutils import Vector

    cam.rotation_quaternion = Vector(look.tolist()).to_track_quat("-Z", "Y")
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "VERTEX"
    scene.display.shading.show_cavity = False
    scene.render.resolution_x = 1500
    scene.render.resolution_y = int(round(1500 * vis_h / vis_w))
    scene.render.film_transparent = False
    scene.world = bpy.data.worlds.new("w")
    scene.world.color = (1.0, 1.0, 1.0)
    scene.display.shading.background_type = "VIEWPORT"
    scene.display.shading.background_color = (1.0, 1.0, 1.0)
    out = Path(out_dir) / f"correctives-{pose}.png"
    scene.render.filepath = str(out)
    bpy.ops.render.render(write_still=True)
    print(
        f"{out}: max distance from target LBS {errs['lbs'].max() * 1e3:.1f} mm, "
        f"corrected {errs['corrected'].max() * 1e3:.1f} mm"
    )


def main():
    mesh_dir, out_dir = sys.argv[1], sys.argv[2]
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    render(mesh_dir, out_dir, "forearm", "front", 0.005)
    render(mesh_dir, out_dir, "knee", "side", 0.02)


if __name__ == "__main__":
    try:
        main()
    except Exception as e:  # a failed render must fail the run
        print(f"render_correctives: {e}", file=sys.stderr)
        sys.exit(1)
