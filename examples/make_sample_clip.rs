//! Write the bundled walking clip for the MakeHuman sample model:
//! `cargo run --example make_sample_clip -- samples/makehuman.npz samples/makehuman_walk.npz`.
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

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [model, out] = args.as_slice() else {
        anyhow::bail!("usage: make_sample_clip <model.npz> <clip.npz>");
    };
    let model = bodyport::model::load(&PathBuf::from(model))?;
    let k = model.n_joints();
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
