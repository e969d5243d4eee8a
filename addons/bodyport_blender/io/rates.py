"""Scene frame rates: a rate as Blender's (fps, fps_base), so fps / fps_base is the rate."""

from __future__ import annotations

import math

SNAP = 1e-4  # the CLI snaps a source rate this close to a whole number (AMASS's 120.00004577 is 120)


def scene_rate(rate: float) -> tuple:
    """(fps, fps_base) with fps / fps_base == rate; whole rates get fps_base 1, 29.97 gets (30, 1.001...)."""
    if not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"frame rate {rate!r} is not a positive number")
    whole = round(rate)
    if whole >= 1 and abs(rate - whole) <= SNAP:
        return int(whole), 1.0
    fps = max(1, math.ceil(rate))
    return fps, fps / rate


def rate_of_times(times) -> float:
    """The output rate of evenly spaced key times (k / rate), snapped like the CLI's rates."""
    n = len(times)
    if n < 2:
        raise ValueError("an animation needs two keys to have a rate")
    rate = (n - 1) / (float(times[-1]) - float(times[0]))
    whole = round(rate)
    # key times are f32: compare relative to their precision
    if abs(rate - whole) <= max(SNAP, 1e-6 * rate):
        return float(whole)
    return rate
