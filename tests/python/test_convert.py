"""`bodyport convert`: every official layout converts to a bodyport model file
that evaluates exactly like the source (float64, same bytes out of `pose`),
keeps the family and names, and converting twice gives the same bytes."""

from __future__ import annotations

import json

import numpy as np
import pytest

import bodyport_cli as cli

CASES = [
    ("smpl_pkl_py2", 24, None),
    ("smpl_pkl_py3", 24, None),
    ("smplh_pkl", 52, None),
    ("smplx_npz", 55, None),
    ("mano_pkl", 16, None),
    ("amass_smplh_model", 52, "amass_dmpls"),
]


@pytest.mark.parametrize("key,k,dmpl", CASES)
def test_converted_model_evaluates_identically(bodyport, fx, tmp_path, key, k, dmpl):
    src = fx.paths[key]
    out = tmp_path / "converted.npz"
    again = tmp_path / "again.npz"
    extra = ["--dmpl", fx.paths[dmpl]] if dmpl else []
    proc = cli.run(["convert", src, *extra, "-o", out])
    assert proc.returncode == 0, proc.stderr
    assert cli.run(["convert", src, *extra, "-o", again]).returncode == 0
    assert out.read_bytes() == again.read_bytes(), "convert is deterministic"

    rng = np.random.default_rng(3)
    pose = rng.normal(scale=0.4, size=(4, k, 3))
    kw = {"pose": pose, "betas": rng.normal(size=5)}
    if dmpl:
        kw["dmpl_coeffs"] = rng.normal(size=8)
    v_src, j_src = cli.pose(src, tmp_path, tag="src", dmpl=fx.paths[dmpl] if dmpl else None, **kw)
    v_out, j_out = cli.pose(out, tmp_path, tag="out", **kw)
    # Same float64 model, same evaluation: bit-identical float32 output.
    assert np.array_equal(v_src, v_out)
    assert np.array_equal(j_src, j_out)

    info_src = json.loads(cli.run(["info", src, "--json"] + (["--dmpl", fx.paths[dmpl]] if dmpl else [])).stdout)
    info_out = json.loads(cli.run(["info", out, "--json"]).stdout)
    for field in ("family", "vertices", "faces", "joints", "joint_names", "parents", "shape_dims",
                  "expression_dims", "dmpl_dims", "corrective_dims", "max_influences", "uvs"):  # fmt: skip
        assert info_src[field] == info_out[field], field
