//! Fitting a sequence of frames: warm starts, frames in parallel, and the
//! shared shape solved jointly with every frame's pose.
//!
//! Shared β is solved as one block-sparse Levenberg–Marquardt problem:
//! each frame's parameters couple only with β, so the normal matrix is
//! block-arrow shaped, and every step eliminates the frame blocks (Schur
//! complement) to a β system the size of β, then back-substitutes each
//! frame. Frames are independent given β and run in parallel.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::init;
use super::solver::{self, Active, FrameFit, FrameParams, Layout, LmOptions, Points};

/// How the shape coefficients β are treated over a sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ShapeMode {
    /// One β for the whole sequence, fitted jointly.
    #[default]
    Shared,
    /// A β per frame (registrations of different bodies).
    PerFrame,
    /// β given and held.
    Fixed,
}

/// What to fit over a sequence.
#[derive(Debug, Clone)]
pub struct SeqOptions {
    /// Treatment of β.
    pub shape: ShapeMode,
    /// Coefficient columns of β that are fitted (shared or per frame).
    pub beta_cols: Vec<usize>,
    /// Coefficient columns free in every frame (expression, DMPL).
    pub frame_cols: Vec<usize>,
    /// Starting (or fixed) values of all S coefficients.
    pub coeffs: Vec<f64>,
    /// Levenberg–Marquardt settings.
    pub lm: LmOptions,
    /// Joint (block-sparse) iterations for shared β.
    pub shared_iter: usize,
    /// Frames per warm-started run; runs are fitted in parallel. Fixed so
    /// that the result does not depend on the number of threads.
    pub chunk: usize,
    /// Inverse kinematics (the points are joints).
    pub ik: bool,
    /// A warm start whose fit ends with an RMS residual above this
    /// (metres), or does not converge within `warm_iter` iterations, is
    /// retried from the Kabsch start.
    pub restart_rms: f64,
    /// Iteration limit of a warm-started frame.
    pub warm_iter: usize,
    /// A previous frame further than this (RMS, metres) from the target
    /// is also checked against the cold start.
    pub jump_rms: f64,
    /// Degree of the polynomial that continues the previous frames into a
    /// warm start: 0 the last frame, 1 constant velocity, 2 constant
    /// acceleration (the default: on the bench's swinging motion it starts
    /// closer than constant velocity, 4.2 against 5.2 iterations per
    /// frame).
    pub extrapolation: usize,
}

impl Default for SeqOptions {
    fn default() -> Self {
        SeqOptions {
            shape: ShapeMode::Shared,
            beta_cols: Vec::new(),
            frame_cols: Vec::new(),
            coeffs: Vec::new(),
            lm: LmOptions::default(),
            shared_iter: 30,
            chunk: 32,
            ik: false,
            restart_rms: 0.01,
            warm_iter: 20,
            jump_rms: 0.05,
            extrapolation: 2,
        }
    }
}

/// A fitted sequence.
#[derive(Debug, Clone)]
pub struct SeqFit {
    /// Per frame.
    pub frames: Vec<FrameFit>,
    /// Joint iterations of the shared-β solve (0 otherwise).
    pub shared_iterations: usize,
}

fn rms(pts: &Points<'_>, p: &FrameParams, target: &[f64]) -> f64 {
    let ev = solver::evaluate(pts, p, None);
    (solver::cost(&ev.posed, target, solver::Loss::L2) / pts.n() as f64).sqrt()
}

/// Fit frames one after the other within runs of `opts.chunk` frames,
/// runs in parallel: the first frame of a run from the Kabsch start,
/// the others warm-started from their predecessor.
fn fit_runs(
    pts: &Points<'_>,
    layout: &Layout,
    sets: &[Vec<usize>],
    targets: &[Vec<f64>],
    coeffs: &[f64],
    opts: &SeqOptions,
) -> Vec<FrameFit> {
    let chunk = opts.chunk.max(1);
    let runs: Vec<(usize, usize)> = (0..targets.len())
        .step_by(chunk)
        .map(|a| (a, (a + chunk).min(targets.len())))
        .collect();
    let out: Vec<Vec<FrameFit>> = runs
        .par_iter()
        .map(|&(a, b)| {
            let mut fits: Vec<FrameFit> = Vec::with_capacity(b - a);
            for target in &targets[a..b] {
                let cold = || {
                    let start = init::kabsch_start(pts, layout, sets, coeffs, target, &opts.lm);
                    solver::fit_frame(pts, layout, start, target, &opts.lm, Active::All)
                };
                let fit = match fits.last() {
                    None => cold(),
                    Some(_) => {
                        let mut start = extrapolate(&fits, layout, opts.extrapolation);
                        // Held coefficients come from the caller, not the
                        // previous frame.
                        for (c, x) in start.coeffs.iter_mut().enumerate() {
                            if !layout.frame_coeffs.contains(&c) {
                                *x = coeffs[c];
                            }
                        }
                        // A warm start that is far off (a jump in the motion)
                        // runs into the iteration limit or a poor minimum: then
                        // the cold start decides.
                        let lm = LmOptions {
                            max_iter: opts.warm_iter,
                            ..opts.lm
                        };
                        // A start this far off is a jump, not motion: the
                        // cold start is tried too and the better one kept.
                        // With the plain loss the costs are the squared
                        // distances: no evaluation of their own.
                        let l2 = opts.lm.loss == solver::Loss::L2;
                        let n = pts.n().max(1) as f64;
                        let jump_l = (!l2).then(|| rms(pts, &start, target) > opts.jump_rms);
                        let warm = solver::fit_frame(pts, layout, start, target, &lm, Active::All);
                        let jump =
                            jump_l.unwrap_or_else(|| (warm.start_cost / n).sqrt() > opts.jump_rms);
                        let end_rms = if l2 {
                            (warm.cost / n).sqrt()
                        } else {
                            rms(pts, &warm.params, target)
                        };
                        if !warm.converged || jump || end_rms > opts.restart_rms {
                            let c = cold();
                            if c.cost < warm.cost {
                                c
                            } else {
                                warm
                            }
                        } else {
                            warm
                        }
                    }
                };
                fits.push(fit);
            }
            fits
        })
        .collect();
    out.into_iter().flatten().collect()
}

/// The start of the frame after `fits` (not empty): the last frame's
/// parameters continued by the polynomial of degree `order` (at most 2)
/// through the last `order + 1` frames, so that a fast but smooth motion
/// starts within the change of its velocity (degree 1) or acceleration
/// (degree 2), not of its position. θ is continued only where the
/// axis-angle vectors of those frames are on one branch (no wrap at π
/// between them); t and the per-frame coefficients always.
fn extrapolate(fits: &[FrameFit], layout: &Layout, order: usize) -> FrameParams {
    let n = fits.len();
    let order = order.min(2).min(n - 1);
    let mut start = fits[n - 1].params.clone();
    // Weights of the frames n−1, n−2, n−3.
    let w: &[f64] = match order {
        0 => return start,
        1 => &[2.0, -1.0],
        _ => &[3.0, -3.0, 1.0],
    };
    let past = |i: usize| &fits[n - 1 - i].params;
    let combine = |x: &dyn Fn(&FrameParams) -> f64| -> f64 {
        w.iter().enumerate().map(|(i, wi)| wi * x(past(i))).sum()
    };
    for j in 0..start.theta.len() {
        let same_branch = (1..=order).all(|i| {
            let (a, b) = (&past(i - 1).theta[j], &past(i).theta[j]);
            (0..3).map(|m| (a[m] - b[m]).powi(2)).sum::<f64>() < 0.25
        });
        if same_branch {
            for m in 0..3 {
                start.theta[j][m] = combine(&|p| p.theta[j][m]);
            }
        }
    }
    for m in 0..3 {
        start.trans[m] = combine(&|p| p.trans[m]);
    }
    for &c in &layout.frame_coeffs {
        start.coeffs[c] = combine(&|p| p.coeffs[c]);
    }
    start
}

/// Fit `targets` (each (N, 3) flattened, in point order).
pub fn fit_sequence(pts: &Points<'_>, targets: &[Vec<f64>], opts: &SeqOptions) -> SeqFit {
    let sets = init::dominant_sets(pts, opts.ik);
    let mut coeffs = opts.coeffs.clone();
    match opts.shape {
        ShapeMode::Fixed => {
            let layout = Layout {
                frame_coeffs: opts.frame_cols.clone(),
                shared_coeffs: Vec::new(),
            };
            SeqFit {
                frames: fit_runs(pts, &layout, &sets, targets, &coeffs, opts),
                shared_iterations: 0,
            }
        }
        ShapeMode::PerFrame => {
            let mut cols = opts.beta_cols.clone();
            cols.extend(&opts.frame_cols);
            let layout = Layout {
                frame_coeffs: cols,
                shared_coeffs: Vec::new(),
            };
            SeqFit {
                frames: fit_runs(pts, &layout, &sets, targets, &coeffs, opts),
                shared_iterations: 0,
            }
        }
        ShapeMode::Shared => {
            // β from the first frame, then every frame with β held, then
            // the joint problem.
            let mut cols = opts.beta_cols.clone();
            cols.extend(&opts.frame_cols);
            let first = Layout {
                frame_coeffs: cols,
                shared_coeffs: Vec::new(),
            };
            let start = init::kabsch_start(pts, &first, &sets, &coeffs, &targets[0], &opts.lm);
            let f0 = solver::fit_frame(pts, &first, start, &targets[0], &opts.lm, Active::All);
            for &c in &opts.beta_cols {
                coeffs[c] = f0.params.coeffs[c];
            }
            let held = Layout {
                frame_coeffs: opts.frame_cols.clone(),
                shared_coeffs: Vec::new(),
            };
            let mut frames = fit_runs(pts, &held, &sets, targets, &coeffs, opts);
            let joint = Layout {
                frame_coeffs: opts.frame_cols.clone(),
                shared_coeffs: opts.beta_cols.clone(),
            };
            let iterations = if opts.beta_cols.is_empty() {
                0
            } else {
                joint_lm(pts, &joint, &mut frames, targets, opts)
            };
            SeqFit {
                frames,
                shared_iterations: iterations,
            }
        }
    }
}

/// A frame block eliminated: (H_ff + λD)⁻¹ H_fs, (H_ff + λD)⁻¹ g_f, H_fs.
type Eliminated = (DMatrix<f64>, DVector<f64>, DMatrix<f64>);

/// Block-sparse LM over all frames and the shared coefficients; returns
/// the accepted iterations. `frames` hold the start and receive the result.
fn joint_lm(
    pts: &Points<'_>,
    layout: &Layout,
    frames: &mut [FrameFit],
    targets: &[Vec<f64>],
    opts: &SeqOptions,
) -> usize {
    let k = pts.k();
    let nf = layout.n_frame(k);
    let ns = layout.shared_coeffs.len();
    let loss = opts.lm.loss;
    let per_frame_shape = !layout.frame_coeffs.is_empty();
    let eval_all = |params: &[FrameParams]| -> Vec<(solver::Evaluated, f64)> {
        let shape = (!per_frame_shape).then(|| solver::shaped(pts, &params[0].coeffs));
        params
            .par_iter()
            .zip(targets)
            .map(|(p, t)| {
                let ev = solver::evaluate(pts, p, shape.as_ref());
                let c = solver::cost(&ev.posed, t, loss);
                (ev, c)
            })
            .collect()
    };
    let mut params: Vec<FrameParams> = frames.iter().map(|f| f.params.clone()).collect();
    let mut evs = eval_all(&params);
    let mut total: f64 = evs.iter().map(|e| e.1).sum();
    let mut lambda = 1e-4;
    let mut accepted = 0;
    for it in 0..opts.shared_iter {
        if total == 0.0 {
            break;
        }
        let mode = if it >= opts.lm.exact_iters {
            Active::AllSkinningHessian
        } else {
            Active::All
        };
        let normals: Vec<solver::Normal> = params
            .par_iter()
            .zip(&evs)
            .zip(targets)
            .map(|((p, (ev, _)), t)| solver::normal_equations(pts, layout, p, ev, t, loss, mode))
            .collect();
        let mut hss = DMatrix::<f64>::zeros(ns, ns);
        let mut gs = DVector::<f64>::zeros(ns);
        for ne in &normals {
            hss += ne.h.view((nf, nf), (ns, ns));
            gs += ne.g.rows(nf, ns);
        }
        let mut step_ok = false;
        for _ in 0..10 {
            // Per frame: (H_ff + λD)⁻¹ [H_fs | g_f].
            let elim: Vec<Option<Eliminated>> = normals
                .par_iter()
                .map(|ne| {
                    let mut hff = ne.h.view((0, 0), (nf, nf)).into_owned();
                    let scale = (0..nf).map(|i| hff[(i, i)]).fold(0.0f64, f64::max);
                    for i in 0..nf {
                        hff[(i, i)] += lambda * hff[(i, i)] + 1e-12 * scale.max(1e-300);
                    }
                    let ch = nalgebra::Cholesky::new(hff)?;
                    let hfs = ne.h.view((0, nf), (nf, ns)).into_owned();
                    let gf = ne.g.rows(0, nf).into_owned();
                    let xs = ch.solve(&hfs);
                    let xg = ch.solve(&gf);
                    Some((xs, xg, hfs))
                })
                .collect();
            if elim.iter().any(|e| e.is_none()) {
                lambda *= 10.0;
                continue;
            }
            let mut s = hss.clone();
            let scale = (0..ns).map(|i| hss[(i, i)]).fold(0.0f64, f64::max);
            for i in 0..ns {
                s[(i, i)] += lambda * hss[(i, i)] + 1e-12 * scale.max(1e-300);
            }
            let mut rhs = gs.clone();
            for (xs, xg, hfs) in elim.iter().flatten() {
                s -= hfs.transpose() * xs;
                rhs -= hfs.transpose() * xg;
            }
            let Some(ch) = nalgebra::Cholesky::new(s) else {
                lambda *= 10.0;
                continue;
            };
            let ds = -ch.solve(&rhs);
            let (trial, steps): (Vec<FrameParams>, Vec<f64>) = params
                .par_iter()
                .zip(&elim)
                .map(|(p, e)| {
                    let (xs, xg, _) = e.as_ref().expect("checked above");
                    let df = -(xg + xs * &ds);
                    let mut q = solver::apply_step(layout, p, df.as_slice());
                    for (si, &c) in layout.shared_coeffs.iter().enumerate() {
                        q.coeffs[c] += ds[si];
                    }
                    (q, df.amax())
                })
                .unzip();
            let step = steps.iter().copied().fold(ds.amax(), f64::max);
            let evs_t = eval_all(&trial);
            let total_t: f64 = evs_t.iter().map(|e| e.1).sum();
            if total_t < total {
                let drop = (total - total_t) / total;
                params = trial;
                evs = evs_t;
                total = total_t;
                lambda = (lambda / 10.0).max(1e-12);
                accepted += 1;
                step_ok = drop >= opts.lm.rel_tol && step >= opts.lm.step_tol;
                break;
            }
            lambda *= 10.0;
        }
        if !step_ok {
            break;
        }
    }
    for ((f, p), (_, c)) in frames.iter_mut().zip(params).zip(&evs) {
        f.params = p;
        f.cost = *c;
    }
    accepted
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames at t = 0, 1, 2 of a motion quadratic in t (dyadic values:
    /// the continuation is exact in floating point). Joint 1 wraps (a jump
    /// of more than 0.5 rad between frames); coefficient 1 is not per frame.
    fn frames() -> Vec<FrameFit> {
        (0..3)
            .map(|t| {
                let t = t as f64;
                let q = 0.0625 * t * t + 0.125 * t;
                FrameFit {
                    params: FrameParams {
                        theta: vec![[q, -q, 0.5 * q], [0.0, 0.0, 1.5 * t]],
                        trans: [0.25 * t * t + 0.5 * t + 0.125, t, 0.0],
                        coeffs: vec![0.5 * t * t, 4.0 + t],
                    },
                    cost: 0.0,
                    iterations: 0,
                    converged: true,
                    start_cost: 0.0,
                }
            })
            .collect()
    }

    #[test]
    fn extrapolation_continues_the_motion_by_its_degree() {
        let fits = frames();
        let layout = Layout {
            frame_coeffs: vec![0],
            shared_coeffs: Vec::new(),
        };
        let last = &fits[2].params;
        // Degree 0: the last frame.
        let p0 = extrapolate(&fits, &layout, 0);
        assert_eq!(p0.theta, last.theta);
        assert_eq!(p0.trans, last.trans);
        assert_eq!(p0.coeffs, last.coeffs);
        // Degree 2: the quadratic's value at t = 3, exactly; the wrapping
        // joint and the held coefficient stay at the last frame.
        let p2 = extrapolate(&fits, &layout, 2);
        let q3 = 0.0625 * 9.0 + 0.125 * 3.0;
        assert_eq!(p2.theta[0], [q3, -q3, 0.5 * q3]);
        assert_eq!(p2.theta[1], last.theta[1]);
        assert_eq!(p2.trans, [0.25 * 9.0 + 0.5 * 3.0 + 0.125, 3.0, 0.0]);
        assert_eq!(p2.coeffs, vec![0.5 * 9.0, last.coeffs[1]]);
        // Degree 1: constant velocity from the last two frames.
        let p1 = extrapolate(&fits, &layout, 1);
        let (a, b) = (&fits[2].params, &fits[1].params);
        assert_eq!(p1.trans[0], 2.0 * a.trans[0] - b.trans[0]);
        assert_eq!(p1.theta[0][0], 2.0 * a.theta[0][0] - b.theta[0][0]);
        assert_ne!(p1.trans[0], p2.trans[0], "the degrees differ");
        // With fewer frames than the degree needs, the degree drops.
        assert_eq!(extrapolate(&fits[..2], &layout, 2).trans, {
            let (a, b) = (&fits[1].params, &fits[0].params);
            [0, 1, 2].map(|m| 2.0 * a.trans[m] - b.trans[m])
        });
    }
}
