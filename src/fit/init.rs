//! A starting point without a previous frame: per-joint rigid alignment
//! (Kabsch) of the points each joint dominates, then a linear solve for
//! the translation and the free coefficients with the pose held.

use nalgebra::{Matrix3, Vector3};

use super::solver::{self, Active, FrameParams, Layout, LmOptions, Points};

/// Largest local rotation the cold start accepts from a joint's own
/// alignment (radians); beyond it the joint starts at its parent's.
pub const MAX_LOCAL_ANGLE: f64 = 2.0;

/// Weight that puts a point into a joint's alignment set.
pub const SET_WEIGHT: f64 = 0.35;

/// The points each joint's alignment uses: those whose strongest influence
/// give the joint a weight of at least [`SET_WEIGHT`] (short finger
/// segments dominate few points); for IK, the joint and its children.
pub fn dominant_sets(pts: &Points<'_>, ik: bool) -> Vec<Vec<usize>> {
    let k = pts.k();
    let mut sets = vec![Vec::new(); k];
    if ik {
        for (j, set) in sets.iter_mut().enumerate() {
            set.push(j);
        }
        for j in 0..k {
            if let Some(p) = pts.parents[j] {
                sets[p].push(j);
            }
        }
        return sets;
    }
    for i in 0..pts.n() {
        for (j, w) in pts.weights.row(i) {
            if w >= SET_WEIGHT {
                sets[j].push(i);
            }
        }
    }
    sets
}

/// `dst ≈ R·src + d` in the least-squares sense; `None` when the points
/// do not fix a rotation (fewer than 3, or collinear).
pub fn kabsch(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let n = src.len();
    if n < 3 {
        return None;
    }
    let cs = src.iter().sum::<Vector3<f64>>() / n as f64;
    let cd = dst.iter().sum::<Vector3<f64>>() / n as f64;
    let mut h = Matrix3::zeros();
    for (s, d) in src.iter().zip(dst) {
        h += (s - cs) * (d - cd).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let sv = svd.singular_values;
    let top = sv.max();
    if top.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
        || sv.iter().filter(|&&x| x > 1e-6 * top).count() < 2
    {
        return None;
    }
    let v = vt.transpose();
    let mut dmat = Matrix3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        dmat[(2, 2)] = -1.0;
    }
    let r = v * dmat * u.transpose();
    Some((r, cd - r * cs))
}

/// The Kabsch start for `target` with coefficients `coeffs`, followed by
/// the linear solve of t and the layout's frame coefficients.
pub fn kabsch_start(
    pts: &Points<'_>,
    layout: &Layout,
    sets: &[Vec<usize>],
    coeffs: &[f64],
    target: &[f64],
    opts: &LmOptions,
) -> FrameParams {
    let k = pts.k();
    let mut p = FrameParams::rest(k, coeffs.to_vec());
    // Two rounds: the second aligns the shaped rest points of the first
    // round's coefficients.
    for _ in 0..2 {
        let (rest, joints) = solver::shaped(pts, &p.coeffs);
        let mut global: Vec<Option<Matrix3<f64>>> = vec![None; k];
        let mut axes: Vec<Option<Vector3<f64>>> = vec![None; k];
        let mut root_d = None;
        for j in 0..k {
            let src: Vec<Vector3<f64>> = sets[j]
                .iter()
                .map(|&i| Vector3::new(rest[3 * i], rest[3 * i + 1], rest[3 * i + 2]))
                .collect();
            let dst: Vec<Vector3<f64>> = sets[j]
                .iter()
                .map(|&i| Vector3::new(target[3 * i], target[3 * i + 1], target[3 * i + 2]))
                .collect();
            let fit = kabsch(&src, &dst);
            axes[j] = fit.and_then(|_| twist_axis(&src));
            if j == 0 {
                root_d = fit.map(|f| f.1).or_else(|| {
                    // No rotation: align the centroids (or the single point).
                    let n = src.len().max(1) as f64;
                    Some(
                        dst.iter().sum::<Vector3<f64>>() / n - src.iter().sum::<Vector3<f64>>() / n,
                    )
                });
            }
            global[j] = fit.map(|f| f.0);
        }
        let mut g: Vec<Matrix3<f64>> = Vec::with_capacity(k);
        for j in 0..k {
            let parent = pts.parents[j].map(|q| g[q]);
            let mut gj = global[j].or(parent).unwrap_or_else(Matrix3::identity);
            // An elongated, nearly round part (a finger segment) fixes its
            // axis but hardly its twist: take the smallest turn from the
            // parent's frame that puts the axis where the alignment says.
            if let (Some(pg), Some(a), Some(r)) = (parent, axes[j], global[j]) {
                gj = swing(&(pg * a), &(r * a)) * pg;
            }
            let local = match parent {
                Some(pg) => pg.transpose() * gj,
                None => gj,
            };
            // A nearly symmetric part (a finger tip) can align twisted by
            // half a turn; no joint bends that far: follow the parent.
            if let Some(pg) = parent {
                let angle = ((local.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
                if angle > MAX_LOCAL_ANGLE {
                    p.theta[j] = [0.0; 3];
                    g.push(pg);
                    continue;
                }
            }
            p.theta[j] = solver::log_rotation(&local);
            g.push(gj);
        }
        let d = root_d.unwrap_or_else(Vector3::zeros);
        let t = d + g[0] * joints[0] - joints[0];
        p.trans = [t.x, t.y, t.z];
        let lin = solver::fit_frame(pts, layout, p, target, opts, Active::Linear);
        p = lin.params;
        if layout.frame_coeffs.is_empty() {
            break;
        }
    }
    p
}

/// The long axis of a point set when the set is nearly round about it
/// (its two smaller spreads within a factor 2), else `None`.
fn twist_axis(src: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    let n = src.len() as f64;
    let c = src.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for s in src {
        cov += (s - c) * (s - c).transpose();
    }
    let eig = nalgebra::SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let (l1, l2, l3) = (
        eig.eigenvalues[order[0]],
        eig.eigenvalues[order[1]],
        eig.eigenvalues[order[2]],
    );
    (l1 > 2.0 * l2 && l3 > 0.5 * l2).then(|| eig.eigenvectors.column(order[0]).into_owned())
}

/// The smallest rotation taking direction `u` to direction `v`.
fn swing(u: &Vector3<f64>, v: &Vector3<f64>) -> Matrix3<f64> {
    let (u, v) = (u.normalize(), v.normalize());
    let axis = u.cross(&v);
    let s = axis.norm();
    let c = u.dot(&v);
    if s < 1e-12 {
        return if c > 0.0 {
            Matrix3::identity()
        } else {
            // Half a turn about any axis perpendicular to u.
            let p = if u.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            let w = u.cross(&p).normalize();
            2.0 * w * w.transpose() - Matrix3::identity()
        };
    }
    crate::eval::kernels::rodrigues([
        axis.x / s * s.atan2(c),
        axis.y / s * s.atan2(c),
        axis.z / s * s.atan2(c),
    ])
}
