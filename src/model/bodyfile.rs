//! The bodyport model file: an `.npz` in the smplx key layout, plus the
//! named extras [`BodyModel::from_arrays`] honours (`family`,
//! `joint_names`, `shape_names`, `shape_ranges`, `gender`), so any
//! [`BodyModel`] — a converted SMPL file or the MakeHuman import — is
//! written once and read back with [`crate::model::load`].
//!
//! Keys and layouts: `v_template` (V,3), `f` (F,3) int32, `J_regressor`
//! (K,V) dense, `weights` (V,K) dense, `kintree_table` (2,K) int64 with the
//! root's parent stored as 4294967295 (SMPL's uint32 −1, as the official
//! files carry it), `shapedirs` (V,3,S), `posedirs` (V,3,P) only when the
//! model has correctives, `vt` (N,2) / `ft` (F,3) int32 with UVs,
//! `hands_components{l,r}` / `hands_mean{l,r}` (MANO: no suffix).

use std::path::Path;

use super::body::{BodyModel, Family, HandSide};
use super::npy::NpzWriter;
use crate::error::Result;

/// Float width of the written arrays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Precision {
    /// float64: exact; the default for conversions of SMPL files.
    #[default]
    F64,
    /// float32: half the size, for shipped samples.
    F32,
}

/// How to write a model file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WriteOptions {
    /// Float width.
    pub precision: Precision,
    /// Deflate the members (mostly-zero regressor and weights shrink ~3×).
    pub compress: bool,
}

/// The root parent as SMPL stores it (uint32 −1).
const ROOT_PARENT: i64 = u32::MAX as i64;

/// Float arrays go through one place so the precision is applied uniformly.
struct Floats<'a> {
    npz: &'a mut NpzWriter,
    precision: Precision,
}

impl Floats<'_> {
    fn add(&mut self, key: &str, shape: &[usize], data: &[f64]) {
        match self.precision {
            Precision::F64 => self.npz.add_f64(key, shape, data),
            Precision::F32 => {
                let v: Vec<f32> = data.iter().map(|&x| x as f32).collect();
                self.npz.add_f32(key, shape, &v)
            }
        }
    }
}

/// (N, V·3) component-major → (V, 3, N) row-major, as smplx stores bases.
fn vertex_major(data: &[f64], v: usize, n: usize) -> Vec<f64> {
    let mut out = vec![0.0; data.len()];
    for s in 0..n {
        for row in 0..3 * v {
            out[row * n + s] = data[s * 3 * v + row];
        }
    }
    out
}

fn faces_i32(f: &[[u32; 3]]) -> Vec<i32> {
    f.iter().flatten().map(|&i| i as i32).collect()
}

/// Write `model` to `path` (atomically; same model, same bytes).
pub fn write_model(model: &BodyModel, path: &Path, opts: &WriteOptions) -> Result<()> {
    build(model, opts).write(path)
}

/// The archive's bytes, as [`write_model`] would write them.
pub fn model_bytes(model: &BodyModel, opts: &WriteOptions) -> Result<Vec<u8>> {
    build(model, opts).to_bytes()
}

fn build(model: &BodyModel, opts: &WriteOptions) -> NpzWriter {
    let v = model.n_verts();
    let k = model.n_joints();
    let s = model.n_shape_total();
    let mut npz = NpzWriter::new().compressed(opts.compress);
    let mut fl = Floats {
        npz: &mut npz,
        precision: opts.precision,
    };
    fl.add("v_template", &[v, 3], &model.v_template);
    fl.add("J_regressor", &[k, v], &model.joint_regressor.to_dense());
    fl.add("weights", &[v, k], &model.weights.to_dense());
    fl.add(
        "shapedirs",
        &[v, 3, s],
        &vertex_major(&model.shapedirs, v, s),
    );
    let p = model.n_pose_features();
    if p > 0 {
        fl.add("posedirs", &[v, 3, p], &vertex_major(&model.posedirs, v, p));
    }
    if let Some(uv) = &model.uvs {
        let vt: Vec<f64> = uv.vt.iter().flatten().copied().collect();
        fl.add("vt", &[uv.vt.len(), 2], &vt);
    }
    for h in &model.hands {
        let suffix = match (model.family, h.side) {
            (Family::Mano, _) => "",
            (_, HandSide::Left) => "l",
            (_, HandSide::Right) => "r",
        };
        fl.add(
            &format!("hands_components{suffix}"),
            &[h.n_components(), 45],
            &h.components,
        );
        fl.add(&format!("hands_mean{suffix}"), &[45], &h.mean);
    }
    npz.add_i32("f", &[model.faces.len(), 3], &faces_i32(&model.faces));
    if let Some(uv) = &model.uvs {
        npz.add_i32("ft", &[uv.ft.len(), 3], &faces_i32(&uv.ft));
    }
    let mut kt: Vec<i64> = model
        .parents
        .iter()
        .map(|p| p.map_or(ROOT_PARENT, |q| q as i64))
        .collect();
    kt.extend(0..k as i64);
    npz.add_i64("kintree_table", &[2, k], &kt);
    npz.add_str("family", &[], &[model.family.name().to_string()]);
    npz.add_str("joint_names", &[k], &model.joint_names);
    if let Some(names) = &model.shape_names {
        npz.add_str("shape_names", &[names.len()], names);
    }
    let ranges: Vec<i64> = model
        .shape_ranges
        .iter()
        .flat_map(|r| [r.kind.code(), r.start as i64, r.len as i64])
        .collect();
    npz.add_i64("shape_ranges", &[model.shape_ranges.len(), 3], &ranges);
    if let Some(g) = &model.gender {
        npz.add_str("gender", &[], std::slice::from_ref(g));
    }
    npz
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::npy::parse_npz;
    use crate::model::{ModelParts, ShapeKind, ShapeRange, SparseRows, Uvs};

    fn tiny() -> BodyModel {
        let parts = ModelParts {
            family: Family::Custom,
            gender: Some("neutral".into()),
            v_template: vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            faces: vec![[0, 1, 2]],
            joint_names: vec!["root".into(), "tip".into()],
            parents: vec![None, Some(0)],
            joint_regressor: SparseRows::from_dense(2, 3, &[1.0, 0.0, 0.0, 0.0, 0.5, 0.5]),
            weights: SparseRows::from_dense(3, 2, &[1.0, 0.0, 0.25, 0.75, 0.0, 1.0]),
            shapedirs: (0..18).map(|i| i as f64 * 0.01).collect(),
            shape_ranges: vec![ShapeRange {
                kind: ShapeKind::Shape,
                start: 0,
                len: 2,
            }],
            shape_names: Some(vec!["pc_00".into(), "pc_01".into()]),
            posedirs: (0..81).map(|i| i as f64 * -0.001).collect(),
            uvs: Some(Uvs {
                vt: vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
                ft: vec![[2, 1, 0]],
            }),
            hands: vec![],
        };
        BodyModel::new(parts, Path::new("tiny")).unwrap()
    }

    #[test]
    fn written_model_reads_back_identically_in_f64() {
        let m = tiny();
        let bytes = model_bytes(&m, &WriteOptions::default()).unwrap();
        let back = BodyModel::from_arrays(&parse_npz(Path::new("t.npz"), &bytes).unwrap()).unwrap();
        assert_eq!(back.v_template, m.v_template);
        assert_eq!(back.faces, m.faces);
        assert_eq!(back.parents, m.parents);
        assert_eq!(back.joint_names, m.joint_names);
        assert_eq!(back.joint_regressor, m.joint_regressor);
        assert_eq!(back.weights, m.weights);
        assert_eq!(back.shapedirs, m.shapedirs);
        assert_eq!(back.posedirs, m.posedirs);
        assert_eq!(back.shape_names, m.shape_names);
        assert_eq!(back.shape_ranges, m.shape_ranges);
        assert_eq!(back.uvs, m.uvs);
        assert_eq!(back.family, Family::Custom);
        assert_eq!(back.gender.as_deref(), Some("neutral"));
    }

    #[test]
    fn f32_output_is_deterministic_and_smaller() {
        let m = tiny();
        let f32o = WriteOptions {
            precision: Precision::F32,
            compress: false,
        };
        let a = model_bytes(&m, &f32o).unwrap();
        assert_eq!(a, model_bytes(&m, &f32o).unwrap());
        assert!(a.len() < model_bytes(&m, &WriteOptions::default()).unwrap().len());
        let back = BodyModel::from_arrays(&parse_npz(Path::new("t.npz"), &a).unwrap()).unwrap();
        for (x, y) in back.shapedirs.iter().zip(&m.shapedirs) {
            assert!((x - y).abs() < 1e-7);
        }
    }

    #[test]
    fn root_parent_is_stored_as_uint32_minus_one() {
        let bytes = model_bytes(&tiny(), &WriteOptions::default()).unwrap();
        let map = parse_npz(Path::new("t.npz"), &bytes).unwrap();
        let (_, kt) = map.ints("kintree_table", "", |_| true).unwrap();
        assert_eq!(kt, vec![4294967295, 0, 0, 1]);
    }
}
