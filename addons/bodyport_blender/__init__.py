"""bodyport for Blender: SMPL-family avatars with live pose correctives, shape sliders that
move the joints, clips and FBX for engines. Scripts use `bodyport_blender.api`; the operators
and the N-panel (View3D > Sidebar > bodyport) wrap the same calls."""

from __future__ import annotations


def register():
    from .blender import ui

    ui.register()


def unregister():
    from .blender import ui

    ui.unregister()
