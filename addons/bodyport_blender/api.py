"""The public Python API for pipeline scripts (the operators and the panel call these).

    import bodyport_blender.api as bp
    arm = bp.import_avatar("SMPLX_NEUTRAL.npz")      # or a bodyport .glb
    bp.set_shape(arm, betas=[1.0, -0.5], expression=[0.8])
    bp.set_pose(arm, pose, trans=[0, 0, 0.1])         # (K, 3) axis-angle, the model's frames
    bp.load_clip(arm, "walk_poses.npz", fps=30)
    bp.export_fbx(arm, "walk.fbx", preset="unreal")

Every avatar is an armature object; functions also accept its mesh.
"""

from __future__ import annotations

from .blender.avatar import AvatarError, import_avatar
from .blender.clip import load_clip
from .blender.fbx import PRESETS, export_fbx
from .blender.live import bake_correctives, set_live_correctives
from .blender.pose import evaluated_joints, evaluated_vertices, set_pose, set_shape
from .io.cli import BodyportError

__all__ = [
    "import_avatar", "set_pose", "set_shape", "load_clip", "set_live_correctives", "bake_correctives",
    "export_fbx", "PRESETS", "evaluated_vertices", "evaluated_joints", "AvatarError", "BodyportError",
]  # fmt: skip
