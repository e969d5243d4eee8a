//! The forward-pass kernels of docs/FORMATS.md §1, as free functions over
//! slices. Each says which space its inputs live in; none knows about
//! files or CLI options.
//!
//! Spaces: *model space* is the model's own frame (metres, Y-up for SMPL);
//! every rest quantity (template, joints J, posed-but-unskinned vertices)
//! lives there. A joint's *local* frame is its parent's frame translated to
//! the joint.

use nalgebra::{Matrix3, Vector3};

use crate::model::{DirsBand, SparseRows};

/// A rigid transform `p ↦ R·p + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// Rotation part.
    pub rot: Matrix3<f64>,
    /// Translation part.
    pub trans: Vector3<f64>,
}

impl Rigid {
    /// The identity transform.
    pub fn identity() -> Rigid {
        Rigid {
            rot: Matrix3::identity(),
            trans: Vector3::zeros(),
        }
    }

    /// `self ∘ other` (apply `other` first).
    pub fn then_after(&self, other: &Rigid) -> Rigid {
        Rigid {
            rot: self.rot * other.rot,
            trans: self.rot * other.trans + self.trans,
        }
    }

    /// Apply to a point.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rot * p + self.trans
    }
}

/// Axis-angle (rotation vector) to rotation matrix: R = I + sin θ·K +
/// (1 − cos θ)·K², with K the skew matrix of the unit axis. Small angles
/// use the series form so the zero rotation is exact and smooth.
pub fn rodrigues(r: [f64; 3]) -> Matrix3<f64> {
    let v = Vector3::new(r[0], r[1], r[2]);
    let theta2 = v.norm_squared();
    let k = skew(&v);
    if theta2 < 1e-16 {
        // sin θ/θ → 1, (1 − cos θ)/θ² → 1/2; the error is O(θ²) ≤ 1e-16.
        return Matrix3::identity() + k + k * k * 0.5;
    }
    let theta = theta2.sqrt();
    let a = theta.sin() / theta;
    let b = (1.0 - theta.cos()) / theta2;
    Matrix3::identity() + k * a + k * k * b
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Pose feature f = concat over joints 1..K of (R_k − I), each flattened
/// row-major: `out[(k−1)·9 + 3·row + col]`. The root joint is excluded.
pub fn pose_features(rots: &[Matrix3<f64>], out: &mut [f64]) {
    debug_assert_eq!(out.len(), 9 * (rots.len() - 1));
    for (k, r) in rots.iter().enumerate().skip(1) {
        let o = &mut out[(k - 1) * 9..k * 9];
        for row in 0..3 {
            for col in 0..3 {
                let id = if row == col { 1.0 } else { 0.0 };
                o[3 * row + col] = r[(row, col)] - id;
            }
        }
    }
}

/// `out = base + coeffs · basis` for a component-major basis (S, N):
/// `out[n] = base[n] + Σ_s coeffs[s]·basis[s·N + n]`.
pub fn blend(base: &[f64], basis: &[f64], coeffs: &[f64], out: &mut [f64]) {
    let n = base.len();
    out.copy_from_slice(base);
    for (s, &c) in coeffs.iter().enumerate() {
        if c == 0.0 {
            continue;
        }
        let row = &basis[s * n..(s + 1) * n];
        for (o, &b) in out.iter_mut().zip(row) {
            *o += c * b;
        }
    }
}

/// `a · b` as a new row-major (m × n) matrix, for an (m × k) view of `a`
/// and a (k × n) view of `b` given by row and column strides (so a
/// transpose costs nothing). The views must lie within the slices.
#[allow(clippy::too_many_arguments)]
pub fn gemm_strided(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    (rsa, csa): (usize, usize),
    b: &[f64],
    (rsb, csb): (usize, usize),
) -> Vec<f64> {
    let mut c = vec![0.0; m * n];
    if m == 0 || n == 0 || k == 0 {
        return c;
    }
    assert!(
        (m - 1) * rsa + (k - 1) * csa < a.len(),
        "gemm_strided: view of a"
    );
    assert!(
        (k - 1) * rsb + (n - 1) * csb < b.len(),
        "gemm_strided: view of b"
    );
    // SAFETY: the last elements of both views lie within their slices
    // (asserted above, strides non-negative) and c is dense m × n.
    unsafe {
        matrixmultiply::dgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            0.0,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
    c
}

/// Batched `C = A·B + beta·C` with A (m, k), B (k, n), C (m, n), all
/// row-major. One GEMM call, so many frames' blend shapes cost one product.
pub fn gemm(m: usize, k: usize, n: usize, a: &[f64], b: &[f64], beta: f64, c: &mut [f64]) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the slices hold at least m·k, k·n and m·n elements (asserted
    // above) and the strides describe dense row-major matrices within them.
    unsafe {
        matrixmultiply::dgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            k as isize,
            1,
            b.as_ptr(),
            n as isize,
            1,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// Joints J = 𝒥 · v, with `verts` (V, 3) in model space; returns (K, 3).
pub fn regress_joints(regressor: &SparseRows, verts: &[f64]) -> Vec<Vector3<f64>> {
    (0..regressor.rows)
        .map(|k| {
            let mut j = Vector3::zeros();
            for (v, w) in regressor.row(k) {
                j += w * Vector3::new(verts[3 * v], verts[3 * v + 1], verts[3 * v + 2]);
            }
            j
        })
        .collect()
}

/// [`regress_joints`] of each component of a basis band: the joint offsets
/// 𝒥 · b_c per unit coefficient, (K, 3) for each of `band`'s components in
/// order. The same sums in the same order as [`regress_joints`] on the
/// component's own (V, 3) row, so the results are bit-identical.
pub fn regress_band(regressor: &SparseRows, band: &DirsBand<'_>) -> Vec<Vec<Vector3<f64>>> {
    let w = band.components().len();
    let mut out: Vec<Vec<Vector3<f64>>> =
        (0..w).map(|_| Vec::with_capacity(regressor.rows)).collect();
    let mut xyz = [[0.0; DirsBand::WIDTH]; 3];
    let mut acc = Vec::with_capacity(w);
    for k in 0..regressor.rows {
        acc.clear();
        acc.resize(w, Vector3::zeros());
        for (v, wt) in regressor.row(k) {
            for (axis, row) in xyz.iter_mut().enumerate() {
                band.coordinate(3 * v + axis, &mut row[..w]);
            }
            for (j, a) in acc.iter_mut().enumerate() {
                *a += wt * Vector3::new(xyz[0][j], xyz[1][j], xyz[2][j]);
            }
        }
        for (o, &a) in out.iter_mut().zip(&acc) {
            o.push(a);
        }
    }
    out
}

/// The kinematic chain. Inputs: local rotations R_k, rest joints J_k (model
/// space) and parents (parents before children). Returns, per joint,
/// `model_from_joint` G_k (local `T_k = [R_k | J_k − J_parent]`, root
/// `[R_0 | J_0]`) and the skinning transform `A_k = G_k · Translate(−J_k)`,
/// which maps rest model space to posed model space.
pub fn kinematic_chain(
    parents: &[Option<usize>],
    rots: &[Matrix3<f64>],
    joints: &[Vector3<f64>],
) -> (Vec<Rigid>, Vec<Rigid>) {
    let k = parents.len();
    let mut global: Vec<Rigid> = Vec::with_capacity(k);
    for j in 0..k {
        let g = match parents[j] {
            None => Rigid {
                rot: rots[j],
                trans: joints[j],
            },
            Some(p) => global[p].then_after(&Rigid {
                rot: rots[j],
                trans: joints[j] - joints[p],
            }),
        };
        global.push(g);
    }
    let skinning = global
        .iter()
        .zip(joints)
        .map(|(g, jk)| Rigid {
            rot: g.rot,
            trans: g.trans - g.rot * jk,
        })
        .collect();
    (global, skinning)
}

/// A skinning transform flattened for [`skin_lbs`] and [`quads`]:
/// column-major with a zero fourth row (`[4c + r]` is row r of column c,
/// column 3 the translation), so the blend and the product run on whole
/// columns of four lanes (vector registers).
pub type Flat = [f64; 16];

/// The [`Flat`] form of each transform of `skinning`, into `out` (same length).
pub fn flatten(skinning: &[Rigid], out: &mut [Flat]) {
    for (o, a) in out.iter_mut().zip(skinning) {
        let (r, t) = (&a.rot, &a.trans);
        *o = [
            r[(0, 0)],
            r[(1, 0)],
            r[(2, 0)],
            0.0,
            r[(0, 1)],
            r[(1, 1)],
            r[(2, 1)],
            0.0,
            r[(0, 2)],
            r[(1, 2)],
            r[(2, 2)],
            0.0,
            t.x,
            t.y,
            t.z,
            0.0,
        ];
    }
}

/// The skinned position of vertex `v` (rest position `p`): every lane
/// computes what the row-by-row form computes, in the same order:
/// m[4c + r] = Σ_j w_j·A_j[r][c] (from 0, in stored order), then
/// ((m[r]·p0 + m[4 + r]·p1) + m[8 + r]·p2) + m[12 + r] + trans[r].
#[inline(always)]
fn skin_vertex(
    weights: &SparseRows,
    v: usize,
    flat: &[Flat],
    p: [f64; 3],
    tr: [f64; 4],
) -> [f64; 4] {
    let mut m = [0.0f64; 16];
    let (a, b) = (weights.indptr[v], weights.indptr[v + 1]);
    for (&k, &w) in weights.indices[a..b].iter().zip(&weights.values[a..b]) {
        let t = &flat[k as usize];
        for e in 0..16 {
            m[e] += w * t[e];
        }
    }
    let mut o = [0.0f64; 4];
    for r in 0..4 {
        o[r] = m[r] * p[0] + m[4 + r] * p[1] + m[8 + r] * p[2] + m[12 + r] + tr[r];
    }
    o
}

/// Linear blend skinning: `out_v = Σ_k W[v,k]·A_k·(shaped_v + corr_v) +
/// trans`, with `shaped` (V, 3) the shaped rest vertices, `corr` (V, 3) the
/// pose-corrective offsets (empty: none), both in rest model space, and
/// `out` (V, 3) in posed model space. Compiled plain and for AVX
/// (`multiversion`, chosen at run time): the same multiplications and
/// additions in the same order (Rust never fuses them), so the result is
/// bit for bit the same on every x86-64 CPU, and the same as
/// [`skin_quad`]'s.
#[multiversion::multiversion(targets("x86_64+avx"))]
pub fn skin_lbs<T: Store>(
    weights: &SparseRows,
    skinning: &[Rigid],
    shaped: &[f64],
    corr: &[f32],
    trans: [f64; 3],
    out: &mut [T],
) {
    let mut flat = vec![[0.0; 16]; skinning.len()];
    flatten(skinning, &mut flat);
    let tr = [trans[0], trans[1], trans[2], 0.0];
    for v in 0..weights.rows {
        let mut p = [shaped[3 * v], shaped[3 * v + 1], shaped[3 * v + 2]];
        if !corr.is_empty() {
            for c in 0..3 {
                p[c] += corr[3 * v + c] as f64;
            }
        }
        let o = skin_vertex(weights, v, &flat, p, tr);
        for r in 0..3 {
            out[3 * v + r] = T::from_f64(o[r]);
        }
    }
}

/// Frames per group of [`corrective_group`]: two vector registers of
/// float32 lanes.
pub const GROUP: usize = 16;

/// Frames skinned together by [`skin_quad`], one per vector lane.
pub const LANES: usize = 4;

/// A joint's skinning transform for [`LANES`] frames: entry `3c + r` (row
/// r of column c, column 3 the translation) of each frame, frames in
/// lanes.
pub type Quad = [[f64; LANES]; 12];

/// The [`Quad`] of frames `flats[0..]` (up to [`LANES`] of them, each with
/// the [`Flat`] transforms of its K joints) for each joint, into `out` (K).
/// Missing frames' lanes are zero.
pub fn quads(flats: &[&[Flat]], out: &mut [Quad]) {
    for (j, q) in out.iter_mut().enumerate() {
        *q = [[0.0; LANES]; 12];
        for (lane, f) in flats.iter().enumerate().take(LANES) {
            for c in 0..4 {
                for r in 0..3 {
                    q[3 * c + r][lane] = f[j][4 * c + r];
                }
            }
        }
    }
}

/// [`skin_lbs`] of up to [`LANES`] frames at once on the vertices `v0..v0 +
/// nv` (nv = `out[0].len() / 3`), one frame per lane: `tq` the frames'
/// transforms ([`quads`]), `trans[r][lane]` their translations, `shaped[lane]`
/// the block's rest positions of each frame (the same slice for every
/// lane when the shape is shared), and their corrective offsets, when given
/// as `(c, i0)`, at `c[(3·(v − v0) + axis)·GROUP + i0 + lane]` (a
/// [`corrective_group`] block). `out[lane]` gets frame `lane`'s vertices
/// (fewer rows than lanes: the last lanes are computed and dropped). Every
/// lane computes what [`skin_lbs`] computes, with the same operations in
/// the same order, so the values are bit for bit the same; AVX where the
/// CPU has it.
#[allow(clippy::too_many_arguments)]
pub fn skin_quad<T: Store>(
    weights: &SparseRows,
    v0: usize,
    tq: &[Quad],
    trans: [[f64; LANES]; 3],
    shaped: [&[f64]; LANES],
    corr: Option<(&[f32], usize)>,
    out: &mut [&mut [T]],
) {
    let nv = out.first().map_or(0, |o| o.len() / 3);
    assert!(out.len() <= LANES && out.iter().all(|o| o.len() == 3 * nv));
    assert!(shaped.iter().all(|s| s.len() >= 3 * nv) && v0 + nv <= weights.rows);
    let (a, b) = (weights.indptr[v0], weights.indptr[v0 + nv]);
    assert!(
        weights.indices[a..b]
            .iter()
            .all(|&j| (j as usize) < tq.len()),
        "skin_quad: a weight's joint has no transform"
    );
    if let Some((c, i0)) = corr {
        assert!(
            i0 + LANES <= GROUP && c.len() >= 3 * nv * GROUP,
            "skin_quad: correctives"
        );
    }
    let shared = shaped.iter().all(|s| std::ptr::eq(*s, shaped[0]));
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX; the joints, vertices and corrective
            // reads are in bounds (asserted above).
            unsafe {
                if shared {
                    avx::quad::<T, true>(weights, v0, tq, trans, shaped, corr, out)
                } else {
                    avx::quad::<T, false>(weights, v0, tq, trans, shaped, corr, out)
                }
            }
            return;
        }
    }
    skin_quad_portable(weights, v0, tq, trans, shaped, corr, out);
}

/// [`skin_quad`] in portable code (the same operations in the same order).
#[doc(hidden)]
pub fn skin_quad_portable<T: Store>(
    weights: &SparseRows,
    v0: usize,
    tq: &[Quad],
    trans: [[f64; LANES]; 3],
    shaped: [&[f64]; LANES],
    corr: Option<(&[f32], usize)>,
    out: &mut [&mut [T]],
) {
    let nv = out.first().map_or(0, |o| o.len() / 3);
    for l in 0..nv {
        let v = v0 + l;
        let mut m = [[0.0f64; LANES]; 12];
        let (a, b) = (weights.indptr[v], weights.indptr[v + 1]);
        for (&j, &w) in weights.indices[a..b].iter().zip(&weights.values[a..b]) {
            let t = &tq[j as usize];
            for e in 0..12 {
                for lane in 0..LANES {
                    m[e][lane] += w * t[e][lane];
                }
            }
        }
        let mut p = [[0.0f64; LANES]; 3];
        for (axis, pa) in p.iter_mut().enumerate() {
            for lane in 0..LANES {
                pa[lane] = shaped[lane][3 * l + axis];
                if let Some((c, i0)) = corr {
                    pa[lane] += c[(3 * l + axis) * GROUP + i0 + lane] as f64;
                }
            }
        }
        for r in 0..3 {
            for (lane, o) in out.iter_mut().enumerate() {
                let x = m[r][lane] * p[0][lane]
                    + m[3 + r][lane] * p[1][lane]
                    + m[6 + r][lane] * p[2][lane]
                    + m[9 + r][lane]
                    + trans[r][lane];
                o[3 * l + r] = T::from_f64(x);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{Quad, SparseRows, Store, GROUP, LANES};
    use std::arch::x86_64::*;

    /// [`super::skin_quad`] with AVX: one frame per lane of a 4 × f64
    /// register; `SHARED` when every lane has the same rest positions.
    ///
    /// # Safety
    /// The CPU must have AVX, and the caller has checked the bounds that
    /// [`super::skin_quad`] asserts.
    #[target_feature(enable = "avx")]
    pub(super) unsafe fn quad<T: Store, const SHARED: bool>(
        weights: &SparseRows,
        v0: usize,
        tq: &[Quad],
        trans: [[f64; LANES]; 3],
        shaped: [&[f64]; LANES],
        corr: Option<(&[f32], usize)>,
        out: &mut [&mut [T]],
    ) {
        let nv = out.first().map_or(0, |o| o.len() / 3);
        let tr = trans.map(|t| _mm256_loadu_pd(t.as_ptr()));
        let (idx, val, ptr) = (
            weights.indices.as_ptr(),
            weights.values.as_ptr(),
            weights.indptr.as_ptr(),
        );
        let tqp = tq.as_ptr().cast::<f64>();
        let mut lanes = [0.0f64; LANES];
        for l in 0..nv {
            let v = v0 + l;
            let mut m = [_mm256_setzero_pd(); 12];
            for e in *ptr.add(v)..*ptr.add(v + 1) {
                let t = tqp.add(*idx.add(e) as usize * 12 * LANES);
                let w = _mm256_set1_pd(*val.add(e));
                for (i, me) in m.iter_mut().enumerate() {
                    *me = _mm256_add_pd(*me, _mm256_mul_pd(w, _mm256_loadu_pd(t.add(i * LANES))));
                }
            }
            let mut p = [_mm256_setzero_pd(); 3];
            for (axis, pa) in p.iter_mut().enumerate() {
                let i = 3 * l + axis;
                let s = if SHARED {
                    _mm256_set1_pd(*shaped[0].get_unchecked(i))
                } else {
                    _mm256_setr_pd(
                        *shaped[0].get_unchecked(i),
                        *shaped[1].get_unchecked(i),
                        *shaped[2].get_unchecked(i),
                        *shaped[3].get_unchecked(i),
                    )
                };
                *pa = match corr {
                    Some((c, i0)) => _mm256_add_pd(
                        s,
                        _mm256_cvtps_pd(_mm_loadu_ps(c.as_ptr().add(i * GROUP + i0))),
                    ),
                    None => s,
                };
            }
            for r in 0..3 {
                let o = _mm256_add_pd(
                    _mm256_add_pd(
                        _mm256_add_pd(
                            _mm256_add_pd(_mm256_mul_pd(m[r], p[0]), _mm256_mul_pd(m[3 + r], p[1])),
                            _mm256_mul_pd(m[6 + r], p[2]),
                        ),
                        m[9 + r],
                    ),
                    tr[r],
                );
                _mm256_storeu_pd(lanes.as_mut_ptr(), o);
                for (lane, row) in out.iter_mut().enumerate() {
                    *row.get_unchecked_mut(3 * l + r) = T::from_f64(lanes[lane]);
                }
            }
        }
    }
}

/// Pose features of `n` frames, (n, P) row-major, packed for
/// [`corrective_group`] in groups of [`GROUP`] frames: feature k of frame
/// `g·GROUP + ii` at `out[(g·P + k)·GROUP + ii]`, so each group's (P,
/// GROUP) block is contiguous (frames past `n` are zero).
pub fn pack_features(feats: &[f64], n: usize, p: usize, out: &mut Vec<f32>) {
    out.clear();
    out.resize(n.div_ceil(GROUP) * p * GROUP, 0.0);
    for (i, row) in feats.chunks_exact(p).take(n).enumerate() {
        let (g, ii) = (i / GROUP, i % GROUP);
        for (k, &x) in row.iter().enumerate() {
            out[(g * p + k) * GROUP + ii] = x as f32;
        }
    }
}

/// The pose-corrective offsets of one group of [`GROUP`] frames on the
/// coordinates `j0..j0 + out.len() / GROUP`: `out[(j − j0)·GROUP + ii] =
/// Σ_k feats[k·GROUP + ii]·B[k][j]`, with `feats` the group's (P, GROUP)
/// block of [`pack_features`] (P = `p`) and the basis `B[k][j] =
/// basis[k·rs + j·cs]`. Each sum runs over k in order from zero, one
/// fused multiply-add per term where the CPU has FMA (AVX2 + FMA: the
/// operations of matrixmultiply's float32 kernel, so the values are the
/// ones its GEMM gives), otherwise a multiplication then an addition
/// ([`corrective_group_portable`]).
pub fn corrective_group(
    feats: &[f32],
    p: usize,
    basis: &[f32],
    (rs, cs): (usize, usize),
    j0: usize,
    out: &mut [f32],
) {
    let w = out.len() / GROUP;
    if w == 0 {
        return;
    }
    assert!(p * GROUP <= feats.len(), "corrective_group: features");
    assert!(
        p == 0 || (p - 1) * rs + (j0 + w - 1) * cs < basis.len(),
        "corrective_group: view of the basis"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA (checked above); every
            // feature read lies below p·GROUP and every basis read at or
            // below (p − 1)·rs + (j0 + w − 1)·cs (asserted above); `out`
            // holds w·GROUP values.
            unsafe { fma::group(feats, p, basis, (rs, cs), j0, out) };
            return;
        }
    }
    corrective_group_portable(feats, p, basis, (rs, cs), j0, out);
}

/// [`corrective_group`] without FMA: each term a float32 multiplication,
/// then an addition.
#[doc(hidden)]
pub fn corrective_group_portable(
    feats: &[f32],
    p: usize,
    basis: &[f32],
    (rs, cs): (usize, usize),
    j0: usize,
    out: &mut [f32],
) {
    for (jl, o) in out.chunks_exact_mut(GROUP).enumerate() {
        let j = j0 + jl;
        o.fill(0.0);
        for k in 0..p {
            let b = basis[k * rs + j * cs];
            let f = &feats[k * GROUP..(k + 1) * GROUP];
            for (acc, &x) in o.iter_mut().zip(f) {
                *acc += x * b;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod fma {
    use super::GROUP;
    use std::arch::x86_64::*;

    /// Coordinates per register tile: 6 × 2 accumulators, enough to hide
    /// the FMA latency.
    const TILE: usize = 6;

    /// [`super::corrective_group`] with AVX2 and FMA.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA, and the reads described by the
    /// arguments must lie within the slices (the caller asserts it).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn group(
        feats: &[f32],
        p: usize,
        basis: &[f32],
        (rs, cs): (usize, usize),
        j0: usize,
        out: &mut [f32],
    ) {
        let w = out.len() / GROUP;
        let f = feats.as_ptr();
        let o = out.as_mut_ptr();
        let b = |jl: usize| basis.as_ptr().add((j0 + jl) * cs);
        let mut jl = 0;
        while jl + TILE <= w {
            tile::<TILE>(f, p, b(jl), rs, cs, o.add(jl * GROUP));
            jl += TILE;
        }
        while jl < w {
            tile::<1>(f, p, b(jl), rs, cs, o.add(jl * GROUP));
            jl += 1;
        }
    }

    /// `W` coordinates × [`GROUP`] frames: `o[c·GROUP + ii] = Σ_k
    /// f[k·GROUP + ii]·b[k·rs + c·cs]`, one FMA per term from zero.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile<const W: usize>(
        f: *const f32,
        p: usize,
        b: *const f32,
        rs: usize,
        cs: usize,
        o: *mut f32,
    ) {
        let mut lo = [_mm256_setzero_ps(); W];
        let mut hi = [_mm256_setzero_ps(); W];
        for k in 0..p {
            let fk = f.add(k * GROUP);
            let (f0, f1) = (_mm256_loadu_ps(fk), _mm256_loadu_ps(fk.add(8)));
            let bk = b.add(k * rs);
            for c in 0..W {
                let bb = _mm256_broadcast_ss(&*bk.add(c * cs));
                lo[c] = _mm256_fmadd_ps(f0, bb, lo[c]);
                hi[c] = _mm256_fmadd_ps(f1, bb, hi[c]);
            }
        }
        for c in 0..W {
            _mm256_storeu_ps(o.add(c * GROUP), lo[c]);
            _mm256_storeu_ps(o.add(c * GROUP + 8), hi[c]);
        }
    }
}

/// What a kernel's results are stored as: f64 itself, or f32 rounded from
/// the f64 result (`x as f32`, so a float32 output has the bits a later
/// conversion of the f64 result would give).
pub trait Store: Copy + Default + Send + Sync + bytemuck::Zeroable {
    /// The stored form of `x`.
    fn from_f64(x: f64) -> Self;
}

impl Store for f64 {
    #[inline(always)]
    fn from_f64(x: f64) -> f64 {
        x
    }
}

impl Store for f32 {
    #[inline(always)]
    fn from_f64(x: f64) -> f32 {
        x as f32
    }
}

/// Unit vertex normals (V, 3) of the points `p` (V, 3): each vertex sums
/// the cross products of its faces (area-weighted face normals) and
/// normalises the sum. The one rule for a vertex on no face or only on
/// degenerate faces (a zero or non-finite sum): its normal is +Y, so every
/// normal is unit length (glTF requires it). Face indices must be < V.
pub fn vertex_normals(p: &[f64], faces: &[[u32; 3]], n: &mut [f64]) {
    // Whole points, so each face costs three bounds checks, not nine.
    let pts: Vec<[f64; 3]> = p.chunks_exact(3).map(|q| [q[0], q[1], q[2]]).collect();
    let mut acc = vec![[0.0f64; 3]; pts.len()];
    for t in faces {
        let [a, b, c] = t.map(|i| i as usize);
        let (pa, pb, pc) = (pts[a], pts[b], pts[c]);
        let e1 = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
        let e2 = [pc[0] - pa[0], pc[1] - pa[1], pc[2] - pa[2]];
        let x = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        for i in [a, b, c] {
            let q = &mut acc[i];
            q[0] += x[0];
            q[1] += x[1];
            q[2] += x[2];
        }
    }
    for (out, q) in n.chunks_exact_mut(3).zip(&acc) {
        let l = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
        if l > 0.0 && l.is_finite() {
            out.iter_mut().zip(q).for_each(|(o, x)| *o = x / l);
        } else {
            out.copy_from_slice(&[0.0, 1.0, 0.0]);
        }
    }
}
