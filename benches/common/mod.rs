//! Shared inputs of the benchmarks.
#![allow(dead_code)] // each bench uses a part

use std::path::Path;

use bodyport::model::{BodyModel, Family, ModelParts, ShapeKind, ShapeRange, SparseRows};

/// Deterministic inputs (splitmix64) in [-1, 1).
pub struct Rng(pub u64);
impl Rng {
    /// Next value.
    pub fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// A synthetic SMPL-sized model: 6890 vertices, 24 joints, 10 shape
/// components, 207 correctives, 4 influences per vertex.
pub fn smpl_sized() -> BodyModel {
    let (v, k, s) = (6890, 24, 10);
    let mut rng = Rng(1);
    let parents = [
        None,
        Some(0),
        Some(0),
        Some(0),
        Some(1),
        Some(2),
        Some(3),
        Some(4),
        Some(5),
        Some(6),
        Some(7),
        Some(8),
        Some(9),
        Some(9),
        Some(9),
        Some(12),
        Some(13),
        Some(14),
        Some(16),
        Some(17),
        Some(18),
        Some(19),
        Some(20),
        Some(21),
    ];
    let mut reg = vec![0.0; k * v];
    let mut w = vec![0.0; v * k];
    for vi in 0..v {
        let j = vi % k;
        reg[j * v + vi] = 1.0;
        for (n, jj) in [j, (j + 1) % k, (j + 5) % k, (j + 11) % k]
            .iter()
            .enumerate()
        {
            w[vi * k + jj] = [0.4, 0.3, 0.2, 0.1][n];
        }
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
        joint_names: Family::Smpl.joint_names().unwrap(),
        parents: parents.to_vec(),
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
    BodyModel::new(parts, Path::new("synthetic SMPL-sized")).unwrap()
}

/// The model of a bench run: the file given as the first non-flag
/// argument, else [`smpl_sized`].
pub fn model_from_args() -> BodyModel {
    match std::env::args().skip(1).find(|a| !a.starts_with('-')) {
        Some(p) => bodyport::model::load(Path::new(&p)).expect("model"),
        None => smpl_sized(),
    }
}
