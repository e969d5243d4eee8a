"""io/ without Blender: driver expressions, rig maths, rates, the map reader, the CLI locator."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bodyport_blender.io import bodymap, cli, drivers, gltf, rates, rig
from tolerance import tolerance  # noqa: E402  (tests/roundtrip on sys.path: conftest.py)

REPO = Path(__file__).resolve().parents[2]


def _quats(n=50, seed=3):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_driver_expressions_are_r_minus_i_of_the_quaternion():
    for q in _quats():
        w, x, y, z = q
        r = Rotation.from_quat([x, y, z, w]).as_matrix()  # scipy: scalar last, an independent reference
        for row in range(3):
            for col in range(3):
                expr, used = drivers.corrective_expression(row, col)
                assert len(expr.encode()) < drivers.MAX_EXPRESSION
                assert set(used) <= set("wxyz") and all(c in "wxyz*+-2() " for c in expr), expr
                got = drivers.evaluate(expr, {c: v for c, v in zip("wxyz", q) if c in used})
                assert abs(got - (r[row, col] - (row == col))) < tolerance("f64_roundoff")


def test_driver_expression_rejects_an_entry_outside_3x3():
    with pytest.raises(ValueError):
        drivers.corrective_expression(3, 0)


def test_quaternions_and_matrices_agree_with_scipy():
    r = np.random.default_rng(1).normal(size=(40, 3)) * 1.5
    r[0] = 0.0
    q = rig.quat_from_axis_angle(r)
    ref = Rotation.from_rotvec(r).as_quat()[:, [3, 0, 1, 2]]
    assert np.abs(np.abs(np.sum(q * ref, axis=1)) - 1).max() < tolerance("f64_roundoff")
    assert np.abs(rig.matrix_from_quat(q) - Rotation.from_rotvec(r).as_matrix()).max() < tolerance("f64_roundoff")


def test_bone_locations_make_the_chain_skin_at_the_moved_joints():
    """Blender's chain with rest joints J_rest and locations (R − I)·d reproduces the joint
    matrices G_k · T(−J) of the true joints J = J_rest − d (a two-joint chain)."""
    rng = np.random.default_rng(5)
    j_rest = rng.normal(size=(2, 3))
    d = 0.01 * rng.normal(size=(2, 3))
    rots = Rotation.from_rotvec(rng.normal(size=(2, 3))).as_matrix()
    trans = rng.normal(size=3)
    loc = rig.bone_locations(rots, trans, d)
    j = j_rest - d

    def tr(t, r=np.eye(3)):
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = r, t
        return m

    # the model: G0 = [R0 | J0 + trans], G1 = G0 [R1 | J1 − J0]; skinning A = G T(−J)
    g0 = tr(j[0] + trans, rots[0])
    g1 = g0 @ tr(j[1] - j[0], rots[1])
    # Blender: rest offset, then T(loc) R; skinning M · T(−J_rest)
    b0 = tr(j_rest[0]) @ tr(loc[0]) @ tr(np.zeros(3), rots[0])
    b1 = b0 @ tr(j_rest[1] - j_rest[0]) @ tr(loc[1]) @ tr(np.zeros(3), rots[1])
    assert np.abs(g0 @ tr(-j[0]) - b0 @ tr(-j_rest[0])).max() < tolerance("f64_roundoff")
    assert np.abs(g1 @ tr(-j[1]) - b1 @ tr(-j_rest[1])).max() < tolerance("f64_roundoff")


def test_scene_rates_keep_fractional_rates_exact():
    assert rates.scene_rate(30.0) == (30, 1.0)
    assert rates.scene_rate(120.00004577636719) == (120, 1.0)
    fps, base = rates.scene_rate(29.97)
    assert fps == 30 and abs(fps / base - 29.97) < tolerance("f64_roundoff")
    with pytest.raises(ValueError):
        rates.scene_rate(-30)
    t = np.arange(10, dtype=np.float32) / np.float32(29.97)
    assert abs(rates.rate_of_times(t) - 29.97) < tolerance("rate_from_times")


def test_slider_range_holds_every_value_or_refuses():
    assert rig.slider_range([-1.7, 0.2], -2.0, 1.0) == (-2.0, 1.0)
    assert rig.slider_range([3.5, -12 + 4], 0.0, 1.0) == (-8.0, 3.5)
    with pytest.raises(ValueError, match="slider limit"):
        rig.slider_range([11.0])


def test_cli_binary_search_order(tmp_path, monkeypatch):
    fake = tmp_path / "bodyport"
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    monkeypatch.setenv("BODYPORT_BIN", str(fake))
    assert cli.find_binary("/nowhere") == fake
    monkeypatch.delenv("BODYPORT_BIN")
    assert cli.find_binary(str(fake)) == fake
    with pytest.raises(cli.BodyportError, match="preference"):
        cli.find_binary(str(tmp_path / "missing"))
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(cli.BodyportError, match="BODYPORT_BIN"):
        cli.find_binary("")


@pytest.fixture(scope="module")
def sample_glb(tmp_path_factory):
    binary = Path(os.environ.get("BODYPORT_BIN", REPO / "target" / "release" / "bodyport"))
    if not binary.is_file():
        pytest.fail(f"bodyport binary not found at {binary}", pytrace=False)
    out = tmp_path_factory.mktemp("io") / "sample.glb"
    subprocess.run([binary, "export", "--shape-morphs", "3", "-o", out], check=True, capture_output=True)
    return out


def test_map_reads_joint_offsets_and_bind_joints(sample_glb):
    doc = gltf.load(sample_glb)
    m = bodymap.read(doc)
    assert m.version == 3 and m.components("shape") == 3
    k = len(m.joints)
    assert m.bind_joints.shape == (k, 3) and all(t.joint_offsets.shape == (k, 3) for t in m.coeff_targets["shape"])
    # one unit of the first component moves some joint (the sample's tallness component)
    assert np.abs(m.coeff_targets["shape"][0].joint_offsets).max() > tolerance("significant_m")
    back = bodymap.BodyMap.from_json(m.to_json())
    assert np.array_equal(back.joint_delta({"shape": [1, 0, 0]}), m.joint_delta({"shape": [1, 0, 0]}))
    with pytest.raises(ValueError, match="targets for 3"):
        m.joint_delta({"shape": [0, 0, 0, 1]})


def test_map_reader_names_the_file_on_a_non_bodyport_gltf(tmp_path):
    p = tmp_path / "other.gltf"
    p.write_text('{"asset": {"version": "2.0"}, "nodes": [{"mesh": 0, "skin": 0}], "meshes": [{"primitives": [{"attributes": {}}]}]}')
    with pytest.raises(gltf.GltfError, match="other.gltf.*not a bodyport export"):
        bodymap.read(gltf.load(p))


@pytest.fixture(scope="module")
def basis_walk(tmp_path_factory):
    """The sample walking with a 10-target corrective basis: (doc, map, per-frame (K, 4)
    quaternions (w, x, y, z) and (K, 3, 3) rotations from the file's tracks, its weight track)."""
    binary = Path(os.environ.get("BODYPORT_BIN", REPO / "target" / "release" / "bodyport"))
    out = tmp_path_factory.mktemp("basis") / "basis.glb"
    clip = REPO / "samples" / "makehuman_walk.npz"
    subprocess.run([binary, "export", "--motion", clip, "--frames", "0:12", "--corrective-basis", "10", "-o", out],
                   check=True, capture_output=True)  # fmt: skip
    doc = gltf.load(out)
    m = bodymap.read(doc)
    anim = doc.animations()[0]
    joint_nodes = doc.extras()["bodyport"]["jointNodes"]
    n = len(anim["times"])
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, len(m.joints), 1))
    for j, node in enumerate(joint_nodes):
        x, y, z, w = anim["tracks"][(node, "rotation")].T
        quats[:, j] = np.stack([w, x, y, z], axis=1)
    rots = Rotation.from_quat(quats[..., [1, 2, 3, 0]].reshape(-1, 4)).as_matrix().reshape(n, -1, 3, 3)  # scipy: scalar last
    return doc, m, quats, rots, anim["tracks"][(doc.skinned_mesh_node(), "weights")]


def test_map_reads_a_corrective_basis_and_its_weights_follow_the_rotations(basis_walk):
    """A map-version-3 basis file: the add-on reads the basis (no per-joint correctives) and its
    weights w = A f match the file's own weight track (keyed by bodyport's Rust rig)."""
    doc, m, _, rots, weights = basis_walk
    assert m.version == 3 and m.correctives == [] and m.basis is not None
    assert m.basis.matrix.shape == (10, 9 * len(m.basis.feature_joints))
    assert m.basis.error["maxMetres"] > 0.0
    back = bodymap.BodyMap.from_json(m.to_json())
    assert np.array_equal(back.basis.matrix, m.basis.matrix) and back.basis.targets == m.basis.targets
    got = m.basis.weights(rots[0])  # the first frame's weights from the rotation track
    assert np.abs(got).max() > tolerance("significant_m")
    assert np.abs(got - weights[0][m.basis.targets]).max() < tolerance("morph_weight")


def test_basis_driver_network_gives_the_files_weights_in_simple_expressions(basis_walk):
    """The live basis drivers (io.drivers.basis_network), each expression evaluated as written,
    give every frame's weights of the file's track (bodyport's Rust rig); every driver fits
    Blender's expression limit and reads only bone channels or properties driven before it."""
    _, m, quats, _, weights = basis_walk
    net = drivers.basis_network(m.basis.matrix, m.basis.feature_joints)
    seen = set()
    for d in net:
        assert len(d.expression.encode()) < drivers.MAX_EXPRESSION and len(d.variables) <= drivers.MAX_TERMS
        assert set(d.expression) <= set("0123456789.e+-*()vpwxyz"), d.expression
        for _, src in d.variables:
            assert src[0] == "bone" and src[2] in drivers.CHANNEL or src[0] == "prop" and src[1] in seen, (d, src)
        seen.add(d.prop)
    assert sorted(p for p in seen if not isinstance(p, str)) == list(range(len(m.basis.targets)))
    for q, w in zip(quats, weights):
        got = drivers.evaluate_network(net, q)
        assert np.abs(got - w[m.basis.targets]).max() < tolerance("morph_weight")
    assert np.abs(weights).max() > tolerance("significant_m")


def test_basis_weight_range_is_exact_over_every_pose():
    """A basis weight w = A f (f the joints' R − I) never leaves basis_weight_range on random
    rotations, and reaches both ends at basis_extreme_rotations (so the range is not loose)."""
    rng = np.random.default_rng(11)
    n_rows, n_joints, n = 6, 5, 4000
    a = rng.normal(size=(n_rows, 9 * n_joints))
    lo, hi = rig.basis_weight_range(a)
    r = Rotation.random(n * n_joints, random_state=12).as_matrix().reshape(n, n_joints, 3, 3)
    w = (r - np.eye(3)).reshape(n, -1) @ a.T
    scale = np.abs(a).sum(1).max() * 3  # |w| ≤ 3 Σ|A| (|R − I| entries ≤ 2): the roundoff scale
    assert (w <= hi + tolerance("f64_roundoff") * scale).all() and (w >= lo - tolerance("f64_roundoff") * scale).all()
    assert (hi > w.max(0)).any() and (lo < w.min(0)).any(), "random rotations should not reach the bounds"
    for row in range(n_rows):
        for sign, bound in ((1.0, hi[row]), (-1.0, lo[row])):
            rr = rig.basis_extreme_rotations(a, row, sign)
            assert np.abs(rr @ rr.transpose(0, 2, 1) - np.eye(3)).max() < tolerance("f64_roundoff") * 10
            assert np.abs(np.linalg.det(rr) - 1.0).max() < tolerance("f64_roundoff") * 10
            got = (rr - np.eye(3)).reshape(-1) @ a[row]
            assert abs(got - bound) < tolerance("f64_roundoff") * scale, (row, sign, got, bound)


def test_slider_scale_is_the_smallest_power_of_two_within_the_limit():
    for bound, want in ((0.5, 1.0), (10.0, 1.0), (10.5, 2.0), (24.7, 4.0), (80.0, 8.0), (81.0, 16.0)):
        s = rig.slider_scale(bound, 10.0)
        assert s == want, (bound, s)
        assert bound / s <= 10.0 and (s == 1.0 or bound / (s / 2) > 10.0)
