//! Stage 2, evaluate: the forward pass M(θ, β) of FORMATS.md §1.
//!
//! [`kernels`] holds the maths as free functions; [`evaluate`] runs them
//! over a [`Batch`] of frames: the blend-shape products of a chunk of
//! frames are one GEMM each, and the per-frame chain and skinning run in
//! parallel with rayon.

pub mod kernels;

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use crate::model::BodyModel;
pub use kernels::{rodrigues, Rigid};

/// Coefficients of the shape basis (β, then expression ψ, then DMPL, in
/// the order of the model's shape ranges).
#[derive(Debug, Clone, PartialEq)]
pub enum Coeffs {
    /// The same coefficients for every frame (length S).
    Constant(Vec<f64>),
    /// One row per frame, (F, S) row-major.
    PerFrame(Vec<f64>),
}

/// Inputs for F frames.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Number of frames F.
    pub n_frames: usize,
    /// Local joint rotations R_k, (F, K) row-major.
    pub rotations: Vec<Matrix3<f64>>,
    /// Translation per frame, added after skinning (moves joints too).
    pub trans: Vec<[f64; 3]>,
    /// Shape-basis coefficients.
    pub coeffs: Coeffs,
}

/// Evaluated frames.
#[derive(Debug, Clone)]
pub struct Posed {
    /// Number of frames.
    pub n_frames: usize,
    /// Vertices, (F, V, 3), posed model space, metres.
    pub vertices: Vec<f64>,
    /// Posed joint positions (G_k origin + trans), (F, K, 3).
    pub joints: Vec<f64>,
}

/// Frames per GEMM: bounds the temporaries to a few tens of MB while
/// keeping the products large enough to run at full speed.
const CHUNK: usize = 64;

/// Evaluate `batch` on `model`. The batch must match the model (K
/// rotations per frame, S coefficients); callers build it with
/// [`crate::pose`], which checks user input.
pub fn evaluate(model: &BodyModel, batch: &Batch) -> Posed {
    let v = model.n_verts();
    let k = model.n_joints();
    let s = model.n_shape_total();
    let p = model.n_pose_features();
    let f = batch.n_frames;
    assert_eq!(batch.rotations.len(), f * k, "rotations per frame");
    assert_eq!(batch.trans.len(), f, "translations per frame");

    let mut vertices = vec![0.0; f * v * 3];
    let mut joints = vec![0.0; f * k * 3];

    // Shape stage shared by all frames when the coefficients are constant.
    let constant = match &batch.coeffs {
        Coeffs::Constant(c) => {
            assert_eq!(c.len(), s, "shape coefficients");
            let mut shaped = vec![0.0; 3 * v];
            kernels::blend(&model.v_template, &model.shapedirs, c, &mut shaped);
            let j = kernels::regress_joints(&model.joint_regressor, &shaped);
            Some((shaped, j))
        }
        Coeffs::PerFrame(c) => {
            assert_eq!(c.len(), s * f, "shape coefficients per frame");
            None
        }
    };

    let n3 = 3 * v;
    for c0 in (0..f).step_by(CHUNK) {
        let n = CHUNK.min(f - c0);
        // v_shaped for every frame of the chunk, (n, 3V).
        let mut posed = vec![0.0; n * n3];
        let mut chunk_joints: Vec<Vec<Vector3<f64>>> = Vec::with_capacity(n);
        match (&constant, &batch.coeffs) {
            (Some((shaped, j)), _) => {
                for row in posed.chunks_exact_mut(n3) {
                    row.copy_from_slice(shaped);
                }
                chunk_joints.resize(n, j.clone());
            }
            (None, Coeffs::PerFrame(c)) => {
                for row in posed.chunks_exact_mut(n3) {
                    row.copy_from_slice(&model.v_template);
                }
                if s > 0 {
                    let cs = &c[c0 * s..(c0 + n) * s];
                    kernels::gemm(n, s, n3, cs, &model.shapedirs, 1.0, &mut posed);
                }
                chunk_joints = posed
                    .par_chunks_exact(n3)
                    .map(|row| kernels::regress_joints(&model.joint_regressor, row))
                    .collect();
            }
            (None, Coeffs::Constant(_)) => unreachable!("constant coefficients handled above"),
        }
        let rots = &batch.rotations[c0 * k..(c0 + n) * k];
        // Pose correctives: features (n, P) times basis (P, 3V), added in place.
        if p > 0 {
            let mut feats = vec![0.0; n * p];
            for (i, fr) in feats.chunks_exact_mut(p).enumerate() {
                kernels::pose_features(&rots[i * k..(i + 1) * k], fr);
            }
            kernels::gemm(n, p, n3, &feats, &model.posedirs, 1.0, &mut posed);
        }
        // Chain and skinning per frame, in parallel.
        let out_v = &mut vertices[c0 * n3..(c0 + n) * n3];
        let out_j = &mut joints[c0 * k * 3..(c0 + n) * k * 3];
        out_v
            .par_chunks_exact_mut(n3)
            .zip(out_j.par_chunks_exact_mut(3 * k))
            .enumerate()
            .for_each(|(i, (ov, oj))| {
                let fr = c0 + i;
                let (global, skinning) = kernels::kinematic_chain(
                    &model.parents,
                    &rots[i * k..(i + 1) * k],
                    &chunk_joints[i],
                );
                let t = batch.trans[fr];
                kernels::skin_lbs(
                    &model.weights,
                    &skinning,
                    &posed[i * n3..(i + 1) * n3],
                    t,
                    ov,
                );
                for (jk, g) in global.iter().enumerate() {
                    for c in 0..3 {
                        oj[3 * jk + c] = g.trans[c] + t[c];
                    }
                }
            });
    }
    Posed {
        n_frames: f,
        vertices,
        joints,
    }
}

/// The rest joints J(β) of `model` for shape coefficients `coeffs` (length S).
pub fn rest_joints(model: &BodyModel, coeffs: &[f64]) -> Vec<Vector3<f64>> {
    let mut shaped = vec![0.0; 3 * model.n_verts()];
    kernels::blend(&model.v_template, &model.shapedirs, coeffs, &mut shaped);
    kernels::regress_joints(&model.joint_regressor, &shaped)
}
