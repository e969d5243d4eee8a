//! The corrective learner (bodyport::learn): exact recovery of a known
//! basis, the held-out figures of the committed sample (samples/README.md)
//! and its glTF export.

use crate::common;
use common::tolerance;

use std::path::Path;

use bodyport::eval::kernels::Rigid;
use bodyport::eval::rodrigues;
use bodyport::learn::{self, LearnOptions, Poses, Target};
use bodyport::model::BodyModel;
use nalgebra::Vector3;

/// Targets generated from a known basis: LBS of `v + P·f(θ)`.
struct FromBasis<'a> {
    model: &'a BodyModel,
    basis: &'a [f64],
    feats: Vec<f64>,
}

impl Target for FromBasis<'_> {
    fn posed(&self, pose: usize, v: usize, skinning: &[Rigid], shaped: &[f64]) -> Vector3<f64> {
        let p = 9 * (self.model.n_joints() - 1);
        let n3 = 3 * self.model.n_verts();
        let f = &self.feats[pose * p..(pose + 1) * p];
        let mut x = Vector3::new(shaped[3 * v], shaped[3 * v + 1], shaped[3 * v + 2]);
        for (e, &fe) in f.iter().enumerate() {
            for c in 0..3 {
                x[c] += self.basis[e * n3 + 3 * v + c] * fe;
            }
        }
        let mut out = Vector3::zeros();
        for (j, w) in self.model.weights.row(v) {
            out += skinning[j].apply(&x) * w;
        }
        out
    }
}

fn synthetic_without_correctives() -> BodyModel {
    let mut parts = common::synth_parts(6, 300, 2, 7);
    parts.posedirs.clear();
    BodyModel::new(parts, Path::new("synthetic")).unwrap()
}

/// Large random rotations, so every R − I entry varies independently.
fn wide_poses(k: usize, n: usize, seed: u64) -> Poses {
    let mut rng = common::Rng(seed);
    Poses {
        n_joints: k,
        rotations: (0..n * k)
            .map(|_| {
                rodrigues([
                    rng.range(-1.5, 1.5),
                    rng.range(-1.5, 1.5),
                    rng.range(-1.5, 1.5),
                ])
            })
            .collect(),
    }
}

#[test]
fn least_squares_recovers_a_known_corrective_basis() {
    let model = synthetic_without_correctives();
    let (k, v) = (model.n_joints(), model.n_verts());
    let n3 = 3 * v;
    let learned = learn::learned_joints(&model, &[]);
    let sup = learn::supports(&model, &learned);
    assert!(sup.iter().any(|s| s.is_empty()) && sup.iter().any(|s| s.len() >= 2));
    // A random basis on the spatial support only.
    let mut rng = common::Rng(99);
    let mut truth = vec![0.0; 9 * (k - 1) * n3];
    for (vi, s) in sup.iter().enumerate() {
        for &j in s {
            for e in 0..9 {
                for c in 0..3 {
                    truth[(9 * (j - 1) + e) * n3 + 3 * vi + c] = rng.range(-0.02, 0.02);
                }
            }
        }
    }
    let poses = wide_poses(k, 400, 5);
    let skin = learn::pose_skinning(&model, &poses);
    let target = FromBasis {
        model: &model,
        basis: &truth,
        feats: learn::features(&poses),
    };
    let opts = LearnOptions {
        ridge: 0.0,
        min_offset: 0.0,
        ..LearnOptions::default()
    };
    let (fitted, report) = learn::fit(&model, &poses, &skin, &learned, &opts, &target).unwrap();
    assert_eq!(report.poses, 400);
    common::assert_close(
        &fitted,
        &truth,
        tolerance("learn_recovery_m"),
        "fitted basis vs the basis the targets came from",
    );
    // The comparison can fail: a ridge pulls the solution off the truth.
    let ridged = LearnOptions {
        ridge: 1e-2,
        ..opts.clone()
    };
    let (off, _) = learn::fit(&model, &poses, &skin, &learned, &ridged, &target).unwrap();
    let worst = off
        .iter()
        .zip(&truth)
        .fold(0.0f64, |w, (a, b)| w.max((a - b).abs()));
    assert!(
        worst > 1e3 * tolerance("learn_recovery_m"),
        "ridge moved the fit by only {worst}"
    );
}

#[test]
fn a_singular_fit_is_an_error_not_a_panic() {
    // Every pose at rest: all features are zero, the normal equations are
    // singular without a ridge.
    let model = synthetic_without_correctives();
    let k = model.n_joints();
    let poses = Poses {
        n_joints: k,
        rotations: vec![nalgebra::Matrix3::identity(); 10 * k],
    };
    let skin = learn::pose_skinning(&model, &poses);
    let learned = learn::learned_joints(&model, &[]);
    let target = FromBasis {
        model: &model,
        basis: &vec![0.0; 9 * (k - 1) * 3 * model.n_verts()],
        feats: learn::features(&poses),
    };
    let opts = LearnOptions {
        ridge: 0.0,
        min_offset: 0.0,
        ..LearnOptions::default()
    };
    let err = learn::fit(&model, &poses, &skin, &learned, &opts, &target).unwrap_err();
    assert!(err.to_string().contains("singular"), "{err}");
}

fn sample() -> BodyModel {
    bodyport::model::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/makehuman.npz"))
        .unwrap()
}

fn assert_figures(h: &learn::HeldOut, what: &str) {
    let min = tolerance("learn_min_improvement");
    eprintln!("{what}: {h:?}");
    assert!(
        h.max_ratio() >= min,
        "{what}: largest error only {:.2}x closer",
        h.max_ratio()
    );
    assert!(
        h.rms_ratio() >= min,
        "{what}: RMS error only {:.2}x closer",
        h.rms_ratio()
    );
    assert!(
        h.worst_increase <= tolerance("learn_worst_increase_m"),
        "{what}: a vertex got {:.2} mm worse",
        h.worst_increase * 1e3
    );
}

#[test]
fn sample_correctives_bring_held_out_random_poses_closer_to_the_target() {
    let m = sample();
    // Seed + 1 of the training seed: poses the learner never saw.
    let seed = LearnOptions::default().seed + 1;
    let h = learn::held_out(&m, &learn::random_poses(&m, 100, seed));
    assert_figures(&h, "random held-out poses");
}

#[test]
fn sample_correctives_bring_the_held_out_clip_closer_to_the_target() {
    let m = sample();
    let clip = bodyport::motion::read_clip(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/makehuman_reach.npz"),
    )
    .unwrap();
    let h = learn::held_out(&m, &Poses::from_clip(&m, &clip).unwrap());
    assert_figures(&h, "held-out reach clip");
    // Without correctives the same measure shows the LBS error unchanged.
    let mut parts = m.parts().clone();
    parts.posedirs.clear();
    let plain = BodyModel::new(parts, Path::new("plain")).unwrap();
    let h0 = learn::held_out(&plain, &Poses::from_clip(&m, &clip).unwrap());
    assert!((h0.corrected_max - h0.lbs_max).abs() < tolerance("vertex_m"));
}

#[test]
fn sample_export_carries_the_corrective_targets_and_map() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("avatar.glb");
    let o = std::process::Command::new(common::bin())
        .args(["export", "-o"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&out).unwrap();
    assert!(bytes.len() < 12_000_000, "{} bytes", bytes.len());
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let mesh = g.meshes().next().unwrap();
    let n_targets = mesh.primitives().next().unwrap().morph_targets().count();
    let extras: serde_json::Value =
        serde_json::from_str(mesh.extras().as_ref().unwrap().get()).unwrap();
    let names = extras["targetNames"].as_array().unwrap();
    let map = extras["bodyport"]["correctives"]["targets"]
        .as_array()
        .unwrap();
    // 9 targets per joint with learned correctives (samples/README.md).
    assert_eq!(n_targets, 9 * 18);
    assert_eq!(map.len(), n_targets);
    assert!(names.iter().any(|n| n == "lowerarm_l_r01"), "{names:?}");
    assert!(!names
        .iter()
        .any(|n| n.as_str().unwrap().starts_with("index_")));
}

#[test]
fn shrinking_bounds_how_much_worse_than_lbs_any_vertex_gets_on_the_checked_poses() {
    // Learn DQS-targeted correctives on the synthetic model, then shrink
    // them on the same poses: no vertex may end up more than the bound
    // worse than LBS there, and the unshrunk fit does break the bound (so
    // the check can fail).
    let model = synthetic_without_correctives();
    let poses = wide_poses(model.n_joints(), 60, 11);
    let skin = learn::pose_skinning(&model, &poses);
    let target = learn::DqsTarget::new(&model, &skin);
    let learned = learn::learned_joints(&model, &[]);
    let opts = LearnOptions {
        min_offset: 0.0,
        margin: 0.0,
        ..LearnOptions::default()
    };
    let (basis, _) = learn::fit(&model, &poses, &skin, &learned, &opts, &target).unwrap();
    let with = |b: Vec<f64>| with_correctives(&model, b);
    let bound = tolerance("learn_synthetic_margin_m");
    let before = learn::held_out(&with(basis.clone()), &poses);
    assert!(
        before.worst_increase > bound,
        "least squares alone stays within {bound} m: {before:?}"
    );
    let mut shrunk = basis;
    let r = learn::shrink(&model, &mut shrunk, &poses, &skin, &target, bound);
    assert!(r.shrunk > 0, "{r:?}");
    let after = learn::held_out(&with(shrunk), &poses);
    assert!(
        after.worst_increase <= bound + tolerance("vertex_m"),
        "after shrinking: {after:?}"
    );
}

/// The small synthetic rig of the bounded-fit, search and screening tests:
/// 3 joints, 40 vertices, no correctives (the learner makes them).
fn small_rig() -> BodyModel {
    let mut parts = common::synth_parts(3, 40, 2, 7);
    parts.posedirs.clear();
    BodyModel::new(parts, Path::new("synthetic")).unwrap()
}

/// `model` with the learned correctives `posedirs`.
fn with_correctives(model: &BodyModel, posedirs: Vec<f64>) -> BodyModel {
    let mut parts = model.parts().clone();
    parts.posedirs = posedirs;
    BodyModel::new(parts, Path::new("learned")).unwrap()
}

#[test]
fn the_worst_case_aware_fit_stays_within_its_margin_on_every_training_pose() {
    // DQS-targeted correctives on a small synthetic rig with wide rotations:
    // plain least squares overshoots (some vertex ends up more than the
    // margin worse than LBS on a training pose), the bounded fit does not,
    // and it still corrects some of LBS's error. (On the 6-joint,
    // 300-vertex rig of the other tests it ran for over 11 minutes, all of
    // it in the bounded fit's dual coordinate descent: rotations of ±1.5 rad
    // on every joint give each vertex hundreds of nearly parallel cuts from
    // the same 40 poses, and each sweep costs cuts², up to 4000 sweeps a
    // round; this rig has 3 joints and 40 vertices.)
    let model = small_rig();
    let poses = wide_poses(model.n_joints(), 40, 13);
    let skin = learn::pose_skinning(&model, &poses);
    let target = learn::DqsTarget::new(&model, &skin);
    let learned = learn::learned_joints(&model, &[]);
    let margin = tolerance("learn_synthetic_margin_m");
    let plain = LearnOptions {
        min_offset: 0.0,
        margin: 0.0,
        ..LearnOptions::default()
    };
    let bounded = LearnOptions {
        margin,
        ..plain.clone()
    };
    let with = |b: Vec<f64>| with_correctives(&model, b);
    let (ls, _) = learn::fit(&model, &poses, &skin, &learned, &plain, &target).unwrap();
    let before = learn::held_out(&with(ls), &poses);
    assert!(
        before.worst_increase > 2.0 * margin,
        "least squares already stays within the margin: {before:?}"
    );
    let (b, report) = learn::fit(&model, &poses, &skin, &learned, &bounded, &target).unwrap();
    assert!(report.constrained > 0 && report.cuts > 0, "{report:?}");
    let after = learn::held_out(&with(b), &poses);
    eprintln!("least squares: {before:?}\nbounded: {after:?}");
    assert!(
        after.worst_increase <= margin + tolerance("vertex_m"),
        "bounded fit: a vertex got {:.3} mm worse than LBS (margin {:.3} mm)",
        after.worst_increase * 1e3,
        margin * 1e3
    );
    assert!(
        after.rms_ratio() > 1.0,
        "the bounded fit corrects nothing: {after:?}"
    );
}

#[test]
fn the_pose_space_search_finds_poses_that_break_the_bound_and_reduces_the_overshoot() {
    // DQS-targeted correctives on a small synthetic rig from few random
    // poses of its joint box: the bounded fit keeps every training pose
    // within the margin, but other poses of the same box break it badly
    // (so the comparison can fail); the pose-space search finds such poses
    // for the unsearched fit (its first round), and with them the overshoot
    // on a fresh sample of the box drops several times.
    let model = small_rig();
    let train = learn::random_poses(&model, 20, 21);
    let skin = learn::pose_skinning(&model, &train);
    let target = learn::DqsTarget::new(&model, &skin);
    let learned = learn::learned_joints(&model, &[]);
    let margin = tolerance("learn_synthetic_margin_m");
    let plain = LearnOptions {
        min_offset: 0.0,
        margin,
        ..LearnOptions::default()
    };
    let searched = LearnOptions {
        search_rounds: 4,
        ..plain.clone()
    };
    let with = |b: Vec<f64>| with_correctives(&model, b);
    // Fresh poses of the same box, never seen by the fit or the search.
    let check = learn::random_poses(&model, 500, 77);
    let (b0, r0) = learn::fit(&model, &train, &skin, &learned, &plain, &target).unwrap();
    assert_eq!(r0.searched, 0);
    let on_train = learn::held_out(&with(b0.clone()), &train);
    assert!(
        on_train.worst_increase <= margin + tolerance("vertex_m"),
        "bounded fit on its training poses: {on_train:?}"
    );
    let before = learn::held_out(&with(b0), &check);
    assert!(
        before.worst_increase > margin + tolerance("significant_m"),
        "the training poses alone already bound the box: {before:?}"
    );
    let (b1, r1) = learn::fit(&model, &train, &skin, &learned, &searched, &target).unwrap();
    let after = learn::held_out(&with(b1), &check);
    eprintln!("without search: {before:?}\nwith search: {after:?}\n{r1:?}");
    assert!(r1.searched > 0 && r1.search_poses > 0, "{r1:?}");
    let reduction = before.worst_increase / after.worst_increase.max(margin);
    assert!(
        reduction >= tolerance("learn_search_min_reduction"),
        "the search reduced the worst overshoot only {reduction:.2}x: {before:?} -> {after:?}"
    );
    assert!(
        after.corrected_rms < after.lbs_rms,
        "the search removed the correction: {after:?}"
    );
}

#[test]
fn screening_keeps_the_bounded_fit_within_its_margin_on_every_screening_pose() {
    // DQS-targeted correctives on a small synthetic rig from few random
    // poses of its joint box: the bounded fit alone keeps its training
    // poses within the margin but breaks it on the screening poses (so the
    // check can fail); with those poses as constraints (screening) it meets
    // the margin on every one of them, still corrects, and overshoots less
    // on fresh poses of the box it never saw.
    let model = small_rig();
    let train = learn::random_poses(&model, 20, 21);
    let skin = learn::pose_skinning(&model, &train);
    let target = learn::DqsTarget::new(&model, &skin);
    let learned = learn::learned_joints(&model, &[]);
    let margin = tolerance("learn_synthetic_margin_m");
    let plain = LearnOptions {
        min_offset: 0.0,
        margin,
        seed: 21,
        ..LearnOptions::default()
    };
    let screened = LearnOptions {
        n_screen: 150,
        ..plain.clone()
    };
    let with = |b: Vec<f64>| with_correctives(&model, b);
    // The screening poses are seed + 4 of the training seed.
    let screen = learn::random_poses(&model, screened.n_screen, plain.seed + 4);
    let fresh = learn::random_poses(&model, 500, 77);
    let (b0, r0) = learn::fit(&model, &train, &skin, &learned, &plain, &target).unwrap();
    assert_eq!(r0.screen_poses, 0);
    let before = learn::held_out(&with(b0.clone()), &screen);
    assert!(
        before.worst_increase > margin + tolerance("significant_m"),
        "the training poses alone already bound the screening poses: {before:?}"
    );
    let (b1, r1) = learn::fit(&model, &train, &skin, &learned, &screened, &target).unwrap();
    eprintln!("{r1:?}");
    assert!(r1.screen_violating > 0 && r1.screen_added > 0, "{r1:?}");
    let after = learn::held_out(&with(b1.clone()), &screen);
    eprintln!("screening poses without screening: {before:?}\nwith: {after:?}");
    assert!(
        after.worst_increase <= margin + tolerance("vertex_m"),
        "screened fit on its screening poses: {after:?}"
    );
    let on_train = learn::held_out(&with(b1.clone()), &train);
    assert!(
        on_train.worst_increase <= margin + tolerance("vertex_m"),
        "screened fit on its training poses: {on_train:?}"
    );
    let f0 = learn::held_out(&with(b0), &fresh);
    let f1 = learn::held_out(&with(b1), &fresh);
    eprintln!("fresh poses without screening: {f0:?}\nwith: {f1:?}");
    assert!(
        f1.worst_increase < f0.worst_increase,
        "screening did not reduce the overshoot on fresh poses: {f0:?} -> {f1:?}"
    );
    assert!(
        f1.corrected_rms < f1.lbs_rms,
        "screening removed the correction: {f1:?}"
    );
}

#[test]
fn too_many_screening_poses_is_an_error_naming_the_bound_before_any_allocation() {
    // 10¹² screening poses of the sample need petabytes: without the bound
    // the binary aborts on the allocation of their rotations; with it,
    // `--screen` is refused up front, naming N, the memory and the largest
    // N allowed, and no output is written.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("learned.npz");
    let n = "1000000000000";
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/makehuman.npz");
    let o = std::process::Command::new(common::bin())
        .arg("learn-correctives")
        .arg(&model)
        .args(["--random", "1", "--test", "1", "--screen", n, "-o"])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let opts = LearnOptions {
        n_screen: 1,
        ..LearnOptions::default()
    };
    let m = sample();
    let per_pose = learn::screen::bytes_per_pose(m.n_joints(), 9, 0);
    let most = learn::screen::MAX_BYTES / per_pose;
    for needle in [
        "--screen:".to_string(),
        format!("{n} screening poses"),
        "bytes".to_string(),
        format!("limit of {} bytes", learn::screen::MAX_BYTES),
        "at most".to_string(),
    ] {
        assert!(
            err.contains(&needle),
            "message should mention {needle:?}: {err}"
        );
    }
    assert!(!out.exists(), "a partial output was written");
    // The largest N the message names is accepted, one more is not, as a
    // typed error of the setting.
    let most_named: u64 = err
        .split("at most ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no largest N in {err}"));
    assert!(most_named <= most, "{most_named} > {most}");
    let with = |n_screen: u64| LearnOptions {
        n_screen: n_screen as usize,
        ..opts.clone()
    };
    learn::check_screen(&m, &with(most_named)).unwrap();
    match learn::check_screen(&m, &with(most_named + 1)) {
        Err(bodyport::Error::Setting {
            setting: bodyport::error::Setting::Screen,
            ..
        }) => {}
        other => panic!("expected a --screen setting error, got {other:?}"),
    }
}
