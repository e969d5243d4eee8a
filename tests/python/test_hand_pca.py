"""Hand PCA coefficients (smplx `use_pca`): `--left-hand-pca` / `--right-hand-pca`
give the same body as the full finger rotations coeffs · components[:n]
computed here from the file, with and without the model's hand mean."""

from __future__ import annotations

import numpy as np
import pytest

import bodyport_cli as cli
from tolerance import assert_close, tolerance

# family key, joints, first left / right finger joint
CASES = [("smplh_npz", 52, 22, 37), ("smplx_npz", 55, 25, 40)]


@pytest.mark.parametrize("key,k,left,right", CASES)
@pytest.mark.parametrize("hand_mean", ["none", "model"])
def test_pca_coefficients_equal_their_full_finger_pose(bodyport, fx, tmp_path, key, k, left, right, hand_mean):
    path = fx.paths[key]
    z = np.load(path, allow_pickle=False) if key != "smplx_npz" else np.load(path, allow_pickle=True)
    rng = np.random.default_rng(11)
    cl, cr = rng.normal(size=6), rng.normal(size=12)
    full = np.zeros((1, k, 3))
    full[0, 0] = [0.2, -0.1, 0.3]
    full[0, left:left + 15] = (cl @ z["hands_componentsl"][:6]).reshape(15, 3)
    full[0, right:right + 15] = (cr @ z["hands_componentsr"][:12]).reshape(15, 3)
    body = np.zeros((1, k, 3))
    body[0, 0] = full[0, 0]
    v_full, j_full = cli.pose(path, tmp_path, tag="full", pose=full, hand_mean=hand_mean)
    # The PCA options go on the command line; the pose file keeps only the root.
    out = tmp_path / "pca.npy"
    np.save(tmp_path / "body.npy", body)
    proc = cli.run(["pose", path, "--pose", tmp_path / "body.npy", f"--left-hand-pca={cli.numbers(cl)}",
                    f"--right-hand-pca={cli.numbers(cr)}", "--hand-mean", hand_mean, "-o", out])  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert_close(np.load(out).astype(np.float64), v_full, f"{key} hand PCA vs full pose")
    # and the fingers really moved
    v_flat, _ = cli.pose(path, tmp_path, tag="flat", pose=body, hand_mean=hand_mean)
    assert np.abs(v_flat - v_full).max() > tolerance("significant_m")


def test_hand_pca_needs_hand_components(bodyport, fx, tmp_path):
    proc = cli.run(["pose", fx.paths["amass_smplh_model"], "--left-hand-pca=1,2", "-o", tmp_path / "x.npy"])
    assert proc.returncode != 0
    assert "hand PCA" in proc.stderr and "model.npz" in proc.stderr
    assert not (tmp_path / "x.npy").exists()
