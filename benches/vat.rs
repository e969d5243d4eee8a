//! Benchmark: bake a 1000-frame clip of an SMPL-sized model into a
//! vertex-animation texture on one core.
//!
//! `cargo bench --bench vat` evaluates a synthetic SMPL-sized model (6890
//! vertices, 13776 faces, 24 joints) once, then times `write_vat` (packing,
//! EXR encoding, rest OBJ, sidecar, files written to a temporary folder) in
//! a one-thread rayon pool, for several option sets. Prints the median of
//! five runs each: wall time, and process CPU time (the honest figure on
//! a shared machine). `-- MODEL.npz` uses a model file instead.

use std::time::Instant;

use bodyport::app::write_vat;
use bodyport::eval::{evaluate, rodrigues, Batch, Coeffs};
use bodyport::export::vat::{VatCompression, VatMode, VatOptions, VatPrecision};

mod common;
use common::{model_from_args, Rng};

/// Process CPU seconds (user + system) from /proc/self/stat, if readable:
/// on a shared machine wall time also counts other people's work.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0) // USER_HZ is 100 on Linux
}

fn main() {
    let model = model_from_args();
    let (f, k, s) = (1000, model.n_joints(), model.n_shape_total());
    let mut rng = Rng(7);
    let batch = Batch {
        n_frames: f,
        rotations: (0..f * k)
            .map(|_| rodrigues([rng.next() * 0.5, rng.next() * 0.5, rng.next() * 0.5]))
            .collect(),
        trans: (0..f).map(|i| [i as f64 * 1e-3, 0.0, 0.0]).collect(),
        coeffs: Coeffs::Constant((0..s).map(|_| rng.next()).collect()),
    };
    let posed = evaluate(&model, &batch);
    let dir = tempfile::tempdir().expect("temporary folder");
    let out = dir.path().join("clip.exr");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("one-thread pool");

    let base = VatOptions::default();
    let cases = [
        ("positions f32", base.clone()),
        (
            "positions f16",
            VatOptions {
                precision: VatPrecision::F16,
                ..base.clone()
            },
        ),
        (
            "offsets f16 + normals",
            VatOptions {
                mode: VatMode::Offsets,
                precision: VatPrecision::F16,
                normals: true,
                ..base.clone()
            },
        ),
        (
            "positions f32 + normals",
            VatOptions {
                normals: true,
                ..base.clone()
            },
        ),
        (
            "positions f32, zip",
            VatOptions {
                compression: VatCompression::Zip,
                ..base.clone()
            },
        ),
    ];
    println!(
        "bodyport vat: {} ({} vertices), {f} frames, one thread",
        model.source().display(),
        model.n_verts()
    );
    for (name, opts) in cases {
        let mut bytes = 0;
        let mut runs: Vec<(f64, Option<f64>)> = (0..5)
            .map(|_| {
                let (t, c) = (Instant::now(), cpu_seconds());
                let r = pool
                    .install(|| write_vat(&model, &posed, Some(30.0), &opts, &out))
                    .expect("write_vat");
                bytes = r.texture_bytes;
                let cpu = c.zip(cpu_seconds()).map(|(a, b)| b - a);
                (t.elapsed().as_secs_f64(), cpu)
            })
            .collect();
        runs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (wall, cpu) = runs[runs.len() / 2];
        let cpu = cpu.map_or("n/a".into(), |c| format!("{:.0} ms", c * 1e3));
        println!(
            "  {name:<24} median wall {:7.1} ms (cpu {cpu:>7})   texture {:6.1} MB",
            wall * 1e3,
            bytes as f64 / 1e6
        );
    }
}
