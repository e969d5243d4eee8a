//! Training and test poses: the frames of motion clips, and random poses
//! within plausible joint ranges (the table of [`range_of`], documented in
//! samples/README.md).

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result};
use crate::eval::rodrigues;
use crate::model::makehuman::macros::SplitMix64;
use crate::model::BodyModel;
use crate::motion::Clip;

/// Poses as local joint rotations, (N, K) row-major.
#[derive(Debug, Clone, Default)]
pub struct Poses {
    /// Joints per pose K.
    pub n_joints: usize,
    /// Local rotations R_k, (N, K) row-major.
    pub rotations: Vec<Matrix3<f64>>,
}

impl Poses {
    /// No poses, for `n_joints` joints.
    pub fn new(n_joints: usize) -> Poses {
        Poses {
            n_joints,
            rotations: Vec::new(),
        }
    }

    /// Number of poses N.
    pub fn len(&self) -> usize {
        self.rotations.len() / self.n_joints.max(1)
    }

    /// Whether there are no poses.
    pub fn is_empty(&self) -> bool {
        self.rotations.is_empty()
    }

    /// The rotations of pose `n`.
    pub fn pose(&self, n: usize) -> &[Matrix3<f64>] {
        &self.rotations[n * self.n_joints..(n + 1) * self.n_joints]
    }

    /// Append all poses of `other`.
    pub fn extend(&mut self, other: &Poses) {
        assert_eq!(self.n_joints, other.n_joints);
        self.rotations.extend_from_slice(&other.rotations);
    }

    /// Every frame of `clip` (root rotation kept; it does not change the
    /// correctives' targets, which live in rest space).
    pub fn from_clip(model: &BodyModel, clip: &Clip) -> Result<Poses> {
        let k = model.n_joints();
        if clip.n_joints != k {
            return Err(Error::bad(
                &clip.source,
                "poses",
                format!("{k} joints per frame (the model's skeleton)"),
                format!("{} joints", clip.n_joints),
            ));
        }
        Ok(Poses {
            n_joints: k,
            rotations: clip
                .poses
                .chunks_exact(3)
                .map(|r| rodrigues([r[0], r[1], r[2]]))
                .collect(),
        })
    }
}

/// Plausible range of one joint, in radians, for a rotation vector
/// `twist·d + flex·f + side·s` in the joint's local (rest = model) axes:
/// d the bone direction (joint to the mean of its children, or parent to
/// joint for a leaf), f = d × forward (+Z) normalised (x when d is nearly
/// forward), s = d × f. Ranges are given for the left side; a right joint
/// (`_r`) mirrors them (twist and side negated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointRange {
    /// Twist about the bone.
    pub twist: [f64; 2],
    /// Flexion about f (positive moves the bone forward).
    pub flex: [f64; 2],
    /// Side bend about s.
    pub side: [f64; 2],
}

const fn jr(twist: [f64; 2], flex: [f64; 2], side: [f64; 2]) -> JointRange {
    JointRange { twist, flex, side }
}

/// The range of a joint by name (MakeHuman game-engine rig names; any
/// other name gets a moderate ±0.3 rad on every axis). `None`: the joint
/// stays at rest — the root (a global rotation changes no corrective) and
/// the clavicles: the rig weights the shoulder to spine_03 and the upper
/// arm directly, so a clavicle rotation reaches those vertices only as a
/// product with the arm's, which no map linear in each joint's R − I can
/// follow; training on it blurs the arm's correctives (held-out largest
/// error 2.1× closer instead of 3.9×).
pub fn range_of(name: &str) -> Option<JointRange> {
    let base = name
        .strip_suffix("_l")
        .or_else(|| name.strip_suffix("_r"))
        .unwrap_or(name);
    let finger = ["thumb_", "index_", "middle_", "ring_", "pinky_"]
        .iter()
        .any(|p| base.starts_with(p));
    Some(match base {
        "Root" => return None,
        "pelvis" => jr([-0.4, 0.4], [-0.3, 0.3], [-0.2, 0.2]),
        "spine_01" | "spine_02" | "spine_03" => jr([-0.3, 0.3], [-0.25, 0.45], [-0.25, 0.25]),
        "neck_01" => jr([-0.6, 0.6], [-0.5, 0.6], [-0.4, 0.4]),
        "head" => jr([-0.5, 0.5], [-0.4, 0.5], [-0.3, 0.3]),
        "clavicle" => return None,
        "upperarm" => jr([-1.0, 1.0], [-0.8, 1.5], [-1.2, 0.6]),
        "lowerarm" => jr([-0.6, 0.6], [-0.05, 2.2], [-0.1, 0.1]),
        "hand" => jr([-1.3, 1.3], [-0.9, 0.9], [-0.35, 0.35]),
        "thigh" => jr([-0.6, 0.6], [-0.5, 1.7], [-0.8, 0.35]),
        "calf" => jr([-0.3, 0.3], [-2.3, 0.05], [-0.1, 0.1]),
        "foot" => jr([-0.3, 0.3], [-0.7, 0.5], [-0.3, 0.3]),
        "ball" => jr([0.0, 0.0], [-0.5, 0.5], [-0.1, 0.1]),
        _ if finger => jr([-0.1, 0.1], [-0.35, 0.35], [-0.35, 0.35]),
        _ => jr([-0.3, 0.3], [-0.3, 0.3], [-0.3, 0.3]),
    })
}

/// The (d, f, s) axes of every joint on the model's rest joints `j`.
fn joint_axes(model: &BodyModel, j: &[Vector3<f64>]) -> Vec<[Vector3<f64>; 3]> {
    let k = model.n_joints();
    let mut child_sum = vec![Vector3::zeros(); k];
    let mut n_child = vec![0usize; k];
    for (c, p) in model.parents.iter().enumerate() {
        if let Some(p) = *p {
            child_sum[p] += j[c];
            n_child[p] += 1;
        }
    }
    (0..k)
        .map(|i| {
            let name = model.joint_names[i].as_str();
            let mut d = if name == "pelvis" || name.starts_with("spine") {
                Vector3::y()
            } else if n_child[i] > 0 {
                child_sum[i] / n_child[i] as f64 - j[i]
            } else if let Some(p) = model.parents[i] {
                j[i] - j[p]
            } else {
                Vector3::y()
            };
            if d.norm() < 1e-9 {
                d = Vector3::y();
            }
            let d = d.normalize();
            let f = d.cross(&Vector3::z());
            let f = if f.norm() > 0.3 {
                f.normalize()
            } else {
                (Vector3::x() - d * d.x).normalize()
            };
            let s = d.cross(&f);
            [d, f, s]
        })
        .collect()
}

/// The box random poses are drawn from: per joint its (d, f, s) axes,
/// its [`range_of`] box (`None`: at rest) and its mirror sign. A point of
/// the box is given in unit coordinates `u ∈ [0, 1]³` per joint (0: the
/// lower end of the range, 1: the upper end).
#[derive(Debug, Clone)]
pub struct PoseSpace {
    axes: Vec<[Vector3<f64>; 3]>,
    /// Each joint's range, `None` for a joint kept at rest.
    pub ranges: Vec<Option<JointRange>>,
    mirror: Vec<f64>,
}

impl PoseSpace {
    /// The pose box of `model` (rest joints at β = 0).
    pub fn new(model: &BodyModel) -> PoseSpace {
        let j = crate::eval::rest_joints(model, &vec![0.0; model.n_shape_total()]);
        PoseSpace {
            axes: joint_axes(model, &j),
            ranges: model.joint_names.iter().map(|n| range_of(n)).collect(),
            mirror: model
                .joint_names
                .iter()
                .map(|n| if n.ends_with("_r") { -1.0 } else { 1.0 })
                .collect(),
        }
    }

    /// The local rotation of joint `i` at unit coordinates `u` (twist,
    /// flex, side); the identity for a joint at rest.
    pub fn rotation(&self, i: usize, u: [f64; 3]) -> Matrix3<f64> {
        let Some(r) = self.ranges[i] else {
            return Matrix3::identity();
        };
        let at = |r: [f64; 2], t: f64| r[0] + (r[1] - r[0]) * t;
        let [d, f, s] = self.axes[i];
        let m = self.mirror[i];
        let v = d * (m * at(r.twist, u[0])) + f * at(r.flex, u[1]) + s * (m * at(r.side, u[2]));
        rodrigues([v.x, v.y, v.z])
    }
}

/// `n` random poses, seeded: each joint's (twist, flex, side) uniform in
/// its [`range_of`] box, independently.
pub fn random_poses(model: &BodyModel, n: usize, seed: u64) -> Poses {
    let k = model.n_joints();
    let space = PoseSpace::new(model);
    let mut rng = SplitMix64::new(seed);
    let mut rotations = Vec::with_capacity(n * k);
    for _ in 0..n {
        for i in 0..k {
            if space.ranges[i].is_none() {
                rotations.push(Matrix3::identity());
                continue;
            }
            let u = [rng.uniform(), rng.uniform(), rng.uniform()];
            rotations.push(space.rotation(i, u));
        }
    }
    Poses {
        n_joints: k,
        rotations,
    }
}
