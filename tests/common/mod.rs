//! Shared test support: the one tolerance helper and synthetic models.
#![allow(dead_code)] // each test binary uses a different subset

pub mod skin;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use bodyport::model::{BodyModel, Family, ModelParts, ShapeKind, ShapeRange, SparseRows};

/// The tolerance named `key` in tests/tolerances.json (the one table every
/// suite reads; its `_why` says the unit and why each key differs).
pub fn tolerance(key: &str) -> f64 {
    static TABLE: OnceLock<serde_json::Map<String, serde_json::Value>> = OnceLock::new();
    let table = TABLE.get_or_init(|| {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tolerances.json");
        let text = std::fs::read_to_string(&path).expect("tests/tolerances.json");
        let v: serde_json::Value = serde_json::from_str(&text).expect("tolerances.json is JSON");
        let map = v.as_object().expect("tolerances.json is an object").clone();
        let why = map
            .get("_why")
            .and_then(|w| w.as_object())
            .expect("tolerances.json has `_why`");
        for k in map.keys().filter(|k| !k.starts_with('_')) {
            assert!(
                why.contains_key(k),
                "tolerances.json: `{k}` has no `_why` entry"
            );
        }
        map
    });
    table
        .get(key)
        .and_then(|v| v.as_f64())
        .unwrap_or_else(|| panic!("tests/tolerances.json has no tolerance `{key}`"))
}

/// The vertex tolerance in metres (`vertex_m`).
pub fn vertex_tolerance() -> f64 {
    tolerance("vertex_m")
}

/// Assert `actual` and `expected` agree element-wise within `tol`,
/// reporting the largest error and where it is.
pub fn assert_close(actual: &[f64], expected: &[f64], tol: f64, what: &str) {
    assert_eq!(actual.len(), expected.len(), "{what}: lengths differ");
    let (mut worst, mut at) = (0.0f64, 0usize);
    for (i, (a, e)) in actual.iter().zip(expected).enumerate() {
        let d = (a - e).abs();
        if d.is_nan() || d > worst {
            worst = if d.is_nan() { f64::INFINITY } else { d };
            at = i;
        }
    }
    assert!(
        worst <= tol,
        "{what}: max abs error {worst:e} at flat index {at} (actual {}, expected {}) exceeds {tol:e}",
        actual[at],
        expected[at]
    );
}

/// A deterministic pseudo-random stream (splitmix64) for test inputs.
pub struct Rng(pub u64);

impl Rng {
    /// Next value in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Next value in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
}

/// A small articulated model: `k` joints in a branching chain, vertices
/// scattered around the bones, 1–6 influences per vertex, `s` shape
/// components and full pose correctives. Not anatomical; exercises every
/// term of the forward pass.
pub fn synth_parts(k: usize, v: usize, s: usize, seed: u64) -> ModelParts {
    let mut rng = Rng(seed);
    // Parents: a tree where joint j hangs from a random earlier joint.
    let parents: Vec<Option<usize>> = (0..k)
        .map(|j| {
            if j == 0 {
                None
            } else {
                Some((rng.uniform() * j as f64) as usize)
            }
        })
        .collect();
    let mut template = Vec::with_capacity(3 * v);
    for _ in 0..3 * v {
        template.push(rng.range(-0.8, 0.8));
    }
    // Regressor: each joint the mean of 4 random vertices.
    let mut dense_r = vec![0.0; k * v];
    for j in 0..k {
        for _ in 0..4 {
            let vi = (rng.uniform() * v as f64) as usize;
            dense_r[j * v + vi] += 0.25;
        }
    }
    let joint_regressor = SparseRows::from_dense(k, v, &dense_r);
    let mut dense_w = vec![0.0; v * k];
    for vi in 0..v {
        let n = 1 + (rng.uniform() * 6.0) as usize;
        let mut total = 0.0;
        let mut picks = Vec::new();
        for _ in 0..n.min(k) {
            let j = (rng.uniform() * k as f64) as usize;
            let w = rng.range(0.1, 1.0);
            picks.push((j, w));
            total += w;
        }
        for (j, w) in picks {
            dense_w[vi * k + j] += w / total;
        }
    }
    let weights = SparseRows::from_dense(v, k, &dense_w);
    let shapedirs: Vec<f64> = (0..s * 3 * v).map(|_| rng.range(-0.02, 0.02)).collect();
    let p = 9 * (k - 1);
    let posedirs: Vec<f64> = (0..p * 3 * v).map(|_| rng.range(-0.01, 0.01)).collect();
    let faces = (0..v.saturating_sub(2))
        .map(|i| [i as u32, i as u32 + 1, i as u32 + 2])
        .collect();
    ModelParts {
        family: Family::from_joint_count(k),
        gender: None,
        v_template: template,
        faces,
        joint_names: (0..k).map(|j| format!("j{j}")).collect(),
        parents,
        joint_regressor,
        weights,
        shapedirs,
        shape_ranges: vec![ShapeRange {
            kind: ShapeKind::Shape,
            start: 0,
            len: s,
        }],
        shape_names: None,
        posedirs,
        uvs: None,
        hands: Vec::new(),
    }
}

/// [`synth_parts`] checked into a model.
pub fn synth_model(k: usize, v: usize, s: usize, seed: u64) -> BodyModel {
    BodyModel::new(synth_parts(k, v, s, seed), Path::new("synthetic"))
        .expect("synthetic model is valid")
}

/// The built `bodyport` binary.
pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_bodyport"))
}

/// Write `parts` as a model file in the smplx npz layout (vertex-major bases,
/// dense regressor and weights, kintree with the root stored as 2^32 − 1).
/// An AMASS-style clip at `path`: `poses` (frame-major, `per_frame`
/// axis-angle values a frame), zero translation, `betas`, `fps`.
pub fn write_amass_clip(path: &Path, per_frame: usize, poses: &[f64], betas: &[f64], fps: f64) {
    let frames = poses.len() / per_frame;
    let mut w = bodyport::model::npy::NpzWriter::new();
    w.add_f64("poses", &[frames, per_frame], poses);
    w.add_f64("trans", &[frames, 3], &vec![0.0; frames * 3]);
    w.add_f64("betas", &[betas.len()], betas);
    w.add_f64("mocap_framerate", &[], &[fps]);
    w.write(path).unwrap();
}

pub fn write_smplx_npz(parts: &ModelParts, path: &Path) {
    let v = parts.v_template.len() / 3;
    let k = parts.parents.len();
    let vertex_major = |basis: &[f64], s: usize| {
        let mut out = vec![0.0; basis.len()];
        for i in 0..s {
            for r in 0..3 * v {
                out[r * s + i] = basis[i * 3 * v + r];
            }
        }
        out
    };
    let mut w = bodyport::model::npy::NpzWriter::new();
    w.add_f64("v_template", &[v, 3], &parts.v_template);
    w.add_f64("J_regressor", &[k, v], &parts.joint_regressor.to_dense());
    w.add_f64("weights", &[v, k], &parts.weights.to_dense());
    let s = parts.shapedirs.len() / (3 * v);
    w.add_f64("shapedirs", &[v, 3, s], &vertex_major(&parts.shapedirs, s));
    let p = parts.posedirs.len() / (3 * v);
    w.add_f64("posedirs", &[v, 3, p], &vertex_major(&parts.posedirs, p));
    let f: Vec<i64> = parts.faces.iter().flatten().map(|&i| i as i64).collect();
    w.add_i64("f", &[parts.faces.len(), 3], &f);
    let mut kt: Vec<i64> = parts
        .parents
        .iter()
        .map(|p| p.map_or(4294967295, |p| p as i64))
        .collect();
    kt.extend(0..k as i64);
    w.add_i64("kintree_table", &[2, k], &kt);
    w.write(path).unwrap();
}
