//! Benchmark: `bodyport fit` on a smooth sequence posed by the model.
//!
//! `cargo bench --bench fit -- MODEL.npz [FRAMES] [fixed|shared]` (the test
//! fixtures: `python tests/python/fixtures.py DIR`); without a model, the
//! synthetic SMPL-sized model. Targets: a walking-like motion (every joint
//! swinging, the root turning and travelling) at 30 fps, random β; the
//! shape is held at the truth (`fixed`, the default) or fitted as one
//! shared β. Prints the median wall time, frames per second, the CPU time
//! per frame (user + system of the process during the fits, from
//! /proc/self/stat, divided by the frames fitted: the figure that depends
//! least on how busy a shared machine is) and the load average.
//! `BODYPORT_BENCH_RUNS` sets the number of runs (3),
//! `BODYPORT_BENCH_EXTRAPOLATION` the warm start's degree
//! (`SeqOptions::extrapolation`) and `BODYPORT_BENCH_STEP_TOL` the step
//! tolerance, to compare settings.

use std::time::Instant;

use bodyport::fit::sequence::{fit_sequence, SeqOptions, ShapeMode};
use bodyport::fit::solver::{self, FrameParams, Points};
use bodyport::model::ShapeKind;

mod common;
use common::{model_from_args, Rng};

fn main() {
    let model = model_from_args();
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let frames: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(120);
    let shared = args.get(2).is_some_and(|a| a == "shared");
    let pts = Points::of_model(&model);
    let (k, s) = (model.n_joints(), model.n_shape_total());
    let mut rng = Rng(3);
    let mut coeffs = vec![0.0; s];
    let beta = model
        .range(ShapeKind::Shape)
        .map(|r| r.start..r.start + r.len.min(10));
    for c in beta.clone().unwrap_or(0..0) {
        coeffs[c] = rng.next();
    }
    let amp: Vec<[f64; 3]> = (0..k)
        .map(|_| [rng.next() * 0.4, rng.next() * 0.4, rng.next() * 0.4])
        .collect();
    let targets: Vec<Vec<f64>> = (0..frames)
        .map(|f| {
            let t = f as f64 / 30.0;
            let ph = 2.0 * std::f64::consts::PI * t;
            let mut p = FrameParams::rest(k, coeffs.clone());
            for (j, a) in amp.iter().enumerate() {
                let w = (ph + j as f64).sin();
                p.theta[j] = [a[0] * w, a[1] * w, a[2] * w];
            }
            p.theta[0] = [0.2 * (0.2 * ph).sin(), 0.5 * t, 0.0];
            p.trans = [0.02 * ph.sin(), 0.0, 1.3 * t];
            solver::evaluate(&pts, &p, None).posed
        })
        .collect();
    let mut opts = SeqOptions {
        shape: if shared {
            ShapeMode::Shared
        } else {
            ShapeMode::Fixed
        },
        beta_cols: beta.map(|r| r.collect()).unwrap_or_default(),
        coeffs: if shared { vec![0.0; s] } else { coeffs.clone() },
        ..Default::default()
    };
    if let Some(x) = std::env::var("BODYPORT_BENCH_EXTRAPOLATION")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        opts.extrapolation = x;
    }
    if let Some(x) = std::env::var("BODYPORT_BENCH_STEP_TOL")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        opts.lm.step_tol = x;
    }
    let mut times = Vec::new();
    let mut cpu = Some(0.0);
    let mut worst = 0.0f64;
    let mut iters = 0.0;
    let runs: usize = std::env::var("BODYPORT_BENCH_RUNS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(3);
    for _ in 0..runs {
        let (t0, c0) = (Instant::now(), cpu_seconds());
        let fit = fit_sequence(&pts, &targets, &opts);
        times.push(t0.elapsed().as_secs_f64());
        cpu = cpu.zip(cpu_seconds().zip(c0)).map(|(s, (b, a))| s + b - a);
        iters = fit.frames.iter().map(|f| f.iterations as f64).sum::<f64>() / frames as f64;
        for (f, t) in fit.frames.iter().zip(&targets) {
            let v = solver::evaluate(&pts, &f.params, None).posed;
            worst = v
                .iter()
                .zip(t)
                .map(|(a, b)| (a - b).abs())
                .fold(worst, f64::max);
        }
    }
    times.sort_by(f64::total_cmp);
    let med = times[times.len() / 2];
    let cpu_ms = cpu.map_or("?".into(), |c| {
        format!("{:.1}", 1e3 * c / (runs * frames) as f64)
    });
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let load: Vec<&str> = load.split_whitespace().take(3).collect();
    println!(
        "fit {frames} frames, {} vertices, {} joints, shape {}, {} threads: median {:.3} s, {:.1} frames/s, {cpu_ms} CPU-ms per frame, {iters:.1} iterations per frame (max vertex error {worst:.1e} m), load average {}",
        model.n_verts(),
        k,
        if shared { "shared" } else { "fixed" },
        rayon::current_num_threads(),
        med,
        frames as f64 / med,
        load.join(" ")
    );
}

/// User + system CPU seconds of this process so far (Linux; `None`
/// elsewhere). Fields 14 and 15 of /proc/self/stat, in clock ticks of
/// 1/100 s (USER_HZ, fixed at 100 on Linux).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name (field 2) is in parentheses and may hold spaces.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // Fields 14 and 15 are the 12th and 13th after field 2.
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}
