//! Benchmark: evaluate a 1000-frame clip on an SMPL-sized model.
//!
//! `cargo bench --bench eval` uses a synthetic SMPL-sized model (6890
//! vertices, 24 joints, 10 shape components, 207 correctives, up to 4
//! influences); `cargo bench --bench eval -- MODEL.npz` uses a model file
//! (e.g. the fixture the Python reference benchmark evaluates too).
//! Prints the median of several runs, per clip and per frame.

use std::time::Instant;

use bodyport::eval::{evaluate, rodrigues, Batch, Coeffs};

mod common;
use common::{model_from_args, Rng};

fn main() {
    let model = model_from_args();
    let (f, k, s) = (1000, model.n_joints(), model.n_shape_total());
    let mut rng = Rng(7);
    let rotations = (0..f * k)
        .map(|_| rodrigues([rng.next() * 0.5, rng.next() * 0.5, rng.next() * 0.5]))
        .collect();
    let batch = Batch {
        n_frames: f,
        rotations,
        trans: (0..f).map(|i| [i as f64 * 1e-3, 0.0, 0.0]).collect(),
        coeffs: Coeffs::Constant((0..s).map(|_| rng.next()).collect()),
    };
    let _ = evaluate(&model, &batch); // warm-up
    let mut times: Vec<f64> = (0..7)
        .map(|_| {
            let t = Instant::now();
            let out = evaluate(&model, &batch);
            std::hint::black_box(&out.vertices);
            t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let med = times[times.len() / 2];
    println!(
        "bodyport eval: {} ({} vertices, {} joints), {f} frames: median {:.1} ms per clip, {:.3} ms per frame, threads {}",
        model.source().display(),
        model.n_verts(),
        k,
        med * 1e3,
        med * 1e3 / f as f64,
        rayon::current_num_threads()
    );
}
