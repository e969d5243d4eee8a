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
    packed: Vec<f32>,
    flat: Vec<kernels::Flat>,
    quads: Vec<kernels::Quad>,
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
        let out_v = &mut vertices[c0 * n3..(c0 + n) * n3];
        let out_j = &mut joints[c0 * k * 3..(c0 + n) * k * 3];
        // The chain per frame, in parallel: posed joints, and the skinning
        // transforms flattened for the skinning kernel.
        ws.flat.clear();
        ws.flat.resize(n * k, [0.0; 16]);
        ws.flat
            .par_chunks_exact_mut(k.max(1))
            .zip(out_j.par_chunks_exact_mut(3 * k.max(1)))
            .enumerate()
            .for_each(|(i, (fl, oj))| {
                let row = if shared { 0 } else { i };
                let (global, skinning) = kernels::kinematic_chain(
                    &model.parents,
                    &rots[i * k..(i + 1) * k],
                    fixed.unwrap_or(&chunk_joints[row]),
                );
                kernels::flatten(&skinning, fl);
                let t = batch.trans[c0 + i];
                for (jk, g) in global.iter().enumerate() {
                    for c in 0..3 {
                        oj[3 * jk + c] = g.trans[c] + t[c];
                    }
                }
            });
        // Pose features (n, P), packed for the corrective kernel.
        if p > 0 {
            ws.feats.resize(n * p, 0.0);
            for (i, fr) in ws.feats.chunks_exact_mut(p).enumerate() {
                kernels::pose_features(&rots[i * k..(i + 1) * k], fr);
            }
            kernels::pack_features(&ws.feats, n, p, &mut ws.packed);
        }
        let basis = (p > 0).then(|| model.posedirs.f32_view());
        // Correctives and skinning fused per block of vertices: a block's
        // offsets for a group of frames are computed into a small buffer
        // (cache-resident) and skinned straight into the output, so the
        // (n, 3V) corrective matrix never goes through memory. Blocks run
        // in parallel; each output row splits into the blocks' parts.
        let n_blocks = v.div_ceil(BLOCK);
        let mut parts: Vec<Vec<&mut [T]>> = (0..n_blocks).map(|_| Vec::with_capacity(n)).collect();
        for row in out_v.chunks_exact_mut(n3) {
            for (part, piece) in parts.iter_mut().zip(row.chunks_mut(3 * BLOCK)) {
                part.push(piece);
            }
        }
        // The transforms of each quad of frames, frames in lanes.
        let n_quads = n.div_ceil(kernels::LANES);
        ws.quads.clear();
        ws.quads.resize(n_quads * k, [[0.0; kernels::LANES]; 12]);
        let flat = &ws.flat;
        ws.quads
            .par_chunks_exact_mut(k.max(1))
            .enumerate()
            .for_each(|(q, out)| {
                let i0 = q * kernels::LANES;
                let frames: Vec<&[kernels::Flat]> = (i0..n.min(i0 + kernels::LANES))
                    .map(|i| &flat[i * k..(i + 1) * k])
                    .collect();
                kernels::quads(&frames, out);
            });
        let (tq, packed) = (&ws.quads, &ws.packed);
        parts.into_par_iter().enumerate().for_each_init(
            || vec![0.0f32; 3 * BLOCK * kernels::GROUP],
            |buf, (b, mut rows)| {
                let v0 = b * BLOCK;
                let nv = BLOCK.min(v - v0);
                let buf = &mut buf[..3 * nv * kernels::GROUP];
                for g in (0..n).step_by(kernels::GROUP) {
                    if let Some((data, rs, cs)) = basis {
                        let fg = &packed[g * p..(g + kernels::GROUP) * p];
                        kernels::corrective_group(fg, p, data, (rs, cs), 3 * v0, buf);
                    }
                    for i in (g..n.min(g + kernels::GROUP)).step_by(kernels::LANES) {
                        let q = i / kernels::LANES;
                        let end = n.min(i + kernels::LANES);
                        let mut trans = [[0.0; kernels::LANES]; 3];
                        let mut rest = [&shaped[3 * v0..3 * (v0 + nv)]; kernels::LANES];
                        for (lane, f) in (i..end).enumerate() {
                            for (r, t) in trans.iter_mut().enumerate() {
                                t[lane] = batch.trans[c0 + f][r];
                            }
                            if !shared {
                                rest[lane] = &shaped[f * n3 + 3 * v0..f * n3 + 3 * (v0 + nv)];
                            }
                        }
                        kernels::skin_quad(
                            &model.weights,
                            v0,
                            &tq[q * k..(q + 1) * k],
                            trans,
                            rest,
                            basis.map(|_| (&buf[..], i - g)),
                            &mut rows[i..end],
                        );
                    }
                }
            },
        );
    }
}

/// Vertices per block of the fused corrective and skinning pass: a block's
/// slice of the float32 basis (3·64·P values, 159 KB for SMPL) stays in the
/// L2 cache while every frame group of the chunk is computed on it.
const BLOCK: usize = 64;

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
