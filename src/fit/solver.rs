//! The fitting maths: a model in *point form* (rest points that blend
//! shapes move, skinning weights, pose correctives, regressed joints), its
//! forward pass, its analytic Jacobian, and damped Gauss–Newton
//! (Levenberg–Marquardt) on the point residual.
//!
//! Parameters of a frame: θ (axis-angle per joint, local to the parent),
//! the translation t, and the shape-basis coefficients (β, ψ, DMPL), some
//! free per frame, some shared by a sequence, the rest fixed.
//!
//! Jacobian of a posed point `v_i = Σ_k W_ik·A_k·(s_i + c_i) + t`:
//! - θ_j through the chain: every point of joint j's subtree turns about
//!   the posed joint o_j, so `∂v_i/∂θ_j = −[Σ_{k ⊂ j} W_ik (y_ik − o_j)]×
//!   · R^G_parent(j) · J_l(θ_j)`, with y_ik = A_k (s_i + c_i) and J_l the
//!   left Jacobian of the SO(3) exponential (the derivative of Rodrigues:
//!   `R(θ + dθ) = exp([J_l(θ) dθ]×) R(θ)`);
//! - θ_j through the correctives: `M_i · P_ij · ∂vec(R_j − I)/∂θ_j`, with
//!   M_i = Σ_k W_ik R^G_k and P_ij the 3×9 corrective block of the point;
//! - a coefficient c: `M_i S_ic + Σ_k W_ik U_kc`, where U_kc is how the
//!   skinning translation of joint k moves with the joints J(c):
//!   `U_k = U_parent + (R^G_parent − R^G_k)·∂J_k/∂c`;
//! - t: the identity.
//!
//! Each point's Jacobian row block is sparse (the ancestors of its
//! influences, the joints whose corrective block is non-zero on it, t and
//! the coefficient columns), so the normal equations are accumulated point
//! by point in O(V·m²) with m ≈ 30–60, never as a dense 3V × n product.

use std::borrow::Cow;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use crate::eval::kernels::{rodrigues, Rigid};
use crate::model::SparseRows;

/// A skinned point set: the rest points `base + Σ_c coeff_c · basis_c`,
/// skinned by `weights` after the pose correctives, with joints
/// `joints_base + Σ_c coeff_c · joints_basis_c`. Model vertices for mesh
/// fits, the joints themselves (one weight each, no correctives) for IK.
#[derive(Debug, Clone)]
pub struct Points<'a> {
    /// Rest points (N, 3), model space.
    pub base: Cow<'a, [f64]>,
    /// Shape basis, component-major (S, 3N).
    pub basis: Cow<'a, [f64]>,
    /// Skinning weights (N, K).
    pub weights: Cow<'a, SparseRows>,
    /// Parents (parents before children).
    pub parents: Cow<'a, [Option<usize>]>,
    /// Rest joints of the base (K).
    pub joints_base: Vec<Vector3<f64>>,
    /// Joint basis (S, K, 3): how each coefficient moves each rest joint.
    pub joints_basis: Vec<f64>,
    /// Corrective blocks per point, CSR over points: `corr_ptr` (N + 1),
    /// the joint of each block and its 27 values `[9·c + e]` = offset of
    /// coordinate c per unit of feature e = 3·row + col of R_j − I.
    pub corr_ptr: Vec<usize>,
    /// Joint of each corrective block.
    pub corr_joint: Vec<u32>,
    /// Values of each corrective block.
    pub corr_vals: Vec<[f64; 27]>,
    /// The [`NormalPlan`] of each [`Active`] mode, built on first use (the
    /// fields above must not change after that).
    pub plans: [std::sync::OnceLock<NormalPlan>; 3],
}

impl<'a> Points<'a> {
    /// Number of points N.
    pub fn n(&self) -> usize {
        self.base.len() / 3
    }
    /// Number of joints K.
    pub fn k(&self) -> usize {
        self.parents.len()
    }
    /// Number of basis components S.
    pub fn s(&self) -> usize {
        self.joints_basis.len() / (3 * self.k().max(1))
    }

    /// Vertex form of a body model: its vertices, shape basis and
    /// correctives (blocks that are exactly zero on a vertex are dropped;
    /// the Jacobian stays exact).
    pub fn of_model(model: &'a crate::model::BodyModel) -> Points<'a> {
        let v = model.n_verts();
        let k = model.n_joints();
        let s = model.n_shape_total();
        let n3 = 3 * v;
        let joints_base =
            crate::eval::kernels::regress_joints(&model.joint_regressor, &model.v_template);
        let mut joints_basis = vec![0.0; s * k * 3];
        for c in 0..s {
            let j = crate::eval::kernels::regress_joints(
                &model.joint_regressor,
                &model.shapedirs[c * n3..(c + 1) * n3],
            );
            for (kk, jv) in j.iter().enumerate() {
                for d in 0..3 {
                    joints_basis[(c * k + kk) * 3 + d] = jv[d];
                }
            }
        }
        let mut corr_ptr = vec![0];
        let mut corr_joint = Vec::new();
        let mut corr_vals = Vec::new();
        let pd = &model.posedirs;
        if !pd.is_empty() {
            for i in 0..v {
                for j in 1..k {
                    let mut blk = [0.0; 27];
                    let mut any = false;
                    for e in 0..9 {
                        let row = &pd[((j - 1) * 9 + e) * n3..];
                        for c in 0..3 {
                            let x = row[3 * i + c];
                            blk[9 * c + e] = x;
                            any |= x != 0.0;
                        }
                    }
                    if any {
                        corr_joint.push(j as u32);
                        corr_vals.push(blk);
                    }
                }
                corr_ptr.push(corr_joint.len());
            }
        } else {
            corr_ptr.resize(v + 1, 0);
        }
        Points {
            base: Cow::Borrowed(&model.v_template),
            basis: Cow::Borrowed(&model.shapedirs),
            weights: Cow::Borrowed(&model.weights),
            parents: Cow::Borrowed(&model.parents),
            joints_base,
            joints_basis,
            corr_ptr,
            corr_joint,
            corr_vals,
            plans: Default::default(),
        }
    }

    /// Joint form of a model, for inverse kinematics: the posed joints are
    /// the points (`A_k J_k + t`), with no correctives.
    pub fn joints_of(vertex_form: &Points<'_>) -> Points<'static> {
        let k = vertex_form.k();
        let s = vertex_form.s();
        let mut base = Vec::with_capacity(3 * k);
        for j in &vertex_form.joints_base {
            base.extend_from_slice(&[j.x, j.y, j.z]);
        }
        let mut dense = vec![0.0; k * k];
        for j in 0..k {
            dense[j * k + j] = 1.0;
        }
        Points {
            base: Cow::Owned(base),
            basis: Cow::Owned(vertex_form.joints_basis.clone()),
            weights: Cow::Owned(SparseRows::from_dense(k, k, &dense)),
            parents: Cow::Owned(vertex_form.parents.to_vec()),
            joints_base: vertex_form.joints_base.clone(),
            joints_basis: vertex_form.joints_basis.clone(),
            corr_ptr: vec![0; k + 1],
            corr_joint: Vec::new(),
            corr_vals: Vec::new(),
            plans: Default::default(),
        }
        .checked_s(s)
    }

    /// The plan of [`normal_equations`] for `active`, built once.
    pub fn plan(&self, active: Active) -> &NormalPlan {
        let slot = match active {
            Active::All => 0,
            Active::AllSkinningHessian => 1,
            Active::Linear => 2,
        };
        self.plans[slot].get_or_init(|| NormalPlan::new(self, active))
    }

    fn checked_s(self, s: usize) -> Self {
        debug_assert_eq!(self.s(), s);
        self
    }
}

/// Parameters of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameParams {
    /// Axis-angle per joint (K).
    pub theta: Vec<[f64; 3]>,
    /// Translation added after skinning.
    pub trans: [f64; 3],
    /// All S basis coefficients (free and fixed).
    pub coeffs: Vec<f64>,
}

impl FrameParams {
    /// The rest pose with coefficients `coeffs`.
    pub fn rest(k: usize, coeffs: Vec<f64>) -> FrameParams {
        FrameParams {
            theta: vec![[0.0; 3]; k],
            trans: [0.0; 3],
            coeffs,
        }
    }
}

/// Which basis coefficients are free, per frame and shared by all frames.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Layout {
    /// Components free in every frame (expression, DMPL, per-frame β).
    pub frame_coeffs: Vec<usize>,
    /// Components shared by the sequence (β with `--shape shared`).
    pub shared_coeffs: Vec<usize>,
}

impl Layout {
    /// Free parameters of one frame: 3K + 3 + per-frame coefficients.
    pub fn n_frame(&self, k: usize) -> usize {
        3 * k + 3 + self.frame_coeffs.len()
    }
}

/// Robust loss on a point's residual distance.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Loss {
    /// Plain least squares.
    #[default]
    L2,
    /// Huber with the given scale (metres): quadratic below, linear above.
    Huber(f64),
    /// Cauchy (Lorentzian) with the given scale (metres).
    Cauchy(f64),
}

impl Loss {
    /// (ρ(d²), IRLS weight ρ'(d²)) for a squared distance `d2`.
    pub fn eval(self, d2: f64) -> (f64, f64) {
        match self {
            Loss::L2 => (d2, 1.0),
            Loss::Huber(s) => {
                if d2 <= s * s {
                    (d2, 1.0)
                } else {
                    let d = d2.sqrt();
                    (2.0 * s * d - s * s, s / d)
                }
            }
            Loss::Cauchy(s) => {
                let s2 = s * s;
                (s2 * (1.0 + d2 / s2).ln(), 1.0 / (1.0 + d2 / s2))
            }
        }
    }
}

/// The left Jacobian of the SO(3) exponential at θ.
pub fn left_jacobian(r: [f64; 3]) -> Matrix3<f64> {
    let v = Vector3::new(r[0], r[1], r[2]);
    let a2 = v.norm_squared();
    let k = skew(&v);
    if a2 < 1e-12 {
        return Matrix3::identity() + k * 0.5 + k * k * (1.0 / 6.0);
    }
    let a = a2.sqrt();
    Matrix3::identity() + k * ((1.0 - a.cos()) / a2) + k * k * ((a - a.sin()) / (a2 * a))
}

/// The skew (cross-product) matrix of `v`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Rotation vector of a rotation matrix (angle in [0, π]).
pub fn log_rotation(r: &Matrix3<f64>) -> [f64; 3] {
    let rot = nalgebra::Rotation3::from_matrix_unchecked(*r);
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rot);
    let v = q.scaled_axis();
    [v.x, v.y, v.z]
}

/// A frame evaluated: everything the Jacobian needs.
#[derive(Debug, Clone, Default)]
pub struct Evaluated {
    /// Local rotations R_k.
    pub rots: Vec<Matrix3<f64>>,
    /// `model_from_joint` G_k.
    pub global: Vec<Rigid>,
    /// Skinning transforms A_k.
    pub skinning: Vec<Rigid>,
    /// Rest joints J_k for the frame's coefficients.
    pub joints: Vec<Vector3<f64>>,
    /// Shaped + corrected rest points s + c (N, 3).
    pub rest: Vec<f64>,
    /// Posed points including t (N, 3).
    pub posed: Vec<f64>,
}

/// Shaped rest points and rest joints for coefficients `coeffs`.
pub fn shaped(pts: &Points<'_>, coeffs: &[f64]) -> (Vec<f64>, Vec<Vector3<f64>>) {
    let n3 = pts.base.len();
    let k = pts.k();
    let mut s = pts.base.to_vec();
    let mut j = pts.joints_base.clone();
    for (c, &x) in coeffs.iter().enumerate() {
        if x == 0.0 {
            continue;
        }
        for (o, b) in s.iter_mut().zip(&pts.basis[c * n3..(c + 1) * n3]) {
            *o += x * b;
        }
        for (kk, jk) in j.iter_mut().enumerate() {
            let o = (c * k + kk) * 3;
            *jk += Vector3::new(
                pts.joints_basis[o],
                pts.joints_basis[o + 1],
                pts.joints_basis[o + 2],
            ) * x;
        }
    }
    (s, j)
}

/// Evaluate one frame. `shape` (the shaped points and joints of the
/// frame's coefficients) may be passed when it is known.
pub fn evaluate(
    pts: &Points<'_>,
    p: &FrameParams,
    shape: Option<&(Vec<f64>, Vec<Vector3<f64>>)>,
) -> Evaluated {
    let mut out = Evaluated::default();
    match shape {
        Some(s) => evaluate_into(pts, p, s, &mut out),
        None => evaluate_into(pts, p, &shaped(pts, &p.coeffs), &mut out),
    }
    out
}

/// [`evaluate`] into the buffers of `out` (no allocation once they have
/// their size).
pub fn evaluate_into(
    pts: &Points<'_>,
    p: &FrameParams,
    shape: &(Vec<f64>, Vec<Vector3<f64>>),
    out: &mut Evaluated,
) {
    let feats = pose_chain(pts, p, &shape.1, out);
    let n = pts.n();
    // Every entry is written below: no copy of the shaped points first.
    out.rest.resize(3 * n, 0.0);
    out.posed.resize(3 * n, 0.0);
    let t = Vector3::new(p.trans[0], p.trans[1], p.trans[2]);
    for i in 0..n {
        let x = corrected(pts, &feats, &shape.0, i);
        out.rest[3 * i..3 * i + 3].copy_from_slice(x.as_slice());
        let mut y = t;
        for (k, wk) in pts.weights.row(i) {
            y += out.skinning[k].apply(&x) * wk;
        }
        out.posed[3 * i..3 * i + 3].copy_from_slice(y.as_slice());
    }
}

/// The rotations, the kinematic chain and the joints of `out` for `p`;
/// returns the corrective features vec(R_j − I) per joint (none on the root).
fn pose_chain(
    pts: &Points<'_>,
    p: &FrameParams,
    joints: &[Vector3<f64>],
    out: &mut Evaluated,
) -> Vec<[f64; 9]> {
    out.rots.clear();
    out.rots.extend(p.theta.iter().map(|&r| rodrigues(r)));
    let (global, skinning) = crate::eval::kernels::kinematic_chain(&pts.parents, &out.rots, joints);
    out.global = global;
    out.skinning = skinning;
    out.joints.clear();
    out.joints.extend_from_slice(joints);
    let mut feats = vec![[0.0; 9]; pts.k()];
    for (j, r) in out.rots.iter().enumerate().skip(1) {
        for row in 0..3 {
            for col in 0..3 {
                feats[j][3 * row + col] = r[(row, col)] - if row == col { 1.0 } else { 0.0 };
            }
        }
    }
    feats
}

/// Point `i` of the shaped rest points `shaped` plus its pose correctives
/// for the features `feats`. Always inlined: it runs once per point in
/// every evaluation, and inlined into the AVX version of
/// [`evaluate_gradient_into`] it is compiled for AVX too.
#[inline(always)]
fn corrected(pts: &Points<'_>, feats: &[[f64; 9]], shaped: &[f64], i: usize) -> Vector3<f64> {
    let mut x = point(shaped, i);
    for b in pts.corr_ptr[i]..pts.corr_ptr[i + 1] {
        let f = &feats[pts.corr_joint[b] as usize];
        let blk = &pts.corr_vals[b];
        for c in 0..3 {
            let row = &blk[9 * c..9 * c + 9];
            x[c] += row.iter().zip(f).map(|(a, b)| a * b).sum::<f64>();
        }
    }
    x
}

/// Cost Σ_i ρ(|v_i − target_i|²) of an evaluated frame.
pub fn cost(posed: &[f64], target: &[f64], loss: Loss) -> f64 {
    posed
        .chunks_exact(3)
        .zip(target.chunks_exact(3))
        .map(|(a, b)| {
            let d2 = (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2);
            loss.eval(d2).0
        })
        .sum()
}

/// Normal equations of one frame over [frame parameters | shared
/// coefficients]: `h` (n × n, upper triangle filled, then mirrored) and the
/// gradient `g` = Jᵀ W r.
pub struct Normal {
    /// Gauss–Newton matrix JᵀWJ.
    pub h: DMatrix<f64>,
    /// JᵀWr.
    pub g: DVector<f64>,
}

/// Which columns take part: all, or only t and the coefficients (the
/// linear solve of the initialisation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Active {
    /// Every parameter.
    All,
    /// Every parameter, with the pose correctives left out of JᵀWJ (not
    /// of the gradient JᵀWr, which stays exact): a Gauss–Newton matrix of
    /// the skinning alone. The correctives move a point by millimetres per
    /// radian where the chain moves it by decimetres, so steps stay nearly
    /// Newton steps, the minimum is the same (the gradient is exact), and
    /// a point's product then involves only the joints below its
    /// influences' common ancestor.
    AllSkinningHessian,
    /// Translation and coefficients only (θ held).
    Linear,
}

/// Per-frame pieces shared by all points of the Jacobian.
struct FrameJac {
    /// R^G_parent(j) · J_l(θ_j).
    wrot: Vec<Matrix3<f64>>,
    /// ∂vec(R_j)/∂θ_j, m-th column as a 3×3 matrix.
    drot: Vec<[Matrix3<f64>; 3]>,
    /// U_k for every coefficient column (K × n_coeff columns).
    u: Vec<Vector3<f64>>,
}

fn frame_jac(pts: &Points<'_>, p: &FrameParams, ev: &Evaluated, cols: &[usize]) -> FrameJac {
    let k = pts.k();
    let mut wrot = Vec::with_capacity(k);
    let mut drot = Vec::with_capacity(k);
    for j in 0..k {
        let jl = left_jacobian(p.theta[j]);
        let parent_rot = pts.parents[j].map_or(Matrix3::identity(), |q| ev.global[q].rot);
        wrot.push(parent_rot * jl);
        let mut d = [Matrix3::zeros(); 3];
        for (m, dm) in d.iter_mut().enumerate() {
            let w = jl.column(m).into_owned();
            *dm = skew(&w) * ev.rots[j];
        }
        drot.push(d);
    }
    let nc = cols.len();
    let mut u = vec![Vector3::zeros(); k * nc];
    for j in 0..k {
        let parent_rot = pts.parents[j].map_or(Matrix3::identity(), |q| ev.global[q].rot);
        let diff = parent_rot - ev.global[j].rot;
        for (ci, &c) in cols.iter().enumerate() {
            let o = (c * k + j) * 3;
            let dj = Vector3::new(
                pts.joints_basis[o],
                pts.joints_basis[o + 1],
                pts.joints_basis[o + 2],
            );
            let up = pts.parents[j].map_or(Vector3::zeros(), |q| u[q * nc + ci]);
            u[j * nc + ci] = up + diff * dj;
        }
    }
    FrameJac { wrot, drot, u }
}

/// Sums over the points of one group (the points whose moment joints are
/// the path from the root to the group's joint), in the residual weight
/// `wl` and the points' total skinning weight `w`, of the skinned point
/// `y = Σ_k W_k A_k x` (without t).
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    used: bool,
    /// Σ wl·w².
    s0: f64,
    /// Σ wl·w·y.
    s1: Vector3<f64>,
    /// Σ wl·y·yᵀ.
    s2: Matrix3<f64>,
    /// Σ wl·y × r.
    g1: Vector3<f64>,
    /// Σ wl·w·r.
    g0: Vector3<f64>,
}

/// Add `v` to the symmetric matrix's entry (a, b), stored in the upper triangle.
#[inline]
fn add_sym(hf: &mut [f64], n: usize, a: usize, b: usize, v: f64) {
    let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
    hf[lo * n + hi] += v;
}

/// The shape of every point's Jacobian rows in [`normal_equations`]: which
/// joints need per-point products (its *explicit* joints), which influences
/// each of them moves, its corrective block, and the group of its *moment
/// joints*. It depends on the weights, the tree and which corrective blocks
/// are present, not on the pose, so it is built once per point set and
/// mode ([`Points::plan`]).
///
/// Points with the same explicit joints and group form a *class*; the
/// plan lists the points class by class, so that a class's JᵀWJ block is
/// accumulated densely (its columns are contiguous in a small matrix) and
/// added to the frame's matrix once.
#[derive(Debug, Clone, Default)]
pub struct NormalPlan {
    /// Points, class by class.
    order: Vec<u32>,
    /// The classes in `order`.
    classes: Vec<PlanClass>,
    /// Per point of `order`, its first entry in `corr` / `infl_ptr`.
    entry: Vec<u32>,
    /// Per (point, explicit joint): the joint's corrective block on the
    /// point, `u32::MAX` when none is used.
    corr: Vec<u32>,
    /// Per (point, explicit joint): range into `infl_pos` (one more entry).
    infl_ptr: Vec<u32>,
    /// Positions, in the point's weight row, of the influences in the
    /// joint's subtree.
    infl_pos: Vec<u16>,
}

#[derive(Debug, Clone)]
struct PlanClass {
    /// Range into `order`.
    points: std::ops::Range<usize>,
    /// Explicit joints, ascending.
    joints: Vec<usize>,
    /// Last joint of the moment path.
    group: Option<usize>,
}

impl NormalPlan {
    /// The plan for `active` (what takes part in JᵀWJ).
    pub fn new(pts: &Points<'_>, active: Active) -> NormalPlan {
        let k = pts.k();
        let theta_cols = active != Active::Linear;
        let exact_corr = active == Active::All;
        // Per point: its explicit joints (ascending) with (corrective block,
        // influence positions), and its group.
        type PointShape = (Vec<(usize, u32, Vec<u16>)>, Option<usize>);
        let mut shapes: Vec<PointShape> = Vec::with_capacity(pts.n());
        let mut count = vec![0usize; k];
        let mut corr = vec![u32::MAX; k];
        let mut infl: Vec<Vec<u16>> = vec![Vec::new(); k];
        let mut present = vec![false; k];
        let mut moment = vec![false; k];
        for i in 0..pts.n() {
            present.iter_mut().for_each(|x| *x = false);
            if !theta_cols {
                shapes.push((Vec::new(), None));
                continue;
            }
            let mut n_infl = 0;
            for (pos, (kk, _)) in pts.weights.row(i).enumerate() {
                n_infl += 1;
                let mut j = Some(kk);
                while let Some(q) = j {
                    if !present[q] {
                        present[q] = true;
                        count[q] = 0;
                        corr[q] = u32::MAX;
                        infl[q].clear();
                        moment[q] = false;
                    }
                    count[q] += 1;
                    infl[q].push(pos as u16);
                    j = pts.parents[q];
                }
            }
            if exact_corr {
                for b in pts.corr_ptr[i]..pts.corr_ptr[i + 1] {
                    let q = pts.corr_joint[b] as usize;
                    if !present[q] {
                        present[q] = true;
                        count[q] = 0;
                        infl[q].clear();
                        moment[q] = false;
                    }
                    corr[q] = b as u32;
                }
            }
            // The joints holding every influence form a path from the root
            // to the deepest of them (children have larger indices); the
            // moment joints are that path above its first corrective.
            let deepest = (0..k)
                .rev()
                .find(|&j| present[j] && n_infl > 0 && count[j] == n_infl);
            let mut group = None;
            if let Some(d) = deepest {
                let mut end = Some(d);
                let mut j = Some(d);
                while let Some(q) = j {
                    if corr[q] != u32::MAX {
                        end = pts.parents[q];
                    }
                    j = pts.parents[q];
                }
                group = end;
                let mut j = end;
                while let Some(q) = j {
                    moment[q] = true;
                    j = pts.parents[q];
                }
            }
            let explicit = (0..k)
                .filter(|&j| present[j] && !moment[j])
                .map(|j| (j, corr[j], infl[j].clone()))
                .collect();
            shapes.push((explicit, group));
        }
        // Classes in order of first appearance (deterministic).
        let mut index: std::collections::HashMap<(Vec<usize>, Option<usize>), usize> =
            std::collections::HashMap::new();
        let mut members: Vec<Vec<u32>> = Vec::new();
        let mut keys = Vec::new();
        for (i, (ex, group)) in shapes.iter().enumerate() {
            let key = (ex.iter().map(|e| e.0).collect::<Vec<_>>(), *group);
            let c = *index.entry(key.clone()).or_insert_with(|| {
                members.push(Vec::new());
                keys.push(key);
                members.len() - 1
            });
            members[c].push(i as u32);
        }
        let mut plan = NormalPlan::default();
        plan.infl_ptr.push(0);
        for (m, (joints, group)) in members.into_iter().zip(keys) {
            let start = plan.order.len();
            for i in m {
                plan.order.push(i);
                plan.entry.push(plan.corr.len() as u32);
                for (_, b, pos) in &shapes[i as usize].0 {
                    plan.corr.push(*b);
                    plan.infl_pos.extend_from_slice(pos);
                    plan.infl_ptr.push(plan.infl_pos.len() as u32);
                }
            }
            plan.classes.push(PlanClass {
                points: start..plan.order.len(),
                joints,
                group,
            });
        }
        plan.entry.push(plan.corr.len() as u32);
        plan
    }
}

/// `lh` (m × m, upper triangle, row-major) += wl·JᵀJ and `lg` += wl·Jᵀr
/// for one point's three Jacobian rows `rows` (m each): the inner loop of
/// [`normal_equations`]. Written over slices so that it vectorises; every
/// entry's sum is formed in the same order whatever the lanes, so the
/// result does not depend on the instruction set.
#[inline(always)]
fn rank3_update(lh: &mut [f64], lg: &mut [f64], rows: [&[f64]; 3], wl: f64, r: &Vector3<f64>) {
    let m = lg.len();
    let (j0, j1, j2) = (&rows[0][..m], &rows[1][..m], &rows[2][..m]);
    for a in 0..m {
        let (w0, w1, w2) = (wl * j0[a], wl * j1[a], wl * j2[a]);
        lg[a] += w0 * r.x + w1 * r.y + w2 * r.z;
        let row = &mut lh[a * m + a..(a + 1) * m];
        for (((h, x0), x1), x2) in row.iter_mut().zip(&j0[a..]).zip(&j1[a..]).zip(&j2[a..]) {
            *h += w0 * x0 + w1 * x1 + w2 * x2;
        }
    }
}

/// Build the normal equations of one frame. Columns: 3K θ, 3 t, the
/// layout's frame coefficients, then its shared coefficients.
///
/// Most θ columns need no per-point products. A joint j whose subtree
/// holds every influence of a point and that has no corrective block on
/// it turns the point rigidly about the posed joint o_j:
/// `∂v/∂θ_j = −[y − w·o_j]× · R^G_parent(j) J_l(θ_j)`, with y the skinned
/// point without t and w its total weight. Those joints form a path from
/// the root (the point's *moment joints*); their products with each other,
/// with the residual and with the point's other columns are linear in
/// y·yᵀ, y, w and those columns, so they are summed per group of points
/// that share the path's end and expanded per joint once per frame. Only
/// the other columns (joints below the lowest common ancestor of the
/// point's influences, joints with correctives on it, t and the
/// coefficients) are multiplied point by point, densely per class of
/// points with the same columns ([`NormalPlan`]). The result is the exact
/// JᵀWJ and JᵀWr, to rounding.
///
/// Compiled twice, plain and for AVX, chosen once at run time
/// (`multiversion`): AVX runs the inner loops (the rank-3 updates, the
/// corrective blocks) four lanes wide instead of SSE2's two. AVX without
/// FMA: the same multiplications and additions in the same order, so the
/// result is bit for bit the same on every x86-64 CPU.
#[multiversion::multiversion(targets("x86_64+avx"))]
pub fn normal_equations<'a>(
    pts: &Points<'a>,
    layout: &Layout,
    p: &FrameParams,
    ev: &Evaluated,
    target: &[f64],
    loss: Loss,
    active: Active,
) -> Normal {
    let k = pts.k();
    let nf = layout.n_frame(k);
    let cols: Vec<usize> = layout
        .frame_coeffs
        .iter()
        .chain(&layout.shared_coeffs)
        .copied()
        .collect();
    let nc = cols.len();
    let n = nf + layout.shared_coeffs.len();
    let fj = frame_jac(pts, p, ev, &cols);
    let plan = pts.plan(active);
    let n3 = pts.base.len();
    // Upper triangle, row-major.
    let mut hf = vec![0.0f64; n * n];
    let mut g = vec![0.0f64; n];
    let theta_cols = active != Active::Linear;
    let exact_corr = active == Active::All;
    // Corrective gradient per joint when the correctives are left out of
    // JᵀWJ: Σ_points P_ijᵀ M_iᵀ wl·r, a 9-vector per joint.
    let mut corr_g = vec![[0.0f64; 9]; if exact_corr { 0 } else { k }];
    // ∂vec(R_j)/∂θ_j as 9 rows of 3 (padded to 4 lanes).
    let dvec: Vec<[[f64; 4]; 9]> = fj
        .drot
        .iter()
        .map(|d| {
            let mut o = [[0.0; 4]; 9];
            for (e, row) in o.iter_mut().enumerate() {
                for (m, x) in row.iter_mut().take(3).enumerate() {
                    *x = d[m][(e / 3, e % 3)];
                }
            }
            o
        })
        .collect();
    // Per group (indexed by the path's last joint): moments, and for every
    // column c the sums X1 = Σ wl·y × J_c and X0 = Σ wl·w·J_c.
    let ng = if theta_cols { k } else { 0 };
    let mut mom = vec![Moments::default(); ng];
    let mut x1 = vec![Vector3::<f64>::zeros(); ng * n];
    let mut x0 = vec![Vector3::<f64>::zeros(); ng * n];
    // Per class: its columns, the point's Jacobian rows (3 × m), the
    // class's JᵀWJ block (m × m, upper), gradient and moment sums.
    let mut ccols: Vec<usize> = Vec::with_capacity(n);
    let mut jr = [Vec::new(), Vec::new(), Vec::new()];
    let mut lh: Vec<f64> = Vec::new();
    let mut lg: Vec<f64> = Vec::new();
    let mut lx1: Vec<Vector3<f64>> = Vec::new();
    let mut lx0: Vec<Vector3<f64>> = Vec::new();
    let mut ys: Vec<(f64, Vector3<f64>)> = Vec::with_capacity(k);
    for class in &plan.classes {
        ccols.clear();
        for &j in &class.joints {
            ccols.extend([3 * j, 3 * j + 1, 3 * j + 2]);
        }
        ccols.extend(3 * k..3 * k + 3 + nc);
        let m = ccols.len();
        let nj = class.joints.len();
        for row in &mut jr {
            row.clear();
            row.resize(m, 0.0);
        }
        // t: the identity.
        for (c, row) in jr.iter_mut().enumerate() {
            row[3 * nj + c] = 1.0;
        }
        lh.clear();
        lh.resize(m * m, 0.0);
        lg.clear();
        lg.resize(m, 0.0);
        lx1.clear();
        lx1.resize(m, Vector3::zeros());
        lx0.clear();
        lx0.resize(m, Vector3::zeros());
        for (o, &i) in plan.order[class.points.clone()].iter().enumerate() {
            let i = i as usize;
            let r = point(&ev.posed, i) - point(target, i);
            let (_, wl) = loss.eval(r.norm_squared());
            let x = point(&ev.rest, i);
            let mut m_i = Matrix3::zeros();
            let mut y_i = Vector3::zeros();
            let mut w_i = 0.0;
            ys.clear();
            for (kk, w) in pts.weights.row(i) {
                m_i += ev.skinning[kk].rot * w;
                let y = ev.skinning[kk].apply(&x) * w;
                y_i += y;
                w_i += w;
                ys.push((w, y));
            }
            if theta_cols && !exact_corr {
                let q = m_i.transpose() * r * wl;
                for b in pts.corr_ptr[i]..pts.corr_ptr[i + 1] {
                    let pv = &pts.corr_vals[b];
                    let acc = &mut corr_g[pts.corr_joint[b] as usize];
                    for (e, a) in acc.iter_mut().enumerate() {
                        *a += pv[e] * q.x + pv[9 + e] * q.y + pv[18 + e] * q.z;
                    }
                }
            }
            let e0 = plan.entry[class.points.start + o] as usize;
            for (s, &j) in class.joints.iter().enumerate() {
                let e = e0 + s;
                let (mut ysum, mut wsum) = (Vector3::zeros(), 0.0);
                for &pos in &plan.infl_pos[plan.infl_ptr[e] as usize..plan.infl_ptr[e + 1] as usize]
                {
                    let (w, y) = ys[pos as usize];
                    ysum += y;
                    wsum += w;
                }
                let d = ysum - ev.global[j].trans * wsum;
                let mut blk = -skew(&d) * fj.wrot[j];
                let b = plan.corr[e];
                if b != u32::MAX {
                    // M_i · P_ij · ∂vec(R_j − I)/∂θ_j.
                    let pv = &pts.corr_vals[b as usize];
                    let dv = &dvec[j];
                    let mut pd = Matrix3::zeros();
                    for c in 0..3 {
                        // The three sums side by side (one vector of
                        // lanes), each in the order of e.
                        let mut acc = [0.0; 4];
                        for (x, dr) in pv[9 * c..9 * c + 9].iter().zip(dv) {
                            for (a, d) in acc.iter_mut().zip(dr) {
                                *a += x * d;
                            }
                        }
                        for mm in 0..3 {
                            pd[(c, mm)] = acc[mm];
                        }
                    }
                    blk += m_i * pd;
                }
                for mm in 0..3 {
                    for (c, row) in jr.iter_mut().enumerate() {
                        row[3 * s + mm] = blk[(c, mm)];
                    }
                }
            }
            for (ci, &c) in cols.iter().enumerate() {
                let sv = point(&pts.basis[c * n3..(c + 1) * n3], i);
                let mut col = m_i * sv;
                for (kk, w) in pts.weights.row(i) {
                    col += fj.u[kk * nc + ci] * w;
                }
                for (cc, row) in jr.iter_mut().enumerate() {
                    row[3 * nj + 3 + ci] = col[cc];
                }
            }
            let (j0, j1, j2) = (&jr[0], &jr[1], &jr[2]);
            rank3_update(&mut lh, &mut lg, [j0, j1, j2], wl, &r);
            if let Some(gk) = class.group {
                let mo = &mut mom[gk];
                mo.used = true;
                mo.s0 += wl * w_i * w_i;
                mo.s1 += y_i * (wl * w_i);
                mo.s2 += (y_i * y_i.transpose()) * wl;
                mo.g1 += y_i.cross(&r) * wl;
                mo.g0 += r * (wl * w_i);
                let (yw, ww) = (y_i * wl, wl * w_i);
                for a in 0..m {
                    let v = Vector3::new(j0[a], j1[a], j2[a]);
                    lx1[a] += yw.cross(&v);
                    lx0[a] += v * ww;
                }
            }
        }
        // The class's columns ascend, so its upper triangle lands in the
        // upper triangle.
        for (a, &ca) in ccols.iter().enumerate() {
            g[ca] += lg[a];
            let row = &mut hf[ca * n..(ca + 1) * n];
            for (b, &cb) in ccols.iter().enumerate().skip(a) {
                row[cb] += lh[a * m + b];
            }
        }
        if let Some(gk) = class.group {
            let (xa, xb) = (&mut x1[gk * n..(gk + 1) * n], &mut x0[gk * n..(gk + 1) * n]);
            for (a, &ca) in ccols.iter().enumerate() {
                xa[ca] += lx1[a];
                xb[ca] += lx0[a];
            }
        }
    }
    for (j, acc) in corr_g.iter().enumerate() {
        for m in 0..3 {
            let dr = &fj.drot[j][m];
            let mut v = 0.0;
            for (e, a) in acc.iter().enumerate() {
                v += a * dr[(e / 3, e % 3)];
            }
            g[3 * j + m] += v;
        }
    }
    // The moment joints of every group: B_j = −[y − w·o_j]× Q_j with
    // Q_j = R^G_parent(j) J_l(θ_j), so B_jᵀ v = Q_jᵀ (y − w·o_j) × v and
    // B_jᵀ B_l = Q_jᵀ ((a_j·a_l) I − a_l a_jᵀ) Q_l, a_j = y − w·o_j.
    let mut path = Vec::with_capacity(k);
    for (gk, mo) in mom.iter().enumerate() {
        if !mo.used {
            continue;
        }
        path.clear();
        let mut j = Some(gk);
        while let Some(q) = j {
            path.push(q);
            j = pts.parents[q];
        }
        path.reverse();
        let xa = &x1[gk * n..(gk + 1) * n];
        let xb = &x0[gk * n..(gk + 1) * n];
        for &j in &path {
            let o = ev.global[j].trans;
            let qt = fj.wrot[j].transpose();
            let gj = qt * (mo.g1 - o.cross(&mo.g0));
            for m in 0..3 {
                g[3 * j + m] += gj[m];
            }
            for c in 0..n {
                if xa[c] == Vector3::zeros() && xb[c] == Vector3::zeros() {
                    continue;
                }
                let v = qt * (xa[c] - o.cross(&xb[c]));
                for m in 0..3 {
                    add_sym(&mut hf, n, 3 * j + m, c, v[m]);
                }
            }
        }
        let tr = mo.s2.trace();
        for (a, &j) in path.iter().enumerate() {
            let oj = ev.global[j].trans;
            let qt = fj.wrot[j].transpose();
            for &l in &path[a..] {
                let ol = ev.global[l].trans;
                let dot = tr - mo.s1.dot(&(oj + ol)) + mo.s0 * oj.dot(&ol);
                let outer = mo.s2 - mo.s1 * oj.transpose() - ol * mo.s1.transpose()
                    + ol * oj.transpose() * mo.s0;
                let c = Matrix3::identity() * dot - outer;
                let blk = qt * c * fj.wrot[l];
                for m in 0..3 {
                    let row = &mut hf[(3 * j + m) * n..(3 * j + m + 1) * n];
                    for q in 0..3 {
                        if j < l || q >= m {
                            row[3 * l + q] += blk[(m, q)];
                        }
                    }
                }
            }
        }
    }
    let mut h = DMatrix::<f64>::zeros(n, n);
    for a in 0..n {
        h[(a, a)] = hf[a * n + a];
        for b in a + 1..n {
            let v = hf[a * n + b] + hf[b * n + a];
            h[(a, b)] = v;
            h[(b, a)] = v;
        }
    }
    let g = DVector::from_vec(g);
    Normal { h, g }
}

/// The cost and the exact gradient JᵀWr of one frame, columns as in
/// [`normal_equations`], without JᵀWJ: O(N) work, about one evaluation
/// (see [`evaluate_gradient_into`]).
pub fn gradient(
    pts: &Points<'_>,
    layout: &Layout,
    p: &FrameParams,
    target: &[f64],
    loss: Loss,
) -> (f64, DVector<f64>) {
    let mut ev = Evaluated::default();
    let shape = shaped(pts, &p.coeffs);
    evaluate_gradient_into(pts, layout, p, &shape, target, loss, &mut ev)
}

/// [`evaluate_into`], the cost and the exact gradient JᵀWr in one pass
/// over the points (the solver's step: a point is read, corrected,
/// skinned and its residual summed into the gradient while it is in
/// cache).
///
/// The chain part of θ_j's column is `−[d_ij]× Q_j` with
/// `d_ij = Σ_{k ⊂ j} (y_ik − W_ik o_j)`, so its product with the residuals
/// is `Q_jᵀ (Σ_{k ⊂ j} a_k − o_j × Σ_{k ⊂ j} b_k)` with per-joint sums
/// `a_k = Σ_i wl_i y_ik × r_i` and `b_k = Σ_i wl_i W_ik r_i`, summed up the
/// tree once per frame; the correctives add `Σ_i P_ijᵀ M_iᵀ wl_i r_i`
/// through ∂vec(R_j)/∂θ_j, a coefficient `Σ_i S_ic · M_iᵀ wl_i r_i +
/// Σ_k U_kc · b_k`. Compiled plain and for AVX, bit for bit the same (see
/// [`normal_equations`]).
#[multiversion::multiversion(targets("x86_64+avx"))]
pub fn evaluate_gradient_into<'a>(
    pts: &Points<'a>,
    layout: &Layout,
    p: &FrameParams,
    shape: &(Vec<f64>, Vec<Vector3<f64>>),
    target: &[f64],
    loss: Loss,
    out: &mut Evaluated,
) -> (f64, DVector<f64>) {
    let feats = pose_chain(pts, p, &shape.1, out);
    let k = pts.k();
    let cols: Vec<usize> = layout
        .frame_coeffs
        .iter()
        .chain(&layout.shared_coeffs)
        .copied()
        .collect();
    let nc = cols.len();
    let n = layout.n_frame(k) + layout.shared_coeffs.len();
    let fj = frame_jac(pts, p, out, &cols);
    let n3 = pts.base.len();
    let np = pts.n();
    out.rest.resize(3 * np, 0.0);
    out.posed.resize(3 * np, 0.0);
    let t = Vector3::new(p.trans[0], p.trans[1], p.trans[2]);
    let mut a = vec![Vector3::<f64>::zeros(); k];
    let mut b = vec![Vector3::<f64>::zeros(); k];
    let mut corr_g = vec![[0.0f64; 9]; k];
    let mut g = vec![0.0f64; n];
    let mut gt = Vector3::zeros();
    let mut total = 0.0;
    // The point's skinned influences W_ik·A_k·x, until its residual is known.
    let mut ys: Vec<(usize, f64, Vector3<f64>)> = Vec::with_capacity(k);
    for i in 0..np {
        let x = corrected(pts, &feats, &shape.0, i);
        out.rest[3 * i..3 * i + 3].copy_from_slice(x.as_slice());
        let mut v = t;
        let mut m_i = Matrix3::zeros();
        ys.clear();
        for (kk, w) in pts.weights.row(i) {
            let y = out.skinning[kk].apply(&x) * w;
            v += y;
            m_i += out.skinning[kk].rot * w;
            ys.push((kk, w, y));
        }
        out.posed[3 * i..3 * i + 3].copy_from_slice(v.as_slice());
        let r = v - point(target, i);
        let (rho, wl) = loss.eval(r.norm_squared());
        total += rho;
        let rw = r * wl;
        gt += rw;
        for &(kk, w, y) in &ys {
            a[kk] += y.cross(&rw);
            b[kk] += rw * w;
        }
        let q = m_i.transpose() * rw;
        for blk in pts.corr_ptr[i]..pts.corr_ptr[i + 1] {
            let pv = &pts.corr_vals[blk];
            let acc = &mut corr_g[pts.corr_joint[blk] as usize];
            for (e, x) in acc.iter_mut().enumerate() {
                *x += pv[e] * q.x + pv[9 + e] * q.y + pv[18 + e] * q.z;
            }
        }
        for (ci, &c) in cols.iter().enumerate() {
            let o = c * n3 + 3 * i;
            g[3 * k + 3 + ci] +=
                pts.basis[o] * q.x + pts.basis[o + 1] * q.y + pts.basis[o + 2] * q.z;
        }
    }
    for (kk, bk) in b.iter().enumerate() {
        for ci in 0..nc {
            g[3 * k + 3 + ci] += fj.u[kk * nc + ci].dot(bk);
        }
    }
    // Subtree sums: children come after their parents.
    for j in (0..k).rev() {
        if let Some(q) = pts.parents[j] {
            let (aj, bj) = (a[j], b[j]);
            a[q] += aj;
            b[q] += bj;
        }
    }
    for j in 0..k {
        let o = out.global[j].trans;
        let gj = fj.wrot[j].transpose() * (a[j] - o.cross(&b[j]));
        for m in 0..3 {
            let dr = &fj.drot[j][m];
            let mut v = gj[m];
            for (e, x) in corr_g[j].iter().enumerate() {
                v += x * dr[(e / 3, e % 3)];
            }
            g[3 * j + m] = v;
        }
    }
    g[3 * k..3 * k + 3].copy_from_slice(gt.as_slice());
    (total, DVector::from_vec(g))
}

/// The full dense Jacobian (3N × n) of one frame, column order as in
/// [`normal_equations`]; for tests and small problems.
pub fn jacobian_dense(pts: &Points<'_>, layout: &Layout, p: &FrameParams) -> DMatrix<f64> {
    // Rebuild from the normal-equation code path would hide errors in it:
    // instead, each column is JᵀW r with r a unit residual, i.e. the same
    // kernel applied to 3N unit targets. That is slow but exact and
    // exercises the code under test, which is what the finite-difference
    // test needs.
    let ev = evaluate(pts, p, None);
    let n3 = pts.base.len();
    let n = layout.n_frame(pts.k()) + layout.shared_coeffs.len();
    let mut jac = DMatrix::zeros(n3, n);
    for row in 0..n3 {
        let mut target = ev.posed.clone();
        target[row] -= 1.0; // residual e_row
        let ne = normal_equations(pts, layout, p, &ev, &target, Loss::L2, Active::All);
        for c in 0..n {
            jac[(row, c)] = ne.g[c];
        }
    }
    jac
}

/// Apply a step to a frame: θ, t, frame coefficients from `dx[..nf]`.
pub fn apply_step(layout: &Layout, p: &FrameParams, dx: &[f64]) -> FrameParams {
    let k = p.theta.len();
    let mut q = p.clone();
    for j in 0..k {
        let mut r = [0.0; 3];
        for m in 0..3 {
            r[m] = p.theta[j][m] + dx[3 * j + m];
        }
        // Keep the angle in [0, π]: the same rotation, away from the 2π
        // singularity of the axis-angle map.
        let a = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        if a > std::f64::consts::PI {
            let s = 1.0 - 2.0 * std::f64::consts::PI / a;
            for x in &mut r {
                *x *= s;
            }
        }
        q.theta[j] = r;
    }
    for m in 0..3 {
        q.trans[m] += dx[3 * k + m];
    }
    for (ci, &c) in layout.frame_coeffs.iter().enumerate() {
        q.coeffs[c] += dx[3 * k + 3 + ci];
    }
    q
}

/// Solve `(H + λ·diag(H) + ε) x = −g` by Cholesky; `None` if not positive definite.
pub fn damped_solve(h: &DMatrix<f64>, g: &DVector<f64>, lambda: f64) -> Option<DVector<f64>> {
    let mut a = h.clone();
    let scale = (0..h.nrows())
        .map(|i| h[(i, i)])
        .fold(0.0f64, f64::max)
        .max(1e-300);
    for i in 0..h.nrows() {
        a[(i, i)] += lambda * h[(i, i)] + 1e-12 * scale;
    }
    let ch = nalgebra::Cholesky::new(a)?;
    Some(-ch.solve(g))
}

/// Options of the Levenberg–Marquardt loop.
#[derive(Debug, Clone, Copy)]
pub struct LmOptions {
    /// Iteration limit.
    pub max_iter: usize,
    /// Stop when an accepted step lowers the cost by less than this
    /// fraction.
    pub rel_tol: f64,
    /// Stop after an accepted step that moves no parameter by more than
    /// this (radians, metres, coefficient units). Near the minimum the
    /// steps shrink quadratically, so the point after a step of 1e-7 is
    /// within about 1e-14 of the minimum: the step that would confirm it
    /// is not taken. [`fit_frame_reusing`] (whose steps on a reused matrix
    /// shrink geometrically) also stops when the next step, predicted from
    /// the ratio of the last two, is below this.
    pub step_tol: f64,
    /// Iterations with the exact JᵀWJ; later ones use
    /// [`Active::AllSkinningHessian`] (the same minimum, cheaper steps).
    pub exact_iters: usize,
    /// Robust loss.
    pub loss: Loss,
}

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions {
            max_iter: 60,
            rel_tol: 1e-9,
            step_tol: 1e-7,
            exact_iters: usize::MAX,
            loss: Loss::L2,
        }
    }
}

/// Result of fitting one frame.
#[derive(Debug, Clone)]
pub struct FrameFit {
    /// Fitted parameters.
    pub params: FrameParams,
    /// Final cost.
    pub cost: f64,
    /// Accepted iterations.
    pub iterations: usize,
    /// False when the iteration limit stopped the solve.
    pub converged: bool,
    /// Cost at the start.
    pub start_cost: f64,
}

/// Levenberg–Marquardt on one frame's free parameters (the layout's
/// shared coefficients are held). `active` restricts to t and coefficients.
pub fn fit_frame(
    pts: &Points<'_>,
    layout: &Layout,
    start: FrameParams,
    target: &[f64],
    opts: &LmOptions,
    active: Active,
) -> FrameFit {
    if active == Active::All && opts.exact_iters == usize::MAX {
        return fit_frame_reusing(pts, layout, start, target, opts);
    }
    let k = pts.k();
    let nf = layout.n_frame(k);
    let const_shape = layout.frame_coeffs.is_empty();
    let shape = const_shape.then(|| shaped(pts, &start.coeffs));
    let frame_only = Layout {
        frame_coeffs: layout.frame_coeffs.clone(),
        shared_coeffs: Vec::new(),
    };
    let mut p = start;
    let mut ev = evaluate(pts, &p, shape.as_ref());
    let mut c = cost(&ev.posed, target, opts.loss);
    let start_cost = c;
    let mut lambda = 1e-4;
    let mut iterations = 0;
    for it in 0..opts.max_iter {
        if c == 0.0 {
            break;
        }
        let mode = if active == Active::All && it >= opts.exact_iters {
            Active::AllSkinningHessian
        } else {
            active
        };
        let ne = normal_equations(pts, &frame_only, &p, &ev, target, opts.loss, mode);
        let (h, g) = match active {
            Active::All | Active::AllSkinningHessian => (ne.h, ne.g),
            Active::Linear => {
                // Hold θ: keep the t and coefficient rows and columns.
                let idx: Vec<usize> = (3 * k..nf).collect();
                (
                    ne.h.select_rows(&idx).select_columns(&idx),
                    ne.g.select_rows(&idx),
                )
            }
        };
        let mut accepted = false;
        for _ in 0..12 {
            let Some(dx) = damped_solve(&h, &g, lambda) else {
                lambda *= 10.0;
                continue;
            };
            let full: Vec<f64> = match active {
                Active::All | Active::AllSkinningHessian => dx.iter().copied().collect(),
                Active::Linear => {
                    let mut v = vec![0.0; nf];
                    v[3 * k..].copy_from_slice(dx.as_slice());
                    v
                }
            };
            let q = apply_step(&frame_only, &p, &full);
            let ev_q = evaluate(pts, &q, shape.as_ref());
            let c_q = cost(&ev_q.posed, target, opts.loss);
            if c_q < c {
                let drop = (c - c_q) / c;
                let small = full.iter().all(|x| x.abs() < opts.step_tol);
                p = q;
                ev = ev_q;
                c = c_q;
                lambda = (lambda / 10.0).max(1e-12);
                accepted = true;
                iterations += 1;
                if drop < opts.rel_tol || small {
                    return FrameFit {
                        params: p,
                        cost: c,
                        iterations,
                        converged: true,
                        start_cost,
                    };
                }
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            // No step lowers the cost: a minimum to rounding.
            return FrameFit {
                params: p,
                cost: c,
                iterations,
                converged: true,
                start_cost,
            };
        }
    }
    FrameFit {
        params: p,
        cost: c,
        iterations,
        converged: c == 0.0,
        start_cost,
    }
}

/// How far a step may shrink the one before it, at most, and still count as
/// converging on a reused JᵀWJ: a slower ratio rebuilds it.
pub const REUSE_RATIO: f64 = 0.25;

/// Levenberg–Marquardt on every free parameter of one frame, reusing the
/// Gauss–Newton matrix JᵀWJ over several steps (a chord method with
/// rebuilds).
///
/// The gradient JᵀWr ([`gradient`]) is exact at every step, so the
/// minimum is the same; only the matrix is stale. JᵀWJ, the costly part
/// (O(N·m²) against O(N)), is built at the start and rebuilt when a step
/// is rejected on a stale matrix, or when the accepted steps shrink by
/// less than [`REUSE_RATIO`] per step. From a warm start the steps on the
/// start's matrix shrink at about the distance from the start (a few
/// 0.01 rad for motion at 30 fps), so a warm frame usually builds the
/// matrix once. (A previous frame's matrix, a frame's motion away,
/// converged too slowly to pay: it was rebuilt 2.5 times per frame.)
pub fn fit_frame_reusing(
    pts: &Points<'_>,
    layout: &Layout,
    start: FrameParams,
    target: &[f64],
    opts: &LmOptions,
) -> FrameFit {
    let frame_only = Layout {
        frame_coeffs: layout.frame_coeffs.clone(),
        shared_coeffs: Vec::new(),
    };
    let mut h: Option<DMatrix<f64>> = None;
    let const_shape = layout.frame_coeffs.is_empty();
    let shape_of = |p: &FrameParams| shaped(pts, &p.coeffs);
    let fixed_shape = const_shape.then(|| shape_of(&start));
    // Every evaluation brings its gradient along (one pass over the
    // points); a rejected step wastes it, an accepted one needs it.
    let eval = |q: &FrameParams, out: &mut Evaluated| match &fixed_shape {
        Some(s) => evaluate_gradient_into(pts, &frame_only, q, s, target, opts.loss, out),
        None => evaluate_gradient_into(pts, &frame_only, q, &shape_of(q), target, opts.loss, out),
    };
    let mut p = start;
    let mut ev = Evaluated::default();
    let mut trial = Evaluated::default();
    let (mut c, mut g) = eval(&p, &mut ev);
    let start_cost = c;
    let mut lambda = 1e-4;
    let mut fresh = false;
    let mut rebuild = true;
    let mut last_step = f64::INFINITY;
    let mut iterations = 0;
    let done = |p, c, iterations, converged| FrameFit {
        params: p,
        cost: c,
        iterations,
        converged,
        start_cost,
    };
    for _ in 0..opts.max_iter {
        if c == 0.0 {
            break;
        }
        if rebuild {
            h = Some(normal_equations(pts, &frame_only, &p, &ev, target, opts.loss, Active::All).h);
            fresh = true;
            rebuild = false;
        }
        let hm = h.as_ref().expect("built above");
        let mut accepted = false;
        for _ in 0..12 {
            let Some(dx) = damped_solve(hm, &g, lambda) else {
                lambda *= 10.0;
                continue;
            };
            let q = apply_step(&frame_only, &p, dx.as_slice());
            let (c_q, g_q) = eval(&q, &mut trial);
            if c_q < c {
                let drop = (c - c_q) / c;
                let step = dx.amax();
                p = q;
                std::mem::swap(&mut ev, &mut trial);
                c = c_q;
                lambda = (lambda / 10.0).max(1e-12);
                accepted = true;
                iterations += 1;
                // The next step, predicted from the shrink of this one
                // (steps shrink geometrically on a reused matrix, faster on
                // a fresh one): below the tolerance, it is not taken.
                let next = if last_step.is_finite() {
                    step.min(step * step / last_step)
                } else {
                    step
                };
                if drop < opts.rel_tol || next < opts.step_tol {
                    return done(p, c, iterations, true);
                }
                g = g_q;
                rebuild = !fresh && step > REUSE_RATIO * last_step;
                last_step = step;
                fresh = false;
                break;
            }
            if !fresh {
                // The stale matrix may be what fails: rebuild before damping.
                rebuild = true;
                break;
            }
            lambda *= 10.0;
        }
        if !accepted && !rebuild {
            // No step lowers the cost: a minimum to rounding.
            return done(p, c, iterations, true);
        }
    }
    done(p, c, iterations, c == 0.0)
}

/// Point `i` of a flat (n, 3) coordinate array.
#[inline]
fn point(xyz: &[f64], i: usize) -> Vector3<f64> {
    Vector3::new(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2])
}
