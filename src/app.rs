//! The commands as library calls: settings in, a report out. `main` only
//! parses arguments into these settings and prints the report.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::eval::Coeffs;
use crate::eval::{evaluate, Posed};
use crate::export::mesh::{write_obj, write_ply, MeshFrame};
use crate::model::ShapeKind;
use crate::model::{self, BodyModel, ModelInfo};
use crate::motion::{self, FrameRange};
use crate::pose::{prepare, HandMean, PoseArray, PoseInput};
use crate::rig::{build_avatar, AnimClip, AvatarOptions, FrameInput, RigFrames, SkeletonMode};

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
    /// Hand PCA coefficients per side.
    pub hand_pca: Vec<(model::HandSide, Vec<f64>)>,
    /// Output: `.npy`, `.obj`, `.ply` or a folder.
    pub output: PathBuf,
    /// Optional joints `.npy`.
    pub joints: Option<PathBuf>,
}

impl PoseSettings {
    /// The shape, translation and hand inputs, without poses or clips.
    pub fn base_input(&self) -> PoseInput {
        PoseInput {
            betas: self.betas.clone(),
            expression: self.expression.clone(),
            dmpl: self.dmpl_coeffs.clone(),
            trans: self.trans,
            hand_mean: self.hand_mean,
            hand_pca: self.hand_pca.clone(),
            ..Default::default()
        }
    }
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
    let f = evaluate_input(s)?;
    Ok((f.model, f.posed, f.warnings))
}

/// Evaluated frames with what produced them.
pub struct Evaluated {
    /// The model.
    pub model: BodyModel,
    /// The frames.
    pub posed: Posed,
    /// Warnings for the user.
    pub warnings: Vec<String>,
    /// Output frame rate, when the frames come from a clip.
    pub fps: Option<f64>,
    /// Shape-basis coefficients of the first frame.
    pub first_coeffs: Vec<f64>,
}

/// [`pose_frames`] with the frame rate and coefficients kept.
pub fn evaluate_input(s: &PoseSettings) -> Result<Evaluated> {
    let model = load_model(s.model.as_deref(), s.dmpl.as_deref())?;
    let mut input = s.base_input();
    let mut warnings = Vec::new();
    if let Some(p) = &s.pose {
        let mut pa = read_pose_file(p)?;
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
    let fps = input.motion.as_ref().map(|m| m.fps);
    let prepared = prepare(&model, &input)?;
    warnings.extend(prepared.warnings);
    let posed = evaluate(&model, &prepared.batch);
    crate::model::limits::check_output_f32(&s.output, "vertices", &posed.vertices)?; // harden
    crate::model::limits::check_output_f32(&s.output, "joints", &posed.joints)?; // harden
    let first_coeffs = frame_coeffs(&prepared.batch, 0, model.n_shape_total());
    Ok(Evaluated {
        model,
        posed,
        warnings,
        fps,
        first_coeffs,
    })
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

// harden: begin (outputs may not overwrite inputs or each other; crate::io::refuse_overwrite)
fn refuse_input_overwrite(
    s: &PoseSettings,
    more_in: &[(&str, &Path)],
    more_out: &[(&str, &Path)],
) -> Result<()> {
    let named = [
        ("MODEL", &s.model),
        ("--dmpl", &s.dmpl),
        ("--pose", &s.pose),
        ("--motion", &s.motion),
    ];
    let mut inputs: Vec<(&str, &Path)> = named
        .iter()
        .filter_map(|(w, p)| p.as_deref().map(|p| (*w, p)))
        .collect();
    inputs.extend_from_slice(more_in);
    let mut outputs = vec![("-o", s.output.as_path())];
    if let Some(j) = &s.joints {
        outputs.push(("--joints", j.as_path()));
    }
    outputs.extend_from_slice(more_out);
    crate::io::refuse_overwrite(&inputs, &outputs)
}
// harden: end

/// `bodyport pose`.
pub fn pose(s: &PoseSettings) -> Result<PoseReport> {
    refuse_input_overwrite(s, &[], &[])?; // harden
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
    // harden: staged through crate::io::OutputSet (unique temp name, removed on SIGINT/SIGTERM)
    let mut set = crate::io::OutputSet::new();
    let tmp = set.folder(dir)?;
    for i in 0..n {
        write_obj(&tmp.join(format!("frame_{i:05}.obj")), &frame(i)).map_err(|e| set.blame(e))?;
    }
    set.commit()?;
    Ok((0..n)
        .map(|i| dir.join(format!("frame_{i:05}.obj")))
        .collect())
}

/// Settings of `bodyport export`.
#[derive(Debug, Clone, Default)]
pub struct ExportSettings {
    /// Model, DMPL, shape, pose and clip inputs, as for `pose` (`frames`
    /// and `fps` apply to clips; `output` and `joints` are unused).
    pub input: PoseSettings,
    /// Further clips, one animation each, after `input.motion`.
    pub more_motions: Vec<PathBuf>,
    /// Pose the avatar in this frame of the pose file or clip instead of
    /// animating it.
    pub frame: Option<usize>,
    /// Joint translation tracks of animations.
    pub skeleton: SkeletonMode,
    /// Avatar options (bind coefficients are filled in from the input).
    pub avatar: AvatarOptions,
    /// UVs from an OBJ with the model's vertex order.
    pub uv_obj: Option<PathBuf>,
    /// Output `.glb` or `.gltf`.
    pub output: PathBuf,
}

/// What `bodyport export` did.
#[derive(Debug, Clone)]
pub struct ExportReport {
    /// What the writer produced (the glTF report shape, also filled for USD).
    pub file: crate::export::gltf::GltfReport,
    /// Largest weight fraction removed from one vertex by `--max-influences`.
    pub max_dropped_weight: f64,
    /// Influences the model has at most.
    pub model_max_influences: usize,
    /// Animations written, with their frame counts.
    pub animations: Vec<(String, usize)>,
    /// With `SkeletonMode::Fixed`: the largest vertex distance (m) from
    /// the exact result over all frames.
    pub fixed_skeleton_error: Option<f64>,
    /// With shape morph targets: the largest joint displacement (m) one
    /// unit of an exported shape component causes, which the skeleton
    /// cannot follow (glTF morphs move vertices only).
    pub shape_morph_joint_shift: Option<f64>,
    /// Seconds spent building and writing (excluding loading the model).
    pub seconds: f64,
    /// Warnings.
    pub warnings: Vec<String>,
}

/// Largest |Δ J_k| per unit weight over the shape morph targets of `avatar`.
fn shape_morph_joint_shift(model: &BodyModel, avatar: &crate::rig::Avatar) -> Option<f64> {
    let r = model.range(ShapeKind::Shape)?;
    let v = model.n_verts();
    avatar
        .morphs
        .iter()
        .filter_map(|m| match m.kind {
            crate::rig::MorphKind::Shape { component } => {
                let row = r.start + component;
                let basis = &model.shapedirs[row * 3 * v..(row + 1) * 3 * v];
                let shift = crate::eval::kernels::regress_joints(&model.joint_regressor, basis);
                shift.iter().map(|d| d.norm()).reduce(f64::max)
            }
            _ => None,
        })
        .reduce(f64::max)
}

fn single(f: usize) -> FrameRange {
    FrameRange {
        start: Some(f),
        end: Some(f + 1),
        step: None,
    }
}

fn read_pose_file(p: &Path) -> Result<PoseArray> {
    let a = model::npy::read_npy(p)?;
    let data = match a.data {
        model::ArrayData::Float(v) => v,
        model::ArrayData::Int(v) => v.into_iter().map(|x| x as f64).collect(),
        model::ArrayData::Text(_) => {
            return Err(Error::bad(p, "pose", "a float array", "a text array"))
        }
    };
    PoseArray::from_array(p, &a.shape, data)
}

/// Coefficients of frame `f` of a prepared batch.
fn frame_coeffs(b: &crate::eval::Batch, f: usize, s: usize) -> Vec<f64> {
    match &b.coeffs {
        Coeffs::Constant(c) => c.clone(),
        Coeffs::PerFrame(c) => c[f * s..(f + 1) * s].to_vec(),
    }
}

/// `bodyport export`.
pub fn export(s: &ExportSettings) -> Result<ExportReport> {
    let mut more_in: Vec<(&str, &Path)> = s
        .more_motions
        .iter()
        .map(|m| ("--motion", m.as_path()))
        .collect(); // harden
    more_in.extend(s.uv_obj.as_deref().map(|u| ("--uv", u))); // harden
    refuse_input_overwrite(
        &PoseSettings {
            output: s.output.clone(),
            joints: None,
            ..s.input.clone()
        },
        &more_in,
        &[],
    )?; // harden
    let model = load_model(s.input.model.as_deref(), s.input.dmpl.as_deref())?;
    export_with(&model, s)
}

/// `bodyport export` with a model already loaded.
pub fn export_with(model: &BodyModel, s: &ExportSettings) -> Result<ExportReport> {
    let t0 = std::time::Instant::now();
    let i = &s.input;
    let base = i.base_input();
    let mut warnings = Vec::new();
    let sdim = model.n_shape_total();
    let k = model.n_joints();
    let mut opts = s.avatar.clone();

    let clips: Vec<&PathBuf> = i.motion.iter().chain(&s.more_motions).collect();
    let animate = s.frame.is_none() && !clips.is_empty();
    if s.frame.is_some() && clips.len() > 1 {
        return Err(Error::Usage(
            "--frame poses the avatar in one clip; give one --motion".into(),
        ));
    }
    if !animate && i.frames.is_some() {
        return Err(Error::Usage(
            "--frames selects animation frames: use --frame N to pose in one".into(),
        ));
    }

    // The prepared batches: one frame for a posed avatar, whole clips for animations.
    let mut batches = Vec::new();
    if let Some(p) = &i.pose {
        let pa = read_pose_file(p)?;
        let f = s.frame.unwrap_or(0);
        if f >= pa.n_frames {
            return Err(Error::Usage(format!(
                "--frame {f}: {} has {} frame(s)",
                p.display(),
                pa.n_frames
            )));
        }
        let input = PoseInput {
            pose: Some(select_pose_frames(pa, single(f))?),
            ..base.clone()
        };
        batches.push(("pose".to_string(), 0.0, Vec::new(), prepare(model, &input)?));
    } else if !clips.is_empty() {
        let range = if animate {
            i.frames.unwrap_or_default()
        } else {
            single(s.frame.unwrap_or(0))
        };
        for c in &clips {
            let clip = motion::read_clip(c)?;
            let sampled = motion::sample(&clip, range, i.fps)?;
            warnings.extend(sampled.warnings.iter().cloned());
            let name = c
                .file_stem()
                .map_or("clip".into(), |n| n.to_string_lossy().into_owned());
            // Animations start at t = 0 whatever frames were selected.
            let t_first = sampled.times.first().copied().unwrap_or(0.0);
            let (fps, times) = (
                sampled.fps,
                sampled.times.iter().map(|t| t - t_first).collect(),
            );
            let input = PoseInput {
                motion: Some(sampled),
                ..base.clone()
            };
            batches.push((name, fps, times, prepare(model, &input)?));
        }
    } else if s.frame.is_some() {
        return Err(Error::Usage("--frame needs --pose or --motion".into()));
    } else {
        batches.push(("rest".to_string(), 0.0, Vec::new(), prepare(model, &base)?));
    }
    for b in &mut batches {
        warnings.append(&mut b.3.warnings);
    }

    // Bind coefficients: the first frame's shape and expression; DMPL, and
    // expression that an animation varies, become morph weights instead.
    let first = &batches[0].3.batch;
    let mut bind = frame_coeffs(first, 0, sdim);
    if let Some(r) = model.range(ShapeKind::Dmpl) {
        bind[r.start..r.start + r.len]
            .iter_mut()
            .for_each(|x| *x = 0.0);
    }
    let varies = |kind: ShapeKind| {
        model.range(kind).is_some_and(|r| {
            batches.iter().any(|(_, _, _, p)| {
                (0..p.batch.n_frames).any(|f| {
                    let c = frame_coeffs(&p.batch, f, sdim);
                    c[r.start..r.start + r.len] != bind[r.start..r.start + r.len]
                })
            })
        })
    };
    if varies(ShapeKind::Expression) {
        let r = model
            .range(ShapeKind::Expression)
            .expect("checked by varies");
        bind[r.start..r.start + r.len]
            .iter_mut()
            .for_each(|x| *x = 0.0);
        opts.expression_morphs = true;
    }
    if let Some(r) = model.range(ShapeKind::Shape) {
        let differs = batches.iter().skip(1).any(|(_, _, _, p)| {
            frame_coeffs(&p.batch, 0, sdim)[r.start..r.start + r.len]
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
    if let Some(obj) = &s.uv_obj {
        opts.uvs = Some(crate::model::obj::read_uvs(obj, model)?);
    }

    let posed = !animate
        && (i.pose.is_some() || !clips.is_empty() || i.trans.is_some() || i.dmpl_coeffs.is_some());
    let b0 = &batches[0].3.batch;
    let c0 = frame_coeffs(b0, 0, sdim);
    let pose = posed.then(|| FrameInput {
        rotations: &b0.rotations[..k],
        trans: b0.trans[0],
        coeffs: &c0,
    });
    let mut avatar = build_avatar(model, &opts, pose)?;
    let finite = avatar
        .mesh
        .positions
        .as_flattened()
        .iter()
        .map(|&x| f64::from(x)); // harden
    crate::model::limits::check_output_f32(&s.output, "positions", &finite.collect::<Vec<_>>())?; // harden

    let mut fixed_err: Option<f64> = None;
    let mut animations = Vec::new();
    if animate {
        let rig = RigFrames::new(model, &avatar, &bind);
        let mut clips_out = Vec::new();
        for (name, fps, times, p) in &batches {
            let b = &p.batch;
            // Shape differences between clips are baked away: use the bind shape.
            let frames = (0..b.n_frames)
                .map(|f| {
                    let mut c = frame_coeffs(b, f, sdim);
                    if let Some(r) = model.range(ShapeKind::Shape) {
                        c[r.start..r.start + r.len]
                            .copy_from_slice(&bind[r.start..r.start + r.len]);
                    }
                    rig.state_with(&b.rotations[f * k..(f + 1) * k], b.trans[f], &c, s.skeleton)
                })
                .collect::<Result<Vec<_>>>()?;
            if s.skeleton == SkeletonMode::Fixed {
                let exact = evaluate(model, b);
                let fixed =
                    crate::eval::evaluate_with_joints(model, b, Some(&avatar.skeleton.bind_joints));
                let e = exact
                    .vertices
                    .iter()
                    .zip(&fixed.vertices)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                fixed_err = Some(fixed_err.unwrap_or(0.0).max(e));
            }
            animations.push((name.clone(), frames.len()));
            clips_out.push(AnimClip {
                name: name.clone(),
                fps: *fps,
                times: times.clone(),
                frames,
                skeleton: s.skeleton,
            });
        }
        avatar.clips = clips_out;
    }
    let report = match model::extension(&s.output).as_str() {
        "usda" | "usdz" | "usdc" => {
            if avatar.root_motion.is_some() {
                warnings.push(
                    "--root-motion applies to glTF; the USD skeleton keeps the model's joints"
                        .into(),
                );
            }
            let r = crate::export::usd::write(&avatar, &s.output)?;
            crate::export::gltf::GltfReport {
                bytes: r.bytes,
                morph_targets: r.blend_shapes,
                sparse_targets: r.sparse_blend_shapes,
                influences: avatar.skin.influences,
            }
        }
        _ => crate::export::gltf::write(&avatar, &s.output)?,
    };
    Ok(ExportReport {
        file: report,
        max_dropped_weight: avatar.skin.max_dropped_weight,
        model_max_influences: avatar.skin.model_max_influences,
        animations,
        fixed_skeleton_error: fixed_err,
        shape_morph_joint_shift: shape_morph_joint_shift(model, &avatar),
        seconds: t0.elapsed().as_secs_f64(),
        warnings,
    })
}

/// One clip of a batch that failed.
#[derive(Debug, Clone)]
pub struct BatchFailure {
    /// The clip.
    pub clip: PathBuf,
    /// Why.
    pub error: String,
}

/// What a batch did.
#[derive(Debug, Clone, Default)]
pub struct BatchReport {
    /// Clips converted, with their outputs.
    pub converted: Vec<(PathBuf, PathBuf)>,
    /// Clips that failed (skipped; the rest went on).
    pub failed: Vec<BatchFailure>,
}

/// Every clip (`.npz`, `.smpl`) under `dir`, sorted (rules: [`crate::walk`]).
pub fn find_clips(dir: &Path) -> Result<Vec<PathBuf>> {
    Ok(crate::walk::find_clips(dir)?.clips) // harden: walker lives in walk.rs
}

/// Convert every clip under `clips_dir` into `out_dir` (same relative
/// paths, extension `ext`), in parallel. A bad clip is reported and
/// skipped; what was written stays. `progress` is called after each clip.
pub fn export_batch(
    s: &ExportSettings,
    clips_dir: &Path,
    out_dir: &Path,
    ext: &str,
    progress: &(dyn Fn(&Path, bool) + Sync),
) -> Result<BatchReport> {
    use rayon::prelude::*;
    let model = load_model(s.input.model.as_deref(), s.input.dmpl.as_deref())?;
    // harden: walker + output collisions (walk.rs)
    let walk = crate::walk::find_clips(clips_dir)?;
    let clips = walk.clips;
    crate::walk::output_paths(&clips, clips_dir, out_dir, ext)?;
    if clips.is_empty() {
        return Err(Error::Usage(format!(
            "{}: no .npz or .smpl clips found",
            clips_dir.display()
        )));
    }
    let results: Vec<(PathBuf, std::result::Result<PathBuf, String>)> = clips
        .par_iter()
        .map(|clip| {
            let rel = clip.strip_prefix(clips_dir).unwrap_or(clip);
            let out = out_dir.join(rel).with_extension(ext);
            let mut one = s.clone();
            one.input.motion = Some(clip.clone());
            one.more_motions.clear();
            one.output = out.clone();
            let r = out
                .parent()
                .map_or(Ok(()), |p| {
                    std::fs::create_dir_all(p).map_err(|e| Error::io(p, e))
                })
                .and_then(|_| export_with(&model, &one));
            progress(clip, r.is_ok());
            (clip.clone(), r.map(|_| out).map_err(|e| e.to_string()))
        })
        .collect();
    let mut report = BatchReport::default();
    // harden: what the walker skipped counts as failed
    for (clip, error) in walk.skipped {
        report.failed.push(BatchFailure { clip, error });
    }
    for (clip, r) in results {
        match r {
            Ok(out) => report.converted.push((clip, out)),
            Err(error) => report.failed.push(BatchFailure { clip, error }),
        }
    }
    Ok(report)
}

/// Settings of `bodyport convert`.
#[derive(Debug, Clone, Default)]
pub struct ConvertSettings {
    /// A model file, or a MakeHuman / MPFB2 asset folder.
    pub source: PathBuf,
    /// DMPL components to append.
    pub dmpl: Option<PathBuf>,
    /// MakeHuman import options (folders only).
    pub makehuman: crate::model::makehuman::ImportOptions,
    /// How to write the bodyport model file.
    pub write: crate::model::bodyfile::WriteOptions,
    /// Output `.npz`.
    pub output: PathBuf,
}

/// `bodyport convert`: returns the written model's summary.
pub fn convert(s: &ConvertSettings) -> Result<ModelInfo> {
    let mut inputs = vec![("SRC", s.source.as_path())]; // harden
    inputs.extend(s.dmpl.as_deref().map(|d| ("--dmpl", d))); // harden
    crate::io::refuse_overwrite(&inputs, &[("-o", &s.output)])?; // harden
    if model::extension(&s.output) != "npz" {
        return Err(Error::Usage(format!(
            "{}: bodyport model files are .npz",
            s.output.display()
        )));
    }
    let m = if s.source.is_dir() {
        let m = crate::model::makehuman::import(&s.source, &s.makehuman)?;
        match &s.dmpl {
            Some(d) => model::add_dmpl(m, d)?,
            None => m,
        }
    } else {
        load_model(Some(&s.source), s.dmpl.as_deref())?
    };
    crate::model::bodyfile::write_model(&m, &s.output, &s.write)?;
    Ok(ModelInfo::of(&m))
}

/// Settings of `bodyport bake`.
#[derive(Debug, Clone, Default)]
pub struct BakeSettings {
    /// Inputs and output as for `pose` (`.exr` is the vertex-animation texture).
    pub input: PoseSettings,
    /// VAT options (fps is filled in from the clip).
    pub vat: crate::export::vat::VatOptions,
    /// Offsets relative to the shaped rest body (true) or the template.
    pub shaped_base: bool,
}

/// `bodyport bake`: a vertex cache of a clip.
pub fn bake(s: &BakeSettings) -> Result<PoseReport> {
    if s.input.motion.is_none() {
        return Err(Error::Usage("bake needs --motion CLIP".into()));
    }
    if model::extension(&s.input.output) != "exr" {
        return pose(&s.input);
    }
    let (c1, c2, c3) = crate::export::vat::companion_paths(&s.input.output); // harden
    refuse_input_overwrite(
        &s.input,
        &[],
        &[
            ("OUT.normals.exr", &c1),
            ("OUT.rest.obj", &c2),
            ("OUT.json", &c3),
        ],
    )?; // harden
    let e = evaluate_input(&s.input)?;
    let mut vat = s.vat.clone();
    vat.fps = e.fps.unwrap_or(0.0);
    if s.shaped_base {
        vat.base = crate::export::vat::OffsetBase::shape_of(&e.model, &e.first_coeffs);
    }
    let r = crate::export::vat::write_vat(&e.model, &e.posed, &vat, &s.input.output)?;
    Ok(PoseReport {
        frames: e.posed.n_frames,
        vertices: e.model.n_verts(),
        written: r.written,
        warnings: e.warnings,
    })
}
