//! Stage 3, build: one intermediate [`Avatar`] (mesh, skeleton, skin,
//! morph targets, poses) that every writer reads. Nothing here knows a
//! file format.
//!
//! Spaces: the avatar is built in the model's own space (metres, Y-up).
//! [`Axes`] describes the one conversion writers apply at a root node above
//! the joint hierarchy, so joint rest rotations stay identity and the
//! corrective features (R − I of each joint's local rotation) stay valid.

mod assemble;
pub mod basis;
mod build;
pub mod driver;

use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;

use crate::model::Family;

pub use assemble::{assemble, frame_coeffs, Assembled, Influences, RootMotion, Take};
pub use build::{
    build_avatar, frame_state, AvatarOptions, CorrectiveSel, FrameInput, RigFrames, ShapeMorphs,
};

/// Up axis of the written file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Up {
    /// Y up (glTF's, USD's default and the models' own).
    #[default]
    Y,
    /// Z up (USD stages that expect it): model (x, y, z) becomes (x, −z, y).
    Z,
}

/// Length unit of the written file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
pub enum Units {
    /// Metres (the model's own).
    #[default]
    #[serde(rename = "m")]
    #[value(name = "m")]
    Metres,
    /// Centimetres (scale 100; USD stages for engines in cm).
    #[serde(rename = "cm")]
    #[value(name = "cm")]
    Centimetres,
}

/// The axis and unit conversion applied once, at the root.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Axes {
    /// Up axis of the written file.
    pub up: Up,
    /// Up axis of the content in model space: Y for the models themselves,
    /// Z for clips recorded in a Z-up world (AMASS orients the body along +Z).
    pub world_up: Up,
    /// Units.
    pub units: Units,
}

impl Axes {
    /// Rotation from model space to file space: takes the content's up
    /// axis to the file's.
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), self.rotation_x_degrees().to_radians())
    }

    /// The rotation as an angle about +X in degrees (+90 takes +Y to +Z).
    pub fn rotation_x_degrees(&self) -> f64 {
        match (self.world_up, self.up) {
            (Up::Y, Up::Y) | (Up::Z, Up::Z) => 0.0,
            (Up::Y, Up::Z) => 90.0,
            (Up::Z, Up::Y) => -90.0,
        }
    }

    /// The content's up direction in model space.
    pub fn world_up_vector(&self) -> Vector3<f64> {
        match self.world_up {
            Up::Y => Vector3::y(),
            Up::Z => Vector3::z(),
        }
    }

    /// Uniform scale from model units (metres) to file units.
    pub fn scale(&self) -> f64 {
        match self.units {
            Units::Metres => 1.0,
            Units::Centimetres => 100.0,
        }
    }

    /// True when no conversion is needed.
    pub fn is_identity(&self) -> bool {
        self.rotation_x_degrees() == 0.0 && self.units == Units::Metres
    }
}

/// What a morph target does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MorphKind {
    /// Shape component `component` (weight = β offset from the baked shape).
    Shape {
        /// Index within the shape range.
        component: usize,
    },
    /// Expression component (weight = ψ offset from the baked expression).
    Expression {
        /// Index within the expression range.
        component: usize,
    },
    /// Pose corrective: weight = (R_joint − I)[row][col].
    Corrective {
        /// Joint index (≥ 1).
        joint: usize,
        /// Row of R − I.
        row: usize,
        /// Column of R − I.
        col: usize,
    },
    /// DMPL component (weight = coefficient).
    Dmpl {
        /// Index within the DMPL range.
        component: usize,
    },
    /// Eigen-corrective basis component: weight = row `component` of the
    /// basis matrix A times the pose features ([`basis`]).
    Basis {
        /// Row of A.
        component: usize,
    },
}

/// A morph target: offsets over the avatar's vertices in rest model space
/// ([`Offsets`], sparse or dense).
#[derive(Debug, Clone)]
pub struct Morph {
    /// Target name.
    pub name: String,
    /// What drives it.
    pub kind: MorphKind,
    /// Offsets over the avatar's vertices.
    pub offsets: Offsets,
    /// Joint offsets of one unit of the component, 𝒥 · S_c, one per joint
    /// (model space); empty for correctives, which do not move joints.
    pub joint_offsets: Vec<[f64; 3]>,
}

/// A morph target's offsets over the avatar's `len()` vertices: one per
/// vertex (dense), or only the vertices the target moves (sparse) where
/// that is smaller by the float32 sparse-accessor rule (4 + 12 bytes per
/// listed vertex against 12 per vertex). A vertex moves when any
/// coordinate of its offset is not zero; a vertex a sparse target does not
/// list has the offset (0, 0, 0).
#[derive(Debug, Clone)]
pub struct Offsets {
    n: usize,
    /// The moved vertices, ascending; `None` when dense.
    vertices: Option<Vec<u32>>,
    /// One offset per listed vertex (per vertex when dense).
    values: Vec<[f32; 3]>,
    /// One offset per vertex of a sparse target, made on first use.
    dense: std::sync::OnceLock<Vec<[f32; 3]>>,
}

impl Offsets {
    /// One offset per vertex.
    pub fn dense(values: Vec<[f32; 3]>) -> Self {
        Offsets {
            n: values.len(),
            vertices: None,
            values,
            dense: std::sync::OnceLock::new(),
        }
    }

    /// A target over `n` vertices that moves `vertices` (ascending, each
    /// below `n`) by `values` and no other vertex. Rows of `values` that
    /// are zero are not listed; the rest is kept sparse when that is
    /// smaller (see [`Offsets`]), else made dense.
    pub fn from_moved(n: usize, vertices: Vec<u32>, values: Vec<[f32; 3]>) -> Self {
        assert_eq!(vertices.len(), values.len(), "one offset per listed vertex");
        assert!(
            vertices.windows(2).all(|p| p[0] < p[1])
                && vertices.last().is_none_or(|&v| (v as usize) < n),
            "listed vertices ascending and within the mesh"
        );
        let moved = |o: &[f32; 3]| o.iter().any(|&x| x != 0.0);
        let (mut vertices, mut values): (Vec<u32>, Vec<[f32; 3]>) = if values.iter().all(moved) {
            (vertices, values)
        } else {
            vertices
                .into_iter()
                .zip(values)
                .filter(|(_, o)| moved(o))
                .unzip()
        };
        if Offsets::held_dense(vertices.len(), n) {
            return Offsets::dense(scatter(n, &vertices, &values));
        }
        vertices.shrink_to_fit();
        values.shrink_to_fit();
        Offsets {
            n,
            vertices: Some(vertices),
            values,
            dense: std::sync::OnceLock::new(),
        }
    }

    /// Whether a target over `n` vertices that moves `moved` of them is
    /// held dense: when listing them would take at least as many bytes
    /// as one offset per vertex (4 + 12 against 12 bytes a vertex).
    pub fn held_dense(moved: usize, n: usize) -> bool {
        16 * moved >= 12 * n
    }

    /// Vertices of the mesh the target is over.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether the mesh has no vertices.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The listed vertices of a sparse target (`None`: dense, every vertex).
    pub fn vertices(&self) -> Option<&[u32]> {
        self.vertices.as_deref()
    }

    /// The stored offsets: of the listed vertices, or of every vertex.
    pub fn values(&self) -> &[[f32; 3]] {
        &self.values
    }

    /// The offset of vertex `i` (below [`Offsets::len`]).
    pub fn get(&self, i: usize) -> [f32; 3] {
        assert!(
            i < self.n,
            "vertex {i} of a target over {} vertices",
            self.n
        );
        match &self.vertices {
            None => self.values[i],
            Some(v) => v
                .binary_search(&(i as u32))
                .map_or([0.0; 3], |k| self.values[k]),
        }
    }

    /// One offset per vertex. A sparse target makes this copy once, on the
    /// first call, and keeps it.
    pub fn to_dense(&self) -> &[[f32; 3]] {
        match &self.vertices {
            None => &self.values,
            Some(v) => self.dense.get_or_init(|| scatter(self.n, v, &self.values)),
        }
    }

    /// The vertices the target moves, ascending.
    pub fn moved_vertices(&self) -> std::borrow::Cow<'_, [u32]> {
        match &self.vertices {
            Some(v) => std::borrow::Cow::Borrowed(v),
            None => std::borrow::Cow::Owned(
                self.values
                    .iter()
                    .enumerate()
                    .filter(|(_, o)| o.iter().any(|&x| x != 0.0))
                    .map(|(i, _)| i as u32)
                    .collect(),
            ),
        }
    }

    /// The offsets of `moved`, a prefix of [`Offsets::moved_vertices`]:
    /// in place for a sparse target, gathered for a dense one.
    pub fn moved_values(&self, moved: &[u32]) -> std::borrow::Cow<'_, [[f32; 3]]> {
        match &self.vertices {
            Some(v) => {
                debug_assert!(v.starts_with(moved), "a prefix of the moved vertices");
                std::borrow::Cow::Borrowed(&self.values[..moved.len()])
            }
            None => {
                std::borrow::Cow::Owned(moved.iter().map(|&i| self.values[i as usize]).collect())
            }
        }
    }
}

/// One offset per vertex of `n`: `values` at `vertices`, zero elsewhere.
pub(crate) fn scatter(n: usize, vertices: &[u32], values: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let mut dense = vec![[0.0; 3]; n];
    for (&v, &o) in vertices.iter().zip(values) {
        dense[v as usize] = o;
    }
    dense
}

/// The render mesh in the bind pose.
#[derive(Debug, Clone)]
pub struct AvatarMesh {
    /// Bind-pose positions (shape baked in), model space.
    pub positions: Vec<[f32; 3]>,
    /// Smooth normals of the bind pose.
    pub normals: Vec<[f32; 3]>,
    /// Texture coordinates (glTF convention: v down), if any.
    pub uvs: Option<Vec<[f32; 2]>>,
    /// Triangles over avatar vertices.
    pub indices: Vec<u32>,
    /// Model vertex of each avatar vertex: the first V are the model's
    /// vertices in order, UV-seam duplicates follow.
    pub source: Vec<u32>,
}

impl AvatarMesh {
    /// Number of model vertices (the rest are seam duplicates).
    pub fn n_model_verts(&self) -> usize {
        self.source
            .iter()
            .enumerate()
            .take_while(|(i, &s)| *i == s as usize)
            .count()
    }
}

/// The joint hierarchy in the bind pose.
#[derive(Debug, Clone)]
pub struct Skeleton {
    /// Joint names.
    pub names: Vec<String>,
    /// Parents (parents before children).
    pub parents: Vec<Option<usize>>,
    /// Bind joints J (model space); inverse bind of joint k is Translate(−J_k).
    pub bind_joints: Vec<Vector3<f64>>,
}

/// Skinning weights, a fixed number of influences per vertex.
#[derive(Debug, Clone)]
pub struct Skin {
    /// Influences per vertex n.
    pub influences: usize,
    /// Joint indices, (vertices, n); unused slots are joint 0 with weight 0.
    pub joints: Vec<u16>,
    /// Weights, (vertices, n), each row summing to 1.
    pub weights: Vec<f32>,
    /// Largest total weight removed from one vertex by truncation.
    pub max_dropped_weight: f64,
    /// Largest rest-pose influence count of the model.
    pub model_max_influences: usize,
}

/// Local transform of a joint node.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointPose {
    /// Local rotation (the joint's θ as a unit quaternion).
    pub rotation: UnitQuaternion<f64>,
    /// Local translation (J_k − J_parent, plus offsets that keep skinning exact).
    pub translation: Vector3<f64>,
}

/// The state of the rig at one instant.
#[derive(Debug, Clone)]
pub struct FrameState {
    /// Per joint local transform.
    pub joints: Vec<JointPose>,
    /// Per morph target weight.
    pub morph_weights: Vec<f64>,
}

/// The intermediate avatar every writer reads.
#[derive(Debug, Clone)]
pub struct Avatar {
    /// Model family.
    pub family: Family,
    /// Shape coefficients baked into the bind pose.
    pub betas: Vec<f64>,
    /// Expression baked into the bind pose.
    pub expression: Vec<f64>,
    /// Output axes.
    pub axes: Axes,
    /// Mesh.
    pub mesh: AvatarMesh,
    /// Skeleton.
    pub skeleton: Skeleton,
    /// Skin.
    pub skin: Skin,
    /// Morph targets.
    pub morphs: Vec<Morph>,
    /// The eigen-corrective basis the [`MorphKind::Basis`] targets carry
    /// (None: per-joint correctives, if any).
    pub corrective_basis: Option<std::sync::Arc<basis::CorrectiveBasis>>,
    /// The rest state (identity rotations, zero weights).
    pub rest: FrameState,
    /// A pose to show instead of the rest state.
    pub pose: Option<FrameState>,
    /// Baked animations.
    pub clips: Vec<AnimClip>,
    /// Root motion: the world up direction (unit, model space). When set,
    /// writers add a ground-level `root` joint above the first joint that
    /// carries the horizontal part of its translation; the first joint keeps
    /// the vertical part. The skinned result is unchanged.
    pub root_motion: Option<Vector3<f64>>,
}

/// Split a root translation into (horizontal, vertical) parts for `up`.
pub fn split_root_motion(t: Vector3<f64>, up: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let v = up * t.dot(&up);
    (t - v, v)
}

/// How joint translations are animated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum SkeletonMode {
    /// Every joint whose translation changes gets a track, so the skinned
    /// result is exactly the forward pass even when DMPL or expression
    /// coefficients move the joints.
    #[default]
    Exact,
    /// Only the root translates; the rest skeleton stays fixed (what most
    /// engines expect). The error this introduces is reported.
    Fixed,
}

/// One baked animation: a rig state per output frame.
#[derive(Debug, Clone)]
pub struct AnimClip {
    /// Name (the clip file's stem).
    pub name: String,
    /// Output frame rate.
    pub fps: f64,
    /// Time of each frame, seconds from the clip start.
    pub times: Vec<f64>,
    /// State per frame.
    pub frames: Vec<FrameState>,
    /// Joint translation tracks.
    pub skeleton: SkeletonMode,
}

#[cfg(test)]
mod tests {
    use super::Offsets;

    #[test]
    fn a_target_that_moves_few_vertices_is_held_sparse_and_reads_back_whole() {
        let o = Offsets::from_moved(8, vec![1, 5], vec![[1.0, 0.0, 0.0], [0.0, -2.0, 0.5]]);
        assert_eq!(o.len(), 8);
        assert_eq!(o.vertices(), Some(&[1u32, 5][..]));
        assert_eq!(o.get(5), [0.0, -2.0, 0.5]);
        assert_eq!(o.get(4), [0.0; 3]);
        let dense = o.to_dense();
        assert_eq!(dense.len(), 8);
        assert_eq!(dense[1], [1.0, 0.0, 0.0]);
        assert_eq!(dense[0], [0.0; 3]);
        let back = Offsets::dense(dense.to_vec());
        let v = back.moved_vertices();
        assert_eq!(&v[..], &[1u32, 5][..]);
        assert_eq!(&back.moved_values(&v)[..], o.values());
        assert_eq!(&o.moved_values(&v[..1])[..], &o.values()[..1]);
    }

    #[test]
    fn a_target_that_moves_most_vertices_is_held_dense_and_zero_rows_are_not_listed() {
        // 16 bytes per listed vertex reach 12 per vertex at 3 of 4 listed.
        let o = Offsets::from_moved(4, vec![0, 1, 3], vec![[1.0; 3], [2.0; 3], [3.0; 3]]);
        assert_eq!(o.vertices(), None);
        assert_eq!(o.values(), &[[1.0; 3], [2.0; 3], [0.0; 3], [3.0; 3]]);
        let o = Offsets::from_moved(8, vec![2, 6], vec![[0.0, -0.0, 0.0], [0.0, 1.0, 0.0]]);
        assert_eq!(o.vertices(), Some(&[6u32][..]));
        assert_eq!(o.values(), &[[0.0, 1.0, 0.0]]);
        // Zero rows do not count towards the dense threshold.
        let o = Offsets::from_moved(4, vec![0, 1, 2], vec![[1.0; 3], [0.0; 3], [0.0; 3]]);
        assert_eq!(o.vertices(), Some(&[0u32][..]));
    }

    #[test]
    #[should_panic(expected = "ascending")]
    fn listed_vertices_out_of_order_are_a_bug() {
        Offsets::from_moved(8, vec![5, 1], vec![[1.0; 3], [1.0; 3]]);
    }
}
