"""F-curve access across Blender's two action layouts: layered actions with slots (4.4+,
the only one in 5.x) and the legacy `action.fcurves` (4.2, 4.3). Tested on 5.0.1."""

from __future__ import annotations


def _layered(action) -> bool:
    return not hasattr(action, "fcurves") or getattr(action, "is_action_layered", False)


def fcurves(ad) -> list:
    """The F-curves the animation data's action plays for its datablock."""
    if ad is None or ad.action is None:
        return []
    if not _layered(ad.action):
        return list(ad.action.fcurves)
    from bpy_extras import anim_utils

    bag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    return list(bag.fcurves) if bag is not None else []


def all_fcurves(action) -> list:
    """Every F-curve of an action, whatever slot it belongs to."""
    if not _layered(action):
        return list(action.fcurves)
    return [fc for layer in action.layers for strip in layer.strips for bag in strip.channelbags for fc in bag.fcurves]


def remove(ad, fc) -> None:
    if not _layered(ad.action):
        ad.action.fcurves.remove(fc)
        return
    from bpy_extras import anim_utils

    anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot).fcurves.remove(fc)


def ensure(action, datablock, path, index, group):
    """The F-curve for (path, index) of `datablock` in `action` (assigned to it), created if needed."""
    if hasattr(action, "fcurve_ensure_for_datablock"):
        return action.fcurve_ensure_for_datablock(datablock, path, index=index, group_name=group)
    return action.fcurves.find(path, index=index) or action.fcurves.new(path, index=index, action_group=group)
