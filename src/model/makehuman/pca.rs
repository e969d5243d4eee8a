//! Principal components of sampled bodies, computed in target space.
//!
//! Every sampled body is `T + Σ_t w_st · target_t`, so its offsets from the
//! template are `X = W · Tg` with W the (N × T) weight offsets and Tg the
//! (T × D) dense targets. The N × N Gram matrix `X Xᵀ = W (Tg Tgᵀ) Wᵀ`
//! then needs only the small T × T product of the targets, and component
//! `i` is `Tgᵀ (Wᵀ u_i) / √N`: the unit direction scaled by its standard
//! deviation (root mean square of the samples' coordinate about T).

use nalgebra::{DMatrix, SymmetricEigen};

/// `a (m × k) · bᵀ` where `b` is (n × k), both row-major; result (m × n).
pub(crate) fn mul_abt(a: &[f64], b: &[f64], m: usize, k: usize, n: usize) -> Vec<f64> {
    crate::eval::kernels::gemm_strided(m, k, n, a, (k, 1), b, (1, k))
}

/// `a (m × k) · b (k × n)`, both row-major; result (m × n).
pub(crate) fn mul_ab(a: &[f64], b: &[f64], m: usize, k: usize, n: usize) -> Vec<f64> {
    let mut c = vec![0.0; m * n];
    if k > 0 {
        crate::eval::kernels::gemm(m, k, n, a, b, 0.0, &mut c);
    }
    c
}

/// Solve the symmetric positive definite system `m x = b` (n × n,
/// row-major) by Cholesky; `None` if `m` is not positive definite.
pub(crate) fn cholesky_solve(m: &[f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut sum = m[i * n + j];
            for k in 0..j {
                sum -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if sum <= 0.0 || !sum.is_finite() {
                    return None;
                }
                l[i * n + i] = sum.sqrt();
            } else {
                l[i * n + j] = sum / l[j * n + j];
            }
        }
    }
    let mut y = b.to_vec();
    for i in 0..n {
        for k in 0..i {
            y[i] -= l[i * n + k] * y[k];
        }
        y[i] /= l[i * n + i];
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            y[i] -= l[k * n + i] * y[k];
        }
        y[i] /= l[i * n + i];
    }
    Some(y)
}

/// Result of [`components`].
#[derive(Debug, Clone)]
pub(crate) struct Pca {
    /// Per component, its target-space coefficients (T values): component
    /// `i` in vertex space is `Σ_t coef[i][t] · target_t`.
    pub coef: Vec<Vec<f64>>,
    /// Eigenvalues of the Gram matrix divided by N (mean squared norm of
    /// the samples along each component), descending.
    pub variance: Vec<f64>,
    /// Mean squared norm of the samples' offsets (sum of all variances).
    pub total: f64,
}

/// The `s` leading components of the samples `w` (N × T weight offsets
/// from the template) given the targets' Gram matrix `g` (T × T).
pub(crate) fn components(w: &[f64], g: &[f64], n: usize, t: usize, s: usize) -> Pca {
    let wg = mul_abt(w, g, n, t, t); // W · G (G is symmetric)
    let gram = mul_abt(&wg, w, n, t, n); // W G Wᵀ
    let mut m = DMatrix::from_row_slice(n, n, &gram);
    // Symmetrise exactly so the eigen-solver sees the same matrix whatever
    // rounding the products left.
    for i in 0..n {
        for j in 0..i {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
    let total = (0..n).map(|i| m[(i, i)]).sum::<f64>() / n as f64;
    let eig = SymmetricEigen::new(m);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| {
        eig.eigenvalues[b]
            .partial_cmp(&eig.eigenvalues[a])
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.cmp(&b))
    });
    let scale = 1.0 / (n as f64).sqrt();
    let mut coef = Vec::with_capacity(s);
    let mut variance = Vec::with_capacity(s);
    for &k in order.iter().take(s) {
        let u = eig.eigenvectors.column(k);
        let mut c = vec![0.0; t];
        for (si, &us) in u.iter().enumerate() {
            let row = &w[si * t..(si + 1) * t];
            for (ct, &wt) in c.iter_mut().zip(row) {
                *ct += us * wt * scale;
            }
        }
        coef.push(c);
        variance.push(eig.eigenvalues[k].max(0.0) / n as f64);
    }
    Pca {
        coef,
        variance,
        total,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mul_abt_matches_naive_product() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]; // 2×3
        let b = [1.0, 0.0, 1.0, 0.0, 1.0, 0.0]; // 2×3
        assert_eq!(mul_abt(&a, &b, 2, 3, 2), vec![4.0, 2.0, 10.0, 5.0]);
    }

    #[test]
    fn cholesky_solves_a_small_spd_system() {
        let m = [4.0, 2.0, 2.0, 3.0];
        let x = cholesky_solve(&m, &[2.0, 1.0], 2).unwrap();
        assert!((4.0 * x[0] + 2.0 * x[1] - 2.0).abs() < 1e-12);
        assert!((2.0 * x[0] + 3.0 * x[1] - 1.0).abs() < 1e-12);
        assert!(cholesky_solve(&[1.0, 2.0, 2.0, 1.0], &[1.0, 1.0], 2).is_none());
    }

    #[test]
    fn mul_ab_matches_naive_product() {
        let a = [1.0, 2.0, 3.0, 4.0]; // 2×2
        let b = [1.0, 0.0, 2.0, 0.0, 1.0, 3.0]; // 2×3
        assert_eq!(mul_ab(&a, &b, 2, 2, 3), vec![1.0, 2.0, 8.0, 3.0, 4.0, 18.0]);
    }

    #[test]
    fn components_recover_the_dominant_direction() {
        // Targets = identity in 2-D: samples are their weights.
        let g = [1.0, 0.0, 0.0, 1.0];
        let w = [3.0, 0.1, -3.0, -0.1, 2.0, 0.0, -2.0, 0.0];
        let p = components(&w, &g, 4, 2, 1);
        let c = &p.coef[0];
        let norm = (c[0] * c[0] + c[1] * c[1]).sqrt();
        assert!((c[0].abs() / norm) > 0.99);
        assert!((norm * norm - p.variance[0]).abs() < 1e-12);
        assert!(p.variance[0] <= p.total + 1e-12);
    }
}
