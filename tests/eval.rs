//! The forward pass against an independent, deliberately naive
//! implementation of docs/FORMATS.md §1 written here with dense 4×4 matrices,
//! plus properties that pin each term.

// The reference is written as plain index loops on purpose, to read like the formulas.

use crate::common;

use bodyport::eval::{evaluate, kernels, rodrigues, Batch, Coeffs};
use bodyport::model::BodyModel;
use common::{assert_close, synth_model, tolerance, Rng};
use nalgebra::{Matrix3, Rotation3, Vector3};

type M4 = [[f64; 4]; 4];

fn mul(a: &M4, b: &M4) -> M4 {
    let mut c = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            for k in 0..4 {
                c[i][j] += a[i][k] * b[k][j];
            }
        }
    }
    c
}

fn naive_rot(r: [f64; 3]) -> [[f64; 3]; 3] {
    let th = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if th == 0.0 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let (x, y, z) = (r[0] / th, r[1] / th, r[2] / th);
    let (c, s) = (th.cos(), th.sin());
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

/// Naive M(θ, β): returns (vertices, joints), both flat.
fn naive(
    model: &BodyModel,
    pose: &[[f64; 3]],
    coeffs: &[f64],
    trans: [f64; 3],
) -> (Vec<f64>, Vec<f64>) {
    let v = model.n_verts();
    let k = model.n_joints();
    let n3 = 3 * v;
    let mut shaped = model.v_template.clone();
    for (s, c) in coeffs.iter().enumerate() {
        for i in 0..n3 {
            shaped[i] += c * model.shapedirs[s * n3 + i];
        }
    }
    let reg = model.joint_regressor.to_dense();
    let mut j = vec![[0.0; 3]; k];
    for jk in 0..k {
        for vi in 0..v {
            for c in 0..3 {
                j[jk][c] += reg[jk * v + vi] * shaped[3 * vi + c];
            }
        }
    }
    let rots: Vec<_> = pose.iter().map(|&r| naive_rot(r)).collect();
    let mut posed = shaped.clone();
    if model.n_pose_features() > 0 {
        for jk in 1..k {
            for row in 0..3 {
                for col in 0..3 {
                    let f = rots[jk][row][col] - if row == col { 1.0 } else { 0.0 };
                    let idx = (jk - 1) * 9 + 3 * row + col;
                    for i in 0..n3 {
                        posed[i] += f * model.posedirs[idx * n3 + i];
                    }
                }
            }
        }
    }
    let mut g: Vec<M4> = Vec::new();
    for jk in 0..k {
        let off = match model.parents[jk] {
            None => j[jk],
            Some(p) => [j[jk][0] - j[p][0], j[jk][1] - j[p][1], j[jk][2] - j[p][2]],
        };
        let r = rots[jk];
        let local: M4 = [
            [r[0][0], r[0][1], r[0][2], off[0]],
            [r[1][0], r[1][1], r[1][2], off[1]],
            [r[2][0], r[2][1], r[2][2], off[2]],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let gk = match model.parents[jk] {
            None => local,
            Some(p) => mul(&g[p], &local),
        };
        g.push(gk);
    }
    let a: Vec<M4> = (0..k)
        .map(|jk| {
            let t: M4 = [
                [1.0, 0.0, 0.0, -j[jk][0]],
                [0.0, 1.0, 0.0, -j[jk][1]],
                [0.0, 0.0, 1.0, -j[jk][2]],
                [0.0, 0.0, 0.0, 1.0],
            ];
            mul(&g[jk], &t)
        })
        .collect();
    let w = model.weights.to_dense();
    let mut out = vec![0.0; n3];
    for vi in 0..v {
        let p = [posed[3 * vi], posed[3 * vi + 1], posed[3 * vi + 2], 1.0];
        for jk in 0..k {
            let wt = w[vi * k + jk];
            for r in 0..3 {
                let q: f64 = (0..4).map(|c| a[jk][r][c] * p[c]).sum();
                out[3 * vi + r] += wt * q;
            }
        }
        for c in 0..3 {
            out[3 * vi + c] += trans[c];
        }
    }
    let joints = g
        .iter()
        .flat_map(|m| [m[0][3] + trans[0], m[1][3] + trans[1], m[2][3] + trans[2]])
        .collect();
    (out, joints)
}

fn random_pose(rng: &mut Rng, k: usize, scale: f64) -> Vec<[f64; 3]> {
    (0..k)
        .map(|_| {
            [
                rng.range(-scale, scale),
                rng.range(-scale, scale),
                rng.range(-scale, scale),
            ]
        })
        .collect()
}

fn batch_of(poses: &[Vec<[f64; 3]>], trans: &[[f64; 3]], coeffs: Coeffs) -> Batch {
    Batch {
        n_frames: poses.len(),
        rotations: poses.iter().flatten().map(|&r| rodrigues(r)).collect(),
        trans: trans.to_vec(),
        coeffs,
    }
}

#[test]
fn rodrigues_matches_an_independent_rotation() {
    let mut rng = Rng(1);
    for i in 0..200 {
        let scale = [1e-9, 1e-4, 1.0, 3.1][i % 4];
        let r = [
            rng.range(-scale, scale),
            rng.range(-scale, scale),
            rng.range(-scale, scale),
        ];
        let ours = rodrigues(r);
        let theirs = Rotation3::from_scaled_axis(Vector3::new(r[0], r[1], r[2])).into_inner();
        assert_close(
            ours.as_slice(),
            theirs.as_slice(),
            tolerance("f64_roundoff"),
            "rotation",
        );
    }
}

#[test]
fn pose_features_are_row_major_r_minus_identity_without_the_root() {
    let th: f64 = 0.3;
    let rots = [Matrix3::identity(), rodrigues([0.0, 0.0, th])];
    let mut f = [0.0; 9];
    kernels::pose_features(&rots, &mut f);
    // Rz(θ) - I = [[c-1, -s, 0], [s, c-1, 0], [0, 0, 0]]
    let expect = [
        th.cos() - 1.0,
        -th.sin(),
        0.0,
        th.sin(),
        th.cos() - 1.0,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    assert_close(&f, &expect, tolerance("f64_roundoff"), "features");
}

#[test]
fn forward_pass_matches_naive_reference_on_random_poses() {
    let model = synth_model(24, 300, 10, 7);
    let mut rng = Rng(11);
    let k = model.n_joints();
    for _ in 0..20 {
        let pose = random_pose(&mut rng, k, 1.2);
        let coeffs: Vec<f64> = (0..10).map(|_| rng.range(-3.0, 3.0)).collect();
        let trans = [
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ];
        let posed = evaluate(
            &model,
            &batch_of(
                std::slice::from_ref(&pose),
                &[trans],
                Coeffs::Constant(coeffs.clone()),
            ),
        );
        let (ev, ej) = naive(&model, &pose, &coeffs, trans);
        // Same maths; only the corrective product runs in f32 (see eval).
        assert_close(
            &posed.vertices,
            &ev,
            tolerance("f32_corrective_m"),
            "vertices",
        );
        assert_close(&posed.joints, &ej, tolerance("f64_roundoff"), "joints");
    }
}

#[test]
fn per_frame_coefficients_and_chunking_match_frame_by_frame_evaluation() {
    let model = synth_model(16, 120, 6, 3);
    let mut rng = Rng(5);
    let f = 300; // crosses the GEMM chunk boundary (256)
    let poses: Vec<_> = (0..f).map(|_| random_pose(&mut rng, 16, 0.8)).collect();
    let trans: Vec<_> = (0..f).map(|i| [i as f64 * 0.01, 0.0, -0.5]).collect();
    let coeffs: Vec<f64> = (0..f * 6).map(|_| rng.range(-2.0, 2.0)).collect();
    let all = evaluate(
        &model,
        &batch_of(&poses, &trans, Coeffs::PerFrame(coeffs.clone())),
    );
    let n3 = 3 * model.n_verts();
    for i in [0, 63, 255, 256, 299] {
        let (ev, _) = naive(&model, &poses[i], &coeffs[i * 6..(i + 1) * 6], trans[i]);
        assert_close(
            &all.vertices[i * n3..(i + 1) * n3],
            &ev,
            tolerance("f32_corrective_m"),
            "frame",
        );
    }
}

#[test]
fn rest_pose_with_zero_coefficients_returns_the_template() {
    let model = synth_model(24, 200, 10, 9);
    let pose = vec![[0.0; 3]; 24];
    let posed = evaluate(
        &model,
        &batch_of(&[pose], &[[0.0; 3]], Coeffs::Constant(vec![0.0; 10])),
    );
    assert_close(
        &posed.vertices,
        &model.v_template,
        tolerance("f64_roundoff"),
        "rest vertices",
    );
}

#[test]
fn a_model_without_correctives_evaluates() {
    let mut parts = common::synth_parts(5, 50, 2, 4);
    parts.posedirs.clear();
    let model = BodyModel::new(parts, std::path::Path::new("synthetic")).unwrap();
    assert_eq!(model.n_pose_features(), 0);
    let mut rng = Rng(2);
    let pose = random_pose(&mut rng, 5, 1.0);
    let posed = evaluate(
        &model,
        &batch_of(
            std::slice::from_ref(&pose),
            &[[0.0; 3]],
            Coeffs::Constant(vec![0.5, -1.0]),
        ),
    );
    let (ev, _) = naive(&model, &pose, &[0.5, -1.0], [0.0; 3]);
    assert_close(
        &posed.vertices,
        &ev,
        tolerance("f64_roundoff"),
        "no correctives",
    );
}

/// The same synthetic model three ways: built from parts (component-major
/// f64 bases), and loaded from npz files with f64 and with float32 bases
/// (kept vertex-major as stored). The bases hold float32 values, so all
/// three describe one model: every evaluation and every view must agree
/// bit for bit, whatever the layout and precision the basis is held in.
#[test]
fn a_basis_evaluates_identically_in_every_stored_layout() {
    use bodyport::model::{npy, ArrayData, Entry};
    let mut parts = common::synth_parts(24, 300, 10, 21);
    for x in parts.shapedirs.iter_mut().chain(parts.posedirs.iter_mut()) {
        *x = *x as f32 as f64;
    }
    let built = BodyModel::new(parts.clone(), std::path::Path::new("synthetic")).unwrap();
    let dir = std::env::temp_dir().join(format!("bodyport-eval-layouts-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f64_path = dir.join("f64.npz");
    common::write_smplx_npz(&parts, &f64_path);
    // The same file with the two bases stored as float32.
    let map = npy::read_npz(&f64_path).unwrap();
    let mut w = npy::NpzWriter::new();
    for (key, entry) in &map.entries {
        let Entry::Dense(a) = entry else {
            panic!("{key}: not dense")
        };
        match &a.data {
            ArrayData::Float(v) if key == "shapedirs" || key == "posedirs" => {
                let v32: Vec<f32> = v.iter().map(|&x| x as f32).collect();
                w.add_f32(key, &a.shape, &v32);
            }
            ArrayData::Float(v) => w.add_f64(key, &a.shape, v),
            ArrayData::Int(v) => w.add_i64(key, &a.shape, v),
            ArrayData::Text(_) => panic!("{key}: text"),
        }
    }
    let f32_path = dir.join("f32.npz");
    w.write(&f32_path).unwrap();
    let loaded64 = bodyport::model::load(&f64_path).unwrap();
    let loaded32 = bodyport::model::load(&f32_path).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();

    let mut rng = Rng(8);
    let f = 40;
    let poses: Vec<_> = (0..f).map(|_| random_pose(&mut rng, 24, 0.9)).collect();
    let trans: Vec<_> = (0..f).map(|i| [i as f64 * 0.02, 0.1, -0.3]).collect();
    let constant: Vec<f64> = (0..10)
        .map(|i| if i == 3 { 0.0 } else { rng.range(-2.0, 2.0) })
        .collect();
    let per_frame: Vec<f64> = (0..f * 10).map(|_| rng.range(-2.0, 2.0)).collect();
    for coeffs in [Coeffs::Constant(constant), Coeffs::PerFrame(per_frame)] {
        let want = evaluate(&built, &batch_of(&poses, &trans, coeffs.clone()));
        for (name, m) in [("f64 file", &loaded64), ("float32 file", &loaded32)] {
            let got = evaluate(m, &batch_of(&poses, &trans, coeffs.clone()));
            assert!(got.vertices == want.vertices, "{name}: vertices differ");
            assert!(got.joints == want.joints, "{name}: joints differ");
        }
    }
    for (name, m) in [("f64 file", &loaded64), ("float32 file", &loaded32)] {
        // The component-major f64 views that fitting and rigging read.
        assert!(m.shapedirs == built.shapedirs, "{name}: shapedirs view");
        assert!(m.posedirs == built.posedirs, "{name}: posedirs view");
        assert!(m.parts().posedirs == parts.posedirs, "{name}: parts");
        assert_eq!(m.n_pose_features(), built.n_pose_features());
    }
}

/// The unfused forward pass, frame by frame, from the public kernels: the
/// shaped rest vertices and joints as the evaluation computes them, the
/// float32 corrective product of one frame by matrixmultiply's GEMM (the
/// product the evaluation ran before its correctives were fused with the
/// skinning), then [`kernels::skin_lbs`] on the whole frame.
fn unfused(model: &BodyModel, batch: &Batch) -> Vec<f64> {
    let (v, k, s, p) = (
        model.n_verts(),
        model.n_joints(),
        model.n_shape_total(),
        model.n_pose_features(),
    );
    let n3 = 3 * v;
    let mut out = vec![0.0; batch.n_frames * n3];
    for i in 0..batch.n_frames {
        let mut shaped = vec![0.0; n3];
        match &batch.coeffs {
            Coeffs::Constant(c) => model.shapedirs.blend(&model.v_template, c, &mut shaped),
            Coeffs::PerFrame(c) => {
                shaped.copy_from_slice(&model.v_template);
                kernels::gemm(
                    1,
                    s,
                    n3,
                    &c[i * s..(i + 1) * s],
                    &model.shapedirs,
                    1.0,
                    &mut shaped,
                );
            }
        }
        let joints = kernels::regress_joints(&model.joint_regressor, &shaped);
        let rots = &batch.rotations[i * k..(i + 1) * k];
        let (_, skinning) = kernels::kinematic_chain(&model.parents, rots, &joints);
        let mut feats = vec![0.0; p];
        kernels::pose_features(rots, &mut feats);
        let feats: Vec<f32> = feats.iter().map(|&x| x as f32).collect();
        let (basis, rs, cs) = model.posedirs.f32_view();
        let mut corr = vec![0.0f32; n3];
        // SAFETY: feats is (1, p), corr (1, n3), and the (p, n3) view of the
        // basis by its strides lies within it (f32_view's contract).
        unsafe {
            matrixmultiply::sgemm(
                1,
                p,
                n3,
                1.0,
                feats.as_ptr(),
                p as isize,
                1,
                basis.as_ptr(),
                rs as isize,
                cs as isize,
                0.0,
                corr.as_mut_ptr(),
                n3 as isize,
                1,
            );
        }
        kernels::skin_lbs(
            &model.weights,
            &skinning,
            &shaped,
            &corr,
            batch.trans[i],
            &mut out[i * n3..(i + 1) * n3],
        );
    }
    out
}

/// The fused pass (correctives per block of vertices and group of frames,
/// skinning four frames at a time in vector lanes) gives the unfused
/// per-frame pass's values bit for bit: vertex counts below, at and off
/// the block size (remainders), frame counts off the group (16) and lane
/// (4) sizes, shared and per-frame shapes, and the float32 store.
#[test]
fn fused_correctives_and_skinning_match_the_unfused_pass_bit_for_bit() {
    let mut rng = Rng(31);
    for (v, frames) in [(7, 1), (64, 3), (165, 21), (301, 37)] {
        let model = synth_model(24, v, 10, v as u64);
        let poses: Vec<_> = (0..frames)
            .map(|_| random_pose(&mut rng, 24, 1.0))
            .collect();
        let trans: Vec<_> = (0..frames)
            .map(|i| [0.1 * i as f64, -0.2, rng.range(-1.0, 1.0)])
            .collect();
        let constant: Vec<f64> = (0..10).map(|_| rng.range(-2.0, 2.0)).collect();
        let per_frame: Vec<f64> = (0..frames * 10).map(|_| rng.range(-2.0, 2.0)).collect();
        for coeffs in [Coeffs::Constant(constant), Coeffs::PerFrame(per_frame)] {
            let batch = batch_of(&poses, &trans, coeffs);
            let want = unfused(&model, &batch);
            let got = evaluate(&model, &batch);
            let first = got
                .vertices
                .iter()
                .zip(&want)
                .position(|(a, b)| a.to_bits() != b.to_bits());
            assert_eq!(
                first, None,
                "{v} vertices, {frames} frames: first differing value"
            );
            let mut f32s = Vec::new();
            bodyport::eval::evaluate_chunks_f32(&model, &batch, 5, |first, vs, _| {
                assert_eq!(first, f32s.len() / (3 * v));
                f32s.extend_from_slice(vs);
                Ok(())
            })
            .unwrap();
            let rounded: Vec<f32> = want.iter().map(|&x| x as f32).collect();
            assert!(
                f32s == rounded,
                "{v} vertices, {frames} frames: float32 store"
            );
        }
    }
}

/// The portable skinning of four frames gives the AVX kernel's values bit
/// for bit (the same operations in the same order), with and without
/// correctives, shared and per-lane rest positions, fewer rows than lanes.
#[test]
fn portable_and_vector_skinning_of_four_frames_agree_bit_for_bit() {
    let model = synth_model(24, 50, 0, 4);
    let mut rng = Rng(9);
    let (k, nv) = (24, 50);
    let tq: Vec<kernels::Quad> = (0..k)
        .map(|_| [[0.0; 4]; 12].map(|e| e.map(|_| rng.range(-1.5, 1.5))))
        .collect();
    let trans = [[0.0; 4]; 3].map(|t| t.map(|_| rng.range(-1.0, 1.0)));
    let rests: Vec<Vec<f64>> = (0..4)
        .map(|_| (0..3 * nv).map(|_| rng.range(-1.0, 1.0)).collect())
        .collect();
    let corr: Vec<f32> = (0..3 * nv * kernels::GROUP)
        .map(|_| rng.range(-0.05, 0.05) as f32)
        .collect();
    for shared in [true, false] {
        let shaped: [&[f64]; 4] = if shared {
            [&rests[0]; 4]
        } else {
            [&rests[0], &rests[1], &rests[2], &rests[3]]
        };
        for c in [None, Some((&corr[..], 8))] {
            for rows in [4, 3, 1] {
                let mut a = vec![vec![0.0f64; 3 * nv]; rows];
                let mut b = a.clone();
                let mut ra: Vec<&mut [f64]> = a.iter_mut().map(|r| &mut r[..]).collect();
                let mut rb: Vec<&mut [f64]> = b.iter_mut().map(|r| &mut r[..]).collect();
                kernels::skin_quad(&model.weights, 0, &tq, trans, shaped, c, &mut ra);
                kernels::skin_quad_portable(&model.weights, 0, &tq, trans, shaped, c, &mut rb);
                let same = a
                    .iter()
                    .flatten()
                    .zip(b.iter().flatten())
                    .all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(
                    same,
                    "shared {shared}, correctives {}, {rows} rows",
                    c.is_some()
                );
            }
        }
    }
}

/// The corrective kernel without FMA (CPUs without it) computes each sum
/// as float32 multiplications then additions, in feature order from zero,
/// on every coordinate of the block (7 of them: a remainder past the
/// vector tile of 6); with FMA its values are matrixmultiply's (the fused
/// pass test above).
#[test]
fn the_portable_corrective_kernel_multiplies_then_adds_in_feature_order() {
    let mut rng = Rng(17);
    let (p, w, j0) = (23, 7, 2);
    let (rs, cs) = (1, p); // a (V·3, P) layout as a file stores it
    let basis: Vec<f32> = (0..(j0 + w) * p)
        .map(|_| rng.range(-0.01, 0.01) as f32)
        .collect();
    let feats: Vec<f32> = (0..p * kernels::GROUP)
        .map(|_| rng.range(-1.0, 1.0) as f32)
        .collect();
    let mut got = vec![f32::NAN; w * kernels::GROUP];
    kernels::corrective_group_portable(&feats, p, &basis, (rs, cs), j0, &mut got);
    for jl in 0..w {
        for ii in 0..kernels::GROUP {
            let mut acc = 0.0f32;
            for k in 0..p {
                let term = feats[k * kernels::GROUP + ii] * basis[k * rs + (j0 + jl) * cs];
                acc += term;
            }
            let g = got[jl * kernels::GROUP + ii];
            assert_eq!(g.to_bits(), acc.to_bits(), "coordinate {jl}, frame {ii}");
        }
    }
}
