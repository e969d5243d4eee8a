//! Learned pose correctives: the linear map from the pose feature R − I to
//! rest-space vertex offsets, fitted by regularised least squares to
//! examples of how the body should deform, the way SMPL's pose blend
//! shapes are learned.
//!
//! - Target: dual-quaternion skinning of the same rig and weights
//!   ([`crate::eval::dqs`]), which keeps twisted and bent limbs' volume.
//! - Examples: the frames of the given clips plus seeded random poses
//!   within plausible joint ranges ([`poses`]). Each example is brought
//!   back to rest space through the vertex's own LBS transform
//!   (`c = M_v⁻¹·(target − t_v) − v`), so LBS of `v + c` is the target.
//! - Fit: per vertex, the features of the joints whose spatial support
//!   holds it (a joint acts on the vertices it or its parent influences,
//!   among vertices with two or more influences — a rigid vertex has
//!   nothing to correct), ridge-regularised normal equations; vertices
//!   sharing a joint set share one Cholesky factor. Joints can be left out
//!   (no correctives, smaller files).
//! - Everything is seeded and reduced in a fixed order: same inputs, same
//!   bytes.

pub mod poses;
pub mod screen;
pub mod search;
pub mod worst;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{DMatrix, Matrix3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::eval::dqs::{self, DualQuat};
use crate::eval::kernels::{self, Rigid};
use crate::model::bodyfile::{write_model, WriteOptions};
use crate::model::BodyModel;
pub use poses::{random_poses, range_of, JointRange, PoseSpace, Poses};

/// How to learn.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnOptions {
    /// Random training poses added to the clips' frames.
    pub n_random: usize,
    /// Random held-out poses the report is measured on.
    pub n_test: usize,
    /// Seed of the random training poses (the held-out ones use seed + 1).
    pub seed: u64,
    /// Ridge weight λ on the mean normal equations `(FᵀF/N + λI)·x = Fᵀc/N`.
    pub ridge: f64,
    /// Joints whose name starts with one of these get no correctives.
    pub leave_out: Vec<String>,
    /// A vertex whose rest-space target offset stays below this (metres)
    /// on every training pose gets no correctives.
    pub min_offset: f64,
    /// Fit only the symmetric part of R − I (6 of 9 coefficients per joint,
    /// entry (r, c) tied to (c, r)): no first-order response to a small
    /// rotation, as the target has none. Off by default: on the sample it
    /// is measured worse (held-out largest error 2.0× closer instead of
    /// 2.1× with moving clavicles; the antisymmetric terms fit one-sided
    /// ranges such as the knee's).
    pub symmetric: bool,
    /// Random validation poses (seed + 2, never measured as held out) on
    /// which, together with the training poses, each vertex's correctives
    /// are shrunk ([`shrink`]); 0 skips the shrinking.
    pub n_validation: usize,
    /// The most a vertex may get further from the target than plain LBS on
    /// the training and validation poses (metres); see [`shrink`].
    pub max_increase: f64,
    /// Rounds of the reweighted refit (0: plain least squares): poses on
    /// which a vertex ends up more than `max_increase` worse than LBS get
    /// `robust_factor` times the weight, and the vertex is solved again.
    pub robust_iterations: usize,
    /// Weight multiplier of a violating pose per round.
    pub robust_factor: f64,
    /// Worst-case-aware fit ([`worst`]): the most a vertex may get further
    /// from the target than plain LBS on any training pose (metres; 0:
    /// plain least squares). Below the 1 mm goal so that poses the fit has
    /// not seen stay within it. Ignored with `robust_iterations > 0`.
    pub margin: f64,
    /// Rounds of the pose-space search of the bounded fit ([`search`]):
    /// each round looks for poses inside the random poses' box on which a
    /// vertex breaks the margin, adds them as constraint-only poses and
    /// solves the vertex again (0: training poses only).
    pub search_rounds: usize,
    /// A vertex's search stops (converged) when it finds no pose putting the
    /// vertex more than `margin + search_tolerance` further from the
    /// target than LBS (metres); the poses it adds are all those above
    /// `margin`.
    pub search_tolerance: f64,
    /// When the last search round still finds poses breaking the margin,
    /// scale the vertex's correction down until the search finds none
    /// ([`search`], step 4). Off by default: on the sample it meets the
    /// 1 mm goal but loses the 3× one (samples/README.md).
    pub search_scale: bool,
    /// Seeded random poses of the random poses' box (seed + 4, never
    /// trained on or measured) used only as constraints of the bounded fit
    /// ([`screen`]): each vertex whose correction breaks the margin on one
    /// of them is solved again with the worst as constraint-only poses
    /// (0: none).
    pub n_screen: usize,
    /// Rounds of the screening at most; a vertex still breaking the margin
    /// on a screening pose after them is scaled down to meet them all.
    pub screen_rounds: usize,
}

impl Default for LearnOptions {
    fn default() -> Self {
        LearnOptions {
            n_random: 1500,
            n_test: 300,
            seed: 20251215,
            ridge: 1e-3,
            leave_out: Vec::new(),
            min_offset: 1e-4,
            symmetric: false,
            n_validation: 0,
            max_increase: 5e-4,
            robust_iterations: 0,
            robust_factor: 4.0,
            margin: 7e-4,
            search_rounds: 0,
            search_tolerance: 1e-4,
            search_scale: false,
            n_screen: 0,
            screen_rounds: 8,
        }
    }
}

impl LearnOptions {
    /// Whether the screening poses are used: `n_screen > 0` and the
    /// bounded fit (a margin, no reweighted refit).
    pub fn screens(&self) -> bool {
        self.n_screen > 0 && self.margin > 0.0 && self.robust_iterations == 0
    }
}

/// The screening poses of `opts` fit in [`screen::MAX_BYTES`] on `model`
/// ([`screen::check_size`]; nothing to check without screening). Called
/// before anything is allocated by [`learn_file`] and [`learn`] (and by
/// [`fit`] before the screening set, for its own callers).
pub fn check_screen(model: &BodyModel, opts: &LearnOptions) -> Result<()> {
    if !opts.screens() {
        return Ok(());
    }
    let sup = supports(model, &learned_joints(model, &opts.leave_out));
    let q = coefficient_entries(opts.symmetric).len();
    screen::check_size(opts.n_screen, screen_bytes_per_pose(model, &sup, q))
}

/// [`screen::bytes_per_pose`] on `model` with the joint supports `sup`
/// ([`supports`]) and `q` coefficients per joint.
fn screen_bytes_per_pose(model: &BodyModel, sup: &[Vec<usize>], q: usize) -> u64 {
    let widest = sup.iter().map(Vec::len).max().unwrap_or(0);
    screen::bytes_per_pose(model.n_joints(), q, q * widest)
}

/// Rest-space target offsets per pose and vertex: the example the fit
/// learns from. `pose` indexes the [`Poses`] given to [`fit`], `skinning`
/// holds that pose's A_k, `shaped` the rest vertices.
pub trait Target: Sync {
    /// The posed position the corrected LBS should reach for vertex `v`.
    fn posed(&self, pose: usize, v: usize, skinning: &[Rigid], shaped: &[f64]) -> Vector3<f64>;

    /// The same on any pose given by its skinning transforms (only those
    /// of the joints weighting `v` need be set); `None`: the target is
    /// known on the training poses only, and no pose-space search runs.
    fn posed_free(&self, _v: usize, _skinning: &[Rigid], _shaped: &[f64]) -> Option<Vector3<f64>> {
        None
    }
}

/// Dual-quaternion skinning as the target.
pub struct DqsTarget<'a> {
    weights: &'a crate::model::SparseRows,
    dq: Vec<Vec<DualQuat>>,
}

impl<'a> DqsTarget<'a> {
    /// Precompute every pose's dual quaternions.
    pub fn new(model: &'a BodyModel, skinning: &[Vec<Rigid>]) -> DqsTarget<'a> {
        DqsTarget {
            weights: &model.weights,
            dq: skinning
                .iter()
                .map(|s| s.iter().map(DualQuat::from_rigid).collect())
                .collect(),
        }
    }
}

impl Target for DqsTarget<'_> {
    fn posed(&self, pose: usize, v: usize, _: &[Rigid], shaped: &[f64]) -> Vector3<f64> {
        let a = dqs::vertex_transform(self.weights, &self.dq[pose], v);
        a.apply(&Vector3::new(
            shaped[3 * v],
            shaped[3 * v + 1],
            shaped[3 * v + 2],
        ))
    }

    fn posed_free(&self, v: usize, skinning: &[Rigid], shaped: &[f64]) -> Option<Vector3<f64>> {
        let a = dqs::vertex_transform_of(self.weights, skinning, v);
        Some(a.apply(&Vector3::new(
            shaped[3 * v],
            shaped[3 * v + 1],
            shaped[3 * v + 2],
        )))
    }
}

/// The per-pose skinning transforms A_k of `poses` on the rest body (β = 0).
pub fn pose_skinning(model: &BodyModel, poses: &Poses) -> Vec<Vec<Rigid>> {
    let j = crate::eval::rest_joints(model, &vec![0.0; model.n_shape_total()]);
    (0..poses.len())
        .into_par_iter()
        .map(|n| kernels::kinematic_chain(&model.parents, poses.pose(n), &j).1)
        .collect()
}

/// Which joints learn correctives: all but the root and those whose name
/// starts with a `leave_out` prefix.
pub fn learned_joints(model: &BodyModel, leave_out: &[String]) -> Vec<bool> {
    model
        .joint_names
        .iter()
        .enumerate()
        .map(|(j, n)| j > 0 && !leave_out.iter().any(|p| n.starts_with(p.as_str())))
        .collect()
}

/// The learned joints acting on each vertex (sorted): joints that weight
/// it or whose parent weights it, for vertices with two or more
/// influences; none for a rigid vertex.
pub fn supports(model: &BodyModel, learned: &[bool]) -> Vec<Vec<usize>> {
    let k = model.n_joints();
    let mut children = vec![Vec::new(); k];
    for (c, p) in model.parents.iter().enumerate() {
        if let Some(p) = *p {
            children[p].push(c);
        }
    }
    (0..model.n_verts())
        .map(|v| {
            let row = model.weights.positive_columns(v);
            if row.len() < 2 {
                return Vec::new();
            }
            let mut s: Vec<usize> = row
                .iter()
                .flat_map(|&j| std::iter::once(j).chain(children[j].iter().copied()))
                .filter(|&j| learned[j])
                .collect();
            s.sort_unstable();
            s.dedup();
            s
        })
        .collect()
}

/// The pose features R − I of every pose, (N, P) row-major.
pub fn features(poses: &Poses) -> Vec<f64> {
    let p = 9 * (poses.n_joints - 1);
    let mut f = vec![0.0; poses.len() * p];
    for (n, row) in f.chunks_exact_mut(p).enumerate() {
        kernels::pose_features(poses.pose(n), row);
    }
    f
}

/// The fitted coefficients of one joint: each is a list of entries
/// `3·row + col` of R − I sharing one value (see [`LearnOptions::symmetric`]).
fn coefficient_entries(symmetric: bool) -> Vec<Vec<usize>> {
    if symmetric {
        vec![
            vec![0],
            vec![4],
            vec![8],
            vec![1, 3],
            vec![2, 6],
            vec![5, 7],
        ]
    } else {
        (0..9).map(|e| vec![e]).collect()
    }
}

/// Fit features of every pose, (N, q·(K−1)) row-major: per joint, the sums
/// of the R − I entries tied together ([`coefficient_entries`]).
fn fit_features(poses: &Poses, entries: &[Vec<usize>]) -> Vec<f64> {
    let n = poses.len();
    let k = poses.n_joints;
    let q = entries.len();
    let full = features(poses);
    let p = q * (k - 1);
    let mut feats = vec![0.0; n * p];
    for i in 0..n {
        for j in 0..k - 1 {
            for (e, list) in entries.iter().enumerate() {
                feats[i * p + q * j + e] = list
                    .iter()
                    .map(|&x| full[i * 9 * (k - 1) + 9 * j + x])
                    .sum();
            }
        }
    }
    feats
}

/// What a fit did.
#[derive(Debug, Clone, Serialize)]
pub struct FitReport {
    /// Training poses.
    pub poses: usize,
    /// Joints with correctives.
    pub joints: Vec<String>,
    /// Vertices with at least one non-zero corrective.
    pub vertices: usize,
    /// Distinct joint sets (one Cholesky factor each).
    pub groups: usize,
    /// Non-zero entries of the basis.
    pub nonzeros: usize,
    /// Vertices whose least-squares fit broke the worst-case bound on a
    /// training pose and were solved with it ([`worst`]).
    pub constrained: usize,
    /// Half-spaces (cuts) added over all vertices.
    pub cuts: usize,
    /// Most cutting-plane rounds of a vertex.
    pub most_rounds: usize,
    /// Vertices the final exact check scaled down.
    pub scaled: usize,
    /// The smallest such scale (1: none).
    pub smallest_scale: f64,
    /// Vertices the pose-space search looked at ([`search`]).
    pub searched: usize,
    /// Constraint-only poses it added over all vertices.
    pub search_poses: usize,
    /// Most search rounds that added poses for one vertex.
    pub search_rounds: usize,
    /// The largest increase over LBS the last search of any vertex found
    /// (metres; within the margin when the search converged).
    pub search_worst: f64,
    /// Vertices whose last search round still found poses breaking the
    /// margin (not converged).
    pub search_unconverged: usize,
    /// Vertices whose search had not converged after the last round and
    /// whose correction was scaled down until it did.
    pub search_scaled: usize,
    /// The smallest such scale (1: none).
    pub search_smallest_scale: f64,
    /// Screening poses ([`screen`]).
    pub screen_poses: usize,
    /// Vertices screened.
    pub screened: usize,
    /// Vertices that broke the margin on a screening pose.
    pub screen_violating: usize,
    /// Screening poses added as constraints over all vertices.
    pub screen_added: usize,
    /// Most screening rounds that added poses for one vertex.
    pub screen_rounds: usize,
    /// Vertices still breaking the margin after the last round, scaled
    /// down to meet every screening pose.
    pub screen_scaled: usize,
    /// The smallest such scale (1: none).
    pub screen_smallest_scale: f64,
}

/// Fit the corrective basis (feature-major (9·(K−1), 3V), as
/// [`crate::model::ModelParts::posedirs`]) to `target` on `poses`, for the
/// joints `learned` marks, on the rest body (β = 0).
pub fn fit(
    model: &BodyModel,
    poses: &Poses,
    skinning: &[Vec<Rigid>],
    learned: &[bool],
    opts: &LearnOptions,
    target: &dyn Target,
) -> Result<(Vec<f64>, FitReport)> {
    let n = poses.len();
    let k = model.n_joints();
    let v = model.n_verts();
    if n == 0 {
        return Err(Error::Usage("learn-correctives: no training poses".into()));
    }
    let shaped = &model.v_template;
    let entries = coefficient_entries(opts.symmetric);
    let q = entries.len();
    let p = q * (k - 1);
    let feats = fit_features(poses, &entries);
    let sup = supports(model, learned);

    // Mean Gram matrix of every feature, entries of learned joints only.
    let cols: Vec<usize> = (1..k)
        .filter(|&j| learned[j])
        .flat_map(|j| (0..q).map(move |e| q * (j - 1) + e))
        .collect();
    let mut gram = vec![0.0; p * p];
    {
        let rows: Vec<Vec<f64>> = cols
            .par_iter()
            .map(|&a| {
                cols.iter()
                    .map(|&b| {
                        (0..n)
                            .map(|i| feats[i * p + a] * feats[i * p + b])
                            .sum::<f64>()
                    })
                    .map(|s| s / n as f64)
                    .collect()
            })
            .collect();
        for (ia, &a) in cols.iter().enumerate() {
            for (ib, &b) in cols.iter().enumerate() {
                gram[a * p + b] = rows[ia][ib];
            }
        }
    }

    // One factor per distinct joint set.
    let mut groups: BTreeMap<&[usize], usize> = BTreeMap::new();
    for s in sup.iter().filter(|s| !s.is_empty()) {
        let next = groups.len();
        groups.entry(s.as_slice()).or_insert(next);
    }
    let sets: Vec<&[usize]> = {
        let mut s = vec![&[][..]; groups.len()];
        for (set, &g) in &groups {
            s[g] = set;
        }
        s
    };
    let factors: Vec<nalgebra::Cholesky<f64, nalgebra::Dyn>> = sets
        .par_iter()
        .map(|set| {
            let idx: Vec<usize> = set
                .iter()
                .flat_map(|&j| (0..q).map(move |e| q * (j - 1) + e))
                .collect();
            let m = idx.len();
            let g = DMatrix::from_fn(m, m, |r, c| {
                gram[idx[r] * p + idx[c]] + if r == c { opts.ridge } else { 0.0 }
            });
            g.cholesky().ok_or_else(|| {
                Error::Usage(format!(
                    "learn-correctives: the normal equations of joints {:?} are singular (use a ridge > 0 or more poses)",
                    set.iter().map(|&j| model.joint_names[j].as_str()).collect::<Vec<_>>()
                ))
            })
        })
        .collect::<Result<_>>()?;

    // Pose-space search (bounded fit only, targets known off the training
    // poses): the random poses' box and the rest joints.
    let space = PoseSpace::new(model);
    let rest_joints = crate::eval::rest_joints(model, &vec![0.0; model.n_shape_total()]);
    // Screening poses (bounded fit only): their own seed, the same box.
    if opts.screens() {
        screen::check_size(opts.n_screen, screen_bytes_per_pose(model, &sup, q))?;
    }
    let screening = opts.screens().then(|| {
        let sp = random_poses(model, opts.n_screen, opts.seed.wrapping_add(4));
        let f = fit_features(&sp, &entries);
        screen::ScreenSet::new(model, &sp, f, p)
    });

    // Per vertex: rest-space target offsets, right-hand side, solve.
    let solved: Vec<Option<Solved>> = (0..v)
        .into_par_iter()
        .map(|vi| {
            let set = &sup[vi];
            if set.is_empty() {
                return None;
            }
            let g = groups[set.as_slice()];
            let idx: Vec<usize> = set
                .iter()
                .flat_map(|&j| (0..q).map(move |e| q * (j - 1) + e))
                .collect();
            let mut rhs = DMatrix::<f64>::zeros(idx.len(), 3);
            let rest = Vector3::new(shaped[3 * vi], shaped[3 * vi + 1], shaped[3 * vi + 2]);
            let mut largest = 0.0f64;
            let robust = opts.robust_iterations > 0;
            let bounded = !robust && opts.margin > 0.0;
            // Per pose (robust refit and bounded fit): the target offset and
            // the blended matrix.
            let mut kept: Vec<(usize, Vector3<f64>, Matrix3<f64>)> = Vec::new();
            for i in 0..n {
                let c = match unpose(
                    model,
                    &skinning[i],
                    vi,
                    &target.posed(i, vi, &skinning[i], shaped),
                ) {
                    Some(x) => x - rest,
                    None => continue,
                };
                if robust || bounded {
                    kept.push((i, c, blended(model, &skinning[i], vi)));
                }
                largest = largest.max(c.amax());
                let f = &feats[i * p..(i + 1) * p];
                for (r, &col) in idx.iter().enumerate() {
                    let x = f[col];
                    if x != 0.0 {
                        for d in 0..3 {
                            rhs[(r, d)] += x * c[d];
                        }
                    }
                }
            }
            if largest < opts.min_offset {
                return None;
            }
            rhs /= n as f64;
            let mut x = factors[g].solve(&rhs);
            let mut stats = None;
            let mut sstats = SearchStats::default();
            let mut scstats = screen::ScreenStats::default();
            if robust {
                x = robust_refit(&feats, p, &idx, &kept, n, x, opts);
            } else if bounded {
                let data: Vec<worst::PoseData> = kept
                    .iter()
                    .map(|(i, c, m)| worst::PoseData {
                        f: idx.iter().map(|&col| feats[i * p + col]).collect(),
                        c: *c,
                        m: *m,
                    })
                    .collect();
                let mut data = data;
                let mut bounded = worst::Bounded::new(&factors[g], x.clone(), opts.margin);
                bounded.solve(&data, worst::MAX_CUTS);
                let (mut xb, mut st) = bounded.solution(&data);
                if opts.search_rounds > 0 && search::can_exceed(&xb, &entries, opts.margin) {
                    let mut vs = search::VertexSearch::new(
                        model,
                        &space,
                        target,
                        &rest_joints,
                        vi,
                        set,
                        &entries,
                    );
                    sstats.searched = true;
                    let seed = |round: usize| {
                        opts.seed
                            .wrapping_add(3)
                            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                            ^ ((vi as u64) << 8 | round as u64)
                    };
                    for round in 0..=opts.search_rounds {
                        let found = vs.worst_poses(&xb, opts.margin, seed(round));
                        sstats.worst = found.worst;
                        if found.poses.is_empty()
                            || found.worst <= opts.margin + opts.search_tolerance
                        {
                            break;
                        }
                        if round == opts.search_rounds {
                            sstats.unconverged = true;
                            if opts.search_scale {
                                // Not converged: scale the correction down
                                // until the search finds no pose breaking the
                                // margin. Each pose's bound holds on an
                                // interval [0, α_p] of scales (its error is
                                // convex in the scale), so a smaller scale
                                // keeps every pose already met.
                                let mut pending = found;
                                for s in 1..=search::SCALE_ROUNDS {
                                    let a =
                                        search::largest_scale_on(&xb, &pending.poses, opts.margin);
                                    xb *= a;
                                    sstats.scale *= a;
                                    pending = vs.worst_poses(&xb, opts.margin, seed(round + s));
                                    sstats.worst = pending.worst;
                                    if pending.poses.is_empty()
                                        || pending.worst <= opts.margin + opts.search_tolerance
                                    {
                                        break;
                                    }
                                }
                            }
                            break;
                        }
                        sstats.poses += found.poses.len();
                        sstats.rounds = round + 1;
                        data.extend(found.poses);
                        // Warm started: the cuts so far stay, the new poses
                        // add theirs.
                        bounded.solve(&data, search::MAX_CUTS);
                        (xb, st) = bounded.solution(&data);
                    }
                }
                if let Some(set) = &screening {
                    if search::can_exceed(&xb, &entries, opts.margin) {
                        scstats.screened = true;
                    }
                    if scstats.screened
                        && screen::breaks(model, set, target, vi, &idx, &xb, opts.margin)
                    {
                        let sd = screen::ScreenData::new(model, set, target, vi, &idx);
                        for round in 0..=opts.screen_rounds {
                            let (viol, worst) = sd.violated(&xb, opts.margin);
                            scstats.worst = worst;
                            if viol.is_empty() {
                                break;
                            }
                            if round == opts.screen_rounds {
                                // Still breaking the bound: scale down to
                                // meet every screening pose.
                                let a = sd.largest_scale(&xb, opts.margin);
                                xb *= a;
                                scstats.scale = a;
                                break;
                            }
                            scstats.rounds = round + 1;
                            scstats.added += viol.len().min(screen::ADD);
                            data.extend(viol.iter().take(screen::ADD).map(|&s| sd.pose(s)));
                            bounded.solve(&data, search::MAX_CUTS);
                            (xb, st) = bounded.solution(&data);
                        }
                    }
                }
                x = xb;
                stats = Some(st);
            }
            Some((x, stats, sstats, scstats))
        })
        .collect();

    let n3 = 3 * v;
    let mut basis = vec![0.0; 9 * (k - 1) * n3];
    let mut vertices = 0;
    let (mut constrained, mut cuts, mut most_rounds, mut scaled, mut smallest_scale) =
        (0, 0, 0, 0, 1.0f64);
    let (mut searched, mut search_poses, mut search_rounds, mut search_worst) =
        (0, 0, 0, f64::NEG_INFINITY);
    let (mut search_scaled, mut search_smallest_scale, mut search_unconverged) = (0, 1.0f64, 0);
    let (mut screened, mut screen_violating, mut screen_added, mut screen_rounds) = (0, 0, 0, 0);
    let (mut screen_scaled, mut screen_smallest_scale) = (0, 1.0f64);
    for (vi, x) in solved.iter().enumerate() {
        let Some((x, st, ss, sc)) = x else { continue };
        vertices += 1;
        if sc.screened {
            screened += 1;
            screen_violating += usize::from(sc.rounds > 0 || sc.scale < 1.0);
            screen_added += sc.added;
            screen_rounds = screen_rounds.max(sc.rounds);
            if sc.scale < 1.0 {
                screen_scaled += 1;
                screen_smallest_scale = screen_smallest_scale.min(sc.scale);
            }
        }
        if ss.searched {
            searched += 1;
            search_poses += ss.poses;
            search_rounds = search_rounds.max(ss.rounds);
            search_worst = search_worst.max(ss.worst);
            search_unconverged += usize::from(ss.unconverged);
            if ss.scale < 1.0 {
                search_scaled += 1;
                search_smallest_scale = search_smallest_scale.min(ss.scale);
            }
        }
        if let Some(st) = st {
            if !st.feasible_at_start {
                constrained += 1;
            }
            cuts += st.cuts;
            most_rounds = most_rounds.max(st.rounds);
            if st.scale < 1.0 {
                scaled += 1;
                smallest_scale = smallest_scale.min(st.scale);
            }
        }
        for (s, &j) in sup[vi].iter().enumerate() {
            for (e, list) in entries.iter().enumerate() {
                for &entry in list {
                    for d in 0..3 {
                        basis[(9 * (j - 1) + entry) * n3 + 3 * vi + d] = x[(q * s + e, d)];
                    }
                }
            }
        }
    }
    let nonzeros = basis.iter().filter(|&&x| x != 0.0).count();
    let report = FitReport {
        poses: n,
        joints: (1..k)
            .filter(|&j| learned[j])
            .map(|j| model.joint_names[j].clone())
            .collect(),
        vertices,
        groups: sets.len(),
        nonzeros,
        constrained,
        cuts,
        most_rounds,
        scaled,
        smallest_scale,
        searched,
        search_poses,
        search_rounds,
        search_worst,
        search_unconverged,
        search_scaled,
        search_smallest_scale,
        screen_poses: screening.as_ref().map_or(0, |s| s.n),
        screened,
        screen_violating,
        screen_added,
        screen_rounds,
        screen_scaled,
        screen_smallest_scale,
    };
    Ok((basis, report))
}

/// One vertex's solution: coefficients, bounded-fit and search statistics.
type Solved = (
    DMatrix<f64>,
    Option<worst::VertexStats>,
    SearchStats,
    screen::ScreenStats,
);

/// What the pose-space search did for one vertex.
#[derive(Debug, Clone, Copy)]
struct SearchStats {
    searched: bool,
    /// The last round still found poses breaking the margin.
    unconverged: bool,
    poses: usize,
    rounds: usize,
    worst: f64,
    /// Scale applied after the last round (1: none).
    scale: f64,
}

impl Default for SearchStats {
    fn default() -> Self {
        SearchStats {
            searched: false,
            unconverged: false,
            poses: 0,
            rounds: 0,
            worst: f64::NEG_INFINITY,
            scale: 1.0,
        }
    }
}

/// The blended LBS matrix `M_v = Σ_k W[v,k]·R_k` of vertex `v`.
fn blended(model: &BodyModel, skinning: &[Rigid], v: usize) -> Matrix3<f64> {
    let mut m = Matrix3::zeros();
    for (j, w) in model.weights.row(v) {
        m += skinning[j].rot * w;
    }
    m
}

/// Reweighted refit of one vertex ([`LearnOptions::robust_iterations`]):
/// each round, every training pose on which the fitted correctives put the
/// vertex more than `max_increase` further from the target than plain LBS
/// (posed space: `|M·(y − c)|` against `|M·c|`) has its weight multiplied
/// by `robust_factor`, and the weighted ridge normal equations are solved
/// again; stops early when no pose violates the bound. `kept` holds
/// (pose, target offset c, M) of the poses with an offset, `x0` the
/// unweighted solution (rows: the entries `idx` of the features).
fn robust_refit(
    feats: &[f64],
    p: usize,
    idx: &[usize],
    kept: &[(usize, Vector3<f64>, Matrix3<f64>)],
    n: usize,
    x0: DMatrix<f64>,
    opts: &LearnOptions,
) -> DMatrix<f64> {
    let m = idx.len();
    let mut w = vec![1.0f64; kept.len()];
    let mut x = x0;
    let mut fs = vec![0.0; m];
    for _ in 0..opts.robust_iterations {
        let mut any = false;
        for (k, (i, c, mv)) in kept.iter().enumerate() {
            let f = &feats[i * p..(i + 1) * p];
            let mut y = Vector3::zeros();
            for (r, &col) in idx.iter().enumerate() {
                let a = f[col];
                if a != 0.0 {
                    for d in 0..3 {
                        y[d] += a * x[(r, d)];
                    }
                }
            }
            if (mv * (y - c)).norm() > (mv * c).norm() + opts.max_increase {
                w[k] *= opts.robust_factor;
                any = true;
            }
        }
        if !any {
            break;
        }
        // Weighted mean normal equations; poses without an offset keep
        // weight 1 with a zero right-hand side, as in the plain fit.
        let mut g = DMatrix::<f64>::zeros(m, m);
        let mut rhs = DMatrix::<f64>::zeros(m, 3);
        let mut seen = vec![false; n];
        for (k, (i, c, _)) in kept.iter().enumerate() {
            seen[*i] = true;
            let f = &feats[i * p..(i + 1) * p];
            for (r, &col) in idx.iter().enumerate() {
                fs[r] = f[col];
            }
            add_outer(&mut g, &fs, w[k]);
            for r in 0..m {
                for d in 0..3 {
                    rhs[(r, d)] += w[k] * fs[r] * c[d];
                }
            }
        }
        for i in (0..n).filter(|&i| !seen[i]) {
            let f = &feats[i * p..(i + 1) * p];
            for (r, &col) in idx.iter().enumerate() {
                fs[r] = f[col];
            }
            add_outer(&mut g, &fs, 1.0);
        }
        g /= n as f64;
        rhs /= n as f64;
        for r in 0..m {
            g[(r, r)] += opts.ridge;
        }
        match g.cholesky() {
            Some(ch) => x = ch.solve(&rhs),
            None => break,
        }
    }
    x
}

/// `g += w·f·fᵀ`.
fn add_outer(g: &mut DMatrix<f64>, f: &[f64], w: f64) {
    for (r, &a) in f.iter().enumerate() {
        if a == 0.0 {
            continue;
        }
        let wa = w * a;
        for (c, &b) in f.iter().enumerate() {
            g[(r, c)] += wa * b;
        }
    }
}

/// What [`shrink`] did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ShrinkReport {
    /// Poses checked (training + validation).
    pub poses: usize,
    /// Vertices whose correctives were scaled down.
    pub shrunk: usize,
    /// Vertices whose correctives were removed (scale 0).
    pub removed: usize,
    /// The smallest scale kept above 0.
    pub smallest_scale: f64,
}

/// Scale each vertex's correctives by the largest `α ∈ [0, 1]` for which
/// no pose of `poses` puts the vertex more than `max_increase` further from
/// the target than plain LBS.
///
/// With `a = LBS − target` and `b = M_v·c` the posed displacement of the
/// vertex's corrective `c` (`M_v` its blended LBS matrix), the corrected
/// error is `|a + α·b|`; `|a + α·b| ≤ |a| + m` holds at `α = 0` and, being
/// convex in α, on an interval whose upper end is the positive root of
/// `α²|b|² + 2α·a·b − (2m|a| + m²) = 0`. The least-squares fit trades a
/// few poses' overshoot for the many it corrects; this bounds the
/// overshoot per vertex on poses the fit may not have seen (a held-out
/// validation set), at the price of a smaller correction where the bound
/// binds.
pub fn shrink(
    model: &BodyModel,
    basis: &mut [f64],
    poses: &Poses,
    skinning: &[Vec<Rigid>],
    target: &dyn Target,
    max_increase: f64,
) -> ShrinkReport {
    let k = model.n_joints();
    let v = model.n_verts();
    let n3 = 3 * v;
    let p = 9 * (k - 1);
    let n = poses.len();
    let feats = features(poses);
    let shaped = &model.v_template;
    let m = max_increase;
    let scales: Vec<f64> = (0..v)
        .into_par_iter()
        .map(|vi| {
            let entries: Vec<(usize, Vector3<f64>)> = (0..p)
                .filter_map(|e| {
                    let b = Vector3::new(
                        basis[e * n3 + 3 * vi],
                        basis[e * n3 + 3 * vi + 1],
                        basis[e * n3 + 3 * vi + 2],
                    );
                    (b != Vector3::zeros()).then_some((e, b))
                })
                .collect();
            if entries.is_empty() {
                return 1.0;
            }
            let rest = Vector3::new(shaped[3 * vi], shaped[3 * vi + 1], shaped[3 * vi + 2]);
            let mut alpha = 1.0f64;
            for i in 0..n {
                let f = &feats[i * p..(i + 1) * p];
                let c: Vector3<f64> = entries.iter().map(|(e, b)| b * f[*e]).sum();
                let mut mv = Matrix3::zeros();
                let mut t = Vector3::zeros();
                for (j, w) in model.weights.row(vi) {
                    mv += skinning[i][j].rot * w;
                    t += skinning[i][j].trans * w;
                }
                let a = mv * rest + t - target.posed(i, vi, &skinning[i], shaped);
                alpha = alpha.min(largest_scale(&a, &(mv * c), m));
            }
            alpha
        })
        .collect();
    let mut report = ShrinkReport {
        poses: n,
        smallest_scale: 1.0,
        ..Default::default()
    };
    for (vi, &a) in scales.iter().enumerate() {
        if a >= 1.0 {
            continue;
        }
        report.shrunk += 1;
        if a <= 0.0 {
            report.removed += 1;
        } else {
            report.smallest_scale = report.smallest_scale.min(a);
        }
        for e in 0..p {
            for d in 0..3 {
                basis[e * n3 + 3 * vi + d] *= a;
            }
        }
    }
    report
}

/// The largest `α ∈ [0, 1]` with `|a + α·b| ≤ |a| + m` (see [`shrink`]):
/// `a` is LBS's posed error, `b` the posed displacement of a corrective.
pub(crate) fn largest_scale(a: &Vector3<f64>, b: &Vector3<f64>, m: f64) -> f64 {
    let bb = b.norm_squared();
    if bb == 0.0 {
        return 1.0;
    }
    let ab = a.dot(b);
    let kk = 2.0 * m * a.norm() + m * m;
    let hi = (-ab + (ab * ab + bb * kk).sqrt()) / bb;
    hi.clamp(0.0, 1.0)
}

/// The rest-space point whose LBS (without correctives) is `posed`:
/// `M_v⁻¹·(posed − t_v)`, with `(M_v, t_v) = Σ_k W[v,k]·A_k`. `None` when
/// the blended matrix is singular.
pub fn unpose(
    model: &BodyModel,
    skinning: &[Rigid],
    v: usize,
    posed: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    let mut m = Matrix3::zeros();
    let mut t = Vector3::zeros();
    for (j, w) in model.weights.row(v) {
        m += skinning[j].rot * w;
        t += skinning[j].trans * w;
    }
    m.try_inverse().map(|mi| mi * (posed - t))
}

/// Held-out error of LBS and of LBS + correctives against the target.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct HeldOut {
    /// Poses measured.
    pub poses: usize,
    /// Largest vertex distance of LBS from the target (m).
    pub lbs_max: f64,
    /// RMS vertex distance of LBS from the target (m).
    pub lbs_rms: f64,
    /// Largest vertex distance of LBS + correctives from the target (m).
    pub corrected_max: f64,
    /// RMS vertex distance of LBS + correctives from the target (m).
    pub corrected_rms: f64,
    /// Largest increase of a vertex's distance by the correctives (m; ≤ 0
    /// when no vertex gets worse).
    pub worst_increase: f64,
}

impl HeldOut {
    /// How many times closer the correctives bring the largest error.
    pub fn max_ratio(&self) -> f64 {
        self.lbs_max / self.corrected_max
    }

    /// How many times closer the correctives bring the RMS error.
    pub fn rms_ratio(&self) -> f64 {
        self.lbs_rms / self.corrected_rms
    }
}

/// Poses per batch of [`held_out`] (bounds the posed vertices held at once).
const CHUNK: usize = 64;

/// Measure `model`'s correctives (evaluated by the ordinary forward pass,
/// [`crate::eval::evaluate`]) against DQS on `poses`, at β = 0.
pub fn held_out(model: &BodyModel, poses: &Poses) -> HeldOut {
    let v = model.n_verts();
    let k = model.n_joints();
    let n = poses.len();
    let n3 = 3 * v;
    let (mut lbs_max, mut lbs_ss, mut cor_max, mut cor_ss, mut worst) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, f64::NEG_INFINITY);
    for c0 in (0..n).step_by(CHUNK) {
        let m = CHUNK.min(n - c0);
        let chunk = Poses {
            n_joints: k,
            rotations: poses.rotations[c0 * k..(c0 + m) * k].to_vec(),
        };
        let batch = crate::eval::Batch {
            n_frames: m,
            rotations: chunk.rotations.clone(),
            trans: vec![[0.0; 3]; m],
            coeffs: crate::eval::Coeffs::Constant(vec![0.0; model.n_shape_total()]),
        };
        let corrected = crate::eval::evaluate(model, &batch);
        let skin = pose_skinning(model, &chunk);
        let stats: Vec<[f64; 5]> = (0..m)
            .into_par_iter()
            .map(|i| {
                let mut lbs = vec![0.0; n3];
                let mut tgt = vec![0.0; n3];
                kernels::skin_lbs(
                    &model.weights,
                    &skin[i],
                    &model.v_template,
                    &[],
                    [0.0; 3],
                    &mut lbs,
                );
                dqs::skin_dqs(
                    &model.weights,
                    &skin[i],
                    &model.v_template,
                    [0.0; 3],
                    &mut tgt,
                );
                let cor = &corrected.vertices[i * n3..(i + 1) * n3];
                let mut s = [0.0, 0.0, 0.0, 0.0, f64::NEG_INFINITY];
                for vi in 0..v {
                    let d = |a: &[f64]| {
                        (0..3)
                            .map(|c| (a[3 * vi + c] - tgt[3 * vi + c]).powi(2))
                            .sum::<f64>()
                            .sqrt()
                    };
                    let (el, ec) = (d(&lbs), d(cor));
                    s[0] = s[0].max(el);
                    s[1] += el * el;
                    s[2] = s[2].max(ec);
                    s[3] += ec * ec;
                    s[4] = s[4].max(ec - el);
                }
                s
            })
            .collect();
        for s in stats {
            lbs_max = lbs_max.max(s[0]);
            lbs_ss += s[1];
            cor_max = cor_max.max(s[2]);
            cor_ss += s[3];
            worst = worst.max(s[4]);
        }
    }
    let count = (n * v).max(1) as f64;
    HeldOut {
        poses: n,
        lbs_max,
        lbs_rms: (lbs_ss / count).sqrt(),
        corrected_max: cor_max,
        corrected_rms: (cor_ss / count).sqrt(),
        worst_increase: worst,
    }
}

/// The report of [`learn`].
#[derive(Debug, Clone, Serialize)]
pub struct LearnReport {
    /// The fit.
    pub fit: FitReport,
    /// The shrinking on training + validation poses.
    pub shrink: ShrinkReport,
    /// Held-out random poses (seed + 1).
    pub random: HeldOut,
    /// Each held-out clip, by file.
    pub clips: Vec<(PathBuf, HeldOut)>,
}

/// Learn DQS-targeted correctives for `model` from the frames of `clips`
/// plus random poses; measure them on random held-out poses and on
/// `held_out_clips`. The model's own correctives, if any, are replaced.
pub fn learn(
    model: &BodyModel,
    clips: &[Poses],
    held_out_clips: &[(PathBuf, Poses)],
    opts: &LearnOptions,
) -> Result<(BodyModel, LearnReport)> {
    check_screen(model, opts)?;
    let mut train = Poses::new(model.n_joints());
    for c in clips {
        train.extend(c);
    }
    train.extend(&random_poses(model, opts.n_random, opts.seed));
    let skin = pose_skinning(model, &train);
    let target = DqsTarget::new(model, &skin);
    let learned = learned_joints(model, &opts.leave_out);
    let (mut basis, mut fit_report) = fit(model, &train, &skin, &learned, opts, &target)?;
    drop(target);
    let shrink_report = if opts.n_validation > 0 {
        let mut check = train;
        check.extend(&random_poses(
            model,
            opts.n_validation,
            opts.seed.wrapping_add(2),
        ));
        let skin = pose_skinning(model, &check);
        let target = DqsTarget::new(model, &skin);
        shrink(model, &mut basis, &check, &skin, &target, opts.max_increase)
    } else {
        ShrinkReport::default()
    };
    fit_report.vertices -= shrink_report.removed;
    fit_report.nonzeros = basis.iter().filter(|&&x| x != 0.0).count();
    let mut parts = model.parts().clone();
    parts.posedirs = basis;
    let out = BodyModel::new(parts, model.source())?;
    let random = held_out(
        &out,
        &random_poses(model, opts.n_test, opts.seed.wrapping_add(1)),
    );
    let clips = held_out_clips
        .iter()
        .map(|(p, c)| (p.clone(), held_out(&out, c)))
        .collect();
    Ok((
        out,
        LearnReport {
            fit: fit_report,
            shrink: shrink_report,
            random,
            clips,
        },
    ))
}

/// What `bodyport learn-correctives` does.
#[derive(Debug, Clone)]
pub struct LearnSettings {
    /// Model file.
    pub model: PathBuf,
    /// Training clips.
    pub clips: Vec<PathBuf>,
    /// Held-out clips (measured, not trained on).
    pub held_out: Vec<PathBuf>,
    /// Learner options.
    pub options: LearnOptions,
    /// How to write the model.
    pub write: WriteOptions,
    /// Output .npz.
    pub output: PathBuf,
}

fn read_poses(model: &BodyModel, path: &Path) -> Result<Poses> {
    Poses::from_clip(model, &crate::motion::read_clip(path)?)
}

/// Load, learn, write (atomically).
pub fn learn_file(s: &LearnSettings) -> Result<LearnReport> {
    let model = crate::model::load(&s.model)?;
    check_screen(&model, &s.options)?;
    let clips = s
        .clips
        .iter()
        .map(|p| read_poses(&model, p))
        .collect::<Result<Vec<_>>>()?;
    let held = s
        .held_out
        .iter()
        .map(|p| Ok((p.clone(), read_poses(&model, p)?)))
        .collect::<Result<Vec<_>>>()?;
    let (out, report) = learn(&model, &clips, &held, &s.options)?;
    write_model(&out, &s.output, &s.write)?;
    Ok(report)
}
