//! From prepared frames to an [`Avatar`]: every decision about what the rig
//! bakes (the bind shape, which coefficients become morph weights) and the
//! rig state of every frame of every animation.

use nalgebra::Vector3;

use super::SkeletonMode;
use super::{
    build_avatar, AnimClip, Avatar, AvatarOptions, Axes, FrameInput, RigFrames, Units, Up,
};
use crate::error::{Error, Result, Setting};
use crate::eval::{Batch, Coeffs};
use crate::model::{BodyModel, ShapeKind};

/// A ground-level root joint for engines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum RootMotion {
    /// The model's skeleton as it is.
    #[default]
    None,
    /// A ground-level root joint with the horizontal motion.
    Ground,
    /// `ground`, in centimetres (Unreal).
    Unreal,
}

/// A cap on skinning influences per vertex: `N` or `all`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Influences(pub Option<usize>);

impl std::str::FromStr for Influences {
    type Err = Error;
    fn from_str(s: &str) -> Result<Influences> {
        match s {
            "all" => Ok(Influences(None)),
            n => match n.parse() {
                Ok(0) | Err(_) => Err(Error::setting(
                    Setting::MaxInfluences,
                    format!("takes N (at least 1) or all, got {n:?}"),
                )),
                Ok(n) => Ok(Influences(Some(n))),
            },
        }
    }
}

impl Axes {
    /// The file's axes for these settings: `--root-motion unreal` implies
    /// centimetres.
    pub fn new(up: Up, world_up: Up, units: Units, root_motion: RootMotion) -> Axes {
        Axes {
            up,
            world_up,
            units: match root_motion {
                RootMotion::Unreal => Units::Centimetres,
                _ => units,
            },
        }
    }

    /// The world up direction root motion splits along, when asked for.
    pub fn root_motion(&self, root_motion: RootMotion) -> Option<Vector3<f64>> {
        (root_motion != RootMotion::None).then(|| self.world_up_vector())
    }
}

/// One prepared clip (or the one posed frame) to put on the avatar.
#[derive(Debug, Clone)]
pub struct Take<'a> {
    /// Animation name.
    pub name: String,
    /// Output frame rate.
    pub fps: f64,
    /// Time of each frame from the animation start, seconds.
    pub times: Vec<f64>,
    /// The frames.
    pub batch: &'a Batch,
}

/// What [`assemble`] built.
#[derive(Debug, Clone)]
pub struct Assembled {
    /// The avatar, with its pose or clips.
    pub avatar: Avatar,
    /// Animations with their frame counts.
    pub animations: Vec<(String, usize)>,
    /// With [`SkeletonMode::Fixed`]: the largest vertex error (m).
    pub fixed_skeleton_error: Option<f64>,
    /// Things the user should know.
    pub warnings: Vec<String>,
}

/// Coefficients of frame `f` of a batch (length S).
pub fn frame_coeffs(b: &Batch, f: usize, s: usize) -> Vec<f64> {
    match &b.coeffs {
        Coeffs::Constant(c) => c.clone(),
        Coeffs::PerFrame(c) => c[f * s..(f + 1) * s].to_vec(),
    }
}

/// Build the avatar for `takes`: animated (one clip per take) when
/// `animate`, else posed in the first frame of the first take when `posed`,
/// else at rest. The first frame's shape and expression are baked into the
/// bind pose; DMPL, and expression that an animation varies, become morph
/// weights.
pub fn assemble(
    model: &BodyModel,
    mut opts: AvatarOptions,
    takes: &[Take],
    animate: bool,
    posed: bool,
    skeleton: SkeletonMode,
) -> Result<Assembled> {
    let sdim = model.n_shape_total();
    let k = model.n_joints();
    let mut warnings = Vec::new();
    let first = takes
        .first()
        .ok_or_else(|| Error::setting(Setting::Motion, "nothing to export"))?;
    let mut bind = frame_coeffs(first.batch, 0, sdim);
    let zero = |bind: &mut Vec<f64>, kind: ShapeKind| {
        if let Some(r) = model.range(kind) {
            bind[r.start..r.start + r.len]
                .iter_mut()
                .for_each(|x| *x = 0.0);
        }
    };
    zero(&mut bind, ShapeKind::Dmpl);
    let varies = |kind: ShapeKind, bind: &[f64]| {
        model.range(kind).is_some_and(|r| {
            takes.iter().any(|t| {
                (0..t.batch.n_frames).any(|f| {
                    let c = frame_coeffs(t.batch, f, sdim);
                    c[r.start..r.start + r.len] != bind[r.start..r.start + r.len]
                })
            })
        })
    };
    if varies(ShapeKind::Expression, &bind) {
        zero(&mut bind, ShapeKind::Expression);
        opts.expression_morphs = true;
    }
    if let Some(r) = model.range(ShapeKind::Shape) {
        let differs = takes.iter().skip(1).any(|t| {
            frame_coeffs(t.batch, 0, sdim)[r.start..r.start + r.len]
                != bind[r.start..r.start + r.len]
        });
        if differs {
            warnings.push(
                "the clips have different betas: the first clip's shape is baked into the avatar"
                    .into(),
            );
        }
    }
    opts.bind_coeffs = bind.clone();

    let b0 = first.batch;
    let c0 = frame_coeffs(b0, 0, sdim);
    let pose = (posed && !animate).then(|| FrameInput {
        rotations: &b0.rotations[..k],
        trans: b0.trans[0],
        coeffs: &c0,
    });
    let mut avatar = build_avatar(model, &opts, pose)?;

    let mut fixed_err: Option<f64> = None;
    let mut animations = Vec::new();
    if animate {
        let rig = RigFrames::new(model, &avatar, &bind);
        let mut clips = Vec::new();
        for t in takes {
            let b = t.batch;
            // Shape differences between clips are baked away: use the bind shape.
            let frames = (0..b.n_frames)
                .map(|f| {
                    let mut c = frame_coeffs(b, f, sdim);
                    if let Some(r) = model.range(ShapeKind::Shape) {
                        c[r.start..r.start + r.len]
                            .copy_from_slice(&bind[r.start..r.start + r.len]);
                    }
                    rig.state_with(&b.rotations[f * k..(f + 1) * k], b.trans[f], &c, skeleton)
                })
                .collect::<Result<Vec<_>>>()?;
            if skeleton == SkeletonMode::Fixed {
                let e = fixed_skeleton_error(model, b, &avatar.skeleton.bind_joints);
                fixed_err = Some(fixed_err.unwrap_or(0.0).max(e));
            }
            animations.push((t.name.clone(), frames.len()));
            clips.push(AnimClip {
                name: t.name.clone(),
                fps: t.fps,
                times: t.times.clone(),
                frames,
                skeleton,
            });
        }
        avatar.clips = clips;
    }
    Ok(Assembled {
        avatar,
        animations,
        fixed_skeleton_error: fixed_err,
        warnings,
    })
}

/// Largest coordinate difference between the exact forward pass and the one
/// with the skeleton fixed at `bind_joints`, chunk by chunk.
fn fixed_skeleton_error(model: &BodyModel, b: &Batch, bind_joints: &[Vector3<f64>]) -> f64 {
    let mut e = 0.0f64;
    crate::eval::for_each_chunk(b, crate::eval::CHUNK, |chunk| {
        let exact = crate::eval::evaluate(model, &chunk);
        let fixed = crate::eval::evaluate_with_joints(model, &chunk, Some(bind_joints));
        for (a, b) in exact.vertices.iter().zip(&fixed.vertices) {
            e = e.max((a - b).abs());
        }
    });
    e
}
