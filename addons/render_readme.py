"""Render the README picture headless with Blender itself (Cycles, CPU):

    python addons/render_readme.py docs/blender-avatar.png      # Python with bpy (the test venv)

The bundled MakeHuman sample imported through the add-on twice, both walking (load_clip of
samples/makehuman_walk.npz at frame 18); the right one reshaped with set_shape (pc_00 = +2.5,
pc_01 = −1.5), so its joints moved with the mesh. Needs the bodyport binary (BODYPORT_BIN or
target/release/bodyport).
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(out):
    os.environ.setdefault("BODYPORT_BIN", str(REPO / "target" / "release" / "bodyport"))
    sys.path.insert(0, str(REPO / "addons"))
    import bpy
    import bodyport_blender
    from bodyport_blender import api

    bodyport_blender.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    model, walk = REPO / "samples" / "makehuman.npz", REPO / "samples" / "makehuman_walk.npz"
    arms = []
    for x, betas in ((-0.45, None), (0.45, [2.5, -1.5])):
        arm = api.import_avatar(model)
        api.load_clip(arm, walk)
        if betas:
            api.set_shape(arm, betas)
        arm.location.x = x
        arms.append(arm)
    sc = bpy.context.scene
    sc.frame_set(sc.frame_start + 18)
    for arm in arms:  # set_shape moved the rest skeleton; the clip's keys still pose it
        mat = bpy.data.materials.new("skin")
        mat.diffuse_color = (0.8, 0.62, 0.5, 1.0)
        if mat.node_tree:
            mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.8, 0.6, 0.5, 1.0)
        arm["bodyport_mesh"].data.materials.append(mat)
        arm.show_in_front = False
        arm.hide_render = True
    feet = min(float(api.evaluated_vertices(a)[:, 1].min()) for a in arms)  # model +Y is Blender +Z
    top = max(float(api.evaluated_vertices(a)[:, 1].max()) for a in arms)
    bpy.ops.mesh.primitive_plane_add(size=12, location=(0, 0, feet))
    cam_data = bpy.data.cameras.new("cam")
    cam = bpy.data.objects.new("cam", cam_data)
    sc.collection.objects.link(cam)
    mid = 0.5 * (feet + top)
    cam.location = (0.7, -4.6, mid + 0.35)
    cam.rotation_euler = (math.radians(85), 0, math.radians(8.5))
    cam_data.lens = 40
    sc.camera = cam
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 3.5
    sun.rotation_euler = (math.radians(50), math.radians(10), math.radians(30))
    sc.collection.objects.link(sun)
    world = bpy.data.worlds.new("w")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.55, 0.6, 0.68, 1.0)
    sc.world = world
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = 24
    sc.cycles.use_denoising = False
    sc.render.resolution_x, sc.render.resolution_y = 800, 500
    sc.render.filepath = str(Path(out).resolve())
    sc.render.image_settings.file_format = "PNG"
    bpy.ops.render.render(write_still=True)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else str(REPO / "docs" / "blender-avatar.png"))
