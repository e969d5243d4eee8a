//! A starting point without a previous frame: per-joint rigid alignment
//! (Kabsch) of the points each joint dominates, then a linear solve for
//! the translation and the free coefficients with the pose held.

use nalgebra::{Matrix3, Vector3};

use super::solver::{self, Active, FrameParams, Layout, LmOptions, Points};

/// Points whose strongest influence is joint k with weight ≥ 0.5, per
/// joint; joints that dominate fewer than 3 points also take their
/// children's rest joints' points... kept simple: IK point sets are the
/// joint and its children.
pub fn dominant_sets(pts: &Points<'_>, ik: bool) -> Vec<Vec<usize>> {
    let k = pts.k();
    let mut sets = vec![Vec::new(); k];
    if ik {
        for j in 0..k {
            sets[j].push(j);
        }
        for j in 0..k {
            if let Some(p) = pts.parents[j] {
                sets[p].push(j);
            }
        }
        return sets;
    }
    for i in 0..pts.n() {
        let best = pts
            .weights
            .row(i)
            .fold(None::<(usize, f64)>, |b, (j, w)| match b {
                Some((_, bw)) if bw >= w => b,
                _ => Some((j, w)),
            });
        if let Some((j, w)) = best {
            if w >= 0.5 {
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
    if !(top > 0.0) || sv.iter().filter(|&&x| x > 1e-6 * top).count() < 2 {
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
            let gj = global[j].or(parent).unwrap_or_else(Matrix3::identity);
            let local = match parent {
                Some(pg) => pg.transpose() * gj,
                None => gj,
            };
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
