"""The harness checks itself: fixtures are consistent and body-models reads them as meant.

No bodyport binary is needed here.
"""

from __future__ import annotations

import io
import pickletools
import zlib

import numpy as np
import pytest

import bm_ref
import fixtures
import lbs
import pickle2
from tolerance import assert_close, max_abs_error, tolerance

MODELS = {
    "smpl_pkl_py2": ("smpl", 6890, 13776, 24, 207, 10),
    "smpl_pkl_py3": ("smpl", 6890, 13776, 24, 207, 300),
    "smpl_npz": ("smpl", 6890, 13776, 24, 207, 10),
    "smplh_npz": ("smplh", 6890, 13776, 52, 459, 16),
    "smplh_pkl": ("smplh", 6890, 13776, 52, 459, 10),
    "amass_smplh_model": ("smplh", 6890, 13776, 52, 459, 16),
    "smplx_npz": ("smplx", 10475, 20908, 55, 486, 400),
    "smplx_npz_v10": ("smplx", 10475, 20908, 55, 486, 20),
    "mano_pkl": ("mano", 778, 1538, 16, 135, 10),
}
ALLOWED_GLOBALS = {
    "numpy.core.multiarray _reconstruct",
    "numpy ndarray",
    "numpy dtype",
    "chumpy.ch Ch",
    "chumpy.reordering Select",
    "scipy.sparse.csc csc_matrix",
    "__builtin__ set",
    "_codecs encode",
}


def _globals(data: bytes):
    return {arg for op, arg, _ in pickletools.genops(io.BytesIO(data)) if op.name == "GLOBAL"}


def _opnames(data: bytes):
    return {op.name for op, _, _ in pickletools.genops(io.BytesIO(data))}


def test_fixture_generation_is_complete(fx):
    # no timed assertion (figures belong in benchmarks): a loaded CI machine took 55 s here
    print(f"fixture generation took {fx.seconds:.1f} s")
    assert len(fx.paths) == len(fixtures.FILES) >= 14
    for name, path in fx.paths.items():
        assert path.is_file() and path.stat().st_size > 1000, name


@pytest.mark.parametrize("name", sorted(MODELS))
def test_models_have_official_dimensions(fx, name):
    family, V, F, K, P, S = MODELS[name]
    loaded = _load_any(fx.paths[name])
    assert loaded["v_template"].shape == (V, 3)
    assert loaded["f"].shape == (F, 3)
    assert loaded["f"].max() == V - 1 and loaded["f"].min() == 0
    assert np.unique(loaded["f"]).size == V, "every vertex is referenced by a face"
    assert loaded["kintree_table"].shape == (2, K)
    assert int(loaded["kintree_table"][0, 0]) == fixtures.ROOT_SENTINEL
    assert loaded["posedirs"].shape == (V, 3, P)
    assert np.asarray(loaded["shapedirs"]).shape == (V, 3, S)
    assert np.asarray(loaded["weights"]).shape == (V, K)
    assert np.asarray(loaded["J_regressor"]).shape == (K, V)


def _load_any(path):
    """Load through body-models' own loader (which replaces chumpy / scipy classes)."""
    from body_models._common.chumpy_fix import load_model_dict

    return load_model_dict(path)


def test_py2_pickle_stores_bytes_as_binstring_without_codecs(fx):
    data = fx.paths["smpl_pkl_py2"].read_bytes()
    ops = _opnames(data)
    assert {"BINSTRING", "SHORT_BINSTRING", "NEWOBJ", "BUILD"} <= ops
    assert "BINUNICODE" not in ops
    globs = _globals(data)
    assert "_codecs encode" not in globs
    assert {"chumpy.ch Ch", "scipy.sparse.csc csc_matrix", "__builtin__ set"} <= globs
    assert globs <= ALLOWED_GLOBALS


def test_py3_pickle_stores_bytes_through_codecs_encode(fx):
    data = fx.paths["smpl_pkl_py3"].read_bytes()
    ops = _opnames(data)
    assert "BINUNICODE" in ops and "BINSTRING" not in ops
    globs = _globals(data)
    assert {"_codecs encode", "chumpy.ch Ch", "scipy.sparse.csc csc_matrix"} <= globs
    assert globs <= ALLOWED_GLOBALS


def test_mano_pickle_shapedirs_is_a_chumpy_select(fx):
    data = fx.paths["mano_pkl"].read_bytes()
    assert "chumpy.reordering Select" in _globals(data)
    assert _globals(data) <= ALLOWED_GLOBALS
    loaded = _load_any(fx.paths["mano_pkl"])
    np.testing.assert_array_equal(loaded["shapedirs"], fx.models["mano_pkl"].shapedirs)
    assert loaded["hands_components"].shape == (45, 45)
    assert loaded["hands_mean"].shape == (45,)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_written_arrays_equal_the_in_memory_model(fx, name):
    m = fx.models[name]
    loaded = _load_any(fx.paths[name])
    np.testing.assert_array_equal(loaded["v_template"], m.v_template)
    np.testing.assert_array_equal(np.asarray(loaded["shapedirs"], np.float64), m.shapedirs)
    np.testing.assert_array_equal(np.asarray(loaded["posedirs"], np.float64), m.posedirs)
    np.testing.assert_array_equal(np.asarray(loaded["J_regressor"]), m.J_regressor)
    np.testing.assert_array_equal(np.asarray(loaded["weights"]), m.weights)


@pytest.mark.parametrize("name", ["smpl_npz", "smplh_npz", "smplx_npz", "mano_pkl"])
def test_skinning_weights_are_convex_smooth_and_sometimes_wide(fx, name):
    W = fx.models[name].weights
    assert W.min() >= 0
    np.testing.assert_allclose(W.sum(1), 1.0, rtol=0, atol=tolerance("f64_roundoff"))
    nnz = (W > 0).sum(1)
    assert nnz.min() >= 1 and nnz.max() <= 6
    assert (nnz > 4).sum() > 10, "some vertices need more than 4 influences"
    assert (nnz == 1).sum() > 100
    # no weight below body-models' 1e-8 drop threshold except exact zeros
    smallest = W[W > 0].min()
    assert smallest >= 1e-6, f"smallest non-zero weight {smallest}"  # not a tolerance: fixture design


@pytest.mark.parametrize("name", ["smpl_npz", "smplh_npz", "smplx_npz", "mano_pkl"])
def test_joint_regressor_rows_are_sparse_averages(fx, name):
    m = fx.models[name]
    R = m.J_regressor
    np.testing.assert_allclose(R.sum(1), 1.0, rtol=0, atol=tolerance("f64_roundoff"))
    assert R.min() >= 0
    assert (R > 0).sum(1).max() < 300
    # regressed joints sit close to the designed skeleton (the mesh was built around it)
    _, _, designed = fixtures.skeleton(m.family)
    J = R @ m.v_template
    assert np.abs(J - designed).max() < 0.05


def test_shape_basis_gives_cm_level_changes(fx):
    m = fx.models["smpl_npz"]
    for s in range(m.n_betas):
        d = np.abs(3 * m.shapedirs[:, :, s]).max()
        assert 0.003 < d < 0.1, f"beta {s}: |3 * shapedir| max {d:.4f} m"
    P = np.abs(m.posedirs).max()
    assert 0.001 < P < 0.05, f"posedirs max {P}"


def test_rest_pose_looks_like_a_standing_humanoid(fx):
    v = fx.models["smpl_npz"].v_template
    height = v[:, 1].max() - v[:, 1].min()
    span = v[:, 0].max() - v[:, 0].min()
    assert 1.5 < height < 2.0 and 1.4 < span < 2.0
    assert abs(v[:, 0].mean()) < 0.01, "left/right symmetric"


def test_model_generation_is_deterministic():
    a = fixtures.make_model("mano", 10, seed=10)
    b = fixtures.make_model("mano", 10, seed=10)
    for k in ("v_template", "shapedirs", "posedirs", "weights", "J_regressor"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert pickle2.dumps({"a": a.v_template}, "py2") == pickle2.dumps({"a": b.v_template}, "py2")


def test_clips_have_amass_layouts(fx):
    with np.load(fx.paths["clip_smplh"]) as z:
        assert z["poses"].shape == (240, 156) and z["trans"].shape == (240, 3)
        assert z["betas"].shape == (16,) and z["dmpls"].shape == (240, 8)
        assert z["mocap_framerate"].shape == () and float(z["mocap_framerate"]) == pytest.approx(120.00004577)
        assert z["gender"].dtype.kind == "U"
    with np.load(fx.paths["clip_smplh_bytes"], allow_pickle=True) as z:
        assert z["gender"].dtype.kind == "S" and z["gender"][()] == b"female"
        assert z["marker_labels"].dtype == object
    with np.load(fx.paths["clip_smplx"]) as z:
        assert z["poses"].shape == (240, 165) and "mocap_frame_rate" in z.files
        assert str(z["surface_model_type"]) == "smplx" and z["expression"].shape == (240, 10)
        poses = z["poses"]
    with np.load(fx.paths["clip_smplx_parts"]) as z:
        assert "poses" not in z.files
        parts = np.concatenate([z[k] for k in ("root_orient", "pose_body", "pose_jaw", "pose_eye", "pose_hand")], 1)
    np.testing.assert_array_equal(parts, poses)
    # plausible motion: joint angles within human ranges, smooth between frames
    body = poses.reshape(240, 55, 3)[:, 1:]
    assert np.linalg.norm(body, axis=-1).max() < 2.0
    assert np.abs(np.diff(poses, axis=0)).max() < 0.1


def test_smplx_npz_has_uvs_landmarks_and_object_arrays(fx):
    with np.load(fx.paths["smplx_npz"], allow_pickle=True) as z:
        assert z["vt"].shape[1] == 2 and z["ft"].shape == (20908, 3)
        assert z["ft"].max() == len(z["vt"]) - 1
        assert z["joint2num"].dtype == object and z["part2num"].dtype == object
        assert z["hands_componentsl"].shape == (45, 45) and z["hands_meanr"].shape == (45,)
        assert z["lmk_faces_idx"].shape == (51,) and z["lmk_bary_coords"].shape == (51, 3)
        assert z["shapedirs"].dtype == np.float32


def _random_pose(rng, F, K):
    pose = rng.normal(size=(F, K, 3)) * 0.35
    pose[:, 0] = rng.normal(size=(F, 3)) * 1.2
    pose[0] = 0.0  # the zero-angle guard
    return pose


CASES = [
    ("smpl_pkl_py2", "smpl"),
    ("smpl_pkl_py3", "smpl"),
    ("smpl_npz", "smpl"),
    ("smplh_npz", "smplh"),
    ("smplh_pkl", "smplh"),
    ("amass_smplh_model", "smplh"),
    ("smplx_npz", "smplx"),
    ("mano_pkl", "mano"),
]


HAND_MEAN_CASES = [(n, f, False) for n, f in CASES] + [
    (n, f, True) for n, f in CASES if f != "smpl" and n != "amass_smplh_model"  # these have no hands_mean
]


@pytest.mark.parametrize("name,family,hand_mean", HAND_MEAN_CASES)
def test_formats_forward_pass_agrees_with_body_models(fx, name, family, hand_mean):
    m = fx.models[name]
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    K = len(m.parents)
    pose = _random_pose(rng, 5, K)
    betas = rng.normal(size=min(m.n_betas, 16))
    trans = rng.normal(size=3)
    expr = rng.normal(size=10) if family == "smplx" else None
    v_ref, j_ref = bm_ref.bm_forward(family, fx.paths[name], pose, betas, trans, expr, flat_hand_mean=not hand_mean)
    coeffs = betas
    if family == "smplx":
        coeffs = np.zeros(310)
        coeffs[: len(betas)], coeffs[300:] = betas, expr
    hm = None
    if hand_mean:
        hm = np.zeros((K, 3))
        first = {"smplh": 22, "smplx": 25, "mano": 1}[family]
        hm[first:first + len(m.hands_mean) // 3] = m.hands_mean.reshape(-1, 3)
    v, j = lbs.forward(m, pose, coeffs, trans, hand_mean=hm)
    assert_close(v, v_ref, f"{name} vertices")
    assert_close(j, j_ref, f"{name} joints", key="joint_m")
    # the comparison can fail: posing moved the mesh far more than the tolerance
    assert np.abs(v[1:] - (m.v_template + trans)).max() > 0.05


def test_dmpl_emulation_moves_vertices_and_joints(fx, ref_dir):
    m = fx.models["amass_smplh_model"]
    eig = fx.models["amass_dmpls"]
    path = bm_ref.with_dmpl_basis(fx.paths["amass_smplh_model"], fx.paths["amass_dmpls"], ref_dir / "dmpl_ext.npz")
    rng = np.random.default_rng(5)
    pose = _random_pose(rng, 4, 52)
    coeffs = np.concatenate([rng.normal(size=16), rng.normal(size=8) * 2])
    v_ref, j_ref = bm_ref.bm_forward("smplh", path, pose, coeffs, None, flat_hand_mean=True)
    ext = fixtures.Model(**{**m.__dict__, "shapedirs": np.concatenate([m.shapedirs, eig], 2)})
    v, j = lbs.forward(ext, pose, coeffs)
    assert_close(v, v_ref, "DMPL vertices")
    assert_close(j, j_ref, "DMPL joints", key="joint_m")
    v0, _ = lbs.forward(m, pose, coeffs[:16])
    assert np.abs(v - v0).max() > 0.005, "DMPL coefficients must visibly move the mesh"


def test_padded_old_smplx_matches_concatenated_basis(fx, ref_dir):
    m = fx.models["smplx_npz_v10"]
    path = bm_ref.padded_smplx(fx.paths["smplx_npz_v10"], 10, ref_dir / "smplx_v10_padded.npz")
    rng = np.random.default_rng(6)
    pose = _random_pose(rng, 3, 55)
    betas, expr = rng.normal(size=10), rng.normal(size=10)
    v_ref, j_ref = bm_ref.bm_forward("smplx", path, pose, betas, None, expr, flat_hand_mean=True)
    v, j = lbs.forward(m, pose, np.concatenate([betas, expr]))
    assert_close(v, v_ref, "SMPL-X 10+10 vertices")
    assert_close(j, j_ref, "SMPL-X 10+10 joints", key="joint_m")


def test_assert_close_reports_max_error_and_where():
    a = np.zeros((2, 5, 3))
    b = a.copy()
    b[1, 3, 2] = 3e-5
    assert max_abs_error(a, b) == (3e-5, (1, 3, 2))  # not a tolerance: the helper's exact result
    with pytest.raises(AssertionError, match=r"max abs error 3\.000e-05 .* at index \(1, 3, 2\)"):
        assert_close(a, b, "demo")
    assert assert_close(a, a + 0.5 * tolerance(), "within") <= tolerance()
    with pytest.raises(AssertionError, match="non-finite"):
        assert_close(a + np.nan, a, "nan")
    with pytest.raises(AssertionError, match="shape"):
        assert_close(a[0], a, "shape")
