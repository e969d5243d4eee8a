//! The eigen-corrective basis (issue 11): a basis export read back with the
//! `gltf` crate, its weights computed by the reference driver
//! (`rig::driver`) from the file's joint rotations and the map, skinned by
//! the glTF rules, reproduces `bodyport pose` within the error the export
//! reports; at full rank within the shared tolerance; the pose-weighted
//! basis beats the plain one on its clip; bad combinations fail clearly.

use crate::common;

use std::path::Path;
use std::process::Command;

use bodyport::rig::driver::Correctives;
use common::skin::{skin_gltf, Trs};
use common::{bin, synth_parts, tolerance, vertex_tolerance, write_smplx_npz, Rng};
use nalgebra::{Quaternion, UnitQuaternion};

// not a tolerance: model size (joints, vertices, shape components) and seeds
const K: usize = 24;
const V: usize = 300;

fn run(args: &[&str]) -> String {
    let o = Command::new(bin()).args(args).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{args:?}: {err}");
    err
}

fn run_fails(args: &[&str]) -> String {
    let o = Command::new(bin()).args(args).output().unwrap();
    assert!(!o.status.success(), "{args:?} should fail");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A smooth clip for the 24-joint model (AMASS layout, 156 values a frame):
/// each joint axis a sinusoid with its own phase and amplitude.
fn write_clip(path: &Path, frames: usize, seed: u64, freq: f64) {
    let mut rng = Rng(seed);
    let phase: Vec<f64> = (0..156)
        .map(|_| rng.range(0.0, std::f64::consts::TAU))
        .collect();
    let amp: Vec<f64> = (0..156).map(|_| rng.range(0.0, 0.7)).collect();
    let mut poses = Vec::with_capacity(frames * 156);
    for f in 0..frames {
        for c in 0..156 {
            poses.push((f as f64 / 30.0 * freq + phase[c]).sin() * amp[c]);
        }
    }
    common::write_amass_clip(path, 156, &poses, &[0.3; 16], 30.0);
}

struct Fixture {
    dir: tempfile::TempDir,
}

impl Fixture {
    fn new() -> Fixture {
        let dir = tempfile::tempdir().unwrap();
        write_smplx_npz(&synth_parts(K, V, 10, 31), &dir.path().join("m.npz"));
        write_clip(&dir.path().join("train.npz"), 90, 4, 2.0);
        write_clip(&dir.path().join("other.npz"), 60, 9, 3.0);
        Fixture { dir }
    }
    fn p(&self, name: &str) -> String {
        self.dir.path().join(name).to_str().unwrap().to_string()
    }
}

fn read_npy(path: &str) -> Vec<f64> {
    match bodyport::model::npy::read_npy(Path::new(path))
        .unwrap()
        .data
    {
        bodyport::model::ArrayData::Float(v) => v,
        _ => unreachable!(),
    }
}

/// The map of a glb.
fn map_of(bytes: &[u8]) -> serde_json::Value {
    let g = gltf::Gltf::from_slice(bytes).unwrap();
    let mesh = g.document.meshes().next().unwrap();
    let extras: serde_json::Value =
        serde_json::from_str(mesh.extras().as_ref().unwrap().get()).unwrap();
    extras["bodyport"].clone()
}

/// The morph weights the reference driver computes from the joint nodes'
/// rotations in `trs`, over the file's default weights.
fn driver_weights(map: &serde_json::Value, doc: &gltf::Document, trs: &[Trs]) -> Vec<f32> {
    let nodes: Vec<usize> = map["jointNodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_u64().unwrap() as usize)
        .collect();
    let local: Vec<UnitQuaternion<f64>> = nodes
        .iter()
        .map(|&n| {
            let r = trs[n].1;
            UnitQuaternion::from_quaternion(Quaternion::new(
                r[3] as f64,
                r[0] as f64,
                r[1] as f64,
                r[2] as f64,
            ))
        })
        .collect();
    let mesh = doc.meshes().next().unwrap();
    let n_targets = mesh.primitives().next().unwrap().morph_targets().count();
    let mut w = vec![0.0f32; n_targets];
    for (t, x) in Correctives::from_map(map).unwrap().weights(&local) {
        w[t] = x as f32;
    }
    w
}

/// Largest per-vertex distance between two (V·3) position lists.
fn max_distance(a: &[f64], b: &[f64]) -> f64 {
    a.chunks_exact(3)
        .zip(b.chunks_exact(3))
        .map(|(x, y)| {
            ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max)
}

/// Export posed in frame `frame` of `clip` with `extra`, skin it with the
/// driver's weights; returns (distance from `pose`, reported max error, map).
fn posed_case(
    fx: &Fixture,
    clip: &str,
    frame: usize,
    extra: &[&str],
    tag: &str,
) -> (f64, f64, serde_json::Value) {
    let (m, c) = (fx.p("m.npz"), fx.p(clip));
    let glb = fx.p(&format!("{tag}.glb"));
    let f = frame.to_string();
    let mut args = vec![
        "export",
        &m,
        "--motion",
        &c,
        "--frame",
        &f,
        "--world-up",
        "y",
        "-o",
        &glb,
    ];
    args.extend_from_slice(extra);
    let report = run(&args);
    let reference = fx.p(&format!("{tag}.npy"));
    let frames = format!("{frame}:{}", frame + 1);
    run(&[
        "pose", &m, "--motion", &c, "--frames", &frames, "-o", &reference,
    ]);
    let bytes = std::fs::read(&glb).unwrap();
    let map = map_of(&bytes);
    let (skinned, _) = skin_gltf(&bytes, None, &|doc, trs| {
        Some(driver_weights(&map, doc, trs))
    });
    let reported = map["correctives"]["basis"]["error"]["maxMetres"]
        .as_f64()
        .unwrap_or(0.0);
    if map["correctives"]["form"] == "basis" {
        assert!(
            report.contains("corrective basis:"),
            "the export report names the basis: {report}"
        );
    }
    (max_distance(&skinned, &read_npy(&reference)), reported, map)
}

#[test]
fn basis_export_reproduces_pose_within_the_reported_error() {
    let fx = Fixture::new();
    let train = fx.p("train.npz");
    let (d, reported, map) = posed_case(
        &fx,
        "train.npz",
        17,
        &["--corrective-basis", "12", "--basis-poses", &train],
        "b12",
    );
    assert_eq!(map["version"], 3);
    assert_eq!(map["correctives"]["basis"]["rows"], 12);
    assert_eq!(map["correctives"]["basis"]["cols"], 9 * (K - 1));
    assert!(map["correctives"]["targets"].as_array().unwrap().is_empty());
    // the basis is lossy here (its error is above the shared vertex
    // tolerance), so the bound below is a real constraint
    assert!(reported > vertex_tolerance(), "reported {reported}");
    assert!(
        d <= reported + vertex_tolerance(),
        "skinned {d} m from pose, reported {reported} m"
    );
    // and the driver's weights matter: without them the error is far larger
    let bytes = std::fs::read(fx.p("b12.glb")).unwrap();
    let (rest_weights, _) = skin_gltf(&bytes, None, &|doc, _| {
        Some(vec![
            0.0;
            doc.meshes()
                .next()
                .unwrap()
                .primitives()
                .next()
                .unwrap()
                .morph_targets()
                .count()
        ])
    });
    let reference = read_npy(&fx.p("b12.npy"));
    assert!(max_distance(&rest_weights, &reference) > reported + tolerance("significant_m"));
}

#[test]
fn full_rank_basis_reproduces_the_full_correctives() {
    let fx = Fixture::new();
    let (d, reported, map) = posed_case(
        &fx,
        "other.npz",
        11,
        &["--corrective-basis", "10000"],
        "full",
    );
    let rank = map["correctives"]["basis"]["rank"].as_u64().unwrap();
    let set = map["correctives"]["basis"]["error"]["poseSet"]
        .as_str()
        .unwrap();
    assert!(set.starts_with("random"), "the default pose set: {set}");
    assert_eq!(map["correctives"]["basis"]["rows"].as_u64().unwrap(), rank);
    assert!(rank as usize <= 9 * (K - 1));
    assert!(
        reported <= tolerance("f32_corrective_m"),
        "reported {reported}"
    );
    assert!(d <= vertex_tolerance(), "{d}");
    // the per-joint export of the same frame agrees (the comparison can fail: see above)
    let (dj, _, mj) = posed_case(&fx, "other.npz", 11, &[], "joints");
    assert_eq!(mj["correctives"]["form"], "joints");
    assert!(dj <= vertex_tolerance(), "{dj}");
}

#[test]
fn animated_basis_export_writes_the_drivers_weights_in_its_tracks() {
    let fx = Fixture::new();
    let (m, c) = (fx.p("m.npz"), fx.p("other.npz"));
    let glb = fx.p("anim.glb");
    run(&[
        "export",
        &m,
        "--motion",
        &c,
        "--world-up",
        "y",
        "--corrective-basis",
        "20",
        "--basis-poses",
        &c,
        "-o",
        &glb,
    ]);
    let bytes = std::fs::read(&glb).unwrap();
    let map = map_of(&bytes);
    let reference = fx.p("anim.npy");
    run(&["pose", &m, "--motion", &c, "-o", &reference]);
    let reference = read_npy(&reference);
    let reported = map["correctives"]["basis"]["error"]["maxMetres"]
        .as_f64()
        .unwrap();
    let set = map["correctives"]["basis"]["error"]["poseSet"]
        .as_str()
        .unwrap();
    assert!(set.contains("other.npz"), "{set}");
    let n3 = 3 * V;
    for key in [0, 7, 59] {
        // the file's own weight track at this key ...
        let (tracked, _) = skin_gltf(&bytes, Some(key), &|_, _| None);
        // ... equals the driver's weights from the key's rotations
        let (driven, _) = skin_gltf(&bytes, Some(key), &|doc, trs| {
            Some(driver_weights(&map, doc, trs))
        });
        assert!(
            max_distance(&tracked, &driven) <= vertex_tolerance(),
            "key {key}"
        );
        // the error was measured on this clip's frames
        let d = max_distance(&tracked, &reference[key * n3..(key + 1) * n3]);
        assert!(
            d <= reported + vertex_tolerance(),
            "key {key}: {d} > {reported}"
        );
    }
}

#[test]
fn pose_weighting_lowers_the_error_on_its_clip() {
    let fx = Fixture::new();
    let train = fx.p("train.npz");
    let mut worst = [0.0f64; 2];
    for frame in [3, 30, 61, 88] {
        let (plain, _, _) = posed_case(
            &fx,
            "train.npz",
            frame,
            &["--corrective-basis", "8"],
            "plain",
        );
        let (weighted, _, _) = posed_case(
            &fx,
            "train.npz",
            frame,
            &["--corrective-basis", "8", "--basis-poses", &train],
            "weighted",
        );
        worst[0] = worst[0].max(plain);
        worst[1] = worst[1].max(weighted);
    }
    assert!(worst[0] > tolerance("significant_m"), "plain {worst:?}");
    assert!(worst[1] < worst[0] / 2.0, "weighted vs plain {worst:?}");
}

#[test]
fn tolerance_picks_a_basis_that_meets_it() {
    let fx = Fixture::new();
    let train = fx.p("train.npz");
    for tol in ["1mm", "0.0005", "2cm"] {
        let want: bodyport::rig::basis::Length = tol.parse().unwrap();
        let (d, reported, map) = posed_case(
            &fx,
            "train.npz",
            40,
            &["--corrective-tolerance", tol, "--basis-poses", &train],
            "tol",
        );
        assert!(reported <= want.0, "{tol}: {reported}");
        assert!(d <= reported + vertex_tolerance(), "{tol}: {d}");
        let rows = map["correctives"]["basis"]["rows"].as_u64().unwrap();
        assert!((1..=9 * (K as u64 - 1)).contains(&rows), "{rows}");
    }
}

#[test]
fn morph_budget_fits_the_correctives_into_what_is_left() {
    let fx = Fixture::new();
    let (m, glb) = (fx.p("m.npz"), fx.p("budget.glb"));
    let report = run(&[
        "export",
        &m,
        "--shape-morphs",
        "10",
        "--morph-budget",
        "40",
        "-o",
        &glb,
    ]);
    let map = map_of(&std::fs::read(&glb).unwrap());
    assert_eq!(map["correctives"]["basis"]["rows"], 30);
    assert_eq!(map["shape"]["targets"].as_array().unwrap().len(), 10);
    assert!(report.contains("40 morph targets"), "{report}");
    // a budget the per-joint targets fit in keeps them
    run(&["export", &m, "--morph-budget", "1000", "-o", &glb]);
    let map = map_of(&std::fs::read(&glb).unwrap());
    assert_eq!(map["correctives"]["form"], "joints");
}

#[test]
fn bad_combinations_fail_clearly() {
    let fx = Fixture::new();
    let (m, glb) = (fx.p("m.npz"), fx.p("bad.glb"));
    for (args, expect) in [
        (vec!["--corrective-basis", "0"], "--corrective-basis 0"),
        (vec!["--corrective-tolerance=-1mm"], "positive length"),
        (
            vec!["--corrective-basis", "4", "--corrective-tolerance", "1mm"],
            "not both",
        ),
        (
            vec!["--shape-morphs", "10", "--morph-budget", "10"],
            "leaving nothing",
        ),
        (
            vec!["--corrective-basis", "50", "--morph-budget", "20"],
            "does not fit",
        ),
        (
            vec!["--corrective-basis", "5", "--correctives", "left_knee"],
            "every joint",
        ),
    ] {
        let mut a = vec!["export", m.as_str(), "-o", glb.as_str()];
        a.extend(args.iter().copied());
        let err = run_fails(&a);
        assert!(err.contains(expect), "{args:?}: {err}");
        assert!(!Path::new(&glb).exists(), "{args:?} left an output");
    }
    // a model without correctives
    let mut parts = synth_parts(K, V, 10, 31);
    parts.posedirs.iter_mut().for_each(|x| *x = 0.0);
    let flat = fx.p("flat.npz");
    write_smplx_npz(&parts, Path::new(&flat));
    let err = run_fails(&["export", &flat, "--corrective-basis", "4", "-o", &glb]);
    assert!(err.contains("no pose correctives"), "{err}");
}

#[test]
fn info_reports_the_spectrum() {
    let fx = Fixture::new();
    let m = fx.p("m.npz");
    let o = Command::new(bin())
        .args(["info", &m, "--json"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let info: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let sp = &info["corrective_spectrum"];
    let (one, tenth) = (
        sp["components_for_1mm"].as_u64().unwrap(),
        sp["components_for_0_1mm"].as_u64().unwrap(),
    );
    assert!(
        one <= tenth && tenth <= sp["rank"].as_u64().unwrap(),
        "{sp}"
    );
    assert!(sp["no_correctives_max_m"].as_f64().unwrap() > tolerance("significant_m"));
    let text = Command::new(bin()).args(["info", &m]).output().unwrap();
    assert!(String::from_utf8_lossy(&text.stdout).contains("components for max 1 mm"));
}

#[test]
fn usd_export_carries_the_basis_and_its_weights() {
    let fx = Fixture::new();
    let (m, c, usda) = (fx.p("m.npz"), fx.p("other.npz"), fx.p("b.usda"));
    run(&[
        "export",
        &m,
        "--motion",
        &c,
        "--corrective-basis",
        "6",
        "-o",
        &usda,
    ]);
    let text = std::fs::read_to_string(&usda).unwrap();
    assert!(
        text.contains("\"basis 5\""),
        "blend shape kinds name the basis rows"
    );
    assert!(!text.contains("\"corrective "), "no per-joint correctives");
    assert!(text.contains("float[] correctiveBasisMatrix = ["));
    assert!(text.contains("blendShapeWeights.timeSamples"));
}

/// Poses of the fixture's model: every joint from 1 to `moving` - 1 turned
/// by a random rotation vector within ±`amp` rad, the rest at rest.
fn poses(n: usize, moving: usize, amp: f64, seed: u64) -> bodyport::learn::poses::Poses {
    let mut rng = Rng(seed);
    let mut p = bodyport::learn::poses::Poses::new(K);
    for _ in 0..n {
        for j in 0..K {
            let r = if j >= 1 && j < moving {
                [0; 3].map(|_| rng.range(-amp, amp))
            } else {
                [0.0; 3]
            };
            p.rotations.push(bodyport::eval::kernels::rodrigues(r));
        }
    }
    p
}

#[test]
fn the_prior_keeps_joints_the_fitting_clip_leaves_still() {
    use bodyport::rig::basis::{Factorisation, PoseSet, Weighting};
    // not a tolerance: the fitting clip moves joints 1..12 only; held-out
    // poses move every joint; N between the clip's 99 features and all 207
    let (moving, n) = (12, 140);
    let model = common::synth_model(K, V, 10, 31);
    let f = model.n_pose_features();
    let fit = PoseSet::of(&poses(200, moving, 0.6, 1), "fit");
    let held = PoseSet::of(&poses(100, K, 0.4, 2), "held out");
    let prior = PoseSet::default_for(&model);
    let clip_only = Factorisation::new(&model.posedirs, f, Some(Weighting::clip(&fit))).unwrap();
    let mixed = Factorisation::new(
        &model.posedirs,
        f,
        Some(Weighting::with_prior(&fit, &prior)),
    )
    .unwrap();
    let (c, m) = (
        clip_only.measured_error(&model.posedirs, n, &held),
        mixed.measured_error(&model.posedirs, n, &held),
    );
    // without the prior, the joints the clip leaves still get (almost) no
    // components and their correctives are dropped on the held-out poses
    assert!(c.max_m > tolerance("significant_m"), "clip only {c:?}");
    assert!(m.max_m < c.max_m / 2.0, "with prior {m:?}, clip only {c:?}");
    // on the fitting clip itself the prior costs little
    let (cf, mf) = (
        clip_only.measured_error(&model.posedirs, n, &fit),
        mixed.measured_error(&model.posedirs, n, &fit),
    );
    assert!(
        mf.max_m < 2.0 * cf.max_m.max(tolerance("significant_m")),
        "{mf:?} vs {cf:?}"
    );
}

/// Poses in which joints 1 to `moving` - 1 each turn about their own fixed
/// axis (`axes`, seeded): all by one shared angle per frame
/// (`coordinated`), or each by its own; angles within ±`amp` rad.
fn axis_poses(
    n: usize,
    moving: usize,
    amp: f64,
    coordinated: bool,
    seed: u64,
) -> bodyport::learn::poses::Poses {
    let mut axes = Rng(77);
    let axis: Vec<[f64; 3]> = (0..K)
        .map(|_| {
            let a = [0; 3].map(|_| axes.range(-1.0, 1.0));
            let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
            a.map(|x| x / l)
        })
        .collect();
    let mut rng = Rng(seed);
    let mut p = bodyport::learn::poses::Poses::new(K);
    for _ in 0..n {
        let shared = rng.range(-amp, amp);
        for (j, a) in axis.iter().enumerate() {
            let t = if j == 0 || j >= moving {
                0.0
            } else if coordinated {
                shared
            } else {
                rng.range(-amp, amp)
            };
            p.rotations
                .push(bodyport::eval::kernels::rodrigues(a.map(|x| x * t)));
        }
    }
    p
}

#[test]
fn the_per_joint_weighting_leaves_out_the_fitting_clips_coordination() {
    use bodyport::rig::basis::{Factorisation, PoseSet, Weighting};
    // not a tolerance: joints 1..12 move in the fitting clip, all by one
    // shared angle (a coordinated clip), in the held-out poses each by its
    // own; about the same axes both times, so each joint's R − I spans the
    // same two directions (sin θ·K and (1 − cos θ)·K²): N = 2 per moving joint
    let (moving, n) = (12, 22);
    let model = common::synth_model(K, V, 10, 31);
    let f = model.n_pose_features();
    let fit = PoseSet::of(&axis_poses(200, moving, 0.8, true, 1), "fit");
    let held = PoseSet::of(&axis_poses(100, moving, 0.8, false, 2), "held out");
    let prior = PoseSet::default_for(&model);
    let coupled = Weighting::with_prior(&fit, &prior);
    assert!(!coupled.per_joint, "--basis-poses keeps the whole moment");
    let per_joint_w = Weighting {
        per_joint: true,
        ..coupled
    };
    let error = |w: Weighting| {
        Factorisation::new(&model.posedirs, f, Some(w))
            .unwrap()
            .measured_error(&model.posedirs, n, &held)
    };
    let (per_joint, whole) = (error(per_joint_w), error(coupled));
    // the whole moment spends its components on the clip's coordinated
    // motion, which the held-out poses do not share
    assert!(whole.max_m > tolerance("significant_m"), "whole {whole:?}");
    assert!(
        per_joint.max_m < whole.max_m / 2.0,
        "per joint {per_joint:?}, whole moment {whole:?}"
    );
    // full rank stays exact with the per-joint weighting
    let full = Factorisation::new(&model.posedirs, f, Some(per_joint_w)).unwrap();
    let e = full.measured_error(&model.posedirs, full.rank, &held);
    assert!(e.max_m <= tolerance("f32_corrective_m"), "{e:?}");
}

#[test]
fn basis_weighting_per_joint_is_used_recorded_and_reported() {
    let fx = Fixture::new();
    let train = fx.p("train.npz");
    let weighted = ["--corrective-basis", "8", "--basis-poses", &train];
    let (_, _, whole) = posed_case(&fx, "other.npz", 20, &weighted, "whole");
    let mut per = weighted.to_vec();
    per.extend(["--basis-weighting", "per-joint"]);
    let (d, reported, map) = posed_case(&fx, "other.npz", 20, &per, "per_joint");
    let basis = &map["correctives"]["basis"];
    assert_eq!(basis["weighting"], "per-joint", "{basis}");
    assert_eq!(whole["correctives"]["basis"]["weighting"], "clip");
    // the option changes the factorisation (fails if it is ignored)
    let (a, b) = (&basis["matrix"], &whole["correctives"]["basis"]["matrix"]);
    let diff = a
        .as_array()
        .unwrap()
        .iter()
        .zip(b.as_array().unwrap())
        .map(|(x, y)| (x.as_f64().unwrap() - y.as_f64().unwrap()).abs())
        .fold(0.0, f64::max);
    assert!(
        diff > tolerance("significant_m"),
        "matrices differ by {diff}"
    );
    // and the per-joint basis still reproduces pose within what it reports
    assert!(d <= reported + vertex_tolerance(), "{d} > {reported}");
    // the export report names the weighting; the plain basis has none
    let (m, glb) = (fx.p("m.npz"), fx.p("report.glb"));
    let mut args = vec!["export", m.as_str(), "-o", glb.as_str()];
    args.extend(per.iter().copied());
    assert!(run(&args).contains("(per-joint)"));
    let (_, _, plain) = posed_case(&fx, "other.npz", 20, &["--corrective-basis", "8"], "plain");
    assert!(plain["correctives"]["basis"]["weighting"].is_null());
}

#[test]
fn basis_weighting_errors_name_the_option() {
    let fx = Fixture::new();
    let (m, glb, train) = (fx.p("m.npz"), fx.p("bad.glb"), fx.p("train.npz"));
    for (args, expect) in [
        (
            vec![
                "--basis-poses",
                train.as_str(),
                "--basis-weighting",
                "joints",
            ],
            "--basis-weighting",
        ),
        (
            vec!["--corrective-basis", "4", "--basis-weighting", "per-joint"],
            "--basis-weighting: per-joint weights the factorisation by the --basis-poses clips",
        ),
    ] {
        let mut a = vec!["export", m.as_str(), "-o", glb.as_str()];
        a.extend(args.iter().copied());
        let err = run_fails(&a);
        assert!(err.contains(expect), "{args:?}: {err}");
        assert!(!Path::new(&glb).exists(), "{args:?} left an output");
    }
}

#[test]
fn the_minimax_reweighting_lowers_the_max_error_on_its_fitting_poses() {
    use bodyport::rig::basis::{Factorisation, PoseSet, Weighting, MINIMAX_ROUNDS};
    // not a tolerance: N well below the 207 features of the fixture
    let n = 24;
    let model = common::synth_model(K, V, 10, 31);
    let f = model.n_pose_features();
    let fit = PoseSet::of(&poses(150, K, 0.5, 3), "fit");
    let prior = PoseSet::default_for(&model);
    let w = Weighting::with_prior(&fit, &prior);
    let plain = Factorisation::new(&model.posedirs, f, Some(w)).unwrap();
    let (fac, maxes) = Factorisation::minimax(&model.posedirs, f, Some(w), n, &fit).unwrap();
    assert_eq!(maxes.len(), MINIMAX_ROUNDS + 1, "{maxes:?}");
    let (before, after) = (
        plain.measured_error(&model.posedirs, n, &fit),
        fac.measured_error(&model.posedirs, n, &fit),
    );
    // round 0 is the unreweighted basis
    assert!(
        (maxes[0] - before.max_m).abs() <= tolerance("f32_corrective_m"),
        "{maxes:?} vs {before:?}"
    );
    // the reweighting lowers the max (a no-op reweighting keeps it equal)
    assert!(
        after.max_m < before.max_m - tolerance("f32_corrective_m"),
        "reweighted {after:?}, unreweighted {before:?}, rounds {maxes:?}"
    );
    // deterministic: the same inputs give the same basis
    let (again, _) = Factorisation::minimax(&model.posedirs, f, Some(w), n, &fit).unwrap();
    assert_eq!(again.matrix(n), fac.matrix(n));
    for i in 0..n {
        assert_eq!(again.target(i), fac.target(i));
    }
    // vertex weights of 1 are the plain factorisation
    let ones = vec![1.0; model.n_verts()];
    let same = Factorisation::with_rows(&model.posedirs, f, Some(w), Some(&ones)).unwrap();
    let e = same.measured_error(&model.posedirs, n, &fit);
    assert!(
        (e.max_m - before.max_m).abs() <= tolerance("f32_corrective_m"),
        "{e:?} vs {before:?}"
    );
}
