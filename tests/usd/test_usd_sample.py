"""The bundled MakeHuman sample with its learned pose correctives, exported to USD.

usd-core evaluates the exported stage (blend shapes by BlendShapeQuery, then UsdSkel
skinning) posed in frames of the held-out reach clip, which bends knees and twists forearms
where the correctives act; the points must match `bodyport pose` of the same frames within
the shared vertex tolerance, and must not match without the blend shapes (so the comparison
really exercises the correctives).
"""

from __future__ import annotations

from pathlib import Path

import pytest

import bodyport_cli
import usd_eval
from tolerance import assert_close, max_abs_error, tolerance

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "samples" / "makehuman.npz"
REACH = ROOT / "samples" / "makehuman_reach.npz"

# name: (export arguments beyond the clip, `pose --frames` of the same frames)
CASES = {
    # one posed frame: the deepest squat of the clip, forearms twisted
    "posed_frame": (["--frame", "45"], "45:46"),
    # an animation of a few frames around it (blend shape weights sampled per frame)
    "animated": (["--frames", "40:48:2"], "40:48:2"),
}


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    work = tmp_path_factory.mktemp("usd_sample")
    out = {}
    for name, (extra, frames) in CASES.items():
        path = work / f"{name}.usda"
        args = ["export", SAMPLE, "--motion", REACH, *extra, "--world-up", "y", "-o", path]
        proc = bodyport_cli.run(args)
        assert proc.returncode == 0, f"bodyport {' '.join(map(str, args))}\n{proc.stderr}"
        ref, _ = bodyport_cli.pose(SAMPLE, work, tag=name, motion=REACH, frames=frames)
        out[name] = (path, ref)
    return out


def _points(path, blend_shapes=True):
    stage = usd_eval.open_stage(path)
    times = usd_eval.time_codes(stage)
    p = usd_eval.skinned_points(stage, times, blend_shapes=blend_shapes)
    return usd_eval.model_from_file(p, "y", "m", "y"), stage


@pytest.mark.parametrize("name", CASES)
def test_sample_with_correctives_skins_in_usd_like_bodyport_pose(name, exports, bodyport):
    path, ref = exports[name]
    got, stage = _points(path)
    checks = usd_eval.skel_checks(stage)
    # The sample's correctives are exported as blend shapes (9 per learned joint).
    assert checks["blend_shapes"] > 0 and checks["blend_shapes"] % 9 == 0, checks
    errors = usd_eval.validation_errors(stage)
    assert errors == [], f"{path.name}: {len(errors)} validation issue(s):\n" + "\n".join(errors)
    assert got.shape == ref.shape, f"{got.shape} vs bodyport pose {ref.shape}"
    assert_close(got, ref, f"{name}: usd-core skinned sample with correctives vs bodyport pose")


@pytest.mark.parametrize("name", CASES)
def test_sample_correctives_are_needed_for_the_match(name, exports, bodyport):
    path, ref = exports[name]
    got, _ = _points(path, blend_shapes=False)
    err, _ = max_abs_error(got, ref)
    assert err > 10 * tolerance(), f"{name}: the correctives move the sample by only {err:.2e} m"
