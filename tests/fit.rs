//! `bodyport fit`: the analytic Jacobian against finite differences, the
//! cold start, noise-free fits of synthetic models, and bad input through
//! the command line.

use crate::common;

use std::path::Path;
use std::process::Command;

use bodyport::fit::map::{closest_on_triangle, project, VertexMap};
use bodyport::fit::sequence::{fit_sequence, SeqOptions, ShapeMode};
use bodyport::fit::solver::{self, FrameParams, Layout, Points};
use bodyport::fit::target::natural_key;
use bodyport::model::{BodyModel, ShapeKind, ShapeRange};
use common::{bin, synth_parts, tolerance, vertex_tolerance, Rng};

/// A synthetic model with a shape range and an expression-like second
/// range, so every coefficient path is exercised.
fn model(k: usize, v: usize, seed: u64) -> BodyModel {
    let mut parts = synth_parts(k, v, 5, seed);
    parts.shape_ranges = vec![
        ShapeRange {
            kind: ShapeKind::Shape,
            start: 0,
            len: 3,
        },
        ShapeRange {
            kind: ShapeKind::Expression,
            start: 3,
            len: 2,
        },
    ];
    BodyModel::new(parts, Path::new("synthetic")).unwrap()
}

fn random_params(rng: &mut Rng, k: usize, s: usize, amp: f64) -> FrameParams {
    FrameParams {
        theta: (0..k)
            .map(|_| {
                [
                    rng.range(-amp, amp),
                    rng.range(-amp, amp),
                    rng.range(-amp, amp),
                ]
            })
            .collect(),
        trans: [
            rng.range(-0.3, 0.3),
            rng.range(-0.3, 0.3),
            rng.range(-0.3, 0.3),
        ],
        coeffs: (0..s).map(|_| rng.range(-1.0, 1.0)).collect(),
    }
}

/// Parameter vector in the Jacobian's column order, and back.
fn perturb(p: &FrameParams, layout: &Layout, col: usize, h: f64) -> FrameParams {
    let k = p.theta.len();
    let mut q = p.clone();
    if col < 3 * k {
        q.theta[col / 3][col % 3] += h;
    } else if col < 3 * k + 3 {
        q.trans[col - 3 * k] += h;
    } else {
        let ci = col - 3 * k - 3;
        let c = layout
            .frame_coeffs
            .iter()
            .chain(&layout.shared_coeffs)
            .nth(ci)
            .copied()
            .unwrap();
        q.coeffs[c] += h;
    }
    q
}

#[test]
fn jacobian_matches_central_differences() {
    let m = model(7, 60, 3);
    let pts = Points::of_model(&m);
    assert!(!pts.corr_vals.is_empty(), "correctives take part");
    let layout = Layout {
        frame_coeffs: vec![3, 4],
        shared_coeffs: vec![0, 1, 2],
    };
    let mut rng = Rng(11);
    let mut checked = 0;
    for _ in 0..3 {
        let p = random_params(&mut rng, 7, 5, 1.2);
        let jac = solver::jacobian_dense(&pts, &layout, &p);
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for col in 0..jac.ncols() {
            let a = solver::evaluate(&pts, &perturb(&p, &layout, col, h), None).posed;
            let b = solver::evaluate(&pts, &perturb(&p, &layout, col, -h), None).posed;
            for row in 0..jac.nrows() {
                let fd = (a[row] - b[row]) / (2.0 * h);
                let err = (fd - jac[(row, col)]).abs() / (1.0 + fd.abs());
                worst = worst.max(err);
                checked += 1;
            }
        }
        assert!(
            worst <= tolerance("fit_jacobian_fd_rel"),
            "Jacobian vs central differences: worst relative error {worst:e}"
        );
    }
    assert_eq!(checked, 3 * 180 * (3 * 7 + 3 + 5), "entries checked");
}

/// A model whose points hang from one joint and its parent, with
/// correctives only near their joint, as a body's do: most θ columns of a
/// point then take the grouped (moment) path of the normal equations.
fn chain_local_model(k: usize, v: usize, seed: u64) -> BodyModel {
    let mut parts = synth_parts(k, v, 5, seed);
    let mut rng = Rng(seed + 1);
    let mut dense = vec![0.0; v * k];
    let mut near = vec![0usize; v];
    for (vi, nj) in near.iter_mut().enumerate() {
        let j = (rng.uniform() * k as f64) as usize % k;
        *nj = j;
        match parts.parents[j] {
            Some(q) if rng.uniform() < 0.6 => {
                let w = rng.range(0.2, 0.8);
                dense[vi * k + j] = w;
                dense[vi * k + q] = 1.0 - w;
            }
            _ => dense[vi * k + j] = 1.0,
        }
    }
    parts.weights = bodyport::model::SparseRows::from_dense(v, k, &dense);
    // Corrective rows (joint c, feature e) only on points near c or its parent.
    let n3 = 3 * v;
    for c in 1..k {
        for e in 0..9 {
            let row = &mut parts.posedirs[((c - 1) * 9 + e) * n3..((c - 1) * 9 + e + 1) * n3];
            for (vi, nj) in near.iter().enumerate() {
                if *nj != c && parts.parents[c] != Some(*nj) {
                    row[3 * vi..3 * vi + 3].fill(0.0);
                }
            }
        }
    }
    parts.shape_ranges = vec![
        ShapeRange {
            kind: ShapeKind::Shape,
            start: 0,
            len: 3,
        },
        ShapeRange {
            kind: ShapeKind::Expression,
            start: 3,
            len: 2,
        },
    ];
    BodyModel::new(parts, Path::new("synthetic")).unwrap()
}

#[test]
fn normal_equations_equal_the_dense_product() {
    // JᵀWJ and JᵀWr from the grouped accumulation against the dense
    // Jacobian (whose columns the finite-difference test checks), with a
    // robust loss so that the weights differ per point.
    let layout = Layout {
        frame_coeffs: vec![3, 4],
        shared_coeffs: vec![0, 1, 2],
    };
    let mut rng = Rng(17);
    for (name, m) in [
        ("random weights", model(9, 80, 6)),
        ("chain-local weights", chain_local_model(12, 150, 8)),
    ] {
        let pts = Points::of_model(&m);
        let p = random_params(&mut rng, m.n_joints(), 5, 0.9);
        let ev = solver::evaluate(&pts, &p, None);
        let target: Vec<f64> = ev
            .posed
            .iter()
            .map(|x| x + rng.range(-0.05, 0.05))
            .collect();
        let loss = solver::Loss::Cauchy(0.03);
        let ne =
            solver::normal_equations(&pts, &layout, &p, &ev, &target, loss, solver::Active::All);
        let jac = solver::jacobian_dense(&pts, &layout, &p);
        let mut wj = jac.clone();
        let mut wr = nalgebra::DVector::zeros(jac.nrows());
        for i in 0..pts.n() {
            let r: Vec<f64> = (0..3)
                .map(|c| ev.posed[3 * i + c] - target[3 * i + c])
                .collect();
            let (_, w) = loss.eval(r.iter().map(|x| x * x).sum());
            for c in 0..3 {
                wj.row_mut(3 * i + c).scale_mut(w);
                wr[3 * i + c] = w * r[c];
            }
        }
        let h = jac.transpose() * &wj;
        let g = jac.transpose() * &wr;
        let scale = h.abs().max();
        let err_h = (&ne.h - &h).abs().max() / scale;
        let err_g = (&ne.g - &g).abs().max() / g.abs().max();
        let tol = tolerance("fit_normal_rel");
        assert!(
            err_h <= tol && err_g <= tol,
            "{name}: H {err_h:e}, g {err_g:e}"
        );
        // Without the correctives in JᵀWJ the gradient stays exact (the
        // minimum is the same); the matrix is the skinning part alone.
        let approx = solver::normal_equations(
            &pts,
            &layout,
            &p,
            &ev,
            &target,
            loss,
            solver::Active::AllSkinningHessian,
        );
        let err_ga = (&approx.g - &g).abs().max() / g.abs().max();
        assert!(
            err_ga <= tol,
            "{name}: skinning-Hessian gradient {err_ga:e}"
        );
        let differs = (&approx.h - &h).abs().max() / scale;
        assert!(differs > tol, "{name}: the correctives take part in H");
        // The gradient alone (what the solver evaluates at every step
        // while it reuses JᵀWJ) against the dense JᵀWr, and its cost.
        let (c, gs) = solver::gradient(&pts, &layout, &p, &target, loss);
        let err_gs = (&gs - &g).abs().max() / g.abs().max();
        assert!(err_gs <= tol, "{name}: gradient alone {err_gs:e}");
        let c_ref = solver::cost(&ev.posed, &target, loss);
        assert!(
            (c - c_ref).abs() <= tol * c_ref,
            "{name}: cost {c} against {c_ref}"
        );
    }
}

#[test]
fn point_form_evaluates_like_the_forward_pass() {
    let m = model(6, 50, 5);
    let pts = Points::of_model(&m);
    let mut rng = Rng(2);
    let p = random_params(&mut rng, 6, 5, 0.8);
    let ours = solver::evaluate(&pts, &p, None).posed;
    let batch = bodyport::eval::Batch {
        n_frames: 1,
        rotations: p
            .theta
            .iter()
            .map(|&r| bodyport::eval::rodrigues(r))
            .collect(),
        trans: vec![p.trans],
        coeffs: bodyport::eval::Coeffs::Constant(p.coeffs.clone()),
    };
    let reference = bodyport::eval::evaluate(&m, &batch).vertices;
    common::assert_close(&ours, &reference, vertex_tolerance(), "point form vs eval");
}

#[test]
fn kabsch_recovers_a_rigid_motion() {
    let mut rng = Rng(5);
    let src: Vec<nalgebra::Vector3<f64>> = (0..20)
        .map(|_| {
            nalgebra::Vector3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            )
        })
        .collect();
    let r = bodyport::eval::rodrigues([0.4, -1.1, 2.0]);
    let t = nalgebra::Vector3::new(0.1, -0.2, 0.3);
    let dst: Vec<_> = src.iter().map(|p| r * p + t).collect();
    let (r2, t2) = bodyport::fit::init::kabsch(&src, &dst).unwrap();
    let err = (r2 - r).abs().max().max((t2 - t).abs().max());
    assert!(err <= vertex_tolerance(), "Kabsch error {err:e}");
    // Collinear points fix no rotation.
    let line: Vec<_> = (0..5)
        .map(|i| nalgebra::Vector3::new(i as f64, 0.0, 0.0))
        .collect();
    assert!(bodyport::fit::init::kabsch(&line, &line).is_none());
}

/// Posed targets of `m` for `frames` random parameter sets sharing β.
fn targets(pts: &Points<'_>, params: &[FrameParams]) -> Vec<Vec<f64>> {
    params
        .iter()
        .map(|p| solver::evaluate(pts, p, None).posed)
        .collect()
}

fn smooth_sequence(rng: &mut Rng, k: usize, s: usize, n: usize, amp: f64) -> Vec<FrameParams> {
    let a = random_params(rng, k, s, amp);
    let b = random_params(rng, k, s, amp);
    (0..n)
        .map(|f| {
            let t = f as f64 / n.max(2) as f64;
            let mut p = a.clone();
            for j in 0..k {
                for c in 0..3 {
                    p.theta[j][c] = (1.0 - t) * a.theta[j][c] + t * b.theta[j][c];
                }
            }
            for c in 0..3 {
                p.trans[c] = (1.0 - t) * a.trans[c] + t * b.trans[c];
            }
            // β constant; the expression range varies per frame.
            for c in 3..s {
                p.coeffs[c] = (1.0 - t) * a.coeffs[c] + t * b.coeffs[c];
            }
            p
        })
        .collect()
}

fn max_error(pts: &Points<'_>, fits: &[solver::FrameFit], targets: &[Vec<f64>]) -> f64 {
    fits.iter()
        .zip(targets)
        .map(|(f, t)| {
            let v = solver::evaluate(pts, &f.params, None).posed;
            v.iter()
                .zip(t)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max)
}

#[test]
fn noise_free_sequences_are_fitted_exactly_in_every_shape_mode() {
    // A humanoid-free random model: the fit must still find the exact
    // parameters from the Kabsch start and warm starts.
    let m = model(8, 400, 21);
    let pts = Points::of_model(&m);
    let mut rng = Rng(99);
    let truth = smooth_sequence(&mut rng, 8, 5, 12, 0.5);
    let tg = targets(&pts, &truth);
    for mode in [ShapeMode::Shared, ShapeMode::PerFrame, ShapeMode::Fixed] {
        let mut coeffs = vec![0.0; 5];
        if mode == ShapeMode::Fixed {
            coeffs[..3].copy_from_slice(&truth[0].coeffs[..3]);
        }
        let opts = SeqOptions {
            shape: mode,
            beta_cols: vec![0, 1, 2],
            frame_cols: vec![3, 4],
            coeffs,
            chunk: 5,
            ..Default::default()
        };
        let fit = fit_sequence(&pts, &tg, &opts);
        let err = max_error(&pts, &fit.frames, &tg);
        assert!(
            err <= vertex_tolerance(),
            "{mode:?}: max vertex error {err:e}"
        );
        if mode == ShapeMode::Shared {
            let b = &fit.frames[5].params.coeffs[..3];
            common::assert_close(
                b,
                &truth[0].coeffs[..3],
                1e3 * vertex_tolerance(),
                "shared β",
            );
        }
    }
}

#[test]
fn inverse_kinematics_reaches_the_joints() {
    let m = model(8, 300, 4);
    let vf = Points::of_model(&m);
    let jp = Points::joints_of(&vf);
    let mut rng = Rng(7);
    let mut truth = smooth_sequence(&mut rng, 8, 5, 6, 0.4);
    for p in &mut truth {
        p.coeffs[3] = 0.0;
        p.coeffs[4] = 0.0;
    }
    let tg = targets(&jp, &truth);
    let mut coeffs = vec![0.0; 5];
    coeffs[..3].copy_from_slice(&truth[0].coeffs[..3]);
    let opts = SeqOptions {
        shape: ShapeMode::Fixed,
        coeffs,
        ik: true,
        ..Default::default()
    };
    let fit = fit_sequence(&jp, &tg, &opts);
    let err = max_error(&jp, &fit.frames, &tg);
    assert!(err <= vertex_tolerance(), "IK joint error {err:e}");
}

#[test]
fn robust_loss_ignores_an_outlier() {
    let m = model(6, 300, 8);
    let pts = Points::of_model(&m);
    let mut rng = Rng(3);
    let truth = smooth_sequence(&mut rng, 6, 5, 1, 0.4);
    let mut tg = targets(&pts, &truth);
    let clean = tg.clone();
    for i in 0..10 {
        tg[0][3 * i] += 0.5; // ten vertices half a metre off
    }
    let run = |loss| {
        let opts = SeqOptions {
            shape: ShapeMode::Fixed,
            coeffs: truth[0].coeffs.clone(),
            lm: solver::LmOptions {
                loss,
                ..Default::default()
            },
            ..Default::default()
        };
        let fit = fit_sequence(&pts, &tg, &opts);
        max_error(&pts, &fit.frames, &clean)
    };
    let l2 = run(solver::Loss::L2);
    let cauchy = run(solver::Loss::Cauchy(0.01));
    assert!(cauchy < 0.1 * l2, "Cauchy {cauchy:e} vs L2 {l2:e}");
}

#[test]
fn closest_point_regions() {
    let (a, b, c) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
    assert_eq!(
        closest_on_triangle([-1.0, -1.0, 0.5], a, b, c),
        [1.0, 0.0, 0.0]
    );
    assert_eq!(
        closest_on_triangle([0.5, -1.0, 0.0], a, b, c),
        [0.5, 0.5, 0.0]
    );
    let w = closest_on_triangle([0.25, 0.25, 3.0], a, b, c);
    common::assert_close(
        &w,
        &[0.5, 0.25, 0.25],
        common::tolerance("f64_roundoff"),
        "interior",
    );
}

#[test]
fn a_mesh_projected_on_itself_maps_each_vertex_to_itself() {
    let m = model(5, 80, 1);
    let map = project(&m.v_template, &m.v_template, &m.faces).unwrap();
    let d = map.distance.clone().unwrap();
    assert!(
        d.iter().all(|&x| x <= vertex_tolerance()),
        "max {:e}",
        d.iter().cloned().fold(0.0, f64::max)
    );
    let mapped = map.apply(&m.v_template);
    common::assert_close(&mapped, &m.v_template, vertex_tolerance(), "self map");
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("map.npz");
    map.write(&p).unwrap();
    let back = VertexMap::read(&p).unwrap();
    assert_eq!(back.indptr, map.indptr);
    assert_eq!(back.indices, map.indices);
    assert_eq!(back.data, map.data);
}

#[test]
fn natural_order_compares_numbers() {
    let mut v = vec!["f10.obj", "f2.obj", "f1.obj", "g.obj"];
    v.sort_by_key(|s| natural_key(s));
    assert_eq!(v, ["f1.obj", "f2.obj", "f10.obj", "g.obj"]);
}

// ---- command line: bad input ----------------------------------------------------------

fn write_model_file(m: &BodyModel, path: &Path) {
    bodyport::model::bodyfile::write_model(
        m,
        path,
        &bodyport::model::bodyfile::WriteOptions {
            precision: bodyport::model::bodyfile::Precision::F64,
            compress: false,
        },
    )
    .unwrap();
}

fn write_npy(path: &Path, shape: &[usize], data: &[f32]) {
    bodyport::model::npy::write_npy_f32(path, shape, data).unwrap();
}

fn run(args: &[&std::ffi::OsStr]) -> (bool, String) {
    let out = Command::new(bin()).args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_targets_are_refused_with_a_clear_message_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = model(5, 40, 2);
    let mp = d.join("model.npz");
    write_model_file(&m, &mp);
    let out = d.join("clip.npz");
    let os = |s: &str| std::ffi::OsString::from(s);

    // Wrong vertex count: both counts named.
    let wrong = d.join("wrong.npy");
    write_npy(&wrong, &[2, 39, 3], &vec![0.0; 2 * 39 * 3]);
    let (ok, err) = run(&[
        os("fit").as_os_str(),
        mp.as_os_str(),
        os("--target").as_os_str(),
        wrong.as_os_str(),
        os("-o").as_os_str(),
        out.as_os_str(),
    ]);
    assert!(!ok);
    assert!(
        err.contains("40 vertices") && err.contains("39 vertices"),
        "{err}"
    );
    assert!(!out.exists());

    // NaN in frame 1 of 3: the frame is named, nothing written.
    let pts = Points::of_model(&m);
    let good = solver::evaluate(&pts, &FrameParams::rest(5, vec![0.0; 5]), None).posed;
    let mut frames: Vec<f32> = Vec::new();
    for f in 0..3 {
        let mut g: Vec<f32> = good.iter().map(|&x| x as f32).collect();
        if f == 1 {
            g[7] = f32::NAN;
        }
        frames.extend(g);
    }
    let nan = d.join("nan.npy");
    write_npy(&nan, &[3, 40, 3], &frames);
    let report = d.join("r.json");
    let (ok, err) = run(&[
        os("fit").as_os_str(),
        mp.as_os_str(),
        os("--target").as_os_str(),
        nan.as_os_str(),
        os("-o").as_os_str(),
        out.as_os_str(),
        os("--report").as_os_str(),
        report.as_os_str(),
    ]);
    assert!(!ok);
    assert!(err.contains("1 frame(s): 1"), "{err}");
    assert!(!out.exists() && !report.exists());

    // A map whose shape fits neither the model nor the target.
    let target = d.join("ok.npy");
    write_npy(&target, &[1, 40, 3], &frames[..120]);
    let bad_map = VertexMap {
        rows: 30,
        cols: 40,
        indptr: (0..=30).collect(),
        indices: (0..30).collect(),
        data: vec![1.0; 30],
        distance: None,
    };
    let mpath = d.join("map.npz");
    bad_map.write(&mpath).unwrap();
    let (ok, err) = run(&[
        os("fit").as_os_str(),
        mp.as_os_str(),
        os("--target").as_os_str(),
        target.as_os_str(),
        os("--map").as_os_str(),
        mpath.as_os_str(),
        os("-o").as_os_str(),
        out.as_os_str(),
    ]);
    assert!(!ok);
    assert!(
        err.contains("(30, 40)") && err.contains("(40, 40)"),
        "{err}"
    );
    assert!(!out.exists());

    // An empty folder.
    let empty = d.join("empty");
    std::fs::create_dir(&empty).unwrap();
    let (ok, err) = run(&[
        os("fit").as_os_str(),
        mp.as_os_str(),
        os("--target").as_os_str(),
        empty.as_os_str(),
        os("-o").as_os_str(),
        out.as_os_str(),
    ]);
    assert!(!ok);
    assert!(err.contains("no .obj frames"), "{err}");
    assert!(!out.exists());

    // And the good target fits, writing a clip `pose` reads back.
    let (ok, err) = run(&[
        os("fit").as_os_str(),
        mp.as_os_str(),
        os("--target").as_os_str(),
        target.as_os_str(),
        os("--fps").as_os_str(),
        os("30").as_os_str(),
        os("-o").as_os_str(),
        out.as_os_str(),
    ]);
    assert!(ok, "{err}");
    assert!(out.exists());
    let clip = bodyport::motion::read_clip(&out).unwrap();
    assert_eq!((clip.n_frames, clip.n_joints, clip.fps), (1, 5, Some(30.0)));
}

#[test]
fn clips_with_a_beta_per_frame_are_read_and_wrong_row_counts_refused() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, rows: usize| {
        let mut w = bodyport::model::npy::NpzWriter::new();
        w.add_f64("poses", &[3, 15], &[0.0; 45]);
        w.add_f64("trans", &[3, 3], &[0.0; 9]);
        let b: Vec<f64> = (0..rows * 2).map(|i| i as f64 * 0.1).collect();
        w.add_f64("betas", &[rows, 2], &b);
        w.add_f64("mocap_framerate", &[], &[30.0]);
        let p = dir.path().join(name);
        w.write(&p).unwrap();
        p
    };
    let clip = bodyport::motion::read_clip(&write("three.npz", 3)).unwrap();
    assert_eq!(clip.betas, [0.0, 0.1]);
    let (n, rows) = clip.betas_per_frame.clone().expect("per-frame β");
    assert_eq!((n, rows.len()), (2, 6));
    let s = bodyport::motion::sample(&clip, Default::default(), None).unwrap();
    assert_eq!(s.betas_per_frame.as_ref().map(|b| b.1.len()), Some(6));
    // Identical rows stay one β.
    let mut w = bodyport::model::npy::NpzWriter::new();
    w.add_f64("poses", &[3, 15], &[0.0; 45]);
    w.add_f64("trans", &[3, 3], &[0.0; 9]);
    w.add_f64("betas", &[3, 2], &[0.5, 1.0, 0.5, 1.0, 0.5, 1.0]);
    let same = dir.path().join("same.npz");
    w.write(&same).unwrap();
    let c = bodyport::motion::read_clip(&same).unwrap();
    assert!(c.betas_per_frame.is_none() && c.betas == [0.5, 1.0]);
    // Differing rows that are not one per frame: refused, naming the key.
    let err = bodyport::motion::read_clip(&write("two.npz", 2))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("betas") && err.contains("one row per pose frame (T = 3)"),
        "{err}"
    );
}
