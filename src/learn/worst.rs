//! The worst-case-aware fit of one vertex: ridge least squares subject to
//! "the correctives never put the vertex more than `margin` further from
//! the target than plain LBS" on every training pose.
//!
//! With `f_p` the vertex's features on pose p, `X` its coefficients (one
//! column per axis), `c_p` the rest-space target offset and `M_p` the
//! blended LBS matrix, the corrected posed error is `‖M_p·(Xᵀf_p − c_p)‖`
//! and plain LBS's is `‖M_p·c_p‖`. The problem
//!
//! ```text
//! minimise ½·Σ_d X_dᵀ G X_d − Σ_d g_dᵀ X_d
//! subject to ‖M_p·(Xᵀf_p − c_p)‖ ≤ ‖M_p·c_p‖ + margin   for every p
//! ```
//!
//! (`G = FᵀF/N + λI`, `g_d = Fᵀc_d/N`, the ridge normal equations) is
//! convex: each constraint is a second-order cone. It is solved by cutting
//! planes: starting from the least-squares solution, every round takes the
//! most violated poses, replaces each cone by its tangent half-space at the
//! current error direction `u = e_p/‖e_p‖` (`uᵀM_p(Xᵀf_p − c_p) ≤ b_p`, which
//! every point of the cone satisfies), and solves the quadratic programme
//! over all half-spaces so far by coordinate descent on its dual (the
//! Hessian is `G ⊗ I₃`, so `G⁻¹` comes from the group's Cholesky factor).
//! It stops when no pose violates the bound by more than [`SLACK`] (or after
//! [`MAX_CUTS`] half-spaces). A final
//! exact check scales the correction by the largest `α ≤ 1` that keeps
//! every pose within the bound ([`super::largest_scale`]), so the bound
//! holds exactly on the training poses whatever the loop reached.
//!
//! [`Bounded`] keeps the loop's state, so that poses added later (the
//! pose-space search's) only add their own cuts.
//!
//! Everything runs in a fixed order on one vertex: the result does not
//! depend on the thread count.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn, Matrix3, Vector3};

/// Violations smaller than this (metres) end the cutting-plane loop.
const SLACK: f64 = 1e-6;
/// Cutting-plane rounds at most.
const ROUNDS: usize = 60;
/// Cuts added per round at most (the most violated poses).
const CUTS_PER_ROUND: usize = 24;
/// Half-spaces per vertex at most (then the exact check takes over).
pub const MAX_CUTS: usize = 480;
/// Coordinate-descent sweeps of the dual per round at most.
const SWEEPS: usize = 4000;

/// One training pose of a vertex: its features (the vertex's columns),
/// its rest-space target offset and its blended LBS matrix.
pub struct PoseData {
    /// Features `f_p` (length m).
    pub f: Vec<f64>,
    /// Target offset `c_p` (rest space).
    pub c: Vector3<f64>,
    /// Blended LBS matrix `M_p`.
    pub m: Matrix3<f64>,
}

/// What the constrained fit of one vertex did.
#[derive(Debug, Clone, Copy, Default)]
pub struct VertexStats {
    /// Half-spaces added.
    pub cuts: usize,
    /// Cutting-plane rounds run.
    pub rounds: usize,
    /// The least-squares solution already satisfied every bound.
    pub feasible_at_start: bool,
    /// Scale the final exact check applied (1: none).
    pub scale: f64,
}

struct Cut {
    /// Pose index in the vertex's data.
    pose: usize,
    /// `M_pᵀu`.
    w: Vector3<f64>,
    /// `G⁻¹f_p`.
    hf: DVector<f64>,
    /// Right-hand side: `b_p + uᵀM_p c_p`.
    rhs: f64,
}

/// Solve the constrained fit of one vertex from the least-squares solution
/// `x0` (m × 3), `factor` the Cholesky factor of `G`.
pub fn fit_vertex(
    data: &[PoseData],
    factor: &Cholesky<f64, Dyn>,
    x0: &DMatrix<f64>,
    margin: f64,
) -> (DMatrix<f64>, VertexStats) {
    let mut b = Bounded::new(factor, x0.clone(), margin);
    b.solve(data, MAX_CUTS);
    b.solution(data)
}

/// The cutting-plane state of one vertex's bounded fit, kept between
/// solves so that poses added later (the pose-space search's
/// constraint-only poses, [`super::search`]) only add their own cuts: every
/// earlier half-space stays valid (it contains the cone it was cut from),
/// and the dual is warm started from the last multipliers.
pub struct Bounded<'a> {
    factor: &'a Cholesky<f64, Dyn>,
    x0: DMatrix<f64>,
    margin: f64,
    cuts: Vec<Cut>,
    /// Dual variables, the dual Hessian Q (rows grow with the cuts) and the
    /// violations s_i of each cut at x0.
    lambda: Vec<f64>,
    q: Vec<Vec<f64>>,
    s: Vec<f64>,
    x: DMatrix<f64>,
    stats: VertexStats,
    /// Calls of [`Bounded::solve`] so far.
    solves: usize,
}

impl<'a> Bounded<'a> {
    /// No cuts yet: the solution is the least-squares one `x0`.
    pub fn new(factor: &'a Cholesky<f64, Dyn>, x0: DMatrix<f64>, margin: f64) -> Bounded<'a> {
        Bounded {
            factor,
            x: x0.clone(),
            x0,
            margin,
            cuts: Vec::new(),
            lambda: Vec::new(),
            q: Vec::new(),
            s: Vec::new(),
            stats: VertexStats {
                scale: 1.0,
                ..Default::default()
            },
            solves: 0,
        }
    }

    /// Half-spaces so far.
    pub fn n_cuts(&self) -> usize {
        self.cuts.len()
    }

    /// Run the cutting-plane loop over every pose of `data` (which may
    /// have grown since the last solve) until none breaks its bound by more
    /// than [`SLACK`] or the vertex holds `max_cuts` half-spaces.
    pub fn solve(&mut self, data: &[PoseData], max_cuts: usize) {
        let m = self.x0.nrows();
        let n = data.len();
        let first = self.solves == 0;
        self.solves += 1;
        let fm = DMatrix::from_fn(n, m, |i, r| data[i].f[r]);
        let bound: Vec<f64> = data
            .iter()
            .map(|d| (d.m * d.c).norm() + self.margin)
            .collect();
        for round in 0..ROUNDS {
            let y = &fm * &self.x;
            let mut violated: Vec<(f64, usize, Vector3<f64>)> = (0..n)
                .filter_map(|i| {
                    let d = &data[i];
                    let e = d.m * (Vector3::new(y[(i, 0)], y[(i, 1)], y[(i, 2)]) - d.c);
                    let v = e.norm() - bound[i];
                    (v > SLACK).then_some((v, i, e))
                })
                .collect();
            if first && round == 0 && violated.is_empty() {
                self.stats.feasible_at_start = true;
            }
            if violated.is_empty() || self.cuts.len() >= max_cuts {
                break;
            }
            self.stats.rounds = self.stats.rounds.max(round + 1);
            violated.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            for &(_, i, e) in violated.iter().take(CUTS_PER_ROUND) {
                self.add_cut(&data[i], i, e, bound[i]);
            }
            solve_dual(&self.q, &self.s, &mut self.lambda);
            self.x = primal(&self.x0, &self.cuts, &self.lambda);
        }
        self.stats.cuts = self.cuts.len();
        debug_assert!(self.cuts.iter().all(|c| c.pose < n && c.rhs.is_finite()));
    }

    /// The tangent half-space of pose `i`'s cone at the error `e`.
    fn add_cut(&mut self, d: &PoseData, i: usize, e: Vector3<f64>, bound: f64) {
        let m = self.x0.nrows();
        let x0 = &self.x0;
        let u = e / e.norm();
        let w = d.m.transpose() * u;
        let hf = self.factor.solve(&DVector::from_column_slice(&d.f));
        let rhs = bound + u.dot(&(d.m * d.c));
        // Violation of this half-space at x0: wᵀ(X0ᵀ f) − rhs.
        let y0: Vector3<f64> = (0..m)
            .map(|r| Vector3::new(x0[(r, 0)], x0[(r, 1)], x0[(r, 2)]) * d.f[r])
            .sum();
        self.s.push(w.dot(&y0) - rhs);
        let fi = DVector::from_column_slice(&d.f);
        let row: Vec<f64> = self
            .cuts
            .iter()
            .map(|c| fi.dot(&c.hf) * w.dot(&c.w))
            .chain(std::iter::once(fi.dot(&hf) * w.dot(&w)))
            .collect();
        for (k, qk) in self.q.iter_mut().enumerate() {
            qk.push(row[k]);
        }
        self.q.push(row);
        self.lambda.push(0.0);
        self.cuts.push(Cut {
            pose: i,
            w,
            hf,
            rhs,
        });
    }

    /// The current solution, scaled by the largest `α ≤ 1` that keeps
    /// every pose of `data` within its bound (exact check), and the stats.
    pub fn solution(&self, data: &[PoseData]) -> (DMatrix<f64>, VertexStats) {
        let mut x = self.x.clone();
        let mut stats = self.stats;
        let m = x.nrows();
        let fm = DMatrix::from_fn(data.len(), m, |i, r| data[i].f[r]);
        let y = &fm * &x;
        let mut alpha = 1.0f64;
        for (i, d) in data.iter().enumerate() {
            let a = -(d.m * d.c);
            let b = d.m * Vector3::new(y[(i, 0)], y[(i, 1)], y[(i, 2)]);
            alpha = alpha.min(super::largest_scale(&a, &b, self.margin));
        }
        if alpha < 1.0 {
            x *= alpha;
            stats.scale = alpha;
        }
        (x, stats)
    }
}

/// `X = X0 − Σ_i λ_i·(G⁻¹f_i)·w_iᵀ`.
fn primal(x0: &DMatrix<f64>, cuts: &[Cut], lambda: &[f64]) -> DMatrix<f64> {
    let mut x = x0.clone();
    for (c, &l) in cuts.iter().zip(lambda) {
        if l == 0.0 {
            continue;
        }
        for r in 0..x.nrows() {
            for d in 0..3 {
                x[(r, d)] -= l * c.hf[r] * c.w[d];
            }
        }
    }
    x
}

/// Minimise `½λᵀQλ − λᵀs` over `λ ≥ 0` by cyclic coordinate descent, warm
/// started from `lambda`.
fn solve_dual(q: &[Vec<f64>], s: &[f64], lambda: &mut [f64]) {
    let k = lambda.len();
    let mut grad: Vec<f64> = (0..k)
        .map(|i| (0..k).map(|j| q[i][j] * lambda[j]).sum::<f64>() - s[i])
        .collect();
    for _ in 0..SWEEPS {
        let mut change = 0.0f64;
        for i in 0..k {
            let qii = q[i][i];
            if qii <= 0.0 {
                continue;
            }
            let new = (lambda[i] - grad[i] / qii).max(0.0);
            let delta = new - lambda[i];
            if delta != 0.0 {
                lambda[i] = new;
                // Q is symmetric (each new row is also pushed as the new
                // column): row i is column i, and contiguous.
                for (g, &qij) in grad.iter_mut().zip(&q[i]) {
                    *g += qij * delta;
                }
                // How far this step moved cut i's value (metres).
                change = change.max(delta.abs() * qii);
            }
        }
        if change < 1e-3 * SLACK {
            break;
        }
    }
}
