//! Model loading: `cargo bench --bench load -- FILE...` prints, per file,
//! the median wall time of reading its arrays (`model::read_arrays`, what
//! `np.load` of all members does) and of the whole load into a checked
//! `BodyModel`. `benches/load_bench.py` runs it next to `np.load` on the
//! same files.

use std::path::Path;
use std::time::Instant;

const RUNS: usize = 7;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let files: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    if files.is_empty() {
        eprintln!("usage: cargo bench --bench load -- MODEL.npz|MODEL.pkl ...");
        std::process::exit(2);
    }
    for f in &files {
        let p = Path::new(f);
        let time = |what: &dyn Fn()| {
            median(
                (0..RUNS)
                    .map(|_| {
                        let t0 = Instant::now();
                        what();
                        t0.elapsed().as_secs_f64() * 1e3
                    })
                    .collect(),
            )
        };
        let read = time(&|| {
            bodyport::model::read_arrays(p).expect("readable");
        });
        let load = time(&|| {
            bodyport::model::load(p).expect("loadable");
        });
        println!("load {f}: read_arrays {read:.1} ms, load {load:.1} ms");
    }
}
