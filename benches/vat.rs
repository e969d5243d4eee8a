//! Benchmark: bake a 1000-frame clip of an SMPL-sized model into a
//! vertex-animation texture on one core.
//!
//! `cargo bench --bench vat` evaluates a synthetic SMPL-sized model (6890
//! vertices, 13776 faces, 24 joints) once, then times `write_vat` (packing,
//! EXR encoding, rest OBJ, sidecar, files written to a temporary folder) in
//! a one-thread rayon pool, for several option sets. Prints the median of
//! five runs each: wall time, and process CPU time (the honest figure on
//! a shared machine). `-- MODEL.npz` uses a model file instead.

use std::path::Path;
use std::time::Instant;

use bodyport::eval::{evaluate, rodrigues, Batch, Coeffs};
use bodyport::export::vat::{write_vat, VatCompression, VatMode, VatOptions, VatPrecision};
use bodyport::model::{self, BodyModel, Family, ModelParts, ShapeKind, ShapeRange, SparseRows};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

fn smpl_sized() -> BodyModel {
    let (v, k, s) = (6890, 24, 10);
    let mut rng = Rng(1);
    let parents: Vec<Option<usize>> = (0..k).map(|j: usize| j.checked_sub(1)).collect();
    let mut reg = vec![0.0; k * v];
    let mut w = vec![0.0; v * k];
    for vi in 0..v {
        let j = vi % k;
        reg[j * v + vi] = 1.0;
        w[vi * k + j] = 0.6;
        w[vi * k + (j + 1) % k] = 0.4;
    }
    for j in 0..k {
        let sum: f64 = reg[j * v..(j + 1) * v].iter().sum();
        reg[j * v..(j + 1) * v].iter_mut().for_each(|x| *x /= sum);
    }
    let parts = ModelParts {
        family: Family::Smpl,
        gender: None,
        v_template: (0..3 * v).map(|_| rng.next()).collect(),
        faces: (0..13776u32)
            .map(|i| [i % 6890, (i + 1) % 6890, (i + 2) % 6890])
            .collect(),
        joint_names: Family::Smpl.joint_names().expect("SMPL joint names"),
        parents,
        joint_regressor: SparseRows::from_dense(k, v, &reg),
        weights: SparseRows::from_dense(v, k, &w),
        shapedirs: (0..s * 3 * v).map(|_| rng.next() * 0.01).collect(),
        shape_ranges: vec![ShapeRange {
            kind: ShapeKind::Shape,
            start: 0,
            len: s,
        }],
        shape_names: None,
        posedirs: (0..207 * 3 * v).map(|_| rng.next() * 0.001).collect(),
        uvs: None,
        hands: vec![],
    };
    BodyModel::new(parts, Path::new("synthetic SMPL-sized")).expect("valid model")
}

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
    let arg = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let model = match &arg {
        Some(p) => model::load(Path::new(p)).expect("model"),
        None => smpl_sized(),
    };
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

    let base = VatOptions {
        fps: 30.0,
        ..VatOptions::default()
    };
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
                    .install(|| write_vat(&model, &posed, &opts, &out))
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
