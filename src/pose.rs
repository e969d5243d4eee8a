//! From user input (betas, a pose file, a motion clip) to a checked
//! [`Batch`] for the forward pass. Every rule about which input wins and how
//! a clip's joints map onto a model's joints lives here.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::error::{Error, Result, Setting};
use crate::eval::{rodrigues, Batch, Coeffs};
use crate::model::{BodyModel, Family, ShapeKind};
use crate::motion::Sampled;

/// Whether to add the model's mean hand pose to the finger joints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum HandMean {
    /// Use rotations as given (AMASS, `.smpl`, smplx `flat_hand_mean=True`).
    #[value(name = "none")]
    #[default]
    None,
    /// Add the model's `hands_mean` (smplx `flat_hand_mean=False` inputs).
    #[value(name = "model")]
    Model,
}

/// Axis-angle poses read from a file: F frames of J joints.
#[derive(Debug, Clone)]
pub struct PoseArray {
    /// Where they came from, for messages.
    pub source: PathBuf,
    /// Frames F.
    pub n_frames: usize,
    /// Joints per frame J.
    pub n_joints: usize,
    /// (F, J, 3) row-major.
    pub axis_angle: Vec<f64>,
}

impl PoseArray {
    /// Interpret an array of shape (3J,), (F, 3J) or (F, J, 3).
    pub fn from_array(path: &Path, shape: &[usize], data: Vec<f64>) -> Result<PoseArray> {
        let expected = "axis-angle poses shaped (3K,), (F, 3K) or (F, K, 3)";
        let (f, j) = match *shape {
            [w] if w % 3 == 0 => (1, w / 3),
            [f, w] if w % 3 == 0 => (f, w / 3),
            [f, j, 3] => (f, j),
            _ => {
                return Err(Error::bad(
                    path,
                    "pose",
                    expected,
                    format!("shape {}", crate::model::arrays::shape_str(shape)),
                ))
            }
        };
        if f == 0 || j == 0 {
            return Err(Error::bad(
                path,
                "pose",
                "at least one frame and one joint",
                "an empty array",
            ));
        }
        check_finite(path, "pose", &data)?;
        Ok(PoseArray {
            source: path.to_path_buf(),
            n_frames: f,
            n_joints: j,
            axis_angle: data,
        })
    }
}

/// The inputs shared by `pose`, `bake` and `export`, as the command line
/// gives them: the one struct from the arguments to [`prepare`].
#[derive(Debug, Clone, Default, clap::Args)]
pub struct Inputs {
    /// Model file (.pkl or .npz); the bundled sample when omitted.
    pub model: Option<PathBuf>,
    /// Shape coefficients β, comma-separated (missing ones are 0).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub betas: Option<Vec<f64>>,
    /// Expression coefficients ψ (SMPL-X).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub expression: Option<Vec<f64>>,
    /// DMPL components (dmpls.npz with `eigvec`) to append to the model.
    #[arg(long)]
    pub dmpl: Option<PathBuf>,
    /// DMPL coefficients (needs --dmpl).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub dmpl_coeffs: Option<Vec<f64>>,
    /// Root translation X,Y,Z in metres.
    #[arg(long, allow_hyphen_values = true)]
    pub trans: Option<Trans>,
    /// Axis-angle poses (.npy shaped (3K,), (F, 3K) or (F, K, 3)).
    #[arg(long, conflicts_with = "motion")]
    pub pose: Option<PathBuf>,
    /// Motion clip (AMASS .npz or Meshcapade .smpl); `export` takes several,
    /// or a folder of clips.
    #[arg(long)]
    pub motion: Vec<PathBuf>,
    /// Output frame rate: resample the clip.
    #[arg(long, allow_hyphen_values = true)]
    pub fps: Option<crate::motion::Fps>,
    /// Output frames A:B[:STEP] (after resampling).
    #[arg(long)]
    pub frames: Option<crate::motion::FrameRange>,
    /// Add the model's mean hand pose (for smplx flat_hand_mean=False inputs).
    #[arg(long, value_enum, default_value = "none")]
    pub hand_mean: HandMean,
    /// Left-hand PCA coefficients (smplx use_pca); replace the left fingers' rotations.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub left_hand_pca: Option<Vec<f64>>,
    /// Right-hand PCA coefficients (MANO: the hand's coefficients).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub right_hand_pca: Option<Vec<f64>>,
}

impl Inputs {
    /// The hand PCA coefficients given, per side.
    fn hand_pca(&self) -> Vec<(crate::model::HandSide, &[f64])> {
        use crate::model::HandSide;
        [
            (HandSide::Left, self.left_hand_pca.as_deref()),
            (HandSide::Right, self.right_hand_pca.as_deref()),
        ]
        .into_iter()
        .filter_map(|(side, c)| c.map(|c| (side, c)))
        .collect()
    }
}

/// A root translation `X,Y,Z` in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trans(pub [f64; 3]);

impl std::str::FromStr for Trans {
    type Err = Error;
    fn from_str(s: &str) -> Result<Trans> {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| Error::setting(Setting::Trans, format!("'{s}' is not X,Y,Z in metres")))?;
        match v[..] {
            [x, y, z] => Ok(Trans([x, y, z])),
            _ => Err(Error::setting(
                Setting::Trans,
                format!("takes X,Y,Z, got {} values", v.len()),
            )),
        }
    }
}

/// Where the rotations of the frames come from.
#[derive(Debug, Clone, Copy)]
pub enum Source<'a> {
    /// One frame in the rest pose.
    Rest,
    /// Poses read from a file.
    Pose(&'a PoseArray),
    /// A sampled motion clip.
    Clip(&'a Sampled),
}

/// A batch plus what the user should be told about it.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The frames to evaluate.
    pub batch: Batch,
    /// Warnings (truncated betas, ignored DMPL coefficients, ...).
    pub warnings: Vec<String>,
}

/// The command-line form of [`crate::model::limits::check_input`]: finite
/// and within ±[`crate::model::limits::MAX_INPUT`], naming the setting.
fn check_setting_finite(setting: Setting, v: &[f64]) -> Result<()> {
    use crate::model::limits::MAX_INPUT;
    match v
        .iter()
        .position(|x| !(x.is_finite() && x.abs() <= MAX_INPUT))
    {
        Some(i) => Err(Error::setting(
            setting,
            format!(
                "value {i} is {}; expected finite numbers within ±{MAX_INPUT:e}",
                v[i]
            ),
        )),
        None => Ok(()),
    }
}

fn check_finite(path: &Path, key: &str, v: &[f64]) -> Result<()> {
    crate::model::limits::check_input(path, key, v) // harden: finite and in range
}

/// For each model joint, the source joint that drives it (`None`: rest).
/// Equal counts map one to one. Clips (`subsets`) may also use the
/// documented subsets: an SMPL-H or SMPL-X clip on SMPL (body joints 0–21,
/// SMPL's two hand joints at rest), SMPL-X on SMPL-H (body and fingers;
/// jaw and eyes dropped) and SMPL-H on SMPL-X (jaw and eyes at rest).
/// Pose files are made for one model and must match it exactly.
pub fn joint_map(
    source_joints: usize,
    model: &BodyModel,
    source: &Path,
    key: &str,
    subsets: bool,
) -> Result<Vec<Option<usize>>> {
    let k = model.n_joints();
    let body = |n: usize| (0..n).map(Some);
    let map: Vec<Option<usize>> = match (source_joints, model.family) {
        (j, _) if j == k => (0..k).map(Some).collect(),
        _ if !subsets => {
            return Err(Error::bad(
                source,
                key,
                format!(
                    "{} values per frame ({k} joints × 3) for this {} model",
                    3 * k,
                    model.family.name()
                ),
                format!("{} values ({source_joints} joints)", 3 * source_joints),
            ))
        }
        (52 | 55, Family::Smpl) => body(22).chain([None, None]).collect(),
        (55, Family::SmplH) => body(22).chain((25..55).map(Some)).collect(),
        (52, Family::SmplX) => body(22)
            .chain([None, None, None])
            .chain((22..52).map(Some))
            .collect(),
        _ => {
            return Err(Error::bad(
                source,
                key,
                format!(
                    "{} values per frame ({k} joints × 3) for this {} model (or an SMPL-H/SMPL-X pose on a smaller body model)",
                    3 * k,
                    model.family.name()
                ),
                format!("{} values ({source_joints} joints)", 3 * source_joints),
            ))
        }
    };
    Ok(map)
}

/// Place `values` into the model's `kind` range of a coefficient row.
fn put(
    row: &mut [f64],
    model: &BodyModel,
    kind: ShapeKind,
    values: &[f64],
    what: &str,
    strict: bool,
    warnings: &mut Vec<String>,
) -> Result<()> {
    let range = model.range(kind);
    let n = range.map_or(0, |r| r.len);
    if values.len() > n {
        let extra_nonzero = values[n..].iter().any(|&x| x != 0.0);
        if strict && extra_nonzero {
            let setting = match kind {
                ShapeKind::Shape => Setting::Betas,
                ShapeKind::Expression => Setting::Expression,
                ShapeKind::Dmpl => Setting::DmplCoeffs,
            };
            return Err(Error::setting(
                setting,
                format!("{} values given, but the model has {n}", values.len()),
            ));
        }
        if extra_nonzero {
            warnings.push(format!(
                "{what}: using the first {n} of {} values (the model has {n})",
                values.len()
            ));
        }
    }
    if let Some(r) = range {
        let m = values.len().min(n);
        row[r.start..r.start + m].copy_from_slice(&values[..m]);
    }
    Ok(())
}

/// Build the batch for `input` on `model`, with rotations from `source`.
pub fn prepare(model: &BodyModel, input: &Inputs, source: Source) -> Result<Prepared> {
    let mut warnings = Vec::new();
    let k = model.n_joints();
    let s = model.n_shape_total();
    for (setting, v) in [
        (Setting::Betas, &input.betas),
        (Setting::Expression, &input.expression),
        (Setting::DmplCoeffs, &input.dmpl_coeffs),
    ] {
        if let Some(v) = v {
            check_setting_finite(setting, v)?;
        }
    }
    if let Some(t) = &input.trans {
        check_setting_finite(Setting::Trans, &t.0)?;
    }
    if input.dmpl_coeffs.is_some() && model.range(ShapeKind::Dmpl).is_none() {
        return Err(Error::setting(
            Setting::DmplCoeffs,
            "needs a model with DMPL components (pass --dmpl DMPL.npz)",
        ));
    }
    if input.expression.is_some() && model.range(ShapeKind::Expression).is_none() {
        return Err(Error::setting(
            Setting::Expression,
            format!("this {} model has no expression space", model.family.name()),
        ));
    }

    if input.hand_mean == HandMean::Model && model.hands.is_empty() {
        return Err(Error::setting(
            Setting::HandMean,
            format!(
                "{} has no hands_mean (AMASS model.npz files have none; their clips need no mean)",
                model.source().display()
            ),
        ));
    }
    let mean = hand_mean_offsets(model, input.hand_mean);
    let pca = hand_pca_rotations(model, &input.hand_pca())?;
    let (pose, motion) = match source {
        Source::Rest => (None, None),
        Source::Pose(p) => (Some(p), None),
        Source::Clip(m) => (None, Some(m)),
    };

    // Rotations.
    let (n_frames, rotations) = if let Some(p) = pose {
        let map = joint_map(p.n_joints, model, &p.source, "pose", false)?;
        let mut rots = Vec::with_capacity(p.n_frames * k);
        for f in 0..p.n_frames {
            for (jk, src) in map.iter().enumerate() {
                let mut r = [0.0; 3];
                if let Some(h) = pca[jk] {
                    r = h;
                } else if let Some(j) = src {
                    let o = (f * p.n_joints + j) * 3;
                    r.copy_from_slice(&p.axis_angle[o..o + 3]);
                }
                add(&mut r, &mean[jk]);
                rots.push(rodrigues(r));
            }
        }
        (p.n_frames, rots)
    } else if let Some(m) = motion {
        let map = joint_map(m.n_joints, model, &m.source, "poses", true)?;
        let f = m.times.len();
        let mut rots = Vec::with_capacity(f * k);
        for fr in 0..f {
            for (jk, src) in map.iter().enumerate() {
                let q = src.map(|j| m.rotations[fr * m.n_joints + j]);
                rots.push(match (q, mean[jk], pca[jk]) {
                    (_, h, Some(p)) => {
                        let mut r = p;
                        add(&mut r, &h);
                        rodrigues(r)
                    }
                    (Some(q), None, None) => q.to_rotation_matrix().into_inner(),
                    (q, Some(h), None) => {
                        let mut r = q.map_or([0.0; 3], quat_to_axis_angle);
                        add(&mut r, &Some(h));
                        rodrigues(r)
                    }
                    (None, None, None) => Matrix3::identity(),
                });
            }
        }
        (f, rots)
    } else {
        let rots = (0..k)
            .map(|jk| {
                let mut r = pca[jk].unwrap_or([0.0; 3]);
                add(&mut r, &mean[jk]);
                rodrigues(r)
            })
            .collect();
        (1, rots)
    };
    if n_frames == 0 {
        return Err(Error::setting(Setting::Frames, "no frames to evaluate"));
    }

    // Translation.
    let trans: Vec<[f64; 3]> = match (&input.trans, motion) {
        (Some(t), _) => vec![t.0; n_frames],
        (None, Some(m)) => m
            .trans
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
        (None, None) => vec![[0.0; 3]; n_frames],
    };

    // Coefficients: constant unless the clip carries per-frame DMPL or
    // expression values that the model can use.
    let mut base = vec![0.0; s];
    let betas = input
        .betas
        .as_deref()
        .or(motion.map(|m| m.betas.as_slice()));
    if let Some(b) = betas {
        put(
            &mut base,
            model,
            ShapeKind::Shape,
            b,
            if input.betas.is_some() {
                "--betas"
            } else {
                "clip betas"
            },
            input.betas.is_some(),
            &mut warnings,
        )?;
    }
    if let Some(e) = &input.expression {
        put(
            &mut base,
            model,
            ShapeKind::Expression,
            e,
            "--expression",
            true,
            &mut warnings,
        )?;
    }
    if let Some(d) = &input.dmpl_coeffs {
        put(
            &mut base,
            model,
            ShapeKind::Dmpl,
            d,
            "--dmpl-coeffs",
            true,
            &mut warnings,
        )?;
    }
    let mut per_frame: Vec<(ShapeKind, usize, &[f64], &str)> = Vec::new();
    if let Some(m) = motion {
        if let Some((d, vals)) = &m.dmpls {
            if input.dmpl_coeffs.is_none() {
                if model.range(ShapeKind::Dmpl).is_some() {
                    per_frame.push((ShapeKind::Dmpl, *d, vals, "clip dmpls"));
                } else if vals.iter().any(|&x| x != 0.0) {
                    warnings.push(
                        "the clip has DMPL coefficients but the model has no DMPL basis: pass --dmpl DMPL.npz to use them".into(),
                    );
                }
            }
        }
        if let Some((e, vals)) = &m.expression {
            if input.expression.is_none() && model.range(ShapeKind::Expression).is_some() {
                per_frame.push((ShapeKind::Expression, *e, vals, "clip expression"));
            }
        }
        if let Some((n, vals)) = &m.betas_per_frame {
            if input.betas.is_none() && model.range(ShapeKind::Shape).is_some() {
                per_frame.push((ShapeKind::Shape, *n, vals, "clip betas"));
            }
        }
    }
    let coeffs = if per_frame.is_empty() {
        Coeffs::Constant(base)
    } else {
        let mut all = Vec::with_capacity(n_frames * s);
        for f in 0..n_frames {
            let mut row = base.clone();
            for (kind, width, vals, what) in &per_frame {
                put(
                    &mut row,
                    model,
                    *kind,
                    &vals[f * width..(f + 1) * width],
                    what,
                    false,
                    &mut warnings,
                )?;
            }
            all.extend_from_slice(&row);
        }
        warnings.sort();
        warnings.dedup();
        Coeffs::PerFrame(all)
    };

    Ok(Prepared {
        batch: Batch {
            n_frames,
            rotations,
            trans,
            coeffs,
        },
        warnings,
    })
}

fn add(r: &mut [f64; 3], h: &Option<[f64; 3]>) {
    if let Some(h) = h {
        for c in 0..3 {
            r[c] += h[c];
        }
    }
}

/// Per model joint, the finger rotation given by hand PCA coefficients:
/// `coeffs · components[..n]` (smplx `use_pca`).
fn hand_pca_rotations(
    model: &BodyModel,
    pca: &[(crate::model::HandSide, &[f64])],
) -> Result<Vec<Option<[f64; 3]>>> {
    let mut out = vec![None; model.n_joints()];
    for (side, coeffs) in pca {
        let h = model
            .hands
            .iter()
            .find(|h| h.side == *side)
            .ok_or_else(|| {
                Error::setting(
                    Setting::HandPca,
                    format!(
                        "{} has no {side:?} hand PCA (hands_components)",
                        model.source().display()
                    ),
                )
            })?;
        if coeffs.len() > h.n_components() {
            return Err(Error::setting(
                Setting::HandPca,
                format!(
                    "{} coefficients for {} components",
                    coeffs.len(),
                    h.n_components()
                ),
            ));
        }
        check_setting_finite(Setting::HandPca, coeffs)?;
        let mut full = [0.0; 45];
        for (c, &w) in coeffs.iter().enumerate() {
            for (e, x) in full.iter_mut().enumerate() {
                *x += w * h.components[c * 45 + e];
            }
        }
        for i in 0..15 {
            out[h.first_joint + i] = Some([full[3 * i], full[3 * i + 1], full[3 * i + 2]]);
        }
    }
    Ok(out)
}

/// Per model joint, the axis-angle mean to add (finger joints only).
fn hand_mean_offsets(model: &BodyModel, mode: HandMean) -> Vec<Option<[f64; 3]>> {
    let mut out = vec![None; model.n_joints()];
    if mode == HandMean::Model {
        for h in &model.hands {
            for i in 0..15 {
                out[h.first_joint + i] =
                    Some([h.mean[3 * i], h.mean[3 * i + 1], h.mean[3 * i + 2]]);
            }
        }
    }
    out
}

/// Rotation vector of a unit quaternion (angle in [0, π]).
pub fn quat_to_axis_angle(q: UnitQuaternion<f64>) -> [f64; 3] {
    let v: Vector3<f64> = q.scaled_axis();
    [v.x, v.y, v.z]
}
