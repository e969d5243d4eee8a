"""`bodyport fit` against independent references: targets posed by body-models, fitted
clips evaluated again by body-models, the noisy optimum found by
scipy.optimize.least_squares, the bake -> .exr -> fit -> pose round trip, and the
SMPL -> SMPL-X conversion through `bodyport map`.

Tolerances come from tests/tolerances.json (fit_* keys, vertex_m).
"""

from __future__ import annotations

import json
import zlib

import numpy as np
import pytest
import scipy.optimize
import scipy.sparse

import bm_ref
import bodyport_cli as cli
from tolerance import assert_close, tolerance


def _rng(*key):
    return np.random.default_rng(zlib.crc32(repr(key).encode()))


FINGER_WORDS = ("index", "middle", "pinky", "ring", "thumb")


def _plausible(rng, F, K, names):
    """Random poses within plausible joint ranges: ±0.5 rad a body joint, any root rotation;
    finger segments (along ±x in the fixtures) bend up to 0.8 rad about z, spread 0.2
    about y and twist at most 0.1 about their own axis, as fingers do."""
    pose = np.clip(rng.normal(size=(F, K, 3)) * 0.3, -0.5, 0.5)
    for j, n in enumerate(names):
        if any(w in n for w in FINGER_WORDS):
            pose[:, j] = rng.uniform(-1, 1, size=(F, 3)) * np.array([0.1, 0.2, 0.8])
    pose[:, 0] = rng.normal(size=(F, 3)) * 1.0
    return pose


def _fit(model, target, tmp_path, *extra, tag="fit"):
    out = tmp_path / f"{tag}.npz"
    report = tmp_path / f"{tag}.json"
    r = cli.run(["fit", model, "--target", target, "--fps", "30", "-o", out, "--report", report, *extra])
    assert r.returncode == 0, r.stderr
    assert "frame " in r.stderr and "rms" in r.stderr  # the per-frame report on stderr
    with np.load(out) as z:
        clip = {k: z[k] for k in z.files}
    return clip, json.loads(report.read_text())


def _clip_forward(family, path, clip):
    F = clip["poses"].shape[0]
    pose = clip["poses"].reshape(F, -1, 3)
    expr = clip.get("expression")
    if family == "smplx":
        e = np.zeros((F, 10)) if expr is None else expr
        return bm_ref.bm_forward(family, path, pose, clip["betas"], clip["trans"], e)[0]
    return bm_ref.bm_forward(family, path, pose, clip["betas"], clip["trans"])[0]


FAMILIES = [
    ("smpl_npz", "smpl", 10, "clip_smplh"),
    ("smplh_npz", "smplh", 16, "clip_smplh"),
    ("smplx_npz", "smplx", 10, "clip_smplx"),
    ("mano_pkl", "mano", 10, None),
]


@pytest.mark.parametrize("name,family,n_betas,clip_name", FAMILIES)
def test_noise_free_targets_are_fitted_within_tolerance(bodyport, fx, tmp_path, name, family, n_betas, clip_name):
    """Random β, clip poses and random plausible poses: every frame within vertex_m."""
    rng = _rng("fit", name)
    K = len(fx.models[name].parents)
    frames = []
    if clip_name is not None:
        poses = fx.clips[clip_name]["poses"].reshape(-1, fx.clips[clip_name]["poses"].shape[1] // 3, 3)
        idx = [0, 4, 8]  # a warm-started run of clip frames
        if family == "smpl":
            p = np.zeros((3, K, 3))
            p[:, :22] = poses[idx, :22]
        else:
            p = poses[idx, :K]
        frames.append(p)
    frames.append(_plausible(rng, 3, K, fx.models[name].joint_names))
    pose = np.concatenate(frames)
    F = pose.shape[0]
    betas = np.clip(rng.normal(size=n_betas), -2.5, 2.5)
    trans = rng.normal(size=(F, 3)) * 0.3
    expr = rng.normal(size=(F, 10)) * 0.8 if family == "smplx" else None
    if family == "smplx":
        target = bm_ref.bm_forward(family, fx.paths[name], pose, betas, trans, expr)[0]
    else:
        target = bm_ref.bm_forward(family, fx.paths[name], pose, betas, trans)[0]
    tpath = tmp_path / "target.npy"
    np.save(tpath, target)  # float64: the exact targets
    clip, report = _fit(fx.paths[name], tpath, tmp_path)
    assert clip["poses"].shape == (F, 3 * K)
    assert str(clip["surface_model_type"]) == family
    if family == "smplx":
        assert clip["expression"].shape == (F, 10)
    assert len(report["frames"]) == F
    # The fitted clip, evaluated by body-models, reproduces every target frame.
    v = _clip_forward(family, fx.paths[name], clip)
    for f in range(F):
        assert_close(v[f], target[f], f"{name} frame {f}")
    assert max(fr["max_m"] for fr in report["frames"]) <= tolerance("vertex_m")


def _finger_axis(name):
    """Direction of a finger segment in its parent's frame at rest (the fixtures' fingers
    point along FINGER_DIR, mirrored in x for the right hand)."""
    from fixtures import FINGER_DIR

    word = next(w for w in FINGER_WORDS if w in name)
    d = np.array(FINGER_DIR[word], dtype=np.float64)
    if name.startswith("right"):
        d[0] = -d[0]
    return d / np.linalg.norm(d)


@pytest.mark.xfail(
    strict=True,
    reason="issue 13: a finger twisted 0.8-1.5 rad about its own axis still stops in a local "
    "minimum 1-7 mm off from the cold start (a second start with every part's own twist did "
    "not help); strict, so the test reports when it starts passing",
)
@pytest.mark.parametrize("name,family,n_betas", [("smplh_npz", "smplh", 16), ("smplx_npz", "smplx", 10)])
def test_large_finger_twists_are_fitted_from_a_cold_start(bodyport, fx, tmp_path, name, family, n_betas):
    """Every finger segment twisted 0.8-1.5 rad about its own axis (with a bend): frames far
    apart, so each starts cold; every frame within vertex_m."""
    rng = _rng("twist", name)
    names = fx.models[name].joint_names
    K = len(names)
    F = 4
    pose = _plausible(rng, F, K, names)
    for j, n in enumerate(names):
        if any(w in n for w in FINGER_WORDS):
            a = rng.uniform(0.8, 1.5, size=F) * rng.choice([-1.0, 1.0], size=F)
            bend = rng.uniform(-0.5, 0.5, size=F)
            pose[:, j] = a[:, None] * _finger_axis(n)[None] + bend[:, None] * np.array([0.0, 0.0, 1.0])
    betas = np.clip(rng.normal(size=n_betas), -2.0, 2.0)
    trans = rng.normal(size=(F, 3)) * 0.3
    expr = rng.normal(size=(F, 10)) * 0.5 if family == "smplx" else None
    target = bm_ref.bm_forward(family, fx.paths[name], pose, betas, trans, expr)[0]
    tpath = tmp_path / "twist.npy"
    np.save(tpath, target)
    clip, report = _fit(fx.paths[name], tpath, tmp_path)
    v = _clip_forward(family, fx.paths[name], clip)
    worst = [float(np.abs(v[f] - target[f]).max()) for f in range(F)]
    print("largest vertex error per frame (m):", worst)
    for f in range(F):
        assert_close(v[f], target[f], f"{name} twisted fingers, frame {f}")


def _smpl_forward_batch(path, x, n_betas):
    """Vertices (B, V, 3) of parameter rows x (B, 72 + 3 + n_betas) through body-models."""
    model = bm_ref.bm_model("smpl", str(path), True)
    pose = x[:, :72].reshape(-1, 24, 3)
    return np.asarray(
        model.forward_vertices(
            pose[:, 1:24],
            shape=x[:, 75 : 75 + n_betas],
            pelvis_rotation=pose[:, 0],
            global_translation=x[:, 72:75],
        ),
        dtype=np.float64,
    )


def test_noisy_target_reaches_the_least_squares_optimum(bodyport, fx, tmp_path):
    """2 mm noise: the fit is as close to the clean mesh as scipy's optimum (×1.1), ≤ 1 mm RMS."""
    name = "smpl_npz"
    path = fx.paths[name]
    rng = _rng("noise")
    nb = 10
    pose = _plausible(rng, 1, 24, fx.models[name].joint_names)
    betas = np.clip(rng.normal(size=nb), -2, 2)
    trans = rng.normal(size=(1, 3)) * 0.3
    x_true = np.concatenate([pose.reshape(-1), trans[0], betas])
    clean = _smpl_forward_batch(path, x_true[None], nb)[0]
    noisy = clean + rng.normal(size=clean.shape) * 0.002
    tpath = tmp_path / "noisy.npy"
    np.save(tpath, noisy[None])
    clip, _ = _fit(path, tpath, tmp_path, "--num-betas", "10")
    fitted = _clip_forward("smpl", path, clip)[0]

    # The optimum of the same problem, by scipy from the true parameters, with a
    # batched central-difference Jacobian of the body-models forward pass.
    def residual(x):
        return (_smpl_forward_batch(path, x[None], nb)[0] - noisy).ravel()

    def jac(x):
        h = 1e-6
        xs = np.repeat(x[None], 2 * x.size, 0)
        xs[np.arange(x.size), np.arange(x.size)] += h
        xs[x.size + np.arange(x.size), np.arange(x.size)] -= h
        v = _smpl_forward_batch(path, xs, nb).reshape(2 * x.size, -1)
        return ((v[: x.size] - v[x.size :]) / (2 * h)).T

    opt = scipy.optimize.least_squares(residual, x_true, jac=jac, method="lm", xtol=1e-12, ftol=1e-12)  # not a tolerance: solver stopping rule
    optimum = _smpl_forward_batch(path, opt.x[None], nb)[0]

    def rms(v):
        return float(np.sqrt(np.mean(np.sum((v - clean) ** 2, axis=1))))

    d_fit, d_opt = rms(fitted), rms(optimum)
    print(f"distance to the clean mesh: fit {d_fit * 1e3:.4f} mm, scipy optimum {d_opt * 1e3:.4f} mm")
    assert d_fit <= tolerance("fit_noise_optimum_ratio") * d_opt, (d_fit, d_opt)
    assert d_fit <= tolerance("fit_noise_rms_m"), d_fit


def test_bake_exr_fit_pose_round_trip(bodyport, fx, tmp_path):
    """bake -> .exr -> fit -> pose equals the bake within f32 precision."""
    model, clip = fx.paths["smpl_npz"], fx.paths["clip_smplh"]
    exr = tmp_path / "walk.exr"
    r = cli.run(["bake", model, "--motion", clip, "--fps", "30", "--frames", "0:5", "-o", exr])
    assert r.returncode == 0, r.stderr
    baked = tmp_path / "baked.npy"
    r = cli.run(["pose", model, "--motion", clip, "--fps", "30", "--frames", "0:5", "-o", baked])
    assert r.returncode == 0, r.stderr
    out = tmp_path / "fit.npz"
    r = cli.run(["fit", model, "--target", exr, "-o", out])  # the rate comes from the sidecar
    assert r.returncode == 0, r.stderr
    with np.load(out) as z:
        assert float(z["mocap_framerate"]) == 30.0
    again = tmp_path / "again.npy"
    r = cli.run(["pose", model, "--motion", out, "-o", again])
    assert r.returncode == 0, r.stderr
    assert_close(np.load(again), np.load(baked), "bake -> fit -> pose", key="fit_f32_roundtrip_m")


def _surface_distance(points, verts, faces, n=6):
    """Distance of each point to a triangle surface, through a dense sampling (upper bound)."""
    from scipy.spatial import cKDTree

    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    keep = (u + v) <= 1
    u, v = u[keep], v[keep]
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    samples = (a[:, None] * (1 - u - v)[None, :, None] + b[:, None] * u[None, :, None] + c[:, None] * v[None, :, None])
    d, _ = cKDTree(samples.reshape(-1, 3)).query(points)
    return d


def test_smpl_clip_converted_to_smplx_through_a_map(bodyport, fx, tmp_path):
    """SMPL frames -> `bodyport map` -> SMPL-X clip whose mesh lies on the SMPL surface."""
    smpl, smplx = fx.paths["smpl_npz"], fx.paths["smplx_npz"]
    mpath = tmp_path / "smpl_to_smplx.npz"
    r = cli.run(["map", smpl, smplx, "-o", mpath])
    assert r.returncode == 0, r.stderr
    assert "projection distance" in r.stderr
    m = scipy.sparse.load_npz(mpath)  # the documented layout is scipy's
    assert m.shape == (10475, 6890)
    assert np.allclose(m.sum(axis=1), 1.0)
    seq = tmp_path / "seq.npy"
    r = cli.run(["pose", smpl, "--motion", fx.paths["clip_smplh"], "--frames", "0:24:8", "-o", seq])
    assert r.returncode == 0, r.stderr
    clip, report = _fit(smplx, seq, tmp_path, "--map", mpath, tag="smplx")
    assert clip["poses"].shape == (3, 165)
    print("conversion residual (to the mapped target):", report["max_m"], report["rms_m"])
    v = _clip_forward("smplx", smplx, clip)
    src = np.load(seq).astype(np.float64)
    faces = fx.models["smpl_npz"].faces
    d = np.concatenate([_surface_distance(v[f], src[f], faces) for f in range(3)])
    print(f"SMPL-X vertices to the SMPL surface: median {np.median(d) * 1e3:.2f} mm, "
          f"95% {np.quantile(d, 0.95) * 1e3:.2f} mm, max {d.max() * 1e3:.2f} mm")  # fmt: skip
    assert np.quantile(d, 0.95) <= tolerance("fit_map_surface_p95_m")
    assert report["rms_m"] <= tolerance("fit_map_residual_rms_m")


def test_map_of_the_wrong_size_names_both_shapes(bodyport, fx, tmp_path):
    """A map built for other models is refused before anything is written."""
    mpath = tmp_path / "mano_to_smpl.npz"
    r = cli.run(["map", fx.paths["mano_pkl"], fx.paths["smpl_npz"], "-o", mpath])
    assert r.returncode == 0, r.stderr
    seq = tmp_path / "seq.npy"
    r = cli.run(["pose", fx.paths["smpl_npz"], "-o", seq])
    assert r.returncode == 0, r.stderr
    out = tmp_path / "clip.npz"
    r = cli.run(["fit", fx.paths["smplx_npz"], "--target", seq, "--map", mpath, "-o", out])
    assert r.returncode != 0
    assert "(6890, 778)" in r.stderr and "(10475, 6890)" in r.stderr, r.stderr
    assert not out.exists()


def test_per_frame_betas_clip_is_read_by_pose_bake_and_export(bodyport, fx, tmp_path):
    """`fit --shape per-frame` writes betas (F, N); `pose` evaluates each frame with its own
    β (joints included) as body-models does, `bake` round-trips through `fit`, `export`
    warns that one rest shape is baked."""
    name, path = "smpl_npz", fx.paths["smpl_npz"]
    rng = _rng("per-frame betas")
    F, nb = 3, 10
    pose = _plausible(rng, F, 24, fx.models[name].joint_names)
    betas = np.clip(rng.normal(size=(F, nb)) * 1.5, -2.5, 2.5)  # a different body per frame
    trans = rng.normal(size=(F, 3)) * 0.3
    target = bm_ref.bm_forward("smpl", path, pose, betas, trans)[0]
    tpath = tmp_path / "bodies.npy"
    np.save(tpath, target)
    clip, _ = _fit(path, tpath, tmp_path, "--shape", "per-frame", "--num-betas", str(nb))
    assert clip["betas"].shape == (F, nb)
    cpath = tmp_path / "fit.npz"
    # pose: every frame with its own β, against body-models with the clip's per-frame β.
    out = tmp_path / "posed.npy"
    r = cli.run(["pose", path, "--motion", cpath, "-o", out])
    assert r.returncode == 0, r.stderr
    posed = np.load(out).astype(np.float64)
    ref = bm_ref.bm_forward("smpl", path, clip["poses"].reshape(F, 24, 3), clip["betas"], clip["trans"])[0]
    assert_close(posed, ref, "pose of a per-frame-β clip vs body-models", key="fit_f32_roundtrip_m")
    assert_close(posed, target, "pose of a per-frame-β clip vs the targets", key="fit_f32_roundtrip_m")
    # The joints move with β: the skeleton of frame 0's β would miss the other frames.
    one = bm_ref.bm_forward("smpl", path, clip["poses"].reshape(F, 24, 3), clip["betas"][0], clip["trans"])[0]
    assert np.abs(one[1:] - posed[1:]).max() > 100 * tolerance("fit_f32_roundtrip_m")
    # bake: the texture holds every frame's own shape (read back through fit).
    exr = tmp_path / "bodies.exr"
    r = cli.run(["bake", path, "--motion", cpath, "-o", exr])
    assert r.returncode == 0, r.stderr
    back = tmp_path / "back.npz"
    r = cli.run(["fit", path, "--target", exr, "--shape", "per-frame", "--num-betas", str(nb), "-o", back])
    assert r.returncode == 0, r.stderr
    again = tmp_path / "again.npy"
    r = cli.run(["pose", path, "--motion", back, "-o", again])
    assert r.returncode == 0, r.stderr
    assert_close(np.load(again), posed, "bake -> fit -> pose, per-frame β", key="fit_f32_roundtrip_m")
    # export: readable; one rest shape, said so.
    glb = tmp_path / "bodies.glb"
    r = cli.run(["export", path, "--motion", cpath, "-o", glb])
    assert r.returncode == 0, r.stderr
    assert "β varies per frame" in r.stderr, r.stderr
    assert glb.is_file()
