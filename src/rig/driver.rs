//! The reference corrective driver: morph weights of the pose-corrective
//! targets from joint local rotations, as any runtime computes them from
//! the map in a glTF's `mesh.extras.bodyport.correctives` (see
//! docs/GUIDE.md and docs/three-corrective-driver.js).

use nalgebra::UnitQuaternion;

/// One corrective target of the map: weight = (R_joint − I)[row][col].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CorrectiveTarget {
    /// Morph target index.
    pub target: usize,
    /// Joint index.
    pub joint: usize,
    /// Row of R − I.
    pub row: usize,
    /// Column of R − I.
    pub col: usize,
}

/// (target, weight) for every entry of `map`, from each joint's local
/// rotation (`local[joint]`, the node's own quaternion; rest is identity).
pub fn corrective_weights(
    map: &[CorrectiveTarget],
    local: &[UnitQuaternion<f64>],
) -> Vec<(usize, f64)> {
    map.iter()
        .map(|c| {
            let r = local[c.joint].to_rotation_matrix();
            let id = if c.row == c.col { 1.0 } else { 0.0 };
            (c.target, r[(c.row, c.col)] - id)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn weights_are_r_minus_identity_entries() {
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5);
        let map = [
            CorrectiveTarget {
                target: 7,
                joint: 1,
                row: 0,
                col: 1,
            },
            CorrectiveTarget {
                target: 8,
                joint: 1,
                row: 2,
                col: 2,
            },
        ];
        let w = corrective_weights(&map, &[UnitQuaternion::identity(), q]);
        assert_eq!(w[0].0, 7);
        assert!((w[0].1 - (-(0.5f64).sin())).abs() < 1e-15);
        assert!(w[1].1.abs() < 1e-15, "rotation about z leaves R[2][2] = 1");
    }
}
