//! Stage 2, evaluate: the forward pass M(θ, β) of docs/FORMATS.md §1.
//!
//! [`kernels`] holds the maths as free functions; [`evaluate`] runs them
//! over a [`Batch`] of frames: the blend-shape products of a chunk of
//! frames are one GEMM each, and the per-frame chain and skinning run in
//! parallel with rayon.

pub mod dqs;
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
/// packing the corrective basis only once per 256 frames. Also the default
/// chunk of the streaming writers.
pub const CHUNK: usize = 256;

impl Batch {
    /// Frames `start..start + n` as a batch of their own.
    pub fn slice(&self, start: usize, n: usize) -> Batch {
        let k = self.rotations.len() / self.n_frames.max(1);
        Batch {
            n_frames: n,
            rotations: self.rotations[start * k..(start + n) * k].to_vec(),
            trans: self.trans[start..start + n].to_vec(),
            coeffs: match &self.coeffs {
                Coeffs::Constant(c) => Coeffs::Constant(c.clone()),
                Coeffs::PerFrame(c) => {
                    let s = c.len() / self.n_frames.max(1);
                    Coeffs::PerFrame(c[start * s..(start + n) * s].to_vec())
                }
            },
        }
    }
}

/// Call `f` with consecutive sub-batches of at most `chunk` frames.
pub fn for_each_chunk(batch: &Batch, chunk: usize, mut f: impl FnMut(Batch)) {
    let chunk = chunk.max(1);
    for start in (0..batch.n_frames).step_by(chunk) {
        f(batch.slice(start, chunk.min(batch.n_frames - start)));
    }
}

/// Evaluate `batch` `chunk` frames at a time, handing each evaluated chunk
/// (with the index of its first frame) to `sink`; memory stays bounded by
/// one chunk whatever the clip length. A frame's result does not depend on
/// the chunk it is in, so any chunk size gives the same numbers.
pub fn evaluate_chunks(
    model: &BodyModel,
    batch: &Batch,
    chunk: usize,
    mut sink: impl FnMut(usize, &Posed) -> crate::error::Result<()>,
) -> crate::error::Result<()> {
    let chunk = chunk.max(1);
    // One set of buffers for every chunk: a fresh allocation per chunk
    // would fault in tens of MB of new pages each time.
    let mut ws = Workspace::default();
    let mut posed = Posed {
        n_frames: 0,
        vertices: Vec::new(),
        joints: Vec::new(),
    };
    for start in (0..batch.n_frames).step_by(chunk) {
        let part = batch.slice(start, chunk.min(batch.n_frames - start));
        evaluate_into(model, &part, None, &mut ws, &mut posed);
        sink(start, &posed)?;
    }
    Ok(())
}

/// [`evaluate_chunks`] with the vertices stored as float32: `sink` gets the
/// index of each chunk's first frame, its vertices (n, V, 3) rounded from
/// the f64 evaluation (the bits of `x as f32` of [`evaluate_chunks`]'
/// values; NaN stays NaN, values beyond float32 become ±inf) and its joints
/// (n, K, 3) in f64. No f64 copy of the vertices is made. `sink` may take
/// the vertex buffer (leaving another `Vec` in its place, e.g. a written
/// one handed back for reuse); it is resized for every chunk.
pub fn evaluate_chunks_f32(
    model: &BodyModel,
    batch: &Batch,
    chunk: usize,
    mut sink: impl FnMut(usize, &mut Vec<f32>, &[f64]) -> crate::error::Result<()>,
) -> crate::error::Result<()> {
    let chunk = chunk.max(1);
    let mut ws = Workspace::default();
    let (mut vertices, mut joints) = (Vec::new(), Vec::new());
    for start in (0..batch.n_frames).step_by(chunk) {
        let part = batch.slice(start, chunk.min(batch.n_frames - start));
        evaluate_raw(model, &part, None, &mut ws, &mut vertices, &mut joints);
        sink(start, &mut vertices, &joints)?;
    }
    Ok(())
}

/// Buffers of [`evaluate_into`] kept from one chunk to the next.
#[derive(Default)]
struct Workspace {
    feats: Vec<f64>,
    feats32: Vec<f32>,
    corr: Vec<f32>,
}

/// Evaluate `batch` on `model`. The batch must match the model (K
/// rotations per frame, S coefficients); callers build it with
/// [`crate::pose`], which checks user input.
pub fn evaluate(model: &BodyModel, batch: &Batch) -> Posed {
    evaluate_with_joints(model, batch, None)
}

/// [`evaluate`], but with the rest joints of every frame replaced by
/// `fixed` when given: the result of a rig whose skeleton does not follow
/// the shape coefficients (used to measure that approximation's error).
pub fn evaluate_with_joints(
    model: &BodyModel,
    batch: &Batch,
    fixed: Option<&[Vector3<f64>]>,
) -> Posed {
    let mut posed = Posed {
        n_frames: 0,
        vertices: Vec::new(),
        joints: Vec::new(),
    };
    evaluate_into(model, batch, fixed, &mut Workspace::default(), &mut posed);
    posed
}

/// [`evaluate_with_joints`] into `out`, reusing its buffers and `ws`.
fn evaluate_into(
    model: &BodyModel,
    batch: &Batch,
    fixed: Option<&[Vector3<f64>]>,
    ws: &mut Workspace,
    out: &mut Posed,
) {
    out.n_frames = batch.n_frames;
    evaluate_raw(model, batch, fixed, ws, &mut out.vertices, &mut out.joints);
}

/// The evaluation of [`evaluate_into`], with the vertices stored as `T`
/// (see [`kernels::Store`]) in `vertices` and the joints in `joints`, both
/// resized to the batch.
fn evaluate_raw<T: kernels::Store>(
    model: &BodyModel,
    batch: &Batch,
    fixed: Option<&[Vector3<f64>]>,
    ws: &mut Workspace,
    vertices: &mut Vec<T>,
    joints: &mut Vec<f64>,
) {
    let v = model.n_verts();
    let k = model.n_joints();
    let s = model.n_shape_total();
    let p = model.n_pose_features();
    let f = batch.n_frames;
    assert_eq!(batch.rotations.len(), f * k, "rotations per frame");
    assert_eq!(batch.trans.len(), f, "translations per frame");

    // Every value is written below (skinning and the chain assign, not add).
    resize_fresh(vertices, f * v * 3);
    joints.resize(f * k * 3, 0.0);

    // Shape stage shared by all frames when the coefficients are constant.
    let constant = match &batch.coeffs {
        Coeffs::Constant(c) => {
            assert_eq!(c.len(), s, "shape coefficients");
            let mut shaped = vec![0.0; 3 * v];
            model.shapedirs.blend(&model.v_template, c, &mut shaped);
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
        // Shaped rest vertices and joints of each frame of the chunk; one
        // shared row when the coefficients are constant.
        let (shaped, chunk_joints, shared): (Vec<f64>, Vec<Vec<Vector3<f64>>>, bool) =
            match (&constant, &batch.coeffs) {
                (Some((shaped, j)), _) => (shaped.clone(), vec![j.clone()], true),
                (None, Coeffs::PerFrame(c)) => {
                    let mut rows = Vec::with_capacity(n * n3);
                    for _ in 0..n {
                        rows.extend_from_slice(&model.v_template);
                    }
                    if s > 0 {
                        let cs = &c[c0 * s..(c0 + n) * s];
                        kernels::gemm(n, s, n3, cs, &model.shapedirs, 1.0, &mut rows);
                    }
                    let j = rows
                        .par_chunks_exact(n3)
                        .map(|row| kernels::regress_joints(&model.joint_regressor, row))
                        .collect();
                    (rows, j, false)
                }
                (None, Coeffs::Constant(_)) => unreachable!("constant coefficients handled above"),
            };
        let rots = &batch.rotations[c0 * k..(c0 + n) * k];
        // Pose correctives: features (n, P) times basis (P, 3V), one GEMM.
        let corr: &[f32] = if p > 0 {
            ws.feats.resize(n * p, 0.0);
            for (i, fr) in ws.feats.chunks_exact_mut(p).enumerate() {
                kernels::pose_features(&rots[i * k..(i + 1) * k], fr);
            }
            ws.feats32.clear();
            ws.feats32.extend(ws.feats.iter().map(|&x| x as f32));
            // sgemm overwrites (beta 0): the old contents do not matter.
            resize_fresh(&mut ws.corr, n * n3);
            let (basis, rs, cs) = model.posedirs.f32_view();
            kernels::sgemm(n, p, n3, &ws.feats32, basis, (rs, cs), &mut ws.corr);
            &ws.corr
        } else {
            &[]
        };
        // Chain and skinning per frame, in parallel.
        let out_v = &mut vertices[c0 * n3..(c0 + n) * n3];
        let out_j = &mut joints[c0 * k * 3..(c0 + n) * k * 3];
        out_v
            .par_chunks_exact_mut(n3)
            .zip(out_j.par_chunks_exact_mut(3 * k))
            .enumerate()
            .for_each(|(i, (ov, oj))| {
                let row = if shared { 0 } else { i };
                let (global, skinning) = kernels::kinematic_chain(
                    &model.parents,
                    &rots[i * k..(i + 1) * k],
                    fixed.unwrap_or(&chunk_joints[row]),
                );
                let t = batch.trans[c0 + i];
                let corr_i = if corr.is_empty() {
                    &[][..]
                } else {
                    &corr[i * n3..(i + 1) * n3]
                };
                kernels::skin_lbs(
                    &model.weights,
                    &skinning,
                    &shaped[row * n3..(row + 1) * n3],
                    corr_i,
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
}

/// Resize `v` to `n` values; when it must grow, into fresh memory
/// ([`crate::io::fresh_vec`]: huge pages where the system has them) rather
/// than a copy of the old contents, which callers overwrite anyway.
fn resize_fresh<T: kernels::Store>(v: &mut Vec<T>, n: usize) {
    if v.capacity() < n {
        *v = crate::io::fresh_vec(n);
    } else {
        v.resize(n, T::default());
    }
}

/// The rest joints J(β) of `model` for shape coefficients `coeffs` (length S).
pub fn rest_joints(model: &BodyModel, coeffs: &[f64]) -> Vec<Vector3<f64>> {
    let mut shaped = vec![0.0; 3 * model.n_verts()];
    model
        .shapedirs
        .blend(&model.v_template, coeffs, &mut shaped);
    kernels::regress_joints(&model.joint_regressor, &shaped)
}
