//! The eigen-corrective basis: the model's pose correctives compressed into
//! N morph targets whose weights stay linear in the pose features.
//!
//! The correctives of a model are one matrix P (3V × F, F = 9(K−1)): a
//! pose with features f (R − I of every non-root joint's local rotation,
//! joints in model order, each 3 × 3 row-major; `kernels::pose_features`)
//! moves the rest vertices by P f. A runtime that cannot carry F targets
//! carries N basis targets B (3V × N) and an N × F matrix A instead, and sets
//! the N weights to w = A f, so the offset is B A f ≈ P f.
//!
//! **Factorisation.** B A is the best rank-N approximation of P in the norm
//! the user picks:
//! - plain: ‖P − B A‖_F, every feature equally (a truncated SVD of P);
//! - pose-weighted (`--basis-poses`): the mean squared offset error over
//!   a pose distribution, E‖(P − B A) f‖² = ‖(P − B A) L‖²_F with L Lᵀ =
//!   C + ρ·mean(diag C)·I (ρ = [`POSE_RIDGE`] keeps L invertible), C the
//!   distribution's second moment ([`Weighting`]): the clips' frames'
//!   C_clip = FᵀF / S (F the S frames' features) mixed with a prior that
//!   covers every joint's range, C = C_clip + λ·(tr C_clip / tr C_prior)·
//!   C_prior, C_prior the default pose set's (below) and λ =
//!   [`PRIOR_LAMBDA`]. The clips decide which correctives matter most; the
//!   prior keeps joints the clips barely move represented, so the basis
//!   also holds on other clips (λ was picked by the held-out max error of
//!   `cargo bench --bench basis`: fitted on one clip, measured on another).
//!   [`Weighting::per_joint`] (`--basis-weighting per-joint`; the default
//!   `clip` keeps the whole moment) keeps only each joint's 9 × 9 block of
//!   C_clip: how far and about which axes each joint turns, without how the
//!   clips coordinate the joints — lower held-out max error on other clips,
//!   higher on the clips themselves (README, "Error against target count").
//!   With P L = U Σ Wᵀ, B = P L W_N and A = W_Nᵀ L⁻¹.
//! - minimax-leaning (library and bench only, [`Factorisation::minimax`]):
//!   vertex weights D in ‖D^½ (P − B A) L‖_F, reweighted from each
//!   vertex's max error over the fitting poses (Lawson-style), so the
//!   factorisation leans from the mean square towards the max error.
//!
//! Both come from the Gram matrix (P L)ᵀ(P L) (F × F ≤ 486 × 486, f64) and
//! nalgebra's symmetric eigendecomposition. Each row of A is then scaled to
//! unit length (the target takes the inverse scale), so |w_i| ≤ |f| for
//! every pose: weights stay in the range runtimes accept. A is rounded to
//! f32 (as the file stores it) before any error is measured.
//!
//! **Rank.** Components whose singular value is at most [`RANK_TOLERANCE`]
//! times the largest are numerically zero; their count is the numerical rank
//! r. A basis of N ≥ r is written with r targets, which reproduce the full
//! correctives to rounding (the reported error is then float noise).
//!
//! **Error.** The error of a basis at one vertex is the length of B A f − P f
//! there: the difference of the two corrective offsets in the rest pose.
//! Skinning blends rotations with weights that are non-negative and sum to
//! one, so the posed vertices differ by at most that length: the figure
//! bounds the posed error. It is measured on a pose set: the frames of the
//! `--basis-poses` clips (at most [`MAX_ERROR_POSES`], evenly spaced), or
//! else the default set, [`DEFAULT_POSES`] random poses with seed
//! [`DEFAULT_SEED`] from `learn::poses::random_poses` (each joint's rotation
//! uniform in its plausible range; ±0.3 rad per axis for joint names the
//! range table does not know). Max is over poses and vertices, RMS over
//! poses and model vertices.

use std::path::PathBuf;
use std::sync::Arc;

use nalgebra::DMatrix;
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result, Setting};
use crate::learn::poses::{random_poses, Poses};
use crate::model::BodyModel;

/// Singular values at most this fraction of the largest count as zero.
pub const RANK_TOLERANCE: f64 = 1e-6;
/// Ridge ρ of the pose second moment, relative to its mean diagonal.
pub const POSE_RIDGE: f64 = 1e-3;
/// λ of `--basis-poses`: the share of the default pose set's second moment
/// (random poses over every joint's plausible range, trace-normalised)
/// mixed into the clips' ([`Weighting`]).
pub const PRIOR_LAMBDA: f64 = 0.5;
/// Rounds of the minimax reweighting ([`Factorisation::minimax`]).
pub const MINIMAX_ROUNDS: usize = 6;
/// Exponent γ of the minimax update d_v ← d_v · (e_v / mean e)^γ.
pub const MINIMAX_GAMMA: f64 = 1.0;
/// Smallest factor (e_v / mean e) of one minimax update.
pub const MINIMAX_FLOOR: f64 = 0.05;
/// Poses of the default error set.
pub const DEFAULT_POSES: usize = 256;
/// Seed of the default error set.
pub const DEFAULT_SEED: u64 = 0xB0D1_BA51;
/// Most clip frames the error is measured on (evenly spaced).
pub const MAX_ERROR_POSES: usize = 512;

/// A length on the command line: `1mm`, `0.5mm`, `2cm`, `0.001m` or a bare
/// number of metres (`0.001`). Stored in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Length(pub f64);

impl std::str::FromStr for Length {
    type Err = Error;
    fn from_str(s: &str) -> Result<Length> {
        let t = s.trim();
        let (num, scale) = if let Some(n) = t.strip_suffix("mm") {
            (n, 1e-3)
        } else if let Some(n) = t.strip_suffix("cm") {
            (n, 1e-2)
        } else if let Some(n) = t.strip_suffix('m') {
            (n, 1.0)
        } else {
            (t, 1.0)
        };
        match num.trim().parse::<f64>() {
            Ok(x) if x.is_finite() && x > 0.0 => Ok(Length(x * scale)),
            _ => Err(Error::setting(
                Setting::CorrectiveBasis,
                format!(
                    "--corrective-tolerance takes a positive length: 1mm, 0.5mm, 2cm or metres (0.001), got {s:?}"
                ),
            )),
        }
    }
}

/// `--basis-weighting`: which part of the clips' pose second moment
/// weights the factorisation ([`Weighting::per_joint`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum BasisWeighting {
    /// The whole moment: the clips' joints and how they move together.
    #[default]
    Clip,
    /// Each joint's 9 × 9 block only: how far and about which axes each
    /// joint turns, not how the clips coordinate the joints.
    PerJoint,
}

impl BasisWeighting {
    /// The command-line (and map) name.
    pub fn name(self) -> &'static str {
        match self {
            BasisWeighting::Clip => "clip",
            BasisWeighting::PerJoint => "per-joint",
        }
    }
}

/// The basis options of `export` (one struct so presets can set a budget).
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct BasisRequest {
    /// Replace the per-joint pose correctives by N eigen-corrective targets
    /// driven by w = A·(R − I) (map in mesh.extras.bodyport, docs/GUIDE.md).
    #[arg(long, value_name = "N")]
    pub corrective_basis: Option<usize>,
    /// The smallest basis whose max vertex error on the pose set is within
    /// this length: 1mm, 0.5mm, 2cm or metres (0.001).
    #[arg(long, value_name = "LENGTH")]
    pub corrective_tolerance: Option<Length>,
    /// Fit the basis to the poses of these clips (repeat for several):
    /// minimise the error on their frames rather than on all features
    /// equally; the error is then measured on them.
    #[arg(long, value_name = "CLIP")]
    pub basis_poses: Vec<PathBuf>,
    /// How the --basis-poses clips weight the factorisation: `clip` (their
    /// whole pose second moment, the default) or `per-joint` (only each
    /// joint's own block of it: lower error on other clips, higher on
    /// these).
    #[arg(long, value_name = "WEIGHTING", value_enum)]
    pub basis_weighting: Option<BasisWeighting>,
    /// At most N morph targets in total: the correctives get what shape,
    /// expression and DMPL targets leave (a basis when the per-joint
    /// targets do not fit).
    #[arg(long, value_name = "N")]
    pub morph_budget: Option<usize>,
}

impl BasisRequest {
    /// Whether any basis option is set.
    pub fn is_set(&self) -> bool {
        self.corrective_basis.is_some()
            || self.corrective_tolerance.is_some()
            || !self.basis_poses.is_empty()
            || self.basis_weighting.is_some()
            || self.morph_budget.is_some()
    }
}

/// A set of poses as features, (n, F) row-major, with where it came from.
#[derive(Debug, Clone)]
pub struct PoseSet {
    /// How the set was made (stored in the map).
    pub label: String,
    /// Features, (n, F) row-major.
    pub features: Vec<f64>,
    /// Poses n.
    pub n: usize,
}

impl PoseSet {
    /// The features of `poses`, labelled.
    pub fn of(poses: &Poses, label: impl Into<String>) -> PoseSet {
        PoseSet {
            label: label.into(),
            features: crate::learn::features(poses),
            n: poses.len(),
        }
    }

    /// The default error set of `model` (see the module documentation).
    pub fn default_for(model: &BodyModel) -> PoseSet {
        PoseSet::of(
            &random_poses(model, DEFAULT_POSES, DEFAULT_SEED),
            format!("random: {DEFAULT_POSES} poses, seed {DEFAULT_SEED:#x} (learn::poses::random_poses)"),
        )
    }

    /// At most `max` poses, evenly spaced (first and last kept).
    pub fn thinned(&self, max: usize) -> PoseSet {
        if self.n <= max || max < 2 {
            return self.clone();
        }
        let f = self.features.len() / self.n.max(1);
        let mut out = Vec::with_capacity(max * f);
        for i in 0..max {
            let s = i * (self.n - 1) / (max - 1);
            out.extend_from_slice(&self.features[s * f..(s + 1) * f]);
        }
        PoseSet {
            label: format!(
                "{} (every {:.1}th of {} frames)",
                self.label,
                (self.n - 1) as f64 / (max - 1) as f64,
                self.n
            ),
            features: out,
            n: max,
        }
    }
}

/// Max and RMS vertex error of a basis on a pose set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorFigures {
    /// Largest vertex distance over poses and vertices, metres.
    pub max_m: f64,
    /// Root mean square vertex distance, metres.
    pub rms_m: f64,
}

/// P factored once: every truncation of it is a prefix.
#[derive(Debug, Clone)]
pub struct Factorisation {
    /// Pose features F = 9(K−1).
    pub n_features: usize,
    /// Rows of P, 3V.
    pub n3: usize,
    /// Singular values of P L, descending (F of them).
    pub singular: Vec<f64>,
    /// Numerical rank r.
    pub rank: usize,
    /// Rows of A (unit length), (r, F) row-major.
    a: Vec<f64>,
    /// Basis targets, (r, 3V) row-major (model vertex order).
    targets: Vec<f64>,
    /// Whether the factorisation is weighted by poses.
    pub weighted: bool,
}

/// `c = a · b` for strided views (m × k) of `a` and (k × n) of `b`.
#[allow(clippy::too_many_arguments)]
fn gemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    rsa: isize,
    csa: isize,
    b: &[f64],
    rsb: isize,
    csb: isize,
) -> Vec<f64> {
    let u = |x: isize| x as usize;
    crate::eval::kernels::gemm_strided(m, k, n, a, (u(rsa), u(csa)), b, (u(rsb), u(csb)))
}

/// The pose weighting of a factorisation: the second moment of the clips'
/// features, mixed with a prior that covers every joint's range:
/// C = C_clip + λ·(tr C_clip / tr C_prior)·C_prior (then the ridge ρ).
#[derive(Debug, Clone, Copy)]
pub struct Weighting<'a> {
    /// The clips' frames.
    pub clip: &'a PoseSet,
    /// The prior's poses (`--basis-poses`: the default pose set).
    pub prior: Option<&'a PoseSet>,
    /// λ, the prior's share relative to the clips' (trace-normalised).
    pub lambda: f64,
    /// Keep only each joint's 9 × 9 block of C_clip (the constructors keep
    /// the whole moment, `false`): the blocks between two joints describe
    /// how the clips coordinate them, which other clips need not share.
    /// Measured (`cargo bench --bench basis`, README): lower held-out max
    /// error on another clip for the learned synthetic bodies, higher
    /// error on the fitting clip itself; `tests/basis.rs` shows the
    /// held-out gain on a coordinated clip.
    pub per_joint: bool,
}

impl<'a> Weighting<'a> {
    /// The clips alone (λ = 0).
    pub fn clip(clip: &'a PoseSet) -> Weighting<'a> {
        Weighting {
            clip,
            prior: None,
            lambda: 0.0,
            per_joint: false,
        }
    }

    /// The clips and `prior` at [`PRIOR_LAMBDA`].
    pub fn with_prior(clip: &'a PoseSet, prior: &'a PoseSet) -> Weighting<'a> {
        Weighting {
            clip,
            prior: Some(prior),
            lambda: PRIOR_LAMBDA,
            per_joint: false,
        }
    }

    /// C (F × F) before the ridge.
    fn moment(&self, f: usize) -> Result<DMatrix<f64>> {
        let m = |p: &PoseSet| {
            let fm = DMatrix::from_row_slice(p.n, f, &p.features);
            fm.transpose() * &fm / p.n.max(1) as f64
        };
        let mut c = m(self.clip);
        if self.per_joint {
            // features 9j..9j+9 are joint j's R − I
            for j in 0..f {
                for i in 0..f {
                    if i / 9 != j / 9 {
                        c[(i, j)] = 0.0;
                    }
                }
            }
        }
        let tr = c.trace();
        if tr.is_nan() || tr <= 0.0 {
            return Err(Error::setting(
                Setting::BasisPoses,
                format!(
                    "{}: no frame bends a joint, so the clips say nothing about which correctives matter",
                    self.clip.label
                ),
            ));
        }
        if let (Some(p), true) = (self.prior, self.lambda > 0.0) {
            let cp = m(p);
            let tp = cp.trace();
            if tp > 0.0 {
                c += cp * (self.lambda * tr / tp);
            }
        }
        Ok(c)
    }
}

impl Factorisation {
    /// Factor `posedirs` ((F, 3V) feature-major, as [`BodyModel::posedirs`]),
    /// plain or weighted by the poses of `weight`.
    pub fn new(
        posedirs: &[f64],
        n_features: usize,
        weight: Option<Weighting>,
    ) -> Result<Factorisation> {
        Factorisation::with_rows(posedirs, n_features, weight, None)
    }

    /// [`Factorisation::new`] with vertex weights `rows` (length V, positive):
    /// the best rank-N approximation in ‖D^½ (P − B A) L‖_F, D = diag of
    /// `rows` (each vertex's three coordinates alike). For any A the best B
    /// is D-independent (each vertex's row is its own least squares), so D
    /// only steers which feature directions W_N are kept: the eigenvectors
    /// of Lᵀ Pᵀ D P L; B = P L W_N and A = W_Nᵀ L⁻¹ as before.
    pub fn with_rows(
        posedirs: &[f64],
        n_features: usize,
        weight: Option<Weighting>,
        rows: Option<&[f64]>,
    ) -> Result<Factorisation> {
        let moment = weight.map(|w| w.moment(n_features)).transpose()?;
        let n3 = posedirs.len().checked_div(n_features).unwrap_or(0);
        if let Some(d) = rows {
            if 3 * d.len() != n3 || d.iter().any(|x| !x.is_finite() || *x < 0.0) {
                return Err(Error::Usage(format!(
                    "internal: {} vertex weights (finite, non-negative) for {} vertices",
                    d.len(),
                    n3 / 3
                )));
            }
        }
        // Features whose corrective is all zero (joints without learned
        // correctives) take no part: factor the others, give A zero columns.
        let active: Vec<usize> = (0..n_features)
            .filter(|&c| posedirs[c * n3..(c + 1) * n3].iter().any(|&x| x != 0.0))
            .collect();
        if active.len() == n_features || active.is_empty() {
            return Factorisation::dense(posedirs, n_features, moment, rows);
        }
        let na = active.len();
        let mut pd = Vec::with_capacity(na * n3);
        for &c in &active {
            pd.extend_from_slice(&posedirs[c * n3..(c + 1) * n3]);
        }
        let m = moment.map(|c| DMatrix::from_fn(na, na, |i, j| c[(active[i], active[j])]));
        let mut fac = Factorisation::dense(&pd, na, m, rows)?;
        let mut a = vec![0.0; fac.rank * n_features];
        for i in 0..fac.rank {
            for (k, &c) in active.iter().enumerate() {
                a[i * n_features + c] = fac.a[i * na + k];
            }
        }
        fac.a = a;
        fac.n_features = n_features;
        fac.singular.resize(n_features, 0.0);
        Ok(fac)
    }

    fn dense(
        posedirs: &[f64],
        n_features: usize,
        moment: Option<DMatrix<f64>>,
        rows: Option<&[f64]>,
    ) -> Result<Factorisation> {
        let f = n_features;
        let n3 = posedirs.len().checked_div(f).unwrap_or(0);
        // Gram G0 = PᵀP (F × F), or Pᵀ D P with vertex weights.
        let g0 = match rows {
            None => gemm(f, n3, f, posedirs, n3 as isize, 1, posedirs, 1, n3 as isize),
            Some(d) => {
                let sq: Vec<f64> = d.iter().map(|x| x.max(0.0).sqrt()).collect();
                let mut ps = posedirs.to_vec();
                for row in ps.chunks_exact_mut(n3.max(1)) {
                    for (x, s) in row.iter_mut().zip(sq.iter().flat_map(|&s| [s; 3])) {
                        *x *= s;
                    }
                }
                gemm(f, n3, f, &ps, n3 as isize, 1, &ps, 1, n3 as isize)
            }
        };
        let g0 = DMatrix::from_row_slice(f, f, &g0);
        // L: identity, or the Cholesky factor of the pose second moment.
        let l = match moment {
            None => None,
            Some(mut c) => {
                let mean_diag = c.trace() / f as f64;
                for i in 0..f {
                    c[(i, i)] += POSE_RIDGE * mean_diag;
                }
                let chol = nalgebra::Cholesky::new(c).ok_or_else(|| {
                    Error::Usage(
                        "internal: the ridged pose second moment is not positive definite".into(),
                    )
                })?;
                Some(chol.l())
            }
        };
        let g = match &l {
            None => g0,
            Some(l) => l.transpose() * g0 * l,
        };
        let eig = nalgebra::SymmetricEigen::new(g);
        let mut order: Vec<usize> = (0..f).collect();
        order.sort_by(|&i, &j| {
            eig.eigenvalues[j]
                .total_cmp(&eig.eigenvalues[i])
                .then(i.cmp(&j))
        });
        let singular: Vec<f64> = order
            .iter()
            .map(|&i| eig.eigenvalues[i].max(0.0).sqrt())
            .collect();
        let top = singular.first().copied().unwrap_or(0.0);
        let rank = singular
            .iter()
            .take_while(|&&s| s > top * RANK_TOLERANCE && s > 0.0)
            .count();
        // Columns w_i of W (kept components), with a deterministic sign: the
        // largest-magnitude entry positive.
        let mut w = DMatrix::<f64>::zeros(f, rank);
        for (c, &i) in order.iter().take(rank).enumerate() {
            let col = eig.eigenvectors.column(i);
            let big = col.iter().enumerate().fold((0, 0.0f64), |b, (r, &x)| {
                if x.abs() > b.1.abs() {
                    (r, x)
                } else {
                    b
                }
            });
            let sign = if big.1 < 0.0 { -1.0 } else { 1.0 };
            w.set_column(c, &(col * sign));
        }
        // M = L W (targets t_i = P m_i) and A = Wᵀ L⁻¹.
        let (m, a) = match &l {
            None => (w.clone(), w.transpose()),
            Some(l) => {
                let m = l * &w;
                // Aᵀ = L⁻ᵀ W: solve Lᵀ X = W.
                let at = l.transpose().solve_upper_triangular(&w).ok_or_else(|| {
                    Error::Usage("internal: the pose weighting is singular".into())
                })?;
                (m, at.transpose())
            }
        };
        // Unit rows of A; the targets take the scale.
        let mut a_rows = vec![0.0; rank * f];
        let mut scale = vec![1.0; rank];
        for (i, s) in scale.iter_mut().enumerate() {
            let norm = a.row(i).norm();
            *s = norm;
            for (j, x) in a_rows[i * f..(i + 1) * f].iter_mut().enumerate() {
                // rounded to f32, as the file stores it
                *x = (a[(i, j)] / norm) as f32 as f64;
            }
        }
        // Mᵀ as row-major (r × F): element (i, j) = m[(j, i)], column-major storage.
        let mt = m.as_slice();
        let mut targets = gemm(rank, f, n3, mt, f as isize, 1, posedirs, n3 as isize, 1);
        for (i, row) in targets.chunks_exact_mut(n3.max(1)).enumerate().take(rank) {
            row.iter_mut().for_each(|x| *x *= scale[i]);
        }
        Ok(Factorisation {
            n_features: f,
            n3,
            singular,
            rank,
            a: a_rows,
            targets,
            weighted: l.is_some(),
        })
    }

    /// Rows of A of the first `n` components, (n, F) row-major.
    pub fn matrix(&self, n: usize) -> &[f64] {
        &self.a[..n.min(self.rank) * self.n_features]
    }

    /// Target `i` (3V, model vertex order).
    pub fn target(&self, i: usize) -> &[f64] {
        &self.targets[i * self.n3..(i + 1) * self.n3]
    }

    /// The error of the first `n` components on `poses`, measured directly
    /// against P f (so it includes the components beyond the rank), in
    /// blocks of 64 poses.
    pub fn measured_error(&self, posedirs: &[f64], n: usize, poses: &PoseSet) -> ErrorFigures {
        let f = self.n_features;
        let nv = self.n3 / 3;
        let (mut max, mut sq) = (0.0f64, 0.0f64);
        for s0 in (0..poses.n).step_by(64) {
            let b = 64.min(poses.n - s0);
            let res = self.residual(posedirs, n, &poses.features[s0 * f..(s0 + b) * f], b);
            for r in res.chunks_exact(3) {
                let d = r[0].powi(2) + r[1].powi(2) + r[2].powi(2);
                sq += d;
                max = max.max(d);
            }
        }
        ErrorFigures {
            max_m: max.sqrt(),
            rms_m: (sq / (poses.n * nv).max(1) as f64).sqrt(),
        }
    }

    /// P·f − B·A·f for the `b` poses of `feats` (b × F, pose-major) with
    /// the first `n` components: b × 3V, pose-major.
    fn residual(&self, posedirs: &[f64], n: usize, feats: &[f64], b: usize) -> Vec<f64> {
        let (f, n3) = (self.n_features, self.n3);
        let n = n.min(self.rank);
        let mut res = gemm(b, f, n3, feats, f as isize, 1, posedirs, n3 as isize, 1);
        if n > 0 {
            let coeff = gemm(b, f, n, feats, f as isize, 1, &self.a, 1, f as isize);
            let approx = gemm(
                b,
                n,
                n3,
                &coeff,
                n as isize,
                1,
                &self.targets,
                n3 as isize,
                1,
            );
            res.iter_mut().zip(&approx).for_each(|(x, y)| *x -= y);
        }
        res
    }

    /// Each vertex's largest error over `poses` with the first `n`
    /// components (metres, length V), measured against P f as
    /// [`Factorisation::measured_error`].
    pub fn vertex_errors(&self, posedirs: &[f64], n: usize, poses: &PoseSet) -> Vec<f64> {
        let (f, n3) = (self.n_features, self.n3);
        let blocks: Vec<Vec<f64>> = (0..poses.n)
            .step_by(64)
            .collect::<Vec<_>>()
            .par_iter()
            .map(|&s0| {
                let b = 64.min(poses.n - s0);
                let res = self.residual(posedirs, n, &poses.features[s0 * f..(s0 + b) * f], b);
                let mut max = vec![0.0f64; n3 / 3];
                for p in res.chunks_exact(n3.max(1)) {
                    for (m, v) in max.iter_mut().zip(p.chunks_exact(3)) {
                        *m = m.max(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
                    }
                }
                max
            })
            .collect();
        let mut out = vec![0.0f64; n3 / 3];
        for b in &blocks {
            out.iter_mut().zip(b).for_each(|(o, &x)| *o = o.max(x));
        }
        out.iter().map(|x| x.sqrt()).collect()
    }

    /// A basis of `n` components leaning towards the max error on `fit`
    /// (minimax, Lawson-style): factor with vertex weights D (all 1 at
    /// first), measure each vertex's largest error e_v over `fit`, set
    /// d_v ← d_v · (e_v / mean e)^γ (γ = [`MINIMAX_GAMMA`]) and factor
    /// again, [`MINIMAX_ROUNDS`] times; the round with the lowest max error
    /// on `fit` is returned (round 0 is the unreweighted basis, so the max
    /// on `fit` is never higher than it), with the max error of every round.
    pub fn minimax(
        posedirs: &[f64],
        n_features: usize,
        weight: Option<Weighting>,
        n: usize,
        fit: &PoseSet,
    ) -> Result<(Factorisation, Vec<f64>)> {
        let mut fac = Factorisation::with_rows(posedirs, n_features, weight, None)?;
        let mut e = fac.vertex_errors(posedirs, n, fit);
        let max = |e: &[f64]| e.iter().copied().fold(0.0, f64::max);
        let mut maxes = vec![max(&e)];
        let mut best = (maxes[0], 0usize);
        let mut d = vec![1.0; e.len()];
        let mut kept = None;
        for round in 1..=MINIMAX_ROUNDS {
            let mean = e.iter().sum::<f64>() / e.len().max(1) as f64;
            if mean <= 0.0 || !mean.is_finite() {
                break;
            }
            for (dv, &ev) in d.iter_mut().zip(&e) {
                // a floor keeps every vertex in the fit (and D positive)
                *dv *= (ev / mean).max(MINIMAX_FLOOR).powf(MINIMAX_GAMMA);
            }
            let dm = d.iter().sum::<f64>() / d.len() as f64;
            d.iter_mut().for_each(|x| *x /= dm);
            let next = Factorisation::with_rows(posedirs, n_features, weight, Some(&d))?;
            e = next.vertex_errors(posedirs, n, fit);
            maxes.push(max(&e));
            if maxes[round] < best.0 {
                best = (maxes[round], round);
                kept = Some(next);
            }
        }
        if let Some(k) = kept {
            fac = k;
        }
        Ok((fac, maxes))
    }

    /// The error of every truncation on `poses`: entry N (0 ≤ N ≤ r) is
    /// the error of the first N components (N = 0: no correctives).
    pub fn error_curve(&self, poses: &PoseSet) -> Vec<ErrorFigures> {
        let (f, r, n3) = (self.n_features, self.rank, self.n3);
        let nv = n3 / 3;
        if poses.n == 0 || nv == 0 {
            return vec![
                ErrorFigures {
                    max_m: 0.0,
                    rms_m: 0.0
                };
                r + 1
            ];
        }
        // Weights of every component in every pose, (S, r).
        let coeff = gemm(
            poses.n,
            f,
            r,
            &poses.features,
            f as isize,
            1,
            &self.a,
            1,
            f as isize,
        );
        // Residual of N components = Σ_{i ≥ N} t_i c_i: accumulate from the
        // last component down, recording before each addition. Poses go in
        // blocks so each target is streamed once per block.
        const BLOCK: usize = 16;
        let blocks: Vec<(Vec<f64>, Vec<f64>)> = (0..poses.n)
            .step_by(BLOCK)
            .collect::<Vec<_>>()
            .par_iter()
            .map(|&s0| {
                let b = BLOCK.min(poses.n - s0);
                let mut res = vec![0.0; b * n3];
                let mut max = vec![0.0f64; r + 1];
                let mut sq = vec![0.0f64; r + 1];
                let record = |res: &[f64], max: &mut f64, sq: &mut f64| {
                    for v in res.chunks_exact(3) {
                        let d = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
                        *sq += d;
                        if d > *max {
                            *max = d;
                        }
                    }
                };
                for i in (0..=r).rev() {
                    record(&res, &mut max[i], &mut sq[i]);
                    if i == 0 {
                        break;
                    }
                    let t = &self.targets[(i - 1) * n3..i * n3];
                    for p in 0..b {
                        let c = coeff[(s0 + p) * r + (i - 1)];
                        if c != 0.0 {
                            for (x, &y) in res[p * n3..(p + 1) * n3].iter_mut().zip(t) {
                                *x += c * y;
                            }
                        }
                    }
                }
                (max, sq)
            })
            .collect();
        (0..=r)
            .map(|i| {
                let max = blocks.iter().map(|b| b.0[i]).fold(0.0, f64::max).sqrt();
                let sq: f64 = blocks.iter().map(|b| b.1[i]).sum();
                ErrorFigures {
                    max_m: max,
                    rms_m: (sq / (poses.n * nv) as f64).sqrt(),
                }
            })
            .collect()
    }
}

/// The error of keeping only the per-joint corrective targets `keep`
/// (feature indices) and dropping the rest, on `poses`: the comparison of
/// the benchmark with what engines do when they cap the target count.
pub fn subset_error(
    posedirs: &[f64],
    n_features: usize,
    keep: &[usize],
    poses: &PoseSet,
) -> ErrorFigures {
    let f = n_features;
    let n3 = posedirs.len() / f.max(1);
    let dropped: Vec<usize> = (0..f).filter(|c| !keep.contains(c)).collect();
    let nd = dropped.len();
    let mut pd = Vec::with_capacity(nd * n3);
    for &c in &dropped {
        pd.extend_from_slice(&posedirs[c * n3..(c + 1) * n3]);
    }
    let (mut max, mut sq) = (0.0f64, 0.0f64);
    for s0 in (0..poses.n).step_by(64) {
        let b = 64.min(poses.n - s0);
        let fd: Vec<f64> = (s0..s0 + b)
            .flat_map(|s| dropped.iter().map(move |&c| (s, c)))
            .map(|(s, c)| poses.features[s * f + c])
            .collect();
        let res = gemm(b, nd, n3, &fd, nd as isize, 1, &pd, n3 as isize, 1);
        for v in res.chunks_exact(3) {
            let d = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
            sq += d;
            max = max.max(d);
        }
    }
    ErrorFigures {
        max_m: max.sqrt(),
        rms_m: (sq / (poses.n * n3 / 3).max(1) as f64).sqrt(),
    }
}

/// The basis an export carries: what the map records and the targets.
#[derive(Debug, Clone)]
pub struct CorrectiveBasis {
    /// Pose features F = 9(K−1); A's columns.
    pub n_features: usize,
    /// A, (N, F) row-major: weight i = Σ_f A[i][f]·feature f.
    pub matrix: Vec<f64>,
    /// Targets, (N, 3V) row-major, model vertex order.
    pub targets: Vec<f64>,
    /// Error against the full correctives on `pose_set`.
    pub error: ErrorFigures,
    /// The pose set the error was measured on.
    pub pose_set: String,
    /// Poses in that set.
    pub pose_count: usize,
    /// Numerical rank r of the (weighted) corrective matrix.
    pub rank: usize,
    /// Clips the factorisation was weighted by (empty: plain).
    pub weighted_by: Vec<String>,
    /// How they weighted it (`None`: plain).
    pub weighting: Option<BasisWeighting>,
    /// How N was chosen, for the report.
    pub chosen_by: String,
}

impl CorrectiveBasis {
    /// Basis targets N.
    pub fn len(&self) -> usize {
        self.matrix.len() / self.n_features.max(1)
    }

    /// Whether there are no basis targets.
    pub fn is_empty(&self) -> bool {
        self.matrix.is_empty()
    }

    /// The N weights w = A f for the features `f` (length F).
    pub fn weights(&self, f: &[f64]) -> Vec<f64> {
        self.matrix
            .chunks_exact(self.n_features.max(1))
            .map(|row| row.iter().zip(f).map(|(a, b)| a * b).sum())
            .collect()
    }

    /// The one report line (also printed by `export`).
    pub fn summary(&self) -> String {
        format!(
            "corrective basis: {} targets for {} pose features ({}; rank {}{}): max {:.3} mm, rms {:.4} mm from the full correctives over {} ({} poses)",
            self.len(),
            self.n_features,
            self.chosen_by,
            self.rank,
            match (self.weighted_by.is_empty(), self.weighting) {
                (true, _) => ", plain".to_string(),
                (false, w) => format!(
                    ", weighted by {} ({})",
                    self.weighted_by.join(", "),
                    w.unwrap_or_default().name()
                ),
            },
            self.error.max_m * 1e3,
            self.error.rms_m * 1e3,
            self.pose_set,
            self.pose_count
        )
    }
}

/// Poses that weight the factorisation, with the clip names.
#[derive(Debug, Clone)]
pub struct WeightPoses {
    /// The clips' frames.
    pub poses: PoseSet,
    /// Clip names (file names).
    pub clips: Vec<String>,
}

/// A basis request with the poses it needs, ready for the rig.
#[derive(Debug, Clone, Default)]
pub struct BasisPlan {
    /// The options.
    pub request: BasisRequest,
    /// Frames of `--basis-poses`, when given.
    pub weight: Option<WeightPoses>,
}

/// Decide the correctives of an export: `Ok(None)` keeps the per-joint
/// targets (`per_joint` of them), `Ok(Some(basis))` replaces them.
/// `others` counts the shape, expression and DMPL targets (the budget's
/// share they take first). `selected_all`: the corrective selection is
/// `all` (a basis factors every joint's correctives).
pub fn resolve(
    model: &BodyModel,
    plan: &BasisPlan,
    per_joint: usize,
    others: usize,
    selected_all: bool,
) -> Result<Option<Arc<CorrectiveBasis>>> {
    let req = &plan.request;
    let f = model.n_pose_features();
    let wants_basis = req.corrective_basis.is_some()
        || req.corrective_tolerance.is_some()
        || !req.basis_poses.is_empty();
    if req.corrective_basis == Some(0) {
        return Err(Error::setting(
            Setting::CorrectiveBasis,
            "--corrective-basis 0 keeps no correctives: use --correctives none to drop them, or give N ≥ 1",
        ));
    }
    if req.corrective_basis.is_some() && req.corrective_tolerance.is_some() {
        return Err(Error::setting(
            Setting::CorrectiveBasis,
            "give --corrective-basis N or --corrective-tolerance, not both",
        ));
    }
    if let (Some(w), true) = (req.basis_weighting, req.basis_poses.is_empty()) {
        return Err(Error::setting(
            Setting::BasisWeighting,
            format!(
                "{} weights the factorisation by the --basis-poses clips: give --basis-poses CLIP (or drop --basis-weighting)",
                w.name()
            ),
        ));
    }
    let no_correctives = f == 0 || model.posedirs.all_zero();
    if wants_basis && no_correctives {
        return Err(Error::setting(
            Setting::CorrectiveBasis,
            format!(
                "{} has no pose correctives to factor",
                model.source().display()
            ),
        ));
    }
    if wants_basis && !selected_all {
        return Err(Error::setting(
            Setting::CorrectiveBasis,
            "a basis factors every joint's correctives: drop --correctives (or give --correctives all)",
        ));
    }
    let left = match req.morph_budget {
        None => None,
        Some(b) if others > b || (others == b && per_joint > 0) => {
            return Err(Error::setting(
                Setting::MorphBudget,
                format!(
                    "--morph-budget {b}: the shape, expression and DMPL targets already take {others}, leaving nothing for the correctives (lower --shape-morphs/--expression-morphs, or --correctives none)"
                ),
            ))
        }
        Some(b) => Some(b - others),
    };
    if !wants_basis {
        match left {
            Some(l) if per_joint > l && !no_correctives => {
                if !selected_all {
                    return Err(Error::setting(
                        Setting::MorphBudget,
                        format!("--morph-budget leaves {l} targets for {per_joint} selected per-joint correctives; a basis (which would fit) factors every joint's: drop --correctives"),
                    ));
                }
            }
            _ => return Ok(None),
        }
    }
    let weight = plan.weight.as_ref();
    let prior = weight.map(|w| (w, PoseSet::default_for(model)));
    let weighting = req.basis_weighting.unwrap_or_default();
    let fac = Factorisation::new(
        &model.posedirs,
        f,
        prior.as_ref().map(|(w, p)| Weighting {
            per_joint: weighting == BasisWeighting::PerJoint,
            ..Weighting::with_prior(&w.poses, p)
        }),
    )?;
    let poses = match weight {
        Some(w) => w.poses.thinned(MAX_ERROR_POSES),
        None => PoseSet::default_for(model),
    };
    let curve = fac.error_curve(&poses);
    let cap = |n: usize| n.min(fac.rank);
    let (n, chosen_by) = if let Some(n) = req.corrective_basis {
        if let Some(l) = left {
            if cap(n) > l {
                return Err(Error::setting(
                    Setting::MorphBudget,
                    format!("--corrective-basis {n} does not fit: --morph-budget leaves {l} targets after {others} shape/expression/DMPL targets"),
                ));
            }
        }
        let why = if n >= fac.rank {
            format!("--corrective-basis {n} ≥ rank: the full set")
        } else {
            format!("--corrective-basis {n}")
        };
        (cap(n), why)
    } else if let Some(tol) = req.corrective_tolerance {
        let n = (1..=fac.rank)
            .find(|&n| curve[n].max_m <= tol.0)
            .unwrap_or(fac.rank);
        if let Some(l) = left {
            if n > l {
                return Err(Error::setting(
                    Setting::MorphBudget,
                    format!(
                        "--corrective-tolerance {:.3} mm needs {n} basis targets; --morph-budget leaves {l} after {others} shape/expression/DMPL targets (max error with {l}: {:.3} mm)",
                        tol.0 * 1e3,
                        curve[cap(l)].max_m * 1e3
                    ),
                ));
            }
        }
        (n, format!("--corrective-tolerance {:.3} mm", tol.0 * 1e3))
    } else {
        let l = left.unwrap_or(fac.rank);
        match left {
            Some(l) => (cap(l), format!("--morph-budget leaves {l}")),
            None => (cap(l), "the full rank".to_string()),
        }
    };
    let n = n.clamp(1, fac.rank);
    let mut targets = Vec::with_capacity(n * fac.n3);
    for i in 0..n {
        targets.extend_from_slice(fac.target(i));
    }
    Ok(Some(Arc::new(CorrectiveBasis {
        n_features: f,
        matrix: fac.matrix(n).to_vec(),
        targets,
        error: fac.measured_error(&model.posedirs, n, &poses),
        pose_set: poses.label.clone(),
        pose_count: poses.n,
        rank: fac.rank,
        weighted_by: weight.map(|w| w.clips.clone()).unwrap_or_default(),
        weighting: weight.map(|_| weighting),
        chosen_by,
    })))
}

/// The singular-value spectrum summary of `bodyport info`.
#[derive(Debug, Clone, Serialize)]
pub struct Spectrum {
    /// Pose features F.
    pub features: usize,
    /// Numerical rank r.
    pub rank: usize,
    /// The largest singular values (at most 8), metres per unit feature.
    pub leading_singular_values: Vec<f64>,
    /// Components for a max vertex error ≤ 1 mm on the default pose set.
    pub components_for_1mm: usize,
    /// Components for ≤ 0.1 mm.
    pub components_for_0_1mm: usize,
    /// Max vertex error (m) of dropping the correctives, same pose set.
    pub no_correctives_max_m: f64,
    /// The pose set.
    pub pose_set: String,
}

/// The plain spectrum of `model`'s correctives, `None` without any.
pub fn spectrum(model: &BodyModel) -> Result<Option<Spectrum>> {
    let f = model.n_pose_features();
    if f == 0 || model.posedirs.all_zero() {
        return Ok(None);
    }
    let fac = Factorisation::new(&model.posedirs, f, None)?;
    let poses = PoseSet::default_for(model);
    let curve = fac.error_curve(&poses);
    let first = |tol: f64| {
        (0..=fac.rank)
            .find(|&n| curve[n].max_m <= tol)
            .unwrap_or(fac.rank)
    };
    Ok(Some(Spectrum {
        features: f,
        rank: fac.rank,
        leading_singular_values: fac.singular.iter().take(8).copied().collect(),
        components_for_1mm: first(1e-3),
        components_for_0_1mm: first(1e-4),
        no_correctives_max_m: curve[0].max_m,
        pose_set: poses.label,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A (F, n3) matrix of exact rank `r`: r random outer products.
    fn low_rank(f: usize, n3: usize, r: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let u: Vec<f64> = (0..f * r).map(|_| rnd()).collect();
        let v: Vec<f64> = (0..r * n3).map(|_| rnd() * 0.01).collect();
        gemm(f, r, n3, &u, r as isize, 1, &v, n3 as isize, 1)
    }

    #[test]
    fn lengths_parse_in_metres() {
        assert_eq!("1mm".parse::<Length>().unwrap().0, 1e-3);
        assert_eq!("0.5mm".parse::<Length>().unwrap().0, 0.5e-3);
        assert_eq!("0.001".parse::<Length>().unwrap().0, 0.001);
        assert_eq!("2cm".parse::<Length>().unwrap().0, 0.02);
        assert!("-1mm".parse::<Length>().is_err());
        assert!("mm".parse::<Length>().is_err());
    }

    #[test]
    fn rank_is_found_and_full_rank_reproduces() {
        // not a tolerance: sizes of the synthetic matrix
        let (f, n3, r) = (18, 60, 5);
        let p = low_rank(f, n3, r, 7);
        let fac = Factorisation::new(&p, f, None).unwrap();
        assert_eq!(fac.rank, r);
        let feats: Vec<f64> = (0..4 * f)
            .map(|i| ((i * 37 % 11) as f64 - 5.0) * 0.1)
            .collect();
        let set = PoseSet {
            label: "t".into(),
            features: feats,
            n: 4,
        };
        let curve = fac.error_curve(&set);
        assert!(curve[0].max_m > 0.0);
        assert!(
            curve[r].max_m < 1e-12 * curve[0].max_m.max(1.0),
            "{:?}",
            curve[r]
        );
        // the curve is non-increasing in RMS
        for w in curve.windows(2) {
            assert!(w[1].rms_m <= w[0].rms_m * (1.0 + 1e-12));
        }
    }

    #[test]
    fn unit_rows_and_weighted_beats_plain_on_its_poses() {
        let (f, n3) = (27, 90);
        let p = low_rank(f, n3, 27, 3);
        // poses that move only the first 9 features
        let feats: Vec<f64> = (0..32 * f)
            .map(|i| {
                if i % f < 9 {
                    (((i * 7919) % 13) as f64 - 6.0) * 0.05
                } else {
                    0.0
                }
            })
            .collect();
        let set = PoseSet {
            label: "clip".into(),
            features: feats,
            n: 32,
        };
        let plain = Factorisation::new(&p, f, None).unwrap();
        let weighted = Factorisation::new(&p, f, Some(Weighting::clip(&set))).unwrap();
        for row in weighted.matrix(5).chunks_exact(f) {
            let n: f64 = row.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!((n - 1.0).abs() < 1e-6, "row length {n}");
        }
        let n = 6;
        let (ep, ew) = (plain.error_curve(&set)[n], weighted.error_curve(&set)[n]);
        assert!(ew.max_m < ep.max_m / 2.0, "weighted {ew:?} plain {ep:?}");
    }
}
