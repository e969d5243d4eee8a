//! Building the [`Avatar`] from a [`BodyModel`], and the rig state of any
//! frame (joint node transforms and morph weights) that reproduces the
//! forward pass exactly.

use std::collections::HashMap;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use super::{
    Avatar, AvatarMesh, Axes, FrameState, JointPose, Morph, MorphKind, Offsets, Skeleton,
    SkeletonMode, Skin,
};
use crate::error::{Error, Result, Setting};
use crate::eval::kernels;
use crate::model::{BodyModel, Dirs, DirsBand, ShapeKind, Uvs};

/// Which shape components become morph targets.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum ShapeMorphs {
    /// None (the shape is baked).
    #[default]
    None,
    /// The first n.
    First(usize),
    /// All of them.
    All,
}

impl std::str::FromStr for ShapeMorphs {
    type Err = Error;
    fn from_str(s: &str) -> Result<ShapeMorphs> {
        match s {
            "none" => Ok(ShapeMorphs::None),
            "all" => Ok(ShapeMorphs::All),
            n => n.parse().map(ShapeMorphs::First).map_err(|_| {
                Error::setting(
                    Setting::ShapeMorphs,
                    format!("takes N, all or none, got {n:?}"),
                )
            }),
        }
    }
}

/// Which joints' pose correctives become morph targets.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum CorrectiveSel {
    /// Every non-root joint.
    #[default]
    All,
    /// None.
    None,
    /// These joints, by name.
    Joints(Vec<String>),
}

impl std::str::FromStr for CorrectiveSel {
    type Err = Error;
    fn from_str(s: &str) -> Result<CorrectiveSel> {
        Ok(match s {
            "all" => CorrectiveSel::All,
            "none" => CorrectiveSel::None,
            list => CorrectiveSel::Joints(list.split(',').map(|s| s.trim().to_string()).collect()),
        })
    }
}

/// How to build the avatar.
#[derive(Debug, Clone, Default)]
pub struct AvatarOptions {
    /// Coefficients baked into the bind pose (length S; DMPL entries must be 0).
    pub bind_coeffs: Vec<f64>,
    /// Shape morph targets.
    pub shape_morphs: ShapeMorphs,
    /// All expression components as morph targets (set for animated expression).
    pub expression_morphs: bool,
    /// Expression components as morph targets when `expression_morphs` is
    /// not set (`--expression-morphs`).
    pub expression_targets: ShapeMorphs,
    /// Corrective morph targets.
    pub correctives: CorrectiveSel,
    /// Cap on influences per vertex (None: all the model has).
    pub max_influences: Option<usize>,
    /// Output axes.
    pub axes: Axes,
    /// Texture coordinates to use instead of the model's.
    pub uvs: Option<Uvs>,
    /// Root motion with this world up direction (see [`Avatar::root_motion`]).
    pub root_motion: Option<Vector3<f64>>,
    /// Eigen-corrective basis and morph budget ([`super::basis`]).
    pub basis: super::basis::BasisPlan,
}

/// One frame's inputs: local rotations (K), translation, coefficients (S).
#[derive(Debug, Clone, Copy)]
pub struct FrameInput<'a> {
    /// Local joint rotations.
    pub rotations: &'a [Matrix3<f64>],
    /// Root translation.
    pub trans: [f64; 3],
    /// Shape-basis coefficients.
    pub coeffs: &'a [f64],
}

/// Build the avatar, posed in `pose` when given.
pub fn build_avatar(
    model: &BodyModel,
    opts: &AvatarOptions,
    pose: Option<FrameInput>,
) -> Result<Avatar> {
    let v = model.n_verts();
    let k = model.n_joints();
    let s_total = model.n_shape_total();
    if opts.bind_coeffs.len() != s_total {
        return Err(Error::Unsupported {
            path: model.source().to_path_buf(),
            detail: format!(
                "bind coefficients: {} given for {s_total} shape-basis components",
                opts.bind_coeffs.len()
            ),
        });
    }
    if let Some(r) = model.range(ShapeKind::Dmpl) {
        if opts.bind_coeffs[r.start..r.start + r.len]
            .iter()
            .any(|&x| x != 0.0)
        {
            return Err(Error::Unsupported {
                path: model.source().to_path_buf(),
                detail: "DMPL coefficients are morph weights, never baked into the bind pose"
                    .into(),
            });
        }
    }
    if k > u16::MAX as usize {
        return Err(Error::Unsupported {
            path: model.source().to_path_buf(),
            detail: format!("{k} joints exceed the 65535 a glTF skin can index"),
        });
    }
    let mut shaped = vec![0.0; 3 * v];
    model
        .shapedirs
        .blend(&model.v_template, &opts.bind_coeffs, &mut shaped);
    let bind_joints = kernels::regress_joints(&model.joint_regressor, &shaped);

    let uvs = opts.uvs.as_ref().or(model.uvs.as_ref());
    let mesh = build_mesh(model, &shaped, uvs)?;
    let skin = build_skin(model, &mesh.source, opts.max_influences)?;
    let (morphs, corrective_basis) = build_morphs(model, opts, &mesh.source)?;

    let mut avatar = Avatar {
        family: model.family,
        betas: model.range(ShapeKind::Shape).map_or(Vec::new(), |r| {
            opts.bind_coeffs[r.start..r.start + r.len].to_vec()
        }),
        expression: model.range(ShapeKind::Expression).map_or(Vec::new(), |r| {
            opts.bind_coeffs[r.start..r.start + r.len].to_vec()
        }),
        axes: opts.axes,
        mesh,
        skeleton: Skeleton {
            names: model.joint_names.clone(),
            parents: model.parents.clone(),
            bind_joints,
        },
        skin,
        morphs,
        corrective_basis,
        rest: FrameState {
            joints: Vec::new(),
            morph_weights: Vec::new(),
        },
        pose: None,
        clips: Vec::new(),
        root_motion: opts.root_motion.map(|u| u.normalize()),
    };
    let rig = RigFrames::new(model, &avatar, &opts.bind_coeffs);
    let identity = vec![Matrix3::identity(); k];
    avatar.rest = rig.state(&identity, [0.0; 3], &opts.bind_coeffs)?;
    if let Some(f) = pose {
        avatar.pose = Some(rig.state(f.rotations, f.trans, f.coeffs)?);
    }
    Ok(avatar)
}

/// The rig state of one frame given its rotations, translation and
/// coefficients (see [`RigFrames::state`]).
pub fn frame_state(
    model: &BodyModel,
    avatar: &Avatar,
    bind_coeffs: &[f64],
    rots: &[Matrix3<f64>],
    trans: [f64; 3],
    coeffs: &[f64],
) -> Result<FrameState> {
    RigFrames::new(model, avatar, bind_coeffs).state(rots, trans, coeffs)
}

/// Precomputed data to turn frames into rig states.
pub struct RigFrames<'a> {
    model: &'a BodyModel,
    kinds: Vec<MorphKind>,
    bind_coeffs: Vec<f64>,
    bind_joints: Vec<Vector3<f64>>,
    /// Joint offsets per shape-basis component, (S, K).
    joint_basis: Vec<Vec<Vector3<f64>>>,
    /// Shape-basis components the morph targets carry (others must stay at the bind value).
    carried: Vec<bool>,
    /// The corrective basis of [`MorphKind::Basis`] targets.
    basis: Option<std::sync::Arc<super::basis::CorrectiveBasis>>,
}

impl<'a> RigFrames<'a> {
    /// Prepare for `avatar`, built from `model` with `bind_coeffs`.
    pub fn new(model: &'a BodyModel, avatar: &Avatar, bind_coeffs: &[f64]) -> RigFrames<'a> {
        let s = model.n_shape_total();
        let comps: Vec<usize> = (0..s).collect();
        let joint_basis = model
            .shapedirs
            .bands(&comps, |b| kernels::regress_band(&model.joint_regressor, b));
        let mut carried = vec![false; s];
        let kinds: Vec<MorphKind> = avatar.morphs.iter().map(|m| m.kind).collect();
        for kind in &kinds {
            if let Some(i) = coeff_index(model, kind) {
                carried[i] = true;
            }
        }
        RigFrames {
            model,
            kinds,
            bind_coeffs: bind_coeffs.to_vec(),
            bind_joints: avatar.skeleton.bind_joints.clone(),
            joint_basis,
            carried,
            basis: avatar.corrective_basis.clone(),
        }
    }

    /// Joint node transforms and morph weights for one frame. Where the
    /// frame's coefficients move the joints away from the bind joints, each
    /// node carries the offset d_k = J_bind_k − J_k (docs/FORMATS.md §2) so the
    /// skinned vertices are exactly the forward pass.
    pub fn state(
        &self,
        rots: &[Matrix3<f64>],
        trans: [f64; 3],
        coeffs: &[f64],
    ) -> Result<FrameState> {
        self.state_with(rots, trans, coeffs, SkeletonMode::Exact)
    }

    /// [`RigFrames::state`] with a choice of skeleton: `Fixed` keeps every
    /// joint at its bind position (only the root translates).
    pub fn state_with(
        &self,
        rots: &[Matrix3<f64>],
        trans: [f64; 3],
        coeffs: &[f64],
        mode: SkeletonMode,
    ) -> Result<FrameState> {
        let k = self.model.n_joints();
        for (i, (&c, &b)) in coeffs.iter().zip(&self.bind_coeffs).enumerate() {
            if c != b && !self.carried[i] {
                return Err(Error::Unsupported {
                    path: self.model.source().to_path_buf(),
                    detail: format!(
                        "shape-basis component {i} changes ({b} in the bind pose, {c} in the frame) but is not exported as a morph target"
                    ),
                });
            }
        }
        let mut joints = self.bind_joints.clone();
        for (i, (&c, &b)) in coeffs.iter().zip(&self.bind_coeffs).enumerate() {
            let d = c - b;
            if d != 0.0 && mode == SkeletonMode::Exact {
                for (j, off) in joints.iter_mut().zip(&self.joint_basis[i]) {
                    *j += off * d;
                }
            }
        }
        let d: Vec<Vector3<f64>> = self
            .bind_joints
            .iter()
            .zip(&joints)
            .map(|(b, j)| b - j)
            .collect();
        let t = Vector3::new(trans[0], trans[1], trans[2]);
        let poses = (0..k)
            .map(|j| {
                let r = rots[j];
                let translation = match self.model.parents[j] {
                    None => joints[j] + t + r * d[j],
                    Some(p) => joints[j] - joints[p] + r * d[j] - d[p],
                };
                JointPose {
                    rotation: UnitQuaternion::from_rotation_matrix(
                        &Rotation3::from_matrix_unchecked(r),
                    ),
                    translation,
                }
            })
            .collect();
        // Basis weights w = A f, from this frame's pose features.
        let basis_w = self.basis.as_ref().map(|b| {
            let mut f = vec![0.0; 9 * (k - 1)];
            kernels::pose_features(&rots[..k], &mut f);
            b.weights(&f)
        });
        let morph_weights = self
            .kinds
            .iter()
            .map(|kind| match *kind {
                MorphKind::Corrective { joint, row, col } => {
                    rots[joint][(row, col)] - if row == col { 1.0 } else { 0.0 }
                }
                MorphKind::Basis { component } => basis_w.as_ref().map_or(0.0, |w| w[component]),
                ref other => {
                    let i = coeff_index(self.model, other).unwrap_or(0);
                    coeffs[i] - self.bind_coeffs[i]
                }
            })
            .collect();
        Ok(FrameState {
            joints: poses,
            morph_weights,
        })
    }
}

/// Index into the coefficient vector that drives a non-corrective morph.
fn coeff_index(model: &BodyModel, kind: &MorphKind) -> Option<usize> {
    let at = |k: ShapeKind, c: usize| model.range(k).map(|r| r.start + c);
    match *kind {
        MorphKind::Shape { component } => at(ShapeKind::Shape, component),
        MorphKind::Expression { component } => at(ShapeKind::Expression, component),
        MorphKind::Dmpl { component } => at(ShapeKind::Dmpl, component),
        MorphKind::Corrective { .. } | MorphKind::Basis { .. } => None,
    }
}

/// Mesh with UV seams split: vertex v keeps slot v with the first UV it is
/// seen with; other (v, uv) pairs get appended duplicates.
fn build_mesh(model: &BodyModel, shaped: &[f64], uvs: Option<&Uvs>) -> Result<AvatarMesh> {
    let v = model.n_verts();
    let mut source: Vec<u32> = (0..v as u32).collect();
    let mut indices = Vec::with_capacity(model.faces.len() * 3);
    let mut uv_of: Vec<Option<u32>> = vec![None; v];
    let mut dup: HashMap<(u32, u32), u32> = HashMap::new();
    let mut vertex_uv: Vec<u32> = Vec::new();
    if let Some(uv) = uvs {
        if uv.ft.len() != model.faces.len() {
            return Err(Error::setting(
                Setting::Uv,
                format!(
                    "UVs have {} faces, the model {}",
                    uv.ft.len(),
                    model.faces.len()
                ),
            ));
        }
        vertex_uv = vec![0; v];
        for (f, t) in model.faces.iter().zip(&uv.ft) {
            for c in 0..3 {
                let (vi, ti) = (f[c], t[c]);
                let slot = match uv_of[vi as usize] {
                    None => {
                        uv_of[vi as usize] = Some(ti);
                        vertex_uv[vi as usize] = ti;
                        vi
                    }
                    Some(t0) if t0 == ti => vi,
                    Some(_) => *dup.entry((vi, ti)).or_insert_with(|| {
                        source.push(vi);
                        vertex_uv.push(ti);
                        (source.len() - 1) as u32
                    }),
                };
                indices.push(slot);
            }
        }
    } else {
        indices.extend(model.faces.iter().flatten());
    }
    let normals_model = smooth_normals(shaped, &model.faces);
    let positions = source
        .iter()
        .map(|&s| {
            let s = s as usize;
            [
                shaped[3 * s] as f32,
                shaped[3 * s + 1] as f32,
                shaped[3 * s + 2] as f32,
            ]
        })
        .collect();
    let normals = source.iter().map(|&s| normals_model[s as usize]).collect();
    let uvs = uvs.map(|uv| {
        vertex_uv
            .iter()
            .map(|&t| {
                let p = uv.vt[t as usize];
                // glTF puts the UV origin at the top left.
                [p[0] as f32, (1.0 - p[1]) as f32]
            })
            .collect()
    });
    Ok(AvatarMesh {
        positions,
        normals,
        uvs,
        indices,
        source,
    })
}

/// Vertex normals of the bind pose, by the one normals kernel.
fn smooth_normals(pos: &[f64], faces: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut n = vec![0.0; pos.len()];
    kernels::vertex_normals(pos, faces, &mut n);
    n.chunks_exact(3)
        .map(|q| [q[0] as f32, q[1] as f32, q[2] as f32])
        .collect()
}

/// Fixed-width influences, strongest first, truncated and renormalised so
/// each row sums to 1 in the precision the validator checks.
fn build_skin(model: &BodyModel, source: &[u32], cap: Option<usize>) -> Result<Skin> {
    let v = model.n_verts();
    let model_max = (0..v).map(|r| model.weights.row_len(r)).max().unwrap_or(1);
    let n = match cap {
        Some(0) => return Err(Error::setting(Setting::MaxInfluences, "must be at least 1")),
        Some(c) => c.min(model_max),
        None => model_max,
    };
    let mut rows: Vec<(Vec<u16>, Vec<f32>)> = Vec::with_capacity(v);
    let mut max_dropped = 0.0f64;
    for r in 0..v {
        let mut inf: Vec<(usize, f64)> = model.weights.row(r).filter(|&(_, w)| w > 0.0).collect();
        inf.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let total: f64 = inf.iter().map(|x| x.1).sum();
        let kept: f64 = inf.iter().take(n).map(|x| x.1).sum();
        max_dropped = max_dropped.max((total - kept) / total);
        inf.truncate(n);
        let mut joints = vec![0u16; n];
        let mut weights = vec![0f32; n];
        let mut rest = 0.0f64;
        for (i, &(j, w)) in inf.iter().enumerate().skip(1) {
            joints[i] = j as u16;
            weights[i] = (w / kept) as f32;
            rest += weights[i] as f64;
        }
        joints[0] = inf[0].0 as u16;
        // The strongest weight absorbs the rounding, so the f32 sum is 1.
        weights[0] = (1.0 - rest) as f32;
        rows.push((joints, weights));
    }
    let mut joints = Vec::with_capacity(source.len() * n);
    let mut weights = Vec::with_capacity(source.len() * n);
    for &s in source {
        let (j, w) = &rows[s as usize];
        joints.extend_from_slice(j);
        weights.extend_from_slice(w);
    }
    Ok(Skin {
        influences: n,
        joints,
        weights,
        max_dropped_weight: max_dropped,
        model_max_influences: model_max,
    })
}

/// The morph targets, and the corrective basis when one replaces the
/// per-joint correctives.
type Morphs = (
    Vec<Morph>,
    Option<std::sync::Arc<super::basis::CorrectiveBasis>>,
);

/// A shape-basis morph target: offsets at the mesh's vertices, and the
/// joint offsets (K, 3) per unit weight.
type ShapeTarget = (Offsets, Vec<[f64; 3]>);

fn build_morphs(model: &BodyModel, opts: &AvatarOptions, source: &[u32]) -> Result<Morphs> {
    let v = model.n_verts();
    let n3 = 3 * v;
    let gather = |basis: &[f64], row: usize| -> Offsets {
        let b = &basis[row * n3..(row + 1) * n3];
        Offsets::dense(
            source
                .iter()
                .map(|&s| {
                    let s = s as usize;
                    [b[3 * s] as f32, b[3 * s + 1] as f32, b[3 * s + 2] as f32]
                })
                .collect(),
        )
    };
    // Shape-basis targets (shape, expression, DMPL components `comps`):
    // offsets and joint offsets, read in bands from the stored basis.
    let shape_targets = |comps: &[usize]| -> Vec<ShapeTarget> {
        let offsets = gather_targets(&model.shapedirs, comps, source);
        let joints = model
            .shapedirs
            .bands(comps, |b| kernels::regress_band(&model.joint_regressor, b));
        offsets
            .into_iter()
            .zip(joints)
            .map(|(o, j)| (o, j.iter().map(|j| [j.x, j.y, j.z]).collect()))
            .collect()
    };
    let mut morphs = Vec::new();
    if let Some(r) = model.range(ShapeKind::Shape) {
        let n = match opts.shape_morphs {
            ShapeMorphs::None => 0,
            ShapeMorphs::All => r.len,
            ShapeMorphs::First(n) if n <= r.len => n,
            ShapeMorphs::First(n) => {
                return Err(Error::setting(
                    Setting::ShapeMorphs,
                    format!("{n}: the model has {} shape components", r.len),
                ))
            }
        };
        let comps: Vec<usize> = (r.start..r.start + n).collect();
        for (c, (offsets, joint_offsets)) in shape_targets(&comps).into_iter().enumerate() {
            morphs.push(Morph {
                name: format!("shape_{c:03}"),
                kind: MorphKind::Shape { component: c },
                offsets,
                joint_offsets,
            });
        }
    } else if !matches!(opts.shape_morphs, ShapeMorphs::None) {
        return Err(Error::setting(
            Setting::ShapeMorphs,
            "the model has no shape components",
        ));
    }
    let expression = if opts.expression_morphs {
        &ShapeMorphs::All
    } else {
        &opts.expression_targets
    };
    if let Some(r) = model.range(ShapeKind::Expression) {
        let n = match *expression {
            ShapeMorphs::None => 0,
            ShapeMorphs::All => r.len,
            ShapeMorphs::First(n) if n <= r.len => n,
            ShapeMorphs::First(n) => {
                return Err(Error::setting(
                    Setting::ExpressionMorphs,
                    format!("{n}: the model has {} expression components", r.len),
                ))
            }
        };
        let comps: Vec<usize> = (r.start..r.start + n).collect();
        for (c, (offsets, joint_offsets)) in shape_targets(&comps).into_iter().enumerate() {
            morphs.push(Morph {
                name: format!("expression_{c:03}"),
                kind: MorphKind::Expression { component: c },
                offsets,
                joint_offsets,
            });
        }
    } else if !matches!(expression, ShapeMorphs::None) {
        return Err(Error::setting(
            Setting::ExpressionMorphs,
            "the model has no expression components (SMPL-X has them)",
        ));
    }
    let k = model.n_joints();
    let joints: Vec<usize> = match &opts.correctives {
        CorrectiveSel::None => vec![],
        // --- learn (issue 16): `all` skips joints whose correctives are all
        // zero (a model with learned correctives for some joints only), so
        // files carry no empty targets.
        CorrectiveSel::All => {
            let nonzero = model.posedirs.nonzero_components();
            (1..k)
                .filter(|&j| {
                    model.n_pose_features() == 0 || nonzero[(j - 1) * 9..j * 9].contains(&true)
                })
                .collect()
        }
        // --- end learn ---
        CorrectiveSel::Joints(names) => names
            .iter()
            .map(|n| match model.joint_names.iter().position(|m| m == n) {
                Some(0) => Err(Error::setting(
                    Setting::Correctives,
                    format!("'{n}' is the root joint, which has no correctives"),
                )),
                Some(j) => Ok(j),
                None => Err(Error::setting(
                    Setting::Correctives,
                    unknown_joint(n, &model.joint_names),
                )),
            })
            .collect::<Result<_>>()?,
    };
    // --- basis (issue 11): a basis or the morph budget may replace the
    // per-joint targets; the budget counts every target.
    let dmpl = model.range(ShapeKind::Dmpl).map_or(0, |r| r.len);
    let per_joint = if model.n_pose_features() > 0 {
        9 * joints.len()
    } else {
        0
    };
    let basis = super::basis::resolve(
        model,
        &opts.basis,
        per_joint,
        morphs.len() + dmpl,
        matches!(opts.correctives, CorrectiveSel::All),
    )?;
    if let Some(b) = &basis {
        for c in 0..b.len() {
            morphs.push(Morph {
                name: format!("corrective_basis_{c:03}"),
                kind: MorphKind::Basis { component: c },
                offsets: gather(&b.targets, c),
                joint_offsets: Vec::new(),
            });
        }
    }
    // --- end basis ---
    if model.n_pose_features() > 0 && basis.is_none() {
        let comps: Vec<usize> = joints.iter().flat_map(|&j| (j - 1) * 9..j * 9).collect();
        let mut offsets = gather_targets(&model.posedirs, &comps, source).into_iter();
        for j in joints {
            for row in 0..3 {
                for col in 0..3 {
                    morphs.push(Morph {
                        name: format!("{}_r{row}{col}", model.joint_names[j]),
                        kind: MorphKind::Corrective { joint: j, row, col },
                        offsets: offsets.next().expect("one gathered target per feature"),
                        joint_offsets: Vec::new(),
                    });
                }
            }
        }
    }
    if let Some(r) = model.range(ShapeKind::Dmpl) {
        let comps: Vec<usize> = (r.start..r.start + r.len).collect();
        for (c, (offsets, joint_offsets)) in shape_targets(&comps).into_iter().enumerate() {
            morphs.push(Morph {
                name: format!("dmpl_{c}"),
                kind: MorphKind::Dmpl { component: c },
                offsets,
                joint_offsets,
            });
        }
    }
    Ok((morphs, basis))
}

/// The offsets of components `comps` of `dirs` at the mesh's `source`
/// vertices, as float32, one target per component in order; read in bands
/// straight from the stored basis (its layout and precision), so no
/// component-major f64 view is built. Only the vertices a target moves are
/// written down ([`Offsets::from_moved`]): correctives supported near
/// their joint never touch the rest of the mesh.
fn gather_targets(dirs: &Dirs, comps: &[usize], source: &[u32]) -> Vec<Offsets> {
    /// One target while it is gathered: its moved rows, until they are
    /// as large as one offset per vertex (the [`Offsets`] rule), then
    /// every vertex.
    enum Gathered {
        Moved(Vec<u32>, Vec<[f32; 3]>),
        Dense(Vec<[f32; 3]>),
    }
    let n = source.len();
    dirs.bands(comps, |band| {
        let w = band.components().len();
        let mut out: Vec<Gathered> = (0..w)
            .map(|_| Gathered::Moved(Vec::new(), Vec::new()))
            .collect();
        let mut xyz = [[0.0; DirsBand::WIDTH]; 3];
        for (i, &s) in source.iter().enumerate() {
            for (axis, row) in xyz.iter_mut().enumerate() {
                band.coordinate(3 * s as usize + axis, &mut row[..w]);
            }
            for (j, g) in out.iter_mut().enumerate() {
                let o = [xyz[0][j] as f32, xyz[1][j] as f32, xyz[2][j] as f32];
                if !o.iter().any(|&x| x != 0.0) {
                    continue;
                }
                match g {
                    Gathered::Dense(d) => d[i] = o,
                    Gathered::Moved(v, x) if Offsets::held_dense(v.len() + 1, n) => {
                        let mut d = super::scatter(n, v, x);
                        d[i] = o;
                        *g = Gathered::Dense(d);
                    }
                    Gathered::Moved(v, x) => {
                        v.push(i as u32);
                        x.push(o);
                    }
                }
            }
        }
        out.into_iter()
            .map(|g| match g {
                Gathered::Moved(v, x) => Offsets::from_moved(n, v, x),
                Gathered::Dense(d) => Offsets::dense(d),
            })
            .collect()
    })
}

/// "no joint named X", with the nearest names first.
pub(crate) fn unknown_joint(name: &str, joints: &[String]) -> String {
    let q = name.to_lowercase();
    // Rank by the name parts found in the query, then by edit distance.
    let mut scored: Vec<(std::cmp::Reverse<usize>, usize, &String)> = joints
        .iter()
        .map(|j| {
            let l = j.to_lowercase();
            let parts = l
                .split(['_', '-', '.', ' '])
                .filter(|p| p.len() >= 3 && q.contains(*p))
                .count();
            let d = edit_distance(&q, &l).min(edit_distance(&q, &l.replace('_', "")));
            (std::cmp::Reverse(parts), d, j)
        })
        .collect();
    scored.sort();
    let near: Vec<&str> = scored
        .iter()
        .filter(|(p, d, _)| p.0 > 0 || *d <= q.len().max(3) / 2 + 1)
        .take(3)
        .map(|(_, _, j)| j.as_str())
        .collect();
    let hint = if near.is_empty() {
        String::new()
    } else {
        format!("; did you mean {}?", near.join(", "))
    };
    format!(
        "no joint named '{name}'{hint} (joints: {})",
        joints.join(", ")
    )
}

/// Levenshtein distance over characters.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, &cb) in b.iter().enumerate() {
            cur[j + 1] = (prev[j] + usize::from(ca != cb))
                .min(prev[j + 1] + 1)
                .min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}
