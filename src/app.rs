//! The commands as library calls: settings in, a report out. `main` only
//! parses arguments into these settings and prints the report.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::eval::{evaluate, Posed};
use crate::export::mesh::{write_obj, write_ply, MeshFrame};
use crate::model::{self, BodyModel, ModelInfo};
use crate::motion::{self, FrameRange};
use crate::pose::{prepare, HandMean, PoseArray, PoseInput};

/// The bundled free model (MakeHuman, CC0), used when no model is given.
pub fn default_model_path() -> PathBuf {
    let rel = Path::new("samples").join("makehuman.npz");
    if rel.exists() {
        return rel;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// Load `path` (or the bundled sample) and append DMPL components.
pub fn load_model(path: Option<&Path>, dmpl: Option<&Path>) -> Result<BodyModel> {
    let path = path
        .map(Path::to_path_buf)
        .unwrap_or_else(default_model_path);
    if !path.exists() {
        return Err(Error::io(
            &path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such model file"),
        ));
    }
    let m = model::load(&path)?;
    match dmpl {
        Some(d) => model::add_dmpl(m, d),
        None => Ok(m),
    }
}

/// `bodyport info`.
pub fn info(path: Option<&Path>, dmpl: Option<&Path>) -> Result<ModelInfo> {
    Ok(ModelInfo::of(&load_model(path, dmpl)?))
}

/// Settings of `bodyport pose`.
#[derive(Debug, Clone, Default)]
pub struct PoseSettings {
    /// Model file; `None` uses the bundled sample.
    pub model: Option<PathBuf>,
    /// DMPL file to append.
    pub dmpl: Option<PathBuf>,
    /// β.
    pub betas: Option<Vec<f64>>,
    /// ψ.
    pub expression: Option<Vec<f64>>,
    /// DMPL coefficients.
    pub dmpl_coeffs: Option<Vec<f64>>,
    /// Translation.
    pub trans: Option<[f64; 3]>,
    /// Pose `.npy`.
    pub pose: Option<PathBuf>,
    /// Motion clip.
    pub motion: Option<PathBuf>,
    /// Output frame selection.
    pub frames: Option<FrameRange>,
    /// Output frame rate.
    pub fps: Option<f64>,
    /// Hand mean convention.
    pub hand_mean: HandMean,
    /// Output: `.npy`, `.obj`, `.ply` or a folder.
    pub output: PathBuf,
    /// Optional joints `.npy`.
    pub joints: Option<PathBuf>,
}

/// What `bodyport pose` did.
#[derive(Debug, Clone)]
pub struct PoseReport {
    /// Frames evaluated.
    pub frames: usize,
    /// Vertices per frame.
    pub vertices: usize,
    /// Files written.
    pub written: Vec<PathBuf>,
    /// Warnings for the user.
    pub warnings: Vec<String>,
}

enum OutKind {
    Npy,
    Obj,
    Ply,
    Folder,
}

fn out_kind(path: &Path) -> Result<OutKind> {
    let s = path.to_string_lossy();
    if s.ends_with('/') || path.is_dir() {
        return Ok(OutKind::Folder);
    }
    match model::extension(path).as_str() {
        "npy" => Ok(OutKind::Npy),
        "obj" => Ok(OutKind::Obj),
        "ply" => Ok(OutKind::Ply),
        "" => Ok(OutKind::Folder),
        e => Err(Error::Usage(format!(
            "{}: output must be .npy, .obj, .ply or a folder, not '.{e}'",
            path.display()
        ))),
    }
}

/// Read the inputs, evaluate and return the model and frames (no output).
pub fn pose_frames(s: &PoseSettings) -> Result<(BodyModel, Posed, Vec<String>)> {
    let model = load_model(s.model.as_deref(), s.dmpl.as_deref())?;
    let mut input = PoseInput {
        betas: s.betas.clone(),
        expression: s.expression.clone(),
        dmpl: s.dmpl_coeffs.clone(),
        trans: s.trans,
        hand_mean: s.hand_mean,
        ..Default::default()
    };
    let mut warnings = Vec::new();
    if let Some(p) = &s.pose {
        let a = model::npy::read_npy(p)?;
        let data = match a.data {
            model::ArrayData::Float(v) => v,
            model::ArrayData::Int(v) => v.into_iter().map(|x| x as f64).collect(),
            model::ArrayData::Text(_) => {
                return Err(Error::bad(p, "pose", "a float array", "a text array"))
            }
        };
        let mut pa = PoseArray::from_array(p, &a.shape, data)?;
        if let Some(r) = s.frames {
            pa = select_pose_frames(pa, r)?;
        }
        if s.fps.is_some() {
            return Err(Error::Usage(
                "--fps applies to --motion clips (a pose file has no frame rate)".into(),
            ));
        }
        input.pose = Some(pa);
    } else if let Some(m) = &s.motion {
        let clip = motion::read_clip(m)?;
        let sampled = motion::sample(&clip, s.frames.unwrap_or_default(), s.fps)?;
        warnings.extend(sampled.warnings.iter().cloned());
        input.motion = Some(sampled);
    } else if s.frames.is_some() || s.fps.is_some() {
        return Err(Error::Usage(
            "--frames and --fps need --motion or --pose".into(),
        ));
    }
    let prepared = prepare(&model, &input)?;
    warnings.extend(prepared.warnings);
    let posed = evaluate(&model, &prepared.batch);
    Ok((model, posed, warnings))
}

fn select_pose_frames(p: PoseArray, r: FrameRange) -> Result<PoseArray> {
    let idx = r.indices(p.n_frames);
    if idx.is_empty() {
        return Err(Error::Usage(format!(
            "{}: --frames selects no frame of the {} in the pose file",
            p.source.display(),
            p.n_frames
        )));
    }
    let w = p.n_joints * 3;
    let axis_angle = idx
        .iter()
        .flat_map(|&i| p.axis_angle[i * w..(i + 1) * w].iter().copied())
        .collect();
    Ok(PoseArray {
        n_frames: idx.len(),
        axis_angle,
        ..p
    })
}

/// `bodyport pose`.
pub fn pose(s: &PoseSettings) -> Result<PoseReport> {
    let kind = out_kind(&s.output)?;
    if let Some(j) = &s.joints {
        if model::extension(j) != "npy" {
            return Err(Error::Usage(format!(
                "{}: --joints must be a .npy file",
                j.display()
            )));
        }
    }
    let (model, posed, warnings) = pose_frames(s)?;
    let v = model.n_verts();
    let k = model.n_joints();
    let f = posed.n_frames;
    let frame = |i: usize| MeshFrame {
        vertices: &posed.vertices[i * 3 * v..(i + 1) * 3 * v],
        faces: &model.faces,
        uvs: model.uvs.as_ref(),
    };
    let mut written = Vec::new();
    match kind {
        OutKind::Npy => {
            let data: Vec<f32> = posed.vertices.iter().map(|&x| x as f32).collect();
            model::npy::write_npy_f32(&s.output, &[f, v, 3], &data)?;
            written.push(s.output.clone());
        }
        OutKind::Obj | OutKind::Ply => {
            if f != 1 {
                return Err(Error::Usage(format!(
                    "{}: {f} frames do not fit one mesh file; write .npy or a folder, or pick one with --frames N:N+1",
                    s.output.display()
                )));
            }
            if matches!(kind, OutKind::Obj) {
                write_obj(&s.output, &frame(0))?;
            } else {
                write_ply(&s.output, &frame(0))?;
            }
            written.push(s.output.clone());
        }
        OutKind::Folder => {
            written.extend(write_folder(&s.output, f, frame)?);
        }
    }
    if let Some(j) = &s.joints {
        let data: Vec<f32> = posed.joints.iter().map(|&x| x as f32).collect();
        model::npy::write_npy_f32(j, &[f, k, 3], &data)?;
        written.push(j.clone());
    }
    Ok(PoseReport {
        frames: f,
        vertices: v,
        written,
        warnings,
    })
}

/// One OBJ per frame, written into a temporary folder that is renamed into
/// place at the end, so a failure leaves nothing behind.
fn write_folder<'a>(
    dir: &Path,
    n: usize,
    frame: impl Fn(usize) -> MeshFrame<'a>,
) -> Result<Vec<PathBuf>> {
    if dir.exists() {
        let non_empty = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .next()
            .is_some();
        if non_empty {
            return Err(Error::Usage(format!(
                "{}: output folder exists and is not empty",
                dir.display()
            )));
        }
    }
    let name = dir
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "frames".into());
    let tmp = dir.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let result = (|| {
        for i in 0..n {
            write_obj(&tmp.join(format!("frame_{i:05}.obj")), &frame(i))?;
        }
        if dir.exists() {
            std::fs::remove_dir(dir).map_err(|e| Error::io(dir, e))?;
        }
        std::fs::rename(&tmp, dir).map_err(|e| Error::io(dir, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result?;
    Ok((0..n)
        .map(|i| dir.join(format!("frame_{i:05}.obj")))
        .collect())
}

/// Settings of `bodyport export`.
#[derive(Debug, Clone, Default)]
pub struct ExportSettings {
    /// Model, DMPL, shape, pose and clip inputs, as for `pose` (its
    /// `output`, `joints` and `fps` are unused; `frames` picks nothing).
    pub input: PoseSettings,
    /// The frame of the pose file or clip to pose the avatar in.
    pub frame: Option<usize>,
    /// Avatar options (bind coefficients are filled in from the input).
    pub avatar: crate::rig::AvatarOptions,
    /// Output `.glb` or `.gltf`.
    pub output: PathBuf,
}

/// What `bodyport export` did.
#[derive(Debug, Clone)]
pub struct ExportReport {
    /// The glTF writer's report.
    pub gltf: crate::export::gltf::GltfReport,
    /// Largest weight fraction removed from one vertex by `--max-influences`.
    pub max_dropped_weight: f64,
    /// Influences the model has at most.
    pub model_max_influences: usize,
    /// Seconds spent building and writing (excluding loading the model).
    pub seconds: f64,
    /// Warnings.
    pub warnings: Vec<String>,
}

/// `bodyport export`.
pub fn export(s: &ExportSettings) -> Result<ExportReport> {
    let model = load_model(s.input.model.as_deref(), s.input.dmpl.as_deref())?;
    let t0 = std::time::Instant::now();
    let i = &s.input;
    let mut input = PoseInput {
        betas: i.betas.clone(),
        expression: i.expression.clone(),
        dmpl: i.dmpl_coeffs.clone(),
        trans: i.trans,
        hand_mean: i.hand_mean,
        ..Default::default()
    };
    let mut warnings = Vec::new();
    if let Some(p) = &i.pose {
        let a = model::npy::read_npy(p)?;
        let data = match a.data {
            model::ArrayData::Float(v) => v,
            model::ArrayData::Int(v) => v.into_iter().map(|x| x as f64).collect(),
            model::ArrayData::Text(_) => return Err(Error::bad(p, "pose", "a float array", "a text array")),
        };
        let pa = PoseArray::from_array(p, &a.shape, data)?;
        let f = s.frame.unwrap_or(0);
        if f >= pa.n_frames {
            return Err(Error::Usage(format!(
                "--frame {f}: {} has {} frame(s)",
                p.display(),
                pa.n_frames
            )));
        }
        input.pose = Some(select_pose_frames(pa, FrameRange { start: Some(f), end: Some(f + 1), step: None })?);
    } else if let Some(m) = &i.motion {
        let clip = motion::read_clip(m)?;
        let f = s.frame.unwrap_or(0);
        let sampled = motion::sample(&clip, FrameRange { start: Some(f), end: Some(f + 1), step: None }, i.fps)?;
        warnings.extend(sampled.warnings.iter().cloned());
        input.motion = Some(sampled);
    } else if s.frame.is_some() {
        return Err(Error::Usage("--frame needs --pose or --motion".into()));
    }
    let posed = input.pose.is_some() || input.motion.is_some() || input.trans.is_some() || input.dmpl.is_some();
    let prepared = prepare(&model, &input)?;
    warnings.extend(prepared.warnings);
    let b = &prepared.batch;
    let sdim = model.n_shape_total();
    let coeffs: Vec<f64> = match &b.coeffs {
        crate::eval::Coeffs::Constant(c) => c.clone(),
        crate::eval::Coeffs::PerFrame(c) => c[..sdim].to_vec(),
    };
    let mut bind = coeffs.clone();
    if let Some(r) = model.range(model::ShapeKind::Dmpl) {
        bind[r.start..r.start + r.len].iter_mut().for_each(|x| *x = 0.0);
    }
    let mut opts = s.avatar.clone();
    opts.bind_coeffs = bind;
    let k = model.n_joints();
    let pose = posed.then(|| (&b.rotations[..k], b.trans[0], coeffs.as_slice()));
    let avatar = crate::rig::build_avatar(&model, &opts, pose)?;
    let report = crate::export::gltf::write(&avatar, &s.output)?;
    Ok(ExportReport {
        gltf: report,
        max_dropped_weight: avatar.skin.max_dropped_weight,
        model_max_influences: avatar.skin.model_max_influences,
        seconds: t0.elapsed().as_secs_f64(),
        warnings,
    })
}
