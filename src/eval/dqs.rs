//! Dual-quaternion skinning (Kavan et al. 2007): the same rig and weights
//! as [`super::kernels::skin_lbs`], but each vertex blends its joints'
//! rigid transforms as unit dual quaternions, so a blend of rotations stays
//! a rotation (no collapse of a twisted forearm, no loss of volume at a
//! bent elbow). Used as the training target of the corrective learner
//! ([`crate::learn`]).

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use super::kernels::Rigid;
use crate::model::SparseRows;

/// A rigid transform as a unit dual quaternion `real + ε·dual`, with
/// `dual = ½·(0, t)·real`.
#[derive(Debug, Clone, Copy)]
pub struct DualQuat {
    /// Rotation part (unit quaternion).
    pub real: Quaternion<f64>,
    /// Translation part.
    pub dual: Quaternion<f64>,
}

impl DualQuat {
    /// The dual quaternion of `a`, whose rotation must be orthonormal.
    pub fn from_rigid(a: &Rigid) -> DualQuat {
        let rot = nalgebra::Rotation3::from_matrix_unchecked(a.rot);
        let real = *UnitQuaternion::from_rotation_matrix(&rot).quaternion();
        let t = Quaternion::new(0.0, a.trans.x, a.trans.y, a.trans.z);
        DualQuat {
            real,
            dual: t * real * 0.5,
        }
    }
}

/// The rigid transform of a blended (not yet normalised) dual quaternion:
/// divide by |real|, rotation from the unit real part, translation
/// `2·(w₀·v_ε − w_ε·v₀ + v₀ × v_ε)`.
pub fn blended_rigid(real: Quaternion<f64>, dual: Quaternion<f64>) -> Rigid {
    let n = real.norm();
    let (r, d) = (real / n, dual / n);
    let (w0, v0) = (r.w, Vector3::new(r.i, r.j, r.k));
    let (we, ve) = (d.w, Vector3::new(d.i, d.j, d.k));
    let trans = 2.0 * (ve * w0 - v0 * we + v0.cross(&ve));
    let rot: Matrix3<f64> = UnitQuaternion::new_unchecked(r)
        .to_rotation_matrix()
        .into_inner();
    Rigid { rot, trans }
}

/// Dual-quaternion skinning: `out_v = DQB_v(A)·shaped_v + trans`, with the
/// skinning transforms `A_k` (rest model space → posed model space, as from
/// [`super::kernels::kinematic_chain`]), `shaped` (V, 3) in rest model
/// space and `out` (V, 3) in posed model space. Each vertex flips its
/// joints' quaternions into the hemisphere of its largest-weight joint
/// before blending (q and −q are the same rotation).
pub fn skin_dqs(
    weights: &SparseRows,
    skinning: &[Rigid],
    shaped: &[f64],
    trans: [f64; 3],
    out: &mut [f64],
) {
    let dq: Vec<DualQuat> = skinning.iter().map(DualQuat::from_rigid).collect();
    for v in 0..weights.rows {
        let a = vertex_transform(weights, &dq, v);
        let p = Vector3::new(shaped[3 * v], shaped[3 * v + 1], shaped[3 * v + 2]);
        let q = a.apply(&p);
        for c in 0..3 {
            out[3 * v + c] = q[c] + trans[c];
        }
    }
}

/// The blended rigid transform of vertex `v` (see [`skin_dqs`]), from
/// every joint's dual quaternion.
pub fn vertex_transform(weights: &SparseRows, dq: &[DualQuat], v: usize) -> Rigid {
    blend_row(weights, v, |k| dq[k])
}

/// The blended rigid transform of vertex `v` straight from the skinning
/// transforms, converting only the joints that weight it (a search over
/// one vertex's poses computes only those).
pub fn vertex_transform_of(weights: &SparseRows, skinning: &[Rigid], v: usize) -> Rigid {
    blend_row(weights, v, |k| DualQuat::from_rigid(&skinning[k]))
}

fn blend_row(weights: &SparseRows, v: usize, dq: impl Fn(usize) -> DualQuat) -> Rigid {
    let (a, b) = (weights.indptr[v], weights.indptr[v + 1]);
    let idx = &weights.indices[a..b];
    let w = &weights.values[a..b];
    // Pivot: the first joint of largest weight (deterministic on ties).
    let mut pivot = 0;
    for i in 1..idx.len() {
        if w[i] > w[pivot] {
            pivot = i;
        }
    }
    let p = dq(idx[pivot] as usize).real;
    let mut real = Quaternion::new(0.0, 0.0, 0.0, 0.0);
    let mut dual = Quaternion::new(0.0, 0.0, 0.0, 0.0);
    for (&k, &wk) in idx.iter().zip(w) {
        let q = dq(k as usize);
        let s = if q.real.dot(&p) < 0.0 { -wk } else { wk };
        real += q.real * s;
        dual += q.dual * s;
    }
    blended_rigid(real, dual)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::rodrigues;

    fn rigid(r: [f64; 3], t: [f64; 3]) -> Rigid {
        Rigid {
            rot: rodrigues(r),
            trans: Vector3::new(t[0], t[1], t[2]),
        }
    }

    #[test]
    fn a_single_influence_is_the_rigid_transform() {
        let a = rigid([0.3, -1.2, 2.0], [0.1, -0.4, 2.5]);
        let w = SparseRows::from_dense(1, 1, &[1.0]);
        let mut out = [0.0; 3];
        skin_dqs(&w, &[a], &[0.2, 0.7, -0.3], [0.0; 3], &mut out);
        let expect = a.apply(&Vector3::new(0.2, 0.7, -0.3));
        for c in 0..3 {
            assert!((out[c] - expect[c]).abs() < 1e-14, "{out:?} vs {expect}");
        }
    }

    #[test]
    fn half_and_half_twist_is_the_half_angle_rotation() {
        // Identity and a 160° twist about x through the origin, weighted
        // ½–½: DQS gives the 80° twist (a rotation keeps the radius); LBS
        // would shrink the point towards the axis by cos 80°.
        let ang = 160f64.to_radians();
        let w = SparseRows::from_dense(1, 2, &[0.5, 0.5]);
        let skin = [Rigid::identity(), rigid([ang, 0.0, 0.0], [0.0; 3])];
        let mut out = [0.0; 3];
        skin_dqs(&w, &skin, &[0.5, 0.0, 0.1], [0.0; 3], &mut out);
        let h = ang / 2.0;
        let expect = [0.5, -0.1 * h.sin(), 0.1 * h.cos()];
        for c in 0..3 {
            assert!((out[c] - expect[c]).abs() < 1e-14, "{out:?} vs {expect:?}");
        }
    }

    #[test]
    fn rotation_about_an_offset_joint_keeps_the_pivot_fixed() {
        // Rotation about a joint at (0, 1, 0): A = T(j)·R·T(−j). The joint
        // point itself stays put for any blend with the identity.
        let j = Vector3::new(0.0, 1.0, 0.0);
        let r = rodrigues([0.0, 0.0, 1.3]);
        let a = Rigid {
            rot: r,
            trans: j - r * j,
        };
        let w = SparseRows::from_dense(1, 2, &[0.3, 0.7]);
        let mut out = [0.0; 3];
        skin_dqs(
            &w,
            &[Rigid::identity(), a],
            &[0.0, 1.0, 0.0],
            [0.0; 3],
            &mut out,
        );
        assert!((out[0]).abs() < 1e-14 && (out[1] - 1.0).abs() < 1e-14 && out[2].abs() < 1e-14);
    }

    #[test]
    fn antipodal_quaternions_blend_the_short_way() {
        // 350° about z is −10°; the blend must not take the long way round.
        let w = SparseRows::from_dense(1, 2, &[0.5, 0.5]);
        let skin = [
            Rigid::identity(),
            rigid([0.0, 0.0, 350f64.to_radians()], [0.0; 3]),
        ];
        let mut out = [0.0; 3];
        skin_dqs(&w, &skin, &[1.0, 0.0, 0.0], [0.0; 3], &mut out);
        let h = (-5f64).to_radians();
        assert!((out[0] - h.cos()).abs() < 1e-12 && (out[1] - h.sin()).abs() < 1e-12);
    }
}
