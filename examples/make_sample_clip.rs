//! Write the bundled walking clip for the MakeHuman sample model:
//! `cargo run --example make_sample_clip -- samples/makehuman.npz samples/makehuman_walk.npz`,
//! or with a third argument `reach` the held-out clip the corrective
//! learner is measured on (`samples/makehuman_reach.npz`, see [`reach`]).
//!
//! A procedural gait (no capture data): 4 s at 30 fps, one stride every
//! 1.1 s, walking along +Z at 1.2 m/s. Hips, knees and ankles swing in the
//! sagittal plane, arms counter-swing, pelvis and spine twist a little and
//! the body bobs twice per stride. Poses are axis-angle per joint in the
//! model's joint order (AMASS-like layout: `poses` (T, 3K), `trans` (T, 3),
//! `betas`, `mocap_framerate`). Pure arithmetic: the same bytes every run.

use std::f64::consts::{PI, TAU};
use std::path::PathBuf;

use bodyport::model::npy::NpzWriter;

const FPS: f64 = 30.0;
const SECONDS: f64 = 4.0;
const STRIDE: f64 = 1.1;
const SPEED: f64 = 1.2;

/// Axis-angle (x, y, z) rotations of the joints this gait moves, at phase
/// `p` (radians, 0..2π per stride). The model faces +Z with its left side
/// at +X, so a leg swings forward with a negative rotation about X.
fn gait(p: f64) -> Vec<(&'static str, [f64; 3])> {
    let side = |s: f64| p + if s > 0.0 { 0.0 } else { PI };
    let mut out = Vec::new();
    for s in [1.0, -1.0] {
        let q = side(s);
        let hip = -0.42 * q.sin();
        // The knee bends most in the swing, just after the hip starts forward.
        let knee = 0.08 + 0.55 * (0.5 + 0.5 * (q + 1.3).sin()).powi(2);
        let ankle = 0.18 * (q + 0.6).sin();
        let shoulder = 0.35 * q.sin();
        let thigh: &'static str = if s > 0.0 { "thigh_l" } else { "thigh_r" };
        let calf: &'static str = if s > 0.0 { "calf_l" } else { "calf_r" };
        let foot: &'static str = if s > 0.0 { "foot_l" } else { "foot_r" };
        let upper: &'static str = if s > 0.0 { "upperarm_l" } else { "upperarm_r" };
        let lower: &'static str = if s > 0.0 { "lowerarm_l" } else { "lowerarm_r" };
        out.push((thigh, [hip, 0.0, 0.0]));
        out.push((calf, [knee, 0.0, 0.0]));
        out.push((foot, [ankle, 0.0, 0.0]));
        // Lower the arms from the rest A-pose (about Z), then swing them.
        out.push((upper, [shoulder, 0.0, -0.6 * s]));
        out.push((lower, [-0.15 - 0.1 * (0.5 + 0.5 * q.sin()), 0.0, 0.0]));
    }
    out.push(("pelvis", [0.0, 0.10 * p.sin(), 0.0]));
    out.push(("spine_02", [0.03, -0.08 * p.sin(), 0.0]));
    out.push(("spine_03", [0.0, -0.05 * p.sin(), 0.0]));
    out
}

/// The held-out clip (3 s, 30 fps, standing in place): a squat to a
/// 2 rad knee bend, both arms reaching forward while the hands pronate and
/// supinate by ±1.2 rad about the forearm, the head and chest turning. Not
/// used for training, so it measures the learned correctives on motion
/// they have not seen.
fn reach(p: f64, hand_axis: [[f64; 3]; 2]) -> Vec<(&'static str, [f64; 3])> {
    let squat = 0.5 - 0.5 * p.cos();
    let mut out = Vec::new();
    for (i, s) in [1.0f64, -1.0].into_iter().enumerate() {
        let name = |l: &'static str, r: &'static str| if s > 0.0 { l } else { r };
        out.push((
            name("thigh_l", "thigh_r"),
            [-1.3 * squat, 0.0, 0.1 * s * squat],
        ));
        out.push((name("calf_l", "calf_r"), [2.0 * squat, 0.0, 0.0]));
        out.push((name("foot_l", "foot_r"), [-0.6 * squat, 0.0, 0.0]));
        out.push((name("upperarm_l", "upperarm_r"), [-squat, 0.0, -0.2 * s]));
        out.push((name("lowerarm_l", "lowerarm_r"), [-0.4 * squat, 0.0, 0.0]));
        let twist = 1.2 * (2.0 * p).sin() * s;
        let a = hand_axis[i];
        out.push((
            name("hand_l", "hand_r"),
            [twist * a[0], twist * a[1], twist * a[2]],
        ));
    }
    out.push(("neck_01", [0.0, 0.6 * p.sin(), 0.0]));
    out.push(("spine_02", [0.2 * squat, 0.3 * p.sin(), 0.0]));
    out
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (model, out, held_out) = match args.as_slice() {
        [m, o] => (m, o, false),
        [m, o, kind] if kind == "reach" => (m, o, true),
        _ => anyhow::bail!("usage: make_sample_clip <model.npz> <clip.npz> [reach]"),
    };
    let model = bodyport::model::load(&PathBuf::from(model))?;
    let k = model.n_joints();
    let find = |name: &str| {
        model
            .joint_names
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| anyhow::anyhow!("the model has no joint '{name}'"))
    };
    if held_out {
        // Forearm axes (elbow to wrist) on the rest body.
        let j = bodyport::eval::rest_joints(&model, &vec![0.0; model.n_shape_total()]);
        let mut axes = [[0.0; 3]; 2];
        for (i, (lo, hand)) in [("lowerarm_l", "hand_l"), ("lowerarm_r", "hand_r")]
            .into_iter()
            .enumerate()
        {
            let d = (j[find(hand)?] - j[find(lo)?]).normalize();
            axes[i] = [d.x, d.y, d.z];
        }
        let (seconds, period) = (3.0, 3.0);
        let frames = (seconds * FPS).round() as usize;
        let mut poses = vec![0.0; frames * 3 * k];
        for f in 0..frames {
            let p = TAU * (f as f64 / FPS) / period;
            for (name, r) in reach(p, axes) {
                let jn = find(name)?;
                poses[(f * k + jn) * 3..(f * k + jn) * 3 + 3].copy_from_slice(&r);
            }
        }
        let mut npz = NpzWriter::new();
        npz.add_f64("poses", &[frames, 3 * k], &poses);
        npz.add_f64("trans", &[frames, 3], &vec![0.0; 3 * frames]);
        npz.add_f64(
            "betas",
            &[model.n_shape_total()],
            &vec![0.0; model.n_shape_total()],
        );
        npz.add_f64("mocap_framerate", &[], &[FPS]);
        npz.add_str("gender", &[], &["neutral".to_string()]);
        npz.write(&PathBuf::from(out))?;
        println!("{out}: {frames} frames, {k} joints, {FPS} fps (held-out reach)");
        return Ok(());
    }
    let frames = (SECONDS * FPS).round() as usize;
    let mut poses = vec![0.0; frames * 3 * k];
    let mut trans = vec![0.0; frames * 3];
    for f in 0..frames {
        let t = f as f64 / FPS;
        let p = TAU * t / STRIDE;
        for (name, r) in gait(p) {
            let j = model
                .joint_names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| anyhow::anyhow!("the model has no joint '{name}'"))?;
            poses[(f * k + j) * 3..(f * k + j) * 3 + 3].copy_from_slice(&r);
        }
        trans[3 * f + 1] = 0.015 * (2.0 * p).cos() - 0.015;
        trans[3 * f + 2] = SPEED * t;
    }
    let betas = vec![0.0; model.n_shape_total()];
    let mut npz = NpzWriter::new();
    npz.add_f64("poses", &[frames, 3 * k], &poses);
    npz.add_f64("trans", &[frames, 3], &trans);
    npz.add_f64("betas", &[betas.len()], &betas);
    npz.add_f64("mocap_framerate", &[], &[FPS]);
    npz.add_str("gender", &[], &["neutral".to_string()]);
    npz.write(&PathBuf::from(out))?;
    println!("{out}: {frames} frames, {k} joints, {FPS} fps");
    Ok(())
}
