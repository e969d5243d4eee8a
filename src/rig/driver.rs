//! The reference corrective driver: morph weights of the pose-corrective
//! targets from joint local rotations, as any runtime computes them from
//! the map in a glTF's `mesh.extras.bodyport.correctives` (see
//! docs/GUIDE.md and docs/three-corrective-driver.js).
//!
//! The map has two forms ([`Correctives`]): per-joint targets, each
//! weighted by one entry of one joint's R − I, and (map version 3) an
//! eigen-corrective basis, whose N weights are w = A f with f the pose
//! features (R − I of every joint in `featureJoints`, row-major).

use nalgebra::UnitQuaternion;
use serde_json::Value;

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

/// The basis form of the map: weight of `targets[i]` = Σ_c
/// `matrix[i·cols + c]` · f_c, f_c = entry c % 9 (3·row + col) of R − I of
/// joint `feature_joints[c / 9]`.
#[derive(Debug, Clone, PartialEq)]
pub struct BasisMap {
    /// Morph target of each row.
    pub targets: Vec<usize>,
    /// Joint of each block of 9 feature columns.
    pub feature_joints: Vec<usize>,
    /// A, (rows, cols) row-major.
    pub matrix: Vec<f64>,
    /// Columns, 9 · feature_joints.len().
    pub cols: usize,
}

/// The corrective part of a map, in either form.
#[derive(Debug, Clone, PartialEq)]
pub enum Correctives {
    /// One target per entry of each joint's R − I.
    Joints(Vec<CorrectiveTarget>),
    /// An eigen-corrective basis.
    Basis(BasisMap),
}

impl Correctives {
    /// Read `mesh.extras.bodyport` (versions 1–3); errors say which key is
    /// wrong.
    pub fn from_map(map: &Value) -> Result<Correctives, String> {
        let c = &map["correctives"];
        let num = |v: &Value, what: &str| -> Result<usize, String> {
            v.as_u64().map(|x| x as usize).ok_or_else(|| {
                format!("correctives.{what}: expected a non-negative integer, got {v}")
            })
        };
        if c["form"].as_str() == Some("basis") {
            let b = &c["basis"];
            let list = |key: &str| -> Result<Vec<usize>, String> {
                b[key]
                    .as_array()
                    .ok_or_else(|| format!("correctives.basis.{key}: expected an array"))?
                    .iter()
                    .map(|v| num(v, &format!("basis.{key}[]")))
                    .collect()
            };
            let targets = list("targets")?;
            let feature_joints = list("featureJoints")?;
            let cols = num(&b["cols"], "basis.cols")?;
            let matrix: Vec<f64> = b["matrix"]
                .as_array()
                .ok_or("correctives.basis.matrix: expected an array")?
                .iter()
                .map(|v| {
                    v.as_f64()
                        .ok_or_else(|| format!("correctives.basis.matrix: {v} is not a number"))
                })
                .collect::<Result<_, String>>()?;
            if cols != 9 * feature_joints.len() || matrix.len() != targets.len() * cols {
                return Err(format!(
                    "correctives.basis: {} matrix values for {} rows of {cols} columns ({} feature joints)",
                    matrix.len(),
                    targets.len(),
                    feature_joints.len()
                ));
            }
            return Ok(Correctives::Basis(BasisMap {
                targets,
                feature_joints,
                matrix,
                cols,
            }));
        }
        let list = c["targets"].as_array().map(Vec::as_slice).unwrap_or(&[]);
        list.iter()
            .map(|e| {
                Ok(CorrectiveTarget {
                    target: num(&e["target"], "targets[].target")?,
                    joint: num(&e["joint"], "targets[].joint")?,
                    row: num(&e["row"], "targets[].row")?,
                    col: num(&e["col"], "targets[].col")?,
                })
            })
            .collect::<Result<_, String>>()
            .map(Correctives::Joints)
    }

    /// (target, weight) of every corrective target for the joints' local
    /// rotations.
    pub fn weights(&self, local: &[UnitQuaternion<f64>]) -> Vec<(usize, f64)> {
        match self {
            Correctives::Joints(map) => corrective_weights(map, local),
            Correctives::Basis(b) => basis_weights(b, local),
        }
    }
}

/// (target, weight) of every basis row: w = A f.
pub fn basis_weights(map: &BasisMap, local: &[UnitQuaternion<f64>]) -> Vec<(usize, f64)> {
    let mut f = Vec::with_capacity(map.cols);
    for &j in &map.feature_joints {
        let r = local[j].to_rotation_matrix();
        for row in 0..3 {
            for col in 0..3 {
                f.push(r[(row, col)] - if row == col { 1.0 } else { 0.0 });
            }
        }
    }
    map.targets
        .iter()
        .zip(map.matrix.chunks_exact(map.cols.max(1)))
        .map(|(&t, a)| (t, a.iter().zip(&f).map(|(x, y)| x * y).sum()))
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

    #[test]
    fn basis_weights_are_a_times_features() {
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5);
        // one feature joint; row 0 picks (R − I)[0][1], row 1 sums the diagonal
        let mut a = vec![0.0; 18];
        a[1] = 1.0;
        a[9] = 1.0;
        a[9 + 4] = 1.0;
        a[9 + 8] = 1.0;
        let map = serde_json::json!({"correctives": {"form": "basis", "targets": [], "basis": {
            "targets": [3, 5], "featureJoints": [1], "rows": 2, "cols": 9, "matrix": a}}});
        let c = Correctives::from_map(&map).unwrap();
        let w = c.weights(&[UnitQuaternion::identity(), q]);
        assert_eq!((w[0].0, w[1].0), (3, 5));
        assert!((w[0].1 + (0.5f64).sin()).abs() < 1e-15);
        assert!((w[1].1 - 2.0 * ((0.5f64).cos() - 1.0)).abs() < 1e-15);
        let bad = serde_json::json!({"correctives": {"form": "basis", "basis": {
            "targets": [3], "featureJoints": [1], "cols": 9, "matrix": [1.0]}}});
        assert!(Correctives::from_map(&bad)
            .unwrap_err()
            .contains("matrix values"));
    }
}
