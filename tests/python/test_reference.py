"""bodyport against body-models 0.26.2 (NumPy) on every family, within tests/tolerances.json.

Needs the bodyport binary: a missing binary fails these tests (see conftest.bodyport).
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest

import bm_ref
import bodyport_cli as cli
from tolerance import assert_close

N_BATCHES, PER_BATCH = 4, 6  # 24 random poses per model, each batch with its own β and trans
FIRST_FINGER = {"smplh": 22, "smplx": 25, "mano": 1}


def _rng(*key):
    return np.random.default_rng(zlib.crc32(repr(key).encode()))


def _random_poses(rng, F, K):
    pose = rng.normal(size=(F, K, 3)) * 0.35
    pose[:, 0] = rng.normal(size=(F, 3)) * 1.2
    return pose


def _betas(rng, n):
    b = rng.normal(size=n) * np.where(np.arange(n) < 10, 1.0, 0.3)
    return np.clip(b, -3, 3)


def _compare(name, v, j, v_ref, j_ref):
    assert_close(v, v_ref, f"{name}: vertices")
    assert_close(j, j_ref, f"{name}: joints", key="joint_m")


POSE_CASES = [
    ("smpl_pkl_py2", "smpl", 10),
    ("smpl_pkl_py3", "smpl", 300),
    ("smpl_npz", "smpl", 10),
    ("smplh_npz", "smplh", 16),
    ("smplh_pkl", "smplh", 10),
    ("amass_smplh_model", "smplh", 16),
    ("smplx_npz", "smplx", 300),
    ("mano_pkl", "mano", 10),
]


@pytest.mark.parametrize("name,family,n_betas", POSE_CASES)
def test_random_poses_match_body_models(bodyport, fx, tmp_path, name, family, n_betas):
    K = len(fx.models[name].parents)
    for batch in range(N_BATCHES):
        rng = _rng(name, batch)
        pose = _random_poses(rng, PER_BATCH, K)
        if batch == 0:
            pose[0] = 0.0  # rest pose: the zero-angle guard
            pose[1] = 1e-9 * rng.normal(size=(K, 3))  # tiny angles
        betas = _betas(rng, n_betas)
        trans = rng.normal(size=3) * 0.5
        expr = rng.normal(size=10) if family == "smplx" else None
        shape = (PER_BATCH, K * 3) if batch % 2 else (PER_BATCH, K, 3)  # both accepted layouts
        v, j = cli.pose(fx.paths[name], tmp_path, pose=pose.reshape(shape), betas=betas, expression=expr,
                        trans=trans, tag=f"b{batch}")  # fmt: skip
        v_ref, j_ref = bm_ref.bm_forward(family, fx.paths[name], pose, betas, trans, expr, flat_hand_mean=True)
        assert v.shape == v_ref.shape and j.shape == (PER_BATCH, K, 3)
        _compare(f"{name} batch {batch}", v, j, v_ref, j_ref)


def test_single_pose_vector_gives_one_frame(bodyport, fx, tmp_path):
    rng = _rng("single")
    pose = _random_poses(rng, 1, 24)
    v, j = cli.pose(fx.paths["smpl_npz"], tmp_path, pose=pose.reshape(72))
    v_ref, j_ref = bm_ref.bm_forward("smpl", fx.paths["smpl_npz"], pose, np.zeros(10))
    assert v.shape == (1, 6890, 3)
    _compare("smpl (72,) pose", v, j, v_ref, j_ref)


@pytest.mark.parametrize("name,family", [("smplh_npz", "smplh"), ("smplh_pkl", "smplh"),
                                         ("smplx_npz", "smplx"), ("mano_pkl", "mano")])  # fmt: skip
def test_hand_mean_model_adds_the_files_hands_mean(bodyport, fx, tmp_path, name, family):
    K = len(fx.models[name].parents)
    rng = _rng(name, "hand-mean")
    pose = _random_poses(rng, PER_BATCH, K)
    betas = _betas(rng, 10)
    v, j = cli.pose(fx.paths[name], tmp_path, pose=pose, betas=betas, hand_mean="model")
    v_ref, j_ref = bm_ref.bm_forward(family, fx.paths[name], pose, betas, flat_hand_mean=False)
    _compare(f"{name} --hand-mean model", v, j, v_ref, j_ref)
    v_flat, _ = bm_ref.bm_forward(family, fx.paths[name], pose, betas, flat_hand_mean=True)
    assert np.abs(v_flat - v_ref).max() > 0.002, "the hand mean must make a visible difference"


def test_amass_model_without_hands_mean_defaults_to_flat_hands(bodyport, fx, tmp_path):
    name = "amass_smplh_model"
    rng = _rng(name, "flat")
    pose = _random_poses(rng, PER_BATCH, 52)
    betas = _betas(rng, 16)
    v, j = cli.pose(fx.paths[name], tmp_path, pose=pose, betas=betas)
    v_ref, j_ref = bm_ref.bm_forward("smplh", fx.paths[name], pose, betas, flat_hand_mean=True)
    _compare("AMASS model.npz, default hand mean", v, j, v_ref, j_ref)


def test_dmpl_coefficients_match_basis_appended_to_shapedirs(bodyport, fx, tmp_path, ref_dir):
    ext = bm_ref.with_dmpl_basis(fx.paths["amass_smplh_model"], fx.paths["amass_dmpls"], ref_dir / "dmpl_ext.npz")
    for batch in range(2):
        rng = _rng("dmpl", batch)
        pose = _random_poses(rng, PER_BATCH, 52)
        betas, dmpl = _betas(rng, 16), rng.normal(size=8) * 1.5
        trans = rng.normal(size=3)
        v, j = cli.pose(fx.paths["amass_smplh_model"], tmp_path, pose=pose, betas=betas, dmpl=fx.paths["amass_dmpls"],
                        dmpl_coeffs=dmpl, trans=trans, tag=f"d{batch}")  # fmt: skip
        v_ref, j_ref = bm_ref.bm_forward("smplh", ext, pose, np.concatenate([betas, dmpl]), trans, flat_hand_mean=True)
        _compare(f"DMPL batch {batch}", v, j, v_ref, j_ref)


def test_old_smplx_expression_columns_follow_the_betas(bodyport, fx, tmp_path, ref_dir):
    padded = bm_ref.padded_smplx(fx.paths["smplx_npz_v10"], 10, ref_dir / "smplx_v10_padded.npz")
    for batch in range(2):
        rng = _rng("smplx10", batch)
        pose = _random_poses(rng, PER_BATCH, 55)
        betas, expr = _betas(rng, 10), rng.normal(size=10)
        v, j = cli.pose(fx.paths["smplx_npz_v10"], tmp_path, pose=pose, betas=betas, expression=expr, tag=f"x{batch}")
        v_ref, j_ref = bm_ref.bm_forward("smplx", padded, pose, betas, None, expr, flat_hand_mean=True)
        _compare(f"SMPL-X 10+10 batch {batch}", v, j, v_ref, j_ref)


def _clip_reference_smplh(fx, ext, clip, frames):
    poses = clip["poses"][frames].reshape(-1, 52, 3)
    coeffs = np.concatenate([np.broadcast_to(clip["betas"], (len(poses), 16)), clip["dmpls"][frames]], 1)
    out_v, out_j = [], []
    for a in range(0, len(poses), 60):  # chunks keep body-models' temporaries small
        v, j = bm_ref.bm_forward("smplh", ext, poses[a:a + 60], coeffs[a:a + 60], clip["trans"][frames][a:a + 60],
                                 flat_hand_mean=True)  # fmt: skip
        out_v.append(v)
        out_j.append(j)
    return np.concatenate(out_v), np.concatenate(out_j)


@pytest.mark.parametrize("clip_name", ["clip_smplh", "clip_smplh_bytes"])
def test_amass_smplh_clip_with_dmpls_matches_body_models(bodyport, fx, tmp_path, ref_dir, clip_name):
    ext = bm_ref.with_dmpl_basis(fx.paths["amass_smplh_model"], fx.paths["amass_dmpls"], ref_dir / "dmpl_ext.npz")
    clip = fx.clips[clip_name]
    v, j = cli.pose(fx.paths["amass_smplh_model"], tmp_path, motion=fx.paths[clip_name], dmpl=fx.paths["amass_dmpls"])
    assert v.shape == (240, 6890, 3)
    v_ref, j_ref = _clip_reference_smplh(fx, ext, clip, slice(None))
    _compare(f"{clip_name} (240 frames)", v, j, v_ref, j_ref)


def test_frame_range_selects_source_frames(bodyport, fx, tmp_path, ref_dir):
    ext = bm_ref.with_dmpl_basis(fx.paths["amass_smplh_model"], fx.paths["amass_dmpls"], ref_dir / "dmpl_ext.npz")
    v, j = cli.pose(fx.paths["amass_smplh_model"], tmp_path, motion=fx.paths["clip_smplh"],
                    dmpl=fx.paths["amass_dmpls"], frames="10:200:7")  # fmt: skip
    v_ref, j_ref = _clip_reference_smplh(fx, ext, fx.clips["clip_smplh"], slice(10, 200, 7))
    assert v.shape[0] == len(range(10, 200, 7))
    _compare("clip frames 10:200:7", v, j, v_ref, j_ref)


@pytest.mark.parametrize("clip_name", ["clip_smplx", "clip_smplx_parts"])
def test_amass_smplx_clip_with_expression_matches_body_models(bodyport, fx, tmp_path, clip_name):
    clip = fx.clips[clip_name]
    v, j = cli.pose(fx.paths["smplx_npz"], tmp_path, motion=fx.paths[clip_name])
    assert v.shape == (240, 10475, 3)
    poses = fx.clips["clip_smplx"]["poses"].reshape(-1, 55, 3)
    out_v, out_j = [], []
    for a in range(0, 240, 60):
        rv, rj = bm_ref.bm_forward("smplx", fx.paths["smplx_npz"], poses[a:a + 60], clip["betas"],
                                   clip["trans"][a:a + 60], clip["expression"][a:a + 60], flat_hand_mean=True)  # fmt: skip
        out_v.append(rv)
        out_j.append(rj)
    _compare(f"{clip_name} (240 frames)", v, j, np.concatenate(out_v), np.concatenate(out_j))
