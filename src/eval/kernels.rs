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

/// Single-precision [`gemm`] with `beta = 0`: `C = A·B`, with A (m, k)
/// and C (m, n) dense row-major and B (k, n) given by its row and column
/// strides (so a file's (n, k) layout is read in place, no transposed copy).
pub fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    b: &[f32],
    (rsb, csb): (usize, usize),
    c: &mut [f32],
) {
    assert!(a.len() >= m * k && c.len() >= m * n);
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        k == 0 || (k - 1) * rsb + (n - 1) * csb < b.len(),
        "sgemm: view of b"
    );
    // SAFETY: A and C hold m·k and m·n elements (asserted above) with dense
    // row-major strides; the last element of B's view lies within `b`.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            k as isize,
            1,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            0.0,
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

/// Linear blend skinning: `out_v = Σ_k W[v,k]·A_k·(shaped_v + corr_v) +
/// trans`, with `shaped` (V, 3) the shaped rest vertices, `corr` (V, 3) the
/// pose-corrective offsets (empty: none), both in rest model space, and
/// `out` (V, 3) in posed model space. Compiled plain and for AVX
/// (`multiversion`, chosen at run time): the same multiplications and
/// additions in the same order (Rust never fuses them), so the result is
/// bit for bit the same on every x86-64 CPU.
#[multiversion::multiversion(targets("x86_64+avx"))]
pub fn skin_lbs<T: Store>(
    weights: &SparseRows,
    skinning: &[Rigid],
    shaped: &[f64],
    corr: &[f32],
    trans: [f64; 3],
    out: &mut [T],
) {
    // Each transform column-major with a zero fourth row, so the blend and
    // the product run on whole columns of four lanes (vector registers);
    // every lane computes what the row-by-row form computes, in the same
    // order: m[4c + r] = Σ_j w_j·A_j[r][c], then
    // ((m[r]·p0 + m[4 + r]·p1) + m[8 + r]·p2) + m[12 + r] + trans[r].
    let flat: Vec<[f64; 16]> = skinning
        .iter()
        .map(|a| {
            let (r, t) = (&a.rot, &a.trans);
            [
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
            ]
        })
        .collect();
    let tr = [trans[0], trans[1], trans[2], 0.0];
    for v in 0..weights.rows {
        let mut p = [shaped[3 * v], shaped[3 * v + 1], shaped[3 * v + 2]];
        if !corr.is_empty() {
            for c in 0..3 {
                p[c] += corr[3 * v + c] as f64;
            }
        }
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
        for r in 0..3 {
            out[3 * v + r] = T::from_f64(o[r]);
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
