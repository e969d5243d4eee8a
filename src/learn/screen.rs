//! Dense constraint-only screening of the worst-case-aware fit
//! ([`super::worst`]): many more seeded random poses of the same joint box,
//! used only to find where a vertex's correction breaks its bound.
//!
//! The bounded fit keeps a vertex within `margin` of plain LBS on its
//! training poses; between them it may still overshoot. The screening set
//! ([`ScreenSet`]: its own seed, the random poses' box) is shared by every
//! vertex; per vertex whose correction can break the margin at all
//! ([`super::search::can_exceed`]) the loop
//!
//! 1. evaluates the vertex on every screening pose once (features, target
//!    offset and blended LBS matrix: [`ScreenData`]); each round is then
//!    only a product of the coefficients with the features;
//! 2. takes the screening poses breaking the bound by more than
//!    [`TOLERANCE`], the [`ADD`] worst of them, as constraint-only poses (no
//!    least-squares weight) of the vertex's bounded fit and solves it again,
//!    warm started ([`super::worst::Bounded`]: the cuts so far stay);
//! 3. stops when none is left or after the round cap; a vertex still
//!    breaking the bound on a screening pose then has its correction scaled
//!    by the largest `α ≤ 1` that meets every screening pose (each pose's
//!    bound holds on an interval `[0, α_p]` of scales).
//!
//! Most vertices never bind, so the cost is the one evaluation per vertex
//! and screening pose. Everything is sequential per vertex over a seeded
//! set: the result does not depend on the thread count.

use nalgebra::{DMatrix, Matrix3, Vector3};

use super::worst::PoseData;
use super::{Poses, Target};
use crate::error::{Error, Result, Setting};
use crate::eval::kernels::Rigid;
use crate::model::BodyModel;

/// Violations of the bound on a screening pose smaller than this (metres)
/// are not added as constraints and end a vertex's screening.
pub const TOLERANCE: f64 = 1e-5;
/// Screening poses added per round at most (the most violated).
pub const ADD: usize = 24;

/// The most memory the screening poses may take (2 GiB), checked from
/// their number ([`check_size`]) before anything is allocated. The
/// committed sample's 20 000 poses take about 250 MB of it (12.7 KB each
/// on its 53 joints); like the readers' limits
/// ([`crate::model::limits`]) it leaves an order of magnitude of room
/// above that and stays far below what a laptop can hold.
pub const MAX_BYTES: u64 = 2 << 30;

/// Bytes one screening pose takes at the peak, for `k` joints, `q` fitted
/// coefficients per joint and at most `m` feature columns per vertex:
/// [`ScreenSet`] holds its skinning transforms (a `Vec` of `k` [`Rigid`],
/// 96 bytes each, and its 24-byte header) and its features (`q·(k − 1)`
/// f64); while the set is built the poses' local rotations (`k` 3×3 f64)
/// are held too, and while a vertex is screened its [`ScreenData`]
/// (`m` features, target offset, blended matrix and LBS error: `8·m + 104`
/// bytes), whichever is larger. One vertex in flight is counted (each
/// further worker thread holds one more, `8·m + 104` bytes per pose), so
/// the bound does not depend on the thread count.
pub fn bytes_per_pose(k: usize, q: usize, m: usize) -> u64 {
    let (k, q, m) = (k as u64, q as u64, m as u64);
    let rigid = std::mem::size_of::<Rigid>() as u64;
    let header = std::mem::size_of::<Vec<Rigid>>() as u64;
    let rotation = std::mem::size_of::<Matrix3<f64>>() as u64;
    let vertex = 8 * m
        + (std::mem::size_of::<Vector3<f64>>() + std::mem::size_of::<Matrix3<f64>>() + 8) as u64;
    k * rigid + header + 8 * q * k.saturating_sub(1) + (k * rotation).max(vertex)
}

/// `n` screening poses of [`bytes_per_pose`] `per_pose` bytes each fit in
/// [`MAX_BYTES`]; otherwise an error naming `--screen`, `n`, the memory it
/// would need and the largest `n` allowed.
pub fn check_size(n: usize, per_pose: u64) -> Result<()> {
    let need = (n as u64).saturating_mul(per_pose);
    if need > MAX_BYTES {
        let most = MAX_BYTES / per_pose.max(1);
        return Err(Error::setting(
            Setting::Screen,
            format!(
                "{n} screening poses would need {need} bytes ({per_pose} per pose on this \
                 model), above the limit of {MAX_BYTES} bytes: at most {most} are allowed"
            ),
        ));
    }
    Ok(())
}

/// The shared screening poses: their skinning transforms (β = 0) and fit
/// features (as the training poses').
pub struct ScreenSet {
    /// Poses.
    pub n: usize,
    /// Per pose the skinning transforms A_k.
    pub skinning: Vec<Vec<Rigid>>,
    /// Fit features, (n, p) row-major.
    pub feats: Vec<f64>,
    /// Features per pose p.
    pub p: usize,
}

impl ScreenSet {
    /// The screening set of `poses`; `feats` maps poses to fit features.
    pub fn new(model: &BodyModel, poses: &Poses, feats: Vec<f64>, p: usize) -> ScreenSet {
        ScreenSet {
            n: poses.len(),
            skinning: super::pose_skinning(model, poses),
            feats,
            p,
        }
    }
}

/// One vertex on every screening pose, flat: features (n × m), target
/// offsets, blended LBS matrices and plain LBS's error `‖M·c‖`.
pub struct ScreenData {
    m: usize,
    f: Vec<f64>,
    c: Vec<Vector3<f64>>,
    mm: Vec<Matrix3<f64>>,
    lbs: Vec<f64>,
}

/// Whether the correction `x` of vertex `v` (feature columns `idx`) breaks
/// `margin + TOLERANCE` on any pose of `set`: the same evaluation as
/// [`ScreenData::new`], stopping at the first such pose and storing
/// nothing (most vertices never break it).
pub fn breaks(
    model: &BodyModel,
    set: &ScreenSet,
    target: &dyn Target,
    v: usize,
    idx: &[usize],
    x: &DMatrix<f64>,
    margin: f64,
) -> bool {
    let shaped = &model.v_template;
    let rest = Vector3::new(shaped[3 * v], shaped[3 * v + 1], shaped[3 * v + 2]);
    set.skinning.iter().enumerate().any(|(s, skin)| {
        let row = &set.feats[s * set.p..(s + 1) * set.p];
        let mut y = Vector3::zeros();
        for (r, &col) in idx.iter().enumerate() {
            let a = row[col];
            y[0] += a * x[(r, 0)];
            y[1] += a * x[(r, 1)];
            y[2] += a * x[(r, 2)];
        }
        // The increase is at most ‖M·y‖ ≤ ‖y‖ (triangle inequality; M is a
        // convex blend of rotations): a small correction cannot break the
        // bound, and needs no target (`margin`, not `margin + TOLERANCE`,
        // leaves the rounding a 10 µm berth).
        if y.norm() <= margin {
            return false;
        }
        let Some((mv, c)) = lbs_offset(model, skin, target, v, &rest) else {
            return false;
        };
        (mv * (y - c)).norm() - (mv * c).norm() > margin + TOLERANCE
    })
}

/// Vertex `v`'s blended LBS matrix M on one pose and the rest-space target
/// offset c = M⁻¹·(target − t) − rest (LBS of rest + c is the target), or
/// `None` where M is singular or the target unknown.
fn lbs_offset(
    model: &BodyModel,
    skin: &[Rigid],
    target: &dyn Target,
    v: usize,
    rest: &Vector3<f64>,
) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let mut mv = Matrix3::zeros();
    let mut t = Vector3::zeros();
    for (j, w) in model.weights.row(v) {
        mv += skin[j].rot * w;
        t += skin[j].trans * w;
    }
    let posed = target.posed_free(v, skin, &model.v_template)?;
    let inv = mv.try_inverse()?;
    Some((mv, inv * (posed - t) - rest))
}

/// The correction y = Σ_r f_r·x_r of one pose's features `f` under the
/// coefficients `x` (one row per feature, xyz columns).
fn correction(f: &[f64], x: &DMatrix<f64>) -> Vector3<f64> {
    let mut y = Vector3::zeros();
    for (r, &a) in f.iter().enumerate() {
        y[0] += a * x[(r, 0)];
        y[1] += a * x[(r, 1)];
        y[2] += a * x[(r, 2)];
    }
    y
}

impl ScreenData {
    /// Evaluate vertex `v` (feature columns `idx`) on every pose of `set`;
    /// poses where the blended matrix is singular or the target unknown
    /// are skipped.
    pub fn new(
        model: &BodyModel,
        set: &ScreenSet,
        target: &dyn Target,
        v: usize,
        idx: &[usize],
    ) -> ScreenData {
        let m = idx.len();
        let shaped = &model.v_template;
        let rest = Vector3::new(shaped[3 * v], shaped[3 * v + 1], shaped[3 * v + 2]);
        let mut d = ScreenData {
            m,
            f: Vec::with_capacity(set.n * m),
            c: Vec::with_capacity(set.n),
            mm: Vec::with_capacity(set.n),
            lbs: Vec::with_capacity(set.n),
        };
        for (s, skin) in set.skinning.iter().enumerate() {
            let Some((mv, c)) = lbs_offset(model, skin, target, v, &rest) else {
                continue;
            };
            let row = &set.feats[s * set.p..(s + 1) * set.p];
            d.f.extend(idx.iter().map(|&col| row[col]));
            d.lbs.push((mv * c).norm());
            d.c.push(c);
            d.mm.push(mv);
        }
        d
    }

    /// Poses held.
    pub fn len(&self) -> usize {
        self.c.len()
    }

    /// Whether no pose is held.
    pub fn is_empty(&self) -> bool {
        self.c.is_empty()
    }

    /// Pose `s` as a constraint of the bounded fit.
    pub fn pose(&self, s: usize) -> PoseData {
        PoseData {
            f: self.f[s * self.m..(s + 1) * self.m].to_vec(),
            c: self.c[s],
            m: self.mm[s],
        }
    }

    /// The corrected posed error minus LBS's on pose `s` under `x`.
    pub fn excess(&self, x: &DMatrix<f64>, s: usize) -> f64 {
        let f = &self.f[s * self.m..(s + 1) * self.m];
        (self.mm[s] * (correction(f, x) - self.c[s])).norm() - self.lbs[s]
    }

    /// The screening poses breaking `margin + TOLERANCE` under `x`, worst
    /// first (ties by index), and the largest excess seen.
    pub fn violated(&self, x: &DMatrix<f64>, margin: f64) -> (Vec<usize>, f64) {
        let mut worst = f64::NEG_INFINITY;
        let mut v: Vec<(f64, usize)> = (0..self.len())
            .filter_map(|s| {
                let h = self.excess(x, s);
                worst = worst.max(h);
                (h > margin + TOLERANCE).then_some((h, s))
            })
            .collect();
        v.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        (v.into_iter().map(|(_, s)| s).collect(), worst)
    }

    /// The largest `α ≤ 1` for which `α·x` keeps every screening pose
    /// within `margin` of plain LBS.
    pub fn largest_scale(&self, x: &DMatrix<f64>, margin: f64) -> f64 {
        let mut alpha = 1.0f64;
        for s in 0..self.len() {
            let f = &self.f[s * self.m..(s + 1) * self.m];
            let y = correction(f, x);
            let mv = self.mm[s];
            alpha = alpha.min(super::largest_scale(&-(mv * self.c[s]), &(mv * y), margin));
        }
        alpha
    }
}

/// What screening did for one vertex.
#[derive(Debug, Clone, Copy)]
pub struct ScreenStats {
    /// The vertex was screened.
    pub screened: bool,
    /// Screening poses added as constraints.
    pub added: usize,
    /// Rounds that added poses.
    pub rounds: usize,
    /// Scale applied after the last round (1: none).
    pub scale: f64,
    /// Largest excess over LBS on the screening set at the end (metres).
    pub worst: f64,
}

impl Default for ScreenStats {
    fn default() -> Self {
        ScreenStats {
            screened: false,
            added: 0,
            rounds: 0,
            scale: 1.0,
            worst: f64::NEG_INFINITY,
        }
    }
}
