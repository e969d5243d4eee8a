"""`bodyport export ... -o OUT.usda|.usdz` read back by usd-core and Blender.

Every export is validated (UsdSkel's own checks and every registered UsdValidation validator,
0 errors), then its skinned points at every time code, computed by UsdSkel (blend shapes,
then LBS), by UsdSkel.BakeSkinning and by Blender's USD importer, are compared with
`bodyport pose` at the same frames (tests/tolerances.json).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

import bodyport_cli
import usd_eval
from tolerance import assert_close, max_abs_error, tolerance

HERE = Path(__file__).resolve().parent
RNG = np.random.default_rng(606)


def _pose(n_joints, scale=0.35):
    p = RNG.normal(size=(n_joints, 3)) * scale
    return p.reshape(1, -1)


# name: export inputs (fixture keys for files). Every family; posed and animated; a clip
# resampled 120 -> 30 fps and one at its own 120 fps; DMPL and expression as blend shapes.
CASES = {
    "smpl_posed": dict(model="smpl_npz", betas=[1.2, -0.8, 0.5], pose=_pose(24), trans=[0.1, -0.2, 0.3]),
    "smpl_posed_zup_cm": dict(model="smpl_pkl_py3", betas=[0.5, 1.0], pose=_pose(24), ext="usdz", up="z",
                              units="cm"),  # fmt: skip
    "smplh_dmpl_walk_30fps": dict(model="amass_smplh_model", dmpl="amass_dmpls", motion="clip_smplh", fps=30),
    "smplh_walk_120fps": dict(model="smplh_npz", motion="clip_smplh_bytes", frames="0:20", ext="usdz"),
    "smplx_expression_walk_30fps": dict(model="smplx_npz", motion="clip_smplx", fps=30, frames="0:16"),
    "smplx_expression_posed": dict(model="smplx_npz_v10", betas=[0.7, -0.4], expression=[1.0, -0.6, 0.4],
                                   pose=_pose(55, 0.25)),  # fmt: skip
    "smplx_clip_frame_zup": dict(model="smplx_npz_v10", motion="clip_smplx", fps=30, frame=7, up="z"),
    "mano_posed": dict(model="mano_pkl", betas=[1.0, 0.5], pose=_pose(16, 0.4), ext="usdz"),
    # AMASS content stands along +Z: --world-up z rotates it upright into the Y-up stage
    "smplh_walk_world_z": dict(model="amass_smplh_model", motion="clip_smplh", fps=30, frames="0:8", world_up="z"),
}
BLENDER_CASES = ["smpl_posed_zup_cm", "smplh_dmpl_walk_30fps", "smplx_expression_walk_30fps", "mano_posed"]


@dataclass
class Export:
    name: str
    spec: dict
    path: Path
    reference: np.ndarray  # (F, V, 3) bodyport pose, model space
    stdout: str
    up: str = "y"
    units: str = "m"
    world_up: str = "y"
    cache: dict = field(default_factory=dict)


def export_args(fx, spec, out: Path, pose_file: Path | None):
    args = ["export", fx.paths[spec["model"]]]
    if "dmpl" in spec:
        args += ["--dmpl", fx.paths[spec["dmpl"]]]
    if "betas" in spec:
        args.append(f"--betas={bodyport_cli.numbers(spec['betas'])}")
    if "expression" in spec:
        args.append(f"--expression={bodyport_cli.numbers(spec['expression'])}")
    if "trans" in spec:
        args.append(f"--trans={bodyport_cli.numbers(spec['trans'])}")
    if pose_file is not None:
        args += ["--pose", pose_file]
    for m in [spec["motion"]] if "motion" in spec else []:
        args += ["--motion", fx.paths[m]]
    for m in spec.get("more_motions", []):
        args += ["--motion", fx.paths[m]]
    if "fps" in spec:
        args += ["--fps", spec["fps"]]
    if "frames" in spec:
        args += ["--frames", spec["frames"]]
    if "frame" in spec:
        args += ["--frame", spec["frame"]]
    if "up" in spec:
        args += ["--up", spec["up"]]
    if "units" in spec:
        args += ["--units", spec["units"]]
    # explicit, so each case's expectation holds whatever the detected default
    args += ["--world-up", spec.get("world_up", "y")]
    return args + ["-o", out]


def run_ok(args):
    proc = bodyport_cli.run(args)
    cmd = " ".join(map(str, args))
    assert proc.returncode == 0, f"bodyport {cmd}\nexit {proc.returncode}\nstderr:\n{proc.stderr}"
    return proc


def reference(fx, spec, out_dir, tag, motion=None, betas=None):
    """`bodyport pose` with the same inputs: (F, V, 3) in model space."""
    frames = spec.get("frames")
    if "frame" in spec:
        frames = f"{spec['frame']}:{spec['frame'] + 1}"
    v, _ = bodyport_cli.pose(
        fx.paths[spec["model"]], out_dir, tag=tag,
        pose=spec.get("pose"), betas=betas if betas is not None else spec.get("betas"),
        expression=spec.get("expression"), dmpl=fx.paths[spec["dmpl"]] if "dmpl" in spec else None,
        trans=spec.get("trans"), motion=fx.paths[motion or spec["motion"]] if "motion" in spec else None,
        frames=frames, fps=spec.get("fps"),
    )  # fmt: skip
    return v


_EXPORTS: dict = {}


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("usd")


def get_export(name, fx, work) -> Export:
    if name not in _EXPORTS:
        spec = CASES[name]
        out = work / f"{name}.{spec.get('ext', 'usda')}"
        pose_file = None
        if "pose" in spec:
            pose_file = work / f"{name}_pose.npy"
            np.save(pose_file, spec["pose"])
        proc = run_ok(export_args(fx, spec, out, pose_file))
        ref = reference(fx, spec, work, name)
        _EXPORTS[name] = Export(name, spec, out, ref, proc.stderr, spec.get("up", "y"), spec.get("units", "m"),
                                spec.get("world_up", "y"))  # fmt: skip
    return _EXPORTS[name]


def usd_points(e: Export, key="skinned"):
    """Model-space points per time code, computed once per export."""
    if key not in e.cache:
        stage = usd_eval.open_stage(e.path)
        times = usd_eval.time_codes(stage)
        if key == "skinned":
            p = usd_eval.skinned_points(stage, times)
        elif key == "no_blend_shapes":
            p = usd_eval.skinned_points(stage, times, blend_shapes=False)
        else:
            p = usd_eval.baked_points(stage, times)
        e.cache[key] = (times, usd_eval.model_from_file(p, e.up, e.units, e.world_up))
    return e.cache[key]


# ---------------------------------------------------------------------------------------
# Structure and validation
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CASES)
def test_export_passes_usdskel_checks_and_every_usd_validator(name, fx, bodyport, work):
    e = get_export(name, fx, work)
    stage = usd_eval.open_stage(e.path)
    errors = usd_eval.validation_errors(stage)
    assert errors == [], f"{e.path.name}: {len(errors)} validation issue(s):\n" + "\n".join(errors)
    info = usd_eval.skel_checks(stage)
    model = fx.models[e.spec["model"]]
    assert info["joints"] == len(model.joint_names)
    assert info["points"] == len(model.v_template)
    assert info["animated"], "posed and animated exports carry a SkelAnimation"
    assert info["blend_shapes"] >= 9 * (len(model.joint_names) - 1), "pose correctives missing"


@pytest.mark.parametrize("name", CASES)
def test_stage_metadata_describes_axes_units_and_time(name, fx, bodyport, work):
    from pxr import UsdGeom

    e = get_export(name, fx, work)
    stage = usd_eval.open_stage(e.path)
    assert stage.GetDefaultPrim().GetPath() == "/Body"
    assert UsdGeom.GetStageUpAxis(stage) == {"y": "Y", "z": "Z"}[e.up]
    assert UsdGeom.GetStageMetersPerUnit(stage) == {"m": 1.0, "cm": 0.01}[e.units]
    times = usd_eval.time_codes(stage)
    n_ref = e.reference.shape[0]
    if "motion" in e.spec and "frame" not in e.spec:
        assert [t.GetValue() for t in times] == list(range(n_ref))
        assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == n_ref - 1
        amass_rate = 120.00004577636719 if e.spec["motion"].startswith("clip_smplh") else 120.0
        fps = e.spec.get("fps", amass_rate)
        # bodyport may snap a rate within 1e-6 of an integer (120.0000457... -> 120)
        assert stage.GetTimeCodesPerSecond() == pytest.approx(fps, rel=tolerance("f32_rel"))
        assert stage.GetFramesPerSecond() == stage.GetTimeCodesPerSecond()
    else:
        # a pose is one time sample at 0 (Blender's importer ignores untimed values)
        assert [t.GetValue() for t in times] == [0.0]
        assert stage.GetStartTimeCode() == stage.GetEndTimeCode() == 0
    joints = stage.GetPrimAtPath("/Body/Skeleton").GetAttribute("joints").Get()
    names = fx.models[e.spec["model"]].joint_names
    parents = fx.models[e.spec["model"]].parents
    for k, path in enumerate(joints):
        chain = []
        j = k
        while j >= 0:
            chain.append(names[j])
            j = parents[j]
        assert path == "/".join(reversed(chain)), f"joint {k}: {path}"


def test_skeleton_binds_are_world_translations_and_rests_are_local(fx, bodyport, work):
    e = get_export("smpl_posed", fx, work)
    stage = usd_eval.open_stage(e.path)
    skel = stage.GetPrimAtPath("/Body/Skeleton")
    binds = np.array([np.array(m) for m in skel.GetAttribute("bindTransforms").Get()])
    rests = np.array([np.array(m) for m in skel.GetAttribute("restTransforms").Get()])
    _, joints = bodyport_cli.pose(fx.paths["smpl_npz"], work, betas=CASES["smpl_posed"]["betas"], tag="rest_j")
    J = joints[0]
    assert np.allclose(binds[:, :3, :3], np.eye(3)) and np.allclose(rests[:, :3, :3], np.eye(3))
    assert_close(binds[:, 3, :3], J, "bindTransforms translation", key="joint_m")
    parents = fx.models["smpl_npz"].parents
    local = np.array([J[k] - (J[p] if p >= 0 else 0) for k, p in enumerate(parents)])
    assert_close(rests[:, 3, :3], local, "restTransforms translation", key="joint_m")
    anim = stage.GetPrimAtPath("/Body/Animations/pose")
    assert anim and anim.GetTypeName() == "SkelAnimation"
    assert skel.GetRelationship("skel:animationSource").GetTargets() == [anim.GetPath()]
    for attr in ("translations", "rotations", "blendShapeWeights"):
        assert anim.GetAttribute(attr).GetTimeSamples() == [0.0], attr


def test_sparse_blend_shapes_list_only_the_points_they_move(fx, bodyport, work):
    from pxr import UsdSkel

    e = get_export("smplh_dmpl_walk_30fps", fx, work)
    stage = usd_eval.open_stage(e.path)
    info = usd_eval.skel_checks(stage)
    assert info["sparse"] > 0
    model = fx.models["amass_smplh_model"]
    V = len(model.v_template)
    dense = {
        **{f"left_knee_r{r}{c}": model.posedirs[:, :, 9 * (4 - 1) + 3 * r + c] for r in range(3) for c in range(3)},
        **{f"dmpl_{i}": fx.models["amass_dmpls"][:, :, i] for i in range(8)},
    }
    for name, full in dense.items():
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(f"/Body/Mesh/{name}"))
        assert bs, name
        offsets = np.array(bs.GetOffsetsAttr().Get(), dtype=np.float64)
        idx = bs.GetPointIndicesAttr().Get()
        got = np.zeros((V, 3))
        if idx:
            got[np.array(idx)] = offsets
            assert np.all(np.abs(full[np.array(idx)]).max(1) > 0), f"{name}: lists a point it does not move"
        else:
            got = offsets
        assert_close(got, full.astype(np.float32), f"{name} offsets")


def test_clip_variants_switch_the_animation_source(fx, bodyport, work):
    spec = dict(model="smplh_npz", motion="clip_smplh", more_motions=["clip_smplh_bytes"], fps=30, frames="0:6")
    out = work / "two_clips.usda"
    run_ok(export_args(fx, spec, out, None))
    stage = usd_eval.open_stage(out)
    assert usd_eval.validation_errors(stage) == []
    skel = stage.GetPrimAtPath("/Body/Skeleton")
    vset = skel.GetVariantSets().GetVariantSet("clip")
    names = ["amass_smplh_walk_poses", "amass_smplh_bytes_gender_poses"]
    assert vset.GetVariantNames() == sorted(names) and vset.GetVariantSelection() == names[0]
    # the first clip's shape is baked; the second clip plays on that body
    betas = fx.clips["clip_smplh"]["betas"]
    for i, clip in enumerate(["clip_smplh", "clip_smplh_bytes"]):
        vset.SetVariantSelection(names[i])
        assert skel.GetRelationship("skel:animationSource").GetTargets()[0].name == names[i]
        times = usd_eval.time_codes(stage)
        got = usd_eval.skinned_points(stage, times)
        ref = reference(fx, spec, work, f"two_clips_{i}", motion=clip, betas=betas)
        assert_close(got, ref, f"two clips, variant {names[i]}")


def test_usdz_is_an_uncompressed_64_byte_aligned_package_with_the_layer_first(fx, bodyport, work):
    e = get_export("mano_posed", fx, work)
    data = e.path.read_bytes()
    with zipfile.ZipFile(e.path) as z:
        infos = z.infolist()
        assert [i.filename for i in infos] == ["body.usda"]
        for i in infos:
            assert i.compress_type == zipfile.ZIP_STORED
            n, m = (int.from_bytes(data[i.header_offset + o : i.header_offset + o + 2], "little") for o in (26, 28))
            start = i.header_offset + 30 + n + m
            assert start % 64 == 0, f"{i.filename} data at offset {start}"
            assert data[start : start + 9] == b"#usda 1.0"


def test_validators_report_a_broken_export(fx, bodyport, work):
    """The validation is not vacuous: a layer without SkelBindingAPI on the mesh, and a
    usdz whose data is not 64-byte aligned, are reported."""
    e = get_export("smpl_posed", fx, work)
    text = e.path.read_text()
    head, sep, tail = text.partition('def Mesh "Mesh" (\n        prepend apiSchemas = ["SkelBindingAPI"]\n    )')
    assert sep, "mesh prim header not found"
    broken = work / "broken_binding.usda"
    broken.write_text(head + 'def Mesh "Mesh"' + tail)
    errors = usd_eval.validation_errors(usd_eval.open_stage(broken))
    assert any("SkelBindingAPI" in x and "/Body/Mesh" in x for x in errors), errors
    bad_zip = work / "unaligned.usdz"
    with zipfile.ZipFile(bad_zip, "w", zipfile.ZIP_STORED) as z:
        z.writestr("body.usda", text)  # data at 30 + 9 bytes: not aligned
    errors = usd_eval.validation_errors(usd_eval.open_stage(bad_zip))
    assert any("ByteMisalignment" in x and "offset 39" in x for x in errors), errors


def test_export_is_deterministic(fx, bodyport, work):
    spec = CASES["mano_posed"]
    pose_file = work / "det_pose.npy"
    np.save(pose_file, spec["pose"])
    digests = []
    for i in range(2):
        out = work / f"det_{i}.usdz"
        run_ok(export_args(fx, spec, out, pose_file))
        digests.append(hashlib.sha256(out.read_bytes()).hexdigest())
    assert digests[0] == digests[1]


def test_usdc_is_refused_with_a_message_and_leaves_no_file(fx, bodyport, work):
    out = work / "body.usdc"
    proc = bodyport_cli.run(["export", fx.paths["mano_pkl"], "-o", out])
    assert proc.returncode != 0
    assert ".usdc" in proc.stderr and ".usda" in proc.stderr and "usdcat" in proc.stderr, proc.stderr
    assert not out.exists()
    assert not [p for p in work.iterdir() if p.name.startswith(".body.usdc")]


# ---------------------------------------------------------------------------------------
# Skinned points: UsdSkel, BakeSkinning, Blender
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CASES)
def test_usdskel_skinned_points_match_bodyport_pose(name, fx, bodyport, work):
    e = get_export(name, fx, work)
    times, got = usd_points(e)
    assert got.shape == e.reference.shape, f"{len(times)} time codes for {e.reference.shape[0]} frames"
    assert_close(got, e.reference, f"{name}: UsdSkel skinned points")


@pytest.mark.parametrize("name", ["smpl_posed", "smplh_dmpl_walk_30fps", "smplx_expression_walk_30fps"])
def test_blend_shapes_are_needed_for_the_match(name, fx, bodyport, work):
    """Control: without the blend shapes the same skinning is off by more than the tolerance,
    so the comparison above really exercises correctives / DMPL / expression."""
    e = get_export(name, fx, work)
    _, got = usd_points(e, "no_blend_shapes")
    err, _ = max_abs_error(got, e.reference)
    assert err > 10 * tolerance(), f"{name}: blend shapes change the points by only {err:.2e} m"


@pytest.mark.parametrize("name", CASES)
def test_bake_skinning_gives_the_same_points(name, fx, bodyport, work):
    e = get_export(name, fx, work)
    _, baked = usd_points(e, "baked")
    assert_close(baked, e.reference, f"{name}: UsdSkel.BakeSkinning points")


def _blender(e: Export, work: Path):
    if "blender" not in e.cache:
        python = os.environ.get("BODYPORT_BLENDER_PYTHON", sys.executable)
        out = work / f"{e.name}_blender.npz"
        stage = usd_eval.open_stage(e.path)
        frames = [0 if t.IsDefault() else int(t.GetValue()) for t in usd_eval.time_codes(stage)]
        proc = subprocess.run(
            [python, str(HERE / "blender_eval.py"), str(e.path), str(out), *map(str, frames)],
            capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        assert proc.returncode == 0, (
            f"Blender ({python}) could not import {e.path.name} (bpy is required: pip install --no-deps bpy==5.0.1)"
            f"\nstdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}"
        )
        with np.load(out) as z:
            e.cache["blender"] = (z["widened"], z["as_imported"], json.loads(str(z["info"])))
    return e.cache["blender"]


def _blender_to_model(p):
    """Blender's world is Z-up metres: the importer rotates Y-up stages and applies metersPerUnit."""
    return usd_eval.model_from_file(p, "z", "m")


@pytest.mark.parametrize("name", BLENDER_CASES)
def test_blender_usd_import_reproduces_the_points(name, fx, bodyport, work):
    e = get_export(name, fx, work)
    widened, _, info = _blender(e, work)
    mesh_objects = [n for n, o in info["objects"].items() if o["type"] == "MESH"]
    assert info["objects"][mesh_objects[0]]["modifiers"] == ["ARMATURE"], info
    assert info["shape_keys"] == usd_eval.skel_checks(usd_eval.open_stage(e.path))["blend_shapes"] + 1
    assert_close(_blender_to_model(widened), e.reference, f"{name}: Blender USD import (sliders widened)")


def test_blender_clamps_negative_shape_key_weights_to_the_default_slider_range(fx, bodyport, work):
    """Documents the importer: shape keys come in with slider range [0, 1], so negative
    corrective weights (cos θ − 1 < 0 on every bent joint) are clamped until widened."""
    e = get_export("smplh_dmpl_walk_30fps", fx, work)
    widened, as_imported, info = _blender(e, work)
    assert info["slider_ranges"] == [[0.0, 1.0]], info["slider_ranges"]
    assert info["shape_keys_animated"]
    err, _ = max_abs_error(_blender_to_model(as_imported), e.reference)
    assert err > 10 * tolerance(), f"importer ranges gave {err:.2e} m: has Blender stopped clamping?"
    assert_close(_blender_to_model(widened), e.reference, "widened")


def test_rest_export_has_no_animation_and_skins_to_the_rest_mesh(fx, bodyport, work):
    out = work / "rest.usda"
    spec = dict(model="smplh_pkl", betas=[0.9, -0.3])
    run_ok(export_args(fx, spec, out, None))
    stage = usd_eval.open_stage(out)
    assert usd_eval.validation_errors(stage) == []
    info = usd_eval.skel_checks(stage)
    assert not info["animated"]
    assert not stage.GetPrimAtPath("/Body/Animations")
    times = usd_eval.time_codes(stage)
    assert len(times) == 1 and times[0].IsDefault()
    ref = reference(fx, spec, work, "rest")
    assert_close(usd_eval.skinned_points(stage, times), ref, "rest export, UsdSkel")
    assert_close(usd_eval.baked_points(stage, times), ref, "rest export, BakeSkinning")


def test_mesh_topology_and_face_varying_uvs_are_the_models(fx, bodyport, work):
    from pxr import UsdGeom

    e = get_export("smplx_expression_posed", fx, work)
    stage = usd_eval.open_stage(e.path)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Body/Mesh"))
    model = fx.models["smplx_npz_v10"]
    assert list(mesh.GetFaceVertexCountsAttr().Get()) == [3] * len(model.faces)
    assert np.array_equal(np.array(mesh.GetFaceVertexIndicesAttr().Get()), np.ravel(model.faces))
    assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    with np.load(fx.paths["smplx_npz_v10"]) as z:
        vt, ft = z["vt"], z["ft"]
    per_corner = np.array(st.ComputeFlattened(), dtype=np.float64)
    # USD's st has v up, as the model's vt; f32 storage (unitless, so no length tolerance)
    err, where = max_abs_error(per_corner, vt[np.ravel(ft)])
    assert err < tolerance("f32_rel"), f"st per face corner off by {err} at {where}"
