//! Pose-space search for one vertex's worst pose: the semi-infinite side
//! of the worst-case-aware fit ([`super::worst`]).
//!
//! The bounded fit keeps a vertex within `margin` of plain LBS on its
//! training poses only; between them the correctives may still overshoot.
//! A vertex's corrected and LBS errors depend only on a few joints' local
//! rotations: those of its feature joints (the support, whose R − I drives
//! its correctives) and those of the joints on the paths from its
//! weighting joints up to (not including) their lowest common ancestor —
//! a rotation at or above that ancestor moves all its joints rigidly
//! together, and LBS and DQS both commute with a common rigid transform.
//! So the search varies only those joints, within the same box the random
//! poses are drawn from ([`super::poses::PoseSpace`]), evaluating only the
//! vertex's own chain:
//!
//! 1. screen [`POOL`] random points of the vertex's sub-box (seeded per
//!    vertex and round, a stream distinct from the training and held-out
//!    poses);
//! 2. from the [`STARTS`] best, and from the poses the previous round
//!    added (after a re-solve the worst poses usually move only a little),
//!    local ascent of `h = ‖M·(y − c)‖ − ‖M·c‖` (corrected error minus LBS
//!    error) by forward-difference gradient steps clamped to the box;
//! 3. every point found with `h > margin + SLACK` becomes a
//!    constraint-only pose (no least-squares weight) of the vertex's
//!    bounded fit, which is solved again, warm started
//!    ([`super::worst::Bounded`]: the cuts so far stay); the search stops
//!    when the largest `h` it finds is within `margin + search_tolerance`;
//! 4. optionally (`search_scale`), when the last round still finds such
//!    poses, the vertex's correction is scaled by the largest `α ≤ 1`
//!    that meets them and searched again (at most [`SCALE_ROUNDS`]
//!    times). A pose's bound holds on an
//!    interval `[0, α_p]` of scales (its error is convex in the scale and
//!    within the bound at 0), so every scale keeps the poses met before.
//!
//! Everything is sequential per vertex and seeded: the result does not
//! depend on the thread count.

use nalgebra::{DMatrix, Matrix3, Vector3};

use super::poses::PoseSpace;
use super::worst::PoseData;
use super::Target;
use crate::eval::kernels::Rigid;
use crate::model::makehuman::macros::SplitMix64;
use crate::model::BodyModel;

/// Random points of the vertex's sub-box screened per round.
pub const POOL: usize = 96;
/// Local ascents per round, from the best screened points.
pub const STARTS: usize = 3;
/// Gradient steps per ascent at most.
const ITERS: usize = 40;
/// Forward-difference step in unit box coordinates.
const DELTA: f64 = 1e-4;
/// First step length of an ascent (unit box coordinates); it grows on
/// success and halves on failure, and the ascent stops below [`MIN_STEP`].
const STEP: f64 = 0.08;
const MIN_STEP: f64 = 2e-3;
/// Violations smaller than this (metres) are not added as constraints.
const SLACK: f64 = 2e-6;
/// Poses added per round at most.
const ADD: usize = 6;
/// Half-spaces per vertex at most once the search adds poses (the bounded
/// fit alone stops at [`super::worst::MAX_CUTS`]).
pub const MAX_CUTS: usize = 2 * super::worst::MAX_CUTS;
/// Searches after the last round at most, each scaling the correction
/// down to meet the poses the one before found.
pub const SCALE_ROUNDS: usize = 8;

/// One vertex's pose space: which joints it varies and how to evaluate the
/// vertex on a point of their box.
pub struct VertexSearch<'a> {
    model: &'a BodyModel,
    space: &'a PoseSpace,
    target: &'a dyn Target,
    rest_joints: &'a [Vector3<f64>],
    v: usize,
    rest: Vector3<f64>,
    /// Joints whose skinning transform is needed, parents first.
    chain: Vec<usize>,
    /// Joints varied (each 3 unit coordinates).
    vars: Vec<usize>,
    /// Feature joints and the R − I entries of each fitted coefficient.
    support: &'a [usize],
    entries: &'a [Vec<usize>],
    rots: Vec<Matrix3<f64>>,
    global: Vec<Rigid>,
    skin: Vec<Rigid>,
    /// Unit coordinates of the poses the last search returned: the next
    /// search climbs from them again (after a re-solve the vertex's worst
    /// poses usually move only a little).
    last: Vec<Vec<f64>>,
}

/// What one search found.
pub struct Found {
    /// Largest `h` seen (metres; may be below the margin).
    pub worst: f64,
    /// Poses with `h > margin + SLACK`, worst first (at most [`ADD`]).
    pub poses: Vec<PoseData>,
}

impl<'a> VertexSearch<'a> {
    /// The search space of vertex `v` with feature joints `support`.
    pub fn new(
        model: &'a BodyModel,
        space: &'a PoseSpace,
        target: &'a dyn Target,
        rest_joints: &'a [Vector3<f64>],
        v: usize,
        support: &'a [usize],
        entries: &'a [Vec<usize>],
    ) -> VertexSearch<'a> {
        let k = model.n_joints();
        let weighting = model.weights.positive_columns(v);
        let ancestors = |j: usize| {
            let mut a = vec![j];
            let mut c = j;
            while let Some(p) = model.parents[c] {
                a.push(p);
                c = p;
            }
            a
        };
        let mut in_chain = vec![false; k];
        for &j in &weighting {
            for a in ancestors(j) {
                in_chain[a] = true;
            }
        }
        // Lowest common ancestor of the weighting joints: the deepest joint
        // that is an ancestor (or self) of all of them.
        let lca = weighting
            .first()
            .map(|&j0| {
                ancestors(j0)
                    .into_iter()
                    .find(|&a| weighting.iter().all(|&j| ancestors(j).contains(&a)))
                    .unwrap_or(0)
            })
            .unwrap_or(0);
        let mut varied = vec![false; k];
        for &j in &weighting {
            let mut c = j;
            while c != lca {
                varied[c] = true;
                match model.parents[c] {
                    Some(p) => c = p,
                    None => break,
                }
            }
        }
        for &j in support {
            varied[j] = true;
        }
        let vars = (0..k)
            .filter(|&j| varied[j] && space.ranges[j].is_some())
            .collect();
        let s = &model.v_template;
        VertexSearch {
            model,
            space,
            target,
            rest_joints,
            v,
            rest: Vector3::new(s[3 * v], s[3 * v + 1], s[3 * v + 2]),
            chain: (0..k).filter(|&j| in_chain[j]).collect(),
            vars,
            support,
            entries,
            rots: vec![Matrix3::identity(); k],
            global: vec![Rigid::identity(); k],
            skin: vec![Rigid::identity(); k],
            last: Vec::new(),
        }
    }

    /// Unit coordinates of the search space.
    pub fn dims(&self) -> usize {
        3 * self.vars.len()
    }

    /// The vertex on the pose at unit coordinates `u` (length [`dims`]):
    /// features, rest-space target offset and blended LBS matrix; `None`
    /// when the blended matrix is singular or the target has no value off
    /// the training poses.
    ///
    /// [`dims`]: VertexSearch::dims
    pub fn eval(&mut self, u: &[f64]) -> Option<PoseData> {
        for (t, &j) in self.vars.iter().enumerate() {
            self.rots[j] = self
                .space
                .rotation(j, [u[3 * t], u[3 * t + 1], u[3 * t + 2]]);
        }
        let jt = self.rest_joints;
        for &j in &self.chain {
            let g = match self.model.parents[j] {
                None => Rigid {
                    rot: self.rots[j],
                    trans: jt[j],
                },
                Some(p) => self.global[p].then_after(&Rigid {
                    rot: self.rots[j],
                    trans: jt[j] - jt[p],
                }),
            };
            self.skin[j] = Rigid {
                rot: g.rot,
                trans: g.trans - g.rot * jt[j],
            };
            self.global[j] = g;
        }
        let mut m = Matrix3::zeros();
        let mut t = Vector3::zeros();
        for (j, w) in self.model.weights.row(self.v) {
            m += self.skin[j].rot * w;
            t += self.skin[j].trans * w;
        }
        let posed = self
            .target
            .posed_free(self.v, &self.skin, &self.model.v_template)?;
        let c = m.try_inverse()? * (posed - t) - self.rest;
        let mut f = Vec::with_capacity(self.support.len() * self.entries.len());
        for &j in self.support {
            let r = &self.rots[j];
            for list in self.entries {
                f.push(
                    list.iter()
                        .map(|&e| r[(e / 3, e % 3)] - if e / 3 == e % 3 { 1.0 } else { 0.0 })
                        .sum(),
                );
            }
        }
        Some(PoseData { f, c, m })
    }

    /// Search for the poses on which the correctives `x` (rows: the
    /// vertex's coefficients, columns: axes) put the vertex more than
    /// `margin` further from the target than LBS; `seed` picks the
    /// screened points.
    pub fn worst_poses(&mut self, x: &DMatrix<f64>, margin: f64, seed: u64) -> Found {
        let d = self.dims();
        let mut found: Vec<(f64, Vec<f64>)> = Vec::new();
        if d == 0 {
            return Found {
                worst: f64::NEG_INFINITY,
                poses: Vec::new(),
            };
        }
        let mut rng = SplitMix64::new(seed);
        let (pool_n, starts, add) = (POOL, STARTS, ADD);
        let mut pool: Vec<(f64, Vec<f64>)> = (0..pool_n)
            .map(|_| {
                let u: Vec<f64> = (0..d).map(|_| rng.uniform()).collect();
                (self.h(x, &u), u)
            })
            .collect();
        pool.sort_by(|a, b| b.0.total_cmp(&a.0));
        for (h0, u0) in pool.iter().take(starts) {
            found.push(self.ascend(x, u0.clone(), *h0));
        }
        {
            for u0 in std::mem::take(&mut self.last) {
                let h0 = self.h(x, &u0);
                found.push(self.ascend(x, u0, h0));
            }
        }
        found.extend(pool.into_iter().take(add));
        found.sort_by(|a, b| b.0.total_cmp(&a.0));
        let worst = found.first().map_or(f64::NEG_INFINITY, |f| f.0);
        let mut poses = Vec::new();
        self.last.clear();
        for (h, u) in found {
            if h <= margin + SLACK || poses.len() >= add {
                break;
            }
            if let Some(p) = self.eval(&u) {
                poses.push(p);
                self.last.push(u);
            }
        }
        Found { worst, poses }
    }

    /// `h` at `u`: corrected error minus LBS error (metres; −∞ where the
    /// vertex cannot be evaluated).
    fn h(&mut self, x: &DMatrix<f64>, u: &[f64]) -> f64 {
        let Some(p) = self.eval(u) else {
            return f64::NEG_INFINITY;
        };
        excess(x, &p)
    }

    /// Local ascent of `h` from `u` (value `h0`), clamped to the box.
    fn ascend(&mut self, x: &DMatrix<f64>, mut u: Vec<f64>, mut h0: f64) -> (f64, Vec<f64>) {
        let d = u.len();
        let mut step = STEP;
        let mut g = vec![0.0; d];
        let mut probe = u.clone();
        for _ in 0..ITERS {
            if !h0.is_finite() {
                break;
            }
            for i in 0..d {
                let back = u[i] + DELTA > 1.0;
                probe[i] = if back { u[i] - DELTA } else { u[i] + DELTA };
                let hi = self.h(x, &probe);
                g[i] = if hi.is_finite() {
                    (hi - h0) / (probe[i] - u[i])
                } else {
                    0.0
                };
                probe[i] = u[i];
            }
            let norm = g.iter().map(|a| a * a).sum::<f64>().sqrt();
            if norm == 0.0 {
                break;
            }
            loop {
                for i in 0..d {
                    probe[i] = (u[i] + step * g[i] / norm).clamp(0.0, 1.0);
                }
                let h1 = self.h(x, &probe);
                if h1 > h0 {
                    u.copy_from_slice(&probe);
                    h0 = h1;
                    step *= 1.5;
                    break;
                }
                probe.copy_from_slice(&u);
                step *= 0.5;
                if step < MIN_STEP {
                    break;
                }
            }
            if step < MIN_STEP {
                break;
            }
        }
        (h0, u)
    }
}

/// `‖M·(y − c)‖ − ‖M·c‖` of pose `p` under the coefficients `x`.
pub fn excess(x: &DMatrix<f64>, p: &PoseData) -> f64 {
    let mut y = Vector3::zeros();
    for (r, &a) in p.f.iter().enumerate() {
        if a != 0.0 {
            for d in 0..3 {
                y[d] += a * x[(r, d)];
            }
        }
    }
    (p.m * (y - p.c)).norm() - (p.m * p.c).norm()
}

/// Whether the coefficients `x` can put the vertex more than `margin`
/// further from the target than LBS on any pose: `‖M·y‖` bounds the
/// increase (triangle inequality), `‖M‖ ≤ 1` (a blend of rotations) and
/// every entry of R − I lies in [−2, 1], so a fitted coefficient tied to
/// `n` entries contributes at most `2n·‖x_r‖`.
pub fn can_exceed(x: &DMatrix<f64>, entries: &[Vec<usize>], margin: f64) -> bool {
    let q = entries.len();
    let bound: f64 = (0..x.nrows())
        .map(|r| 2.0 * entries[r % q].len() as f64 * x.row(r).norm())
        .sum();
    bound > margin
}

/// The largest `α ≤ 1` for which the correction `α·x` keeps every pose of
/// `poses` within `margin` of plain LBS ([`super::largest_scale`] per
/// pose).
pub fn largest_scale_on(x: &DMatrix<f64>, poses: &[PoseData], margin: f64) -> f64 {
    poses.iter().fold(1.0f64, |alpha, p| {
        let mut y = Vector3::zeros();
        for (r, &a) in p.f.iter().enumerate() {
            for d in 0..3 {
                y[d] += a * x[(r, d)];
            }
        }
        alpha.min(super::largest_scale(&-(p.m * p.c), &(p.m * y), margin))
    })
}
