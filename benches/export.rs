//! Benchmark: a 1000-frame clip on an SMPL-sized model (207 correctives)
//! → animated glTF, and the rest-pose avatar → glTF. Times the whole
//! `export` after the model is loaded: reading the clip, resampling,
//! building the rig states, writing the file.
//!
//! `cargo bench --bench export`

mod common;

use std::path::Path;
use std::time::Instant;

use bodyport::app::{export_with, ExportSettings, Inputs};
use bodyport::export::Output;
use bodyport::model::npy::NpzWriter;
use common::{smpl_sized, Rng};

fn median(mut f: impl FnMut() -> f64) -> f64 {
    let _ = f();
    let mut t: Vec<f64> = (0..5).map(|_| f()).collect();
    t.sort_by(f64::total_cmp);
    t[2]
}

fn main() {
    let model = smpl_sized();
    let dir = tempfile::tempdir().expect("temp dir");
    let clip = dir.path().join("clip.npz");
    let (frames, mut rng) = (1000usize, Rng(3));
    let poses: Vec<f64> = (0..frames * 72).map(|_| rng.next() * 0.5).collect();
    let trans: Vec<f64> = (0..frames * 3).map(|_| rng.next()).collect();
    let mut w = NpzWriter::new();
    w.add_f64("poses", &[frames, 72], &poses);
    w.add_f64("trans", &[frames, 3], &trans);
    w.add_f64("betas", &[10], &[0.5; 10]);
    w.add_f64("mocap_framerate", &[], &[30.0]);
    w.write(&clip).expect("clip");
    let run = |motion: Option<&Path>, out: &str| {
        let s = ExportSettings::new(
            Inputs {
                motion: motion.map(Path::to_path_buf).into_iter().collect(),
                ..Default::default()
            },
            Output::new(dir.path().join(out)).expect("output"),
        );
        median(|| {
            let t = Instant::now();
            export_with(&model, &s).expect("export");
            t.elapsed().as_secs_f64()
        })
    };
    let rest = run(None, "rest.glb");
    let anim = run(Some(&clip), "anim.glb");
    let size = |n: &str| {
        std::fs::metadata(dir.path().join(n))
            .map(|m| m.len())
            .unwrap_or(0)
    };
    println!(
        "bodyport export: rest avatar {:.1} ms ({:.1} MB); 1000-frame clip {:.1} ms ({:.1} MB)",
        rest * 1e3,
        size("rest.glb") as f64 / 1e6,
        anim * 1e3,
        size("anim.glb") as f64 / 1e6
    );
}
