//! The commands as library calls: settings in, a report out. `main` only
//! parses arguments into these settings and prints the report.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result, Setting};
use crate::eval::{evaluate, Batch, Posed, CHUNK};
use crate::export::frames::{
    self, Chunk, Chunk32, FrameSource, Frames as FramesIr, MeshUvs, NpyField, Sink, Sink32,
};
use crate::export::mesh::{write_obj, write_ply, MeshFrame};
use crate::export::vat::{OffsetBase, VatOptions, VatReport};
use crate::export::{Format, Output};
use crate::model::ShapeKind;
use crate::model::{self, BodyModel, ModelInfo};
use crate::motion::{self, FrameRange, Sampled};
use crate::pose::{prepare, PoseArray, Source};
use crate::rig::{
    assemble, AvatarOptions, Axes, CorrectiveSel, Influences, RootMotion, ShapeMorphs,
    SkeletonMode, Take, Units, Up,
};

pub use crate::pose::Inputs;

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
    let m = model::load(&path).map_err(|e| misplaced_input(&path, "MODEL", e))?;
    match dmpl {
        Some(d) => model::add_dmpl(m, d),
        None => Ok(m),
    }
}

/// What an `.npz` that is not a model holds, when it is a clip or DMPL file.
fn npz_kind(path: &Path) -> Option<&'static str> {
    if model::extension(path) == "smpl" {
        return Some("clip");
    }
    if model::extension(path) != "npz" {
        return None;
    }
    let map = model::npy::read_npz(path).ok()?;
    if map.has("v_template") {
        None
    } else if map.has("poses") || map.has("root_orient") || map.has("bodyPose") {
        Some("clip")
    } else if map.has("eigvec") {
        Some("dmpl")
    } else {
        None
    }
}

/// Replace a reader's error by what to do, when `path` (given as `what`)
/// is a motion clip or a DMPL file.
fn misplaced_input(path: &Path, what: &str, e: Error) -> Error {
    match npz_kind(path) {
        Some("clip") => Error::output(
            path,
            format!("this looks like a motion clip, not a {what}: pass it with --motion"),
        ),
        Some(_) => Error::output(
            path,
            format!("this looks like a DMPL file (eigvec), not a {what}: pass it with --dmpl"),
        ),
        None => e,
    }
}

/// Create the folder an output goes into, so a missing folder is made
/// rather than reported through a temporary file's name.
fn make_parent(path: &Path) -> Result<()> {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() && !p.exists() => {
            std::fs::create_dir_all(p).map_err(|e| Error::io(p, e))
        }
        _ => Ok(()),
    }
}

/// `bodyport info`.
pub fn info(path: Option<&Path>, dmpl: Option<&Path>) -> Result<ModelInfo> {
    Ok(ModelInfo::of(&load_model(path, dmpl)?))
}

/// The rotations an input asks for, read from their file.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)] // fitspeed: one per command; Sampled carries per-frame β
pub enum Frames {
    /// The rest pose (one frame).
    Rest,
    /// A pose file, frames selected.
    Pose(PoseArray),
    /// A clip, resampled and frames selected.
    Clip(Sampled),
}

impl Frames {
    /// As a [`Source`] for [`prepare`].
    pub fn source(&self) -> Source<'_> {
        match self {
            Frames::Rest => Source::Rest,
            Frames::Pose(p) => Source::Pose(p),
            Frames::Clip(c) => Source::Clip(c),
        }
    }

    /// Output frame rate, when the frames come from a clip.
    pub fn fps(&self) -> Option<f64> {
        match self {
            Frames::Clip(c) => Some(c.fps),
            _ => None,
        }
    }
}

/// Read what `input` poses with: the pose file, or `clip` (one of
/// `input.motion`) resampled to `--fps`, keeping the frames `range` selects.
/// The one place the `--fps` and `--frames` rules are applied.
pub fn read_frames(input: &Inputs, clip: Option<&Path>, range: FrameRange) -> Result<Frames> {
    if let Some(p) = &input.pose {
        if input.fps.is_some() {
            return Err(Error::setting(
                Setting::Fps,
                "applies to --motion clips (a pose file has no frame rate)",
            ));
        }
        return Ok(Frames::Pose(select_pose_frames(read_pose_file(p)?, range)?));
    }
    match clip {
        Some(c) => {
            let clip = motion::read_clip(c)?;
            Ok(Frames::Clip(motion::sample(&clip, range, input.fps)?))
        }
        None if input.fps.is_some() => Err(Error::setting(
            Setting::Fps,
            "needs --motion CLIP (it resamples a clip)",
        )),
        None if range != FrameRange::default() => Err(Error::setting(
            Setting::Frames,
            "needs --motion or --pose (it selects their frames)",
        )),
        None => Ok(Frames::Rest),
    }
}

/// The one clip of a command that takes one.
fn one_clip<'a>(input: &'a Inputs, command: &str) -> Result<Option<&'a Path>> {
    match &input.motion[..] {
        [] => Ok(None),
        [c] if c.is_dir() => Err(Error::setting(
            Setting::Motion,
            format!(
                "{}: {command} takes one clip file; a folder of clips is for `export`",
                c.display()
            ),
        )),
        [c] => Ok(Some(c)),
        more => Err(Error::setting(
            Setting::Motion,
            format!("{command} takes one clip, got {}", more.len()),
        )),
    }
}

/// The model, the checked batch and what to tell the user, for `pose`/`bake`.
pub struct Prepared {
    /// The model.
    pub model: BodyModel,
    /// The frames to evaluate.
    pub batch: Batch,
    /// Output frame rate, when the frames come from a clip.
    pub fps: Option<f64>,
    /// The clip's content up axis (true: +Z) and why, when there is a clip.
    pub content_up: Option<(bool, String)>,
    /// Warnings for the user.
    pub warnings: Vec<String>,
}

/// Load the model and prepare the frames of `input` (one clip at most).
pub fn prepare_input(input: &Inputs, command: &str) -> Result<Prepared> {
    let clip = one_clip(input, command)?;
    let model = load_model(input.model.as_deref(), input.dmpl.as_deref())?;
    let frames = read_frames(input, clip, input.frames.unwrap_or_default())?;
    let mut warnings = match &frames {
        Frames::Clip(c) => {
            let mut w = c.warnings.clone();
            w.extend(gender_warning(&model, c));
            w
        }
        _ => Vec::new(),
    };
    let p = prepare(&model, input, frames.source())?;
    warnings.extend(p.warnings);
    let content_up = match &frames {
        Frames::Clip(c) => {
            let (z, why) = c.content_up_is_z();
            Some((z, why.to_string()))
        }
        _ => None,
    };
    Ok(Prepared {
        model,
        batch: p.batch,
        fps: frames.fps(),
        content_up,
        warnings,
    })
}

/// Read the inputs, evaluate and return the model and frames (no output).
pub fn pose_frames(input: &Inputs) -> Result<(BodyModel, Posed, Vec<String>)> {
    let p = prepare_input(input, "pose")?;
    let posed = evaluate(&p.model, &p.batch);
    Ok((p.model, posed, p.warnings))
}

/// Settings of `bodyport pose`.
#[derive(Debug, Clone, clap::Args)]
pub struct PoseSettings {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub input: Inputs,
    /// Output: .npy, .obj, .ply or a folder.
    #[arg(short, long)]
    pub output: Output,
    /// Also write posed joints (F, K, 3) to this .npy.
    #[arg(long)]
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

/// `bodyport pose`.
pub fn pose(s: &PoseSettings) -> Result<PoseReport> {
    pose_chunked(s, CHUNK)
}

/// Refuse outputs that are one of the command's inputs or each other
/// (compared by file identity, so links count): `more_out` adds outputs
/// beyond `-o` (joints, a VAT's companions), `more_in` inputs beyond
/// [`Inputs`] (`--uv`).
fn refuse_input_overwrite(
    input: &Inputs,
    more_in: &[(&str, &Path)],
    outputs: &[(&str, &Path)],
) -> Result<()> {
    let mut inputs: Vec<(&str, &Path)> = [
        ("MODEL", &input.model),
        ("--dmpl", &input.dmpl),
        ("--pose", &input.pose),
    ]
    .into_iter()
    .filter_map(|(w, p)| p.as_deref().map(|p| (w, p)))
    .collect();
    inputs.extend(input.motion.iter().map(|m| ("--motion", m.as_path())));
    inputs.extend_from_slice(more_in);
    crate::io::refuse_overwrite(&inputs, outputs)
}

/// [`pose`], evaluating and writing `chunk` frames at a time.
pub fn pose_chunked(s: &PoseSettings, chunk: usize) -> Result<PoseReport> {
    let mut outputs = vec![("-o", s.output.path.as_path())];
    outputs.extend(s.joints.as_deref().map(|j| ("--joints", j)));
    refuse_input_overwrite(&s.input, &[], &outputs)?;
    s.output.expect(
        "pose",
        &[Format::Npy, Format::Obj, Format::Ply, Format::Folder],
    )?;
    if let Some(j) = &s.joints {
        if model::extension(j) != "npy" {
            return Err(Error::setting(
                Setting::Joints,
                format!("{}: must be a .npy file", j.display()),
            ));
        }
    }
    let p = prepare_input(&s.input, "pose")?;
    make_parent(&s.output.path)?;
    if let Some(j) = &s.joints {
        make_parent(j)?;
    }
    write_frames(&p, &s.output, s.joints.as_deref(), chunk)
}

/// Frames evaluated chunk by chunk from a prepared batch (normals by the
/// one normals kernel when a writer asks).
struct Evaluator<'a> {
    model: &'a BodyModel,
    batch: &'a Batch,
    chunk: usize,
}

impl FrameSource for Evaluator<'_> {
    fn run(&self, normals: bool, sink: &mut Sink) -> Result<()> {
        crate::eval::evaluate_chunks(self.model, self.batch, self.chunk, |first, posed| {
            emit(self.model, first, posed, normals, sink)
        })
    }

    fn run_f32(&self, sink: &mut Sink32) -> Result<()> {
        let per_frame = 3 * self.model.n_verts();
        let per_joints = 3 * self.model.n_joints();
        crate::eval::evaluate_chunks_f32(self.model, self.batch, self.chunk, |first, v, j| {
            // For messages only: the frame evaluated alone in f64 (a
            // frame's values do not depend on its chunk).
            let exact = |i: usize| {
                let frame = first + i / per_frame.max(1);
                let one = crate::eval::evaluate(self.model, &self.batch.slice(frame, 1));
                one.vertices[i % per_frame.max(1)]
            };
            sink(Chunk32 {
                first,
                n: j.len() / per_joints.max(1),
                vertices: v,
                joints: j,
                exact: &exact,
            })
        })
    }
}

/// Frames already evaluated, handed out as one chunk.
struct InMemory<'a> {
    model: &'a BodyModel,
    posed: &'a Posed,
}

impl FrameSource for InMemory<'_> {
    fn run(&self, normals: bool, sink: &mut Sink) -> Result<()> {
        emit(self.model, 0, self.posed, normals, sink)
    }
}

fn emit(
    model: &BodyModel,
    first: usize,
    posed: &Posed,
    normals: bool,
    sink: &mut Sink,
) -> Result<()> {
    use rayon::prelude::*;
    let n3 = 3 * model.n_verts();
    let nrm = normals.then(|| {
        let mut out = vec![0.0; posed.vertices.len()];
        out.par_chunks_exact_mut(n3)
            .zip(posed.vertices.par_chunks_exact(n3))
            .for_each(|(n, p)| crate::eval::kernels::vertex_normals(p, &model.faces, n));
        out
    });
    sink(&Chunk {
        first,
        n: posed.n_frames,
        vertices: &posed.vertices,
        joints: &posed.joints,
        normals: nrm.as_deref(),
    })
}

/// The frames IR of `model`'s topology with rest mesh `rest`.
fn frames_ir<'a>(
    model: &'a BodyModel,
    rest: &'a [f64],
    n_frames: usize,
    fps: Option<f64>,
    source: &'a dyn FrameSource,
) -> FramesIr<'a> {
    FramesIr {
        rest,
        faces: &model.faces,
        uvs: model.uvs.as_ref().map(|u| MeshUvs {
            vt: &u.vt,
            ft: &u.ft,
        }),
        n_joints: model.n_joints(),
        n_frames,
        fps,
        source,
    }
}

/// Write the frames of `p` to a `.npy`, a mesh file or a folder of OBJs,
/// `chunk` frames at a time.
fn write_frames(
    p: &Prepared,
    out: &Output,
    joints: Option<&Path>,
    chunk: usize,
) -> Result<PoseReport> {
    let model = &p.model;
    let v = model.n_verts();
    let f = p.batch.n_frames;
    if out.format.single_frame() && f != 1 {
        return Err(Error::output(
            &out.path,
            format!(
                "{f} frames do not fit one mesh file; write .npy or a folder, or pick one with --frames N"
            ),
        ));
    }
    let source = Evaluator {
        model,
        batch: &p.batch,
        chunk,
    };
    let ir = frames_ir(model, &model.v_template, f, p.fps, &source);
    let write = |ir: &FramesIr| -> Result<Vec<PathBuf>> {
        match out.format {
            Format::Npy => {
                frames::write_npy(ir, NpyField::Vertices, &out.path)?;
                Ok(vec![out.path.clone()])
            }
            Format::Obj | Format::Ply => {
                let mut vertices = Vec::new();
                ir.source.run(false, &mut |c| {
                    vertices.extend_from_slice(c.vertices);
                    Ok(())
                })?;
                if let Some((_, x)) = frames::non_f32(&vertices, 3 * v, 0) {
                    return Err(Error::output(
                        &out.path,
                        format!("a coordinate is {x}, which a float32 file cannot store"),
                    ));
                }
                let mesh = MeshFrame {
                    vertices: &vertices,
                    faces: &model.faces,
                    uvs: ir.uvs,
                };
                if out.format == Format::Obj {
                    write_obj(&out.path, &mesh)?;
                } else {
                    write_ply(&out.path, &mesh)?;
                }
                Ok(vec![out.path.clone()])
            }
            _ => frames::write_obj_folder(ir, &out.path),
        }
    };
    // With --joints, the joints are written as the chunks pass: the clip is
    // evaluated once.
    let written = match joints {
        Some(j) => {
            let mut w = frames::with_joints_npy(&ir, j, write)?;
            w.push(j.to_path_buf());
            w
        }
        None => write(&ir)?,
    };
    Ok(PoseReport {
        frames: f,
        vertices: v,
        written,
        warnings: p.warnings.clone(),
    })
}

fn select_pose_frames(p: PoseArray, r: FrameRange) -> Result<PoseArray> {
    let idx = r.indices(p.n_frames);
    if idx.is_empty() {
        return Err(Error::setting(
            Setting::Frames,
            format!(
                "{r} selects no frame of the {} in {}",
                p.n_frames,
                p.source.display()
            ),
        ));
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

/// File type of each output of a batch export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum BatchFormat {
    /// Binary glTF.
    #[default]
    Glb,
    /// glTF JSON with an embedded buffer.
    Gltf,
    /// UsdSkel text.
    Usda,
    /// UsdSkel package.
    Usdz,
}

impl BatchFormat {
    /// The output kind.
    pub fn format(self) -> Format {
        match self {
            BatchFormat::Glb => Format::Glb,
            BatchFormat::Gltf => Format::Gltf,
            BatchFormat::Usda => Format::Usda,
            BatchFormat::Usdz => Format::Usdz,
        }
    }
}

/// Settings of `bodyport export`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExportSettings {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub input: Inputs,
    /// Pose the avatar in this frame of --pose or --motion (after --fps
    /// resampling) instead of animating it.
    #[arg(long)]
    pub frame: Option<usize>,
    /// Joint translation tracks: exact (joints follow DMPL/expression, skinning is
    /// the forward pass) or fixed (rest skeleton; the error is reported).
    #[arg(long, value_enum, default_value = "exact")]
    pub skeleton: SkeletonMode,
    /// Shape components as morph targets: N, all or none.
    #[arg(long, default_value = "none")]
    pub shape_morphs: ShapeMorphs,
    /// Expression components as morph targets: N, all or none (a clip whose
    /// expression varies adds all of them).
    #[arg(long, default_value = "none")]
    pub expression_morphs: ShapeMorphs,
    /// Pose-corrective morph targets: all, none or JOINT,JOINT,...
    #[arg(long, default_value = "all")]
    pub correctives: CorrectiveSel,
    /// Influences per vertex: N or all (more than 4 add JOINTS_1/WEIGHTS_1).
    #[arg(long, default_value = "all")]
    pub max_influences: Influences,
    /// Up axis of a USD stage (upAxis). glTF is always Y-up.
    #[arg(long, value_enum, default_value = "y")]
    pub up: Up,
    /// Length unit of a USD stage (metersPerUnit). glTF is always metres.
    #[arg(long, value_enum, default_value = "m")]
    pub units: Units,
    /// Output .glb, .gltf, .usda or .usdz (UsdSkel; the binary .usdc is not
    /// written: convert with `usdcat body.usda -o body.usdc`); with
    /// --motion DIR, a folder.
    #[arg(short, long)]
    pub output: Output,
    /// Texture coordinates from an OBJ with the model's vertex order.
    #[arg(long)]
    pub uv: Option<PathBuf>,
    /// Root motion for engines: `ground` adds a ground-level `root` joint carrying the
    /// horizontal motion (the pelvis keeps the vertical); `unreal` is `ground` in
    /// centimetres. The skinned result is unchanged.
    #[arg(long, value_enum, default_value = "none")]
    pub root_motion: RootMotion,
    /// Up axis of the content; the root node rotates it to --up, and root
    /// motion splits horizontal from vertical along it. Default: detected
    /// (AMASS clips are Z-up; other clips show it in their root orientation;
    /// models without a clip are Y-up), and reported.
    #[arg(long, value_enum)]
    pub world_up: Option<Up>,
    /// File type of each output of a batch (--motion DIR).
    #[arg(long, value_enum, default_value = "glb")]
    pub format: BatchFormat,
    // --- basis (issue 11) ---
    /// Eigen-corrective basis and morph budget.
    #[command(flatten)]
    pub basis: crate::rig::basis::BasisRequest,
    // --- end basis ---
    // --- compress (issue 11 parts 2 and 3) ---
    /// glTF only: none (f32), quantize (KHR_mesh_quantization) or meshopt
    /// (EXT_meshopt_compression on top; needs a decoder, e.g. three.js's
    /// MeshoptDecoder). The bounds and the measured error are reported.
    #[arg(long, value_enum)]
    pub compress: Option<crate::export::gltf::Compress>,
    /// Options for an engine (web, unity, unreal, blender): sets influences,
    /// root motion, compression (glTF) and up/units (USD), each only where
    /// not given on the command line (README: presets).
    #[arg(long, value_enum)]
    pub preset: Option<crate::export::preset::Preset>,
    /// Options given on the command line (their ids), which a preset leaves alone.
    #[arg(skip)]
    pub explicit: Vec<String>,
}

impl ExportSettings {
    /// Export settings with every option at its default.
    pub fn new(input: Inputs, output: Output) -> ExportSettings {
        ExportSettings {
            input,
            frame: None,
            skeleton: SkeletonMode::default(),
            shape_morphs: ShapeMorphs::default(),
            expression_morphs: ShapeMorphs::default(),
            correctives: CorrectiveSel::default(),
            max_influences: Influences::default(),
            up: Up::Y,
            units: Units::Metres,
            output,
            uv: None,
            root_motion: RootMotion::None,
            world_up: None,
            format: BatchFormat::Glb,
            basis: Default::default(),
            compress: None,
            preset: None,
            explicit: Vec::new(),
        }
    }

    /// The settings with `--preset` applied to the options not in `explicit`.
    pub fn with_preset(&self) -> ExportSettings {
        let mut s = self.clone();
        let Some(p) = self.preset else { return s };
        let v = p.values();
        let given = |id: &str| self.explicit.iter().any(|e| e == id);
        let gltf = matches!(self.output.format, Format::Glb | Format::Gltf)
            || (self.output.format == Format::Folder
                && matches!(self.format, BatchFormat::Glb | BatchFormat::Gltf));
        if !given("max_influences") {
            s.max_influences = v.max_influences;
        }
        if !given("root_motion") {
            s.root_motion = v.root_motion;
        }
        // a budget only where the user chose no basis option of their own
        if !self.basis.is_set() {
            s.basis.morph_budget = v.morph_budget;
        }
        if gltf {
            if !given("compress") {
                s.compress = Some(v.compress);
            }
        } else {
            if !given("up") {
                s.up = v.up;
            }
            if !given("units") {
                s.units = v.units;
            }
        }
        s
    }
    /// The batch folder, when `--motion` names one.
    pub fn batch_dir(&self) -> Option<&Path> {
        match &self.input.motion[..] {
            [d] if d.is_dir() => Some(d),
            _ => None,
        }
    }

    fn avatar_options(&self, model: &BodyModel, world_up: Up) -> Result<AvatarOptions> {
        let axes = Axes::new(self.up, world_up, self.units, self.root_motion);
        Ok(AvatarOptions {
            shape_morphs: self.shape_morphs.clone(),
            expression_targets: self.expression_morphs.clone(),
            correctives: self.correctives.clone(),
            max_influences: self.max_influences.0,
            axes,
            root_motion: axes.root_motion(self.root_motion),
            uvs: match &self.uv {
                Some(obj) => Some(crate::model::obj::read_uvs(obj, model)?),
                None => None,
            },
            basis: self.basis_plan(model)?,
            ..Default::default()
        })
    }

    // --- basis (issue 11) ---
    /// The basis options with the frames of `--basis-poses` read (every
    /// frame at the clip's own rate, through the same preparation as
    /// `--motion`, so hand PCA and joint counts are handled alike).
    fn basis_plan(&self, model: &BodyModel) -> Result<crate::rig::basis::BasisPlan> {
        use crate::rig::basis::{BasisPlan, PoseSet, WeightPoses};
        let req = self.basis.clone();
        if req.basis_poses.is_empty() {
            return Ok(BasisPlan {
                request: req,
                weight: None,
            });
        }
        let k = model.n_joints();
        let mut poses = crate::learn::poses::Poses::new(k);
        let mut clips = Vec::new();
        for clip in &req.basis_poses {
            let mut inp = self.input.clone();
            inp.pose = None;
            inp.motion = vec![clip.clone()];
            inp.frames = None;
            inp.fps = None;
            let frames = read_frames(&inp, Some(clip), FrameRange::default())?;
            let p = prepare(model, &inp, frames.source())?;
            poses.rotations.extend_from_slice(&p.batch.rotations);
            clips.push(clip.file_name().map_or(clip.display().to_string(), |n| {
                n.to_string_lossy().into_owned()
            }));
        }
        let label = format!("the frames of --basis-poses {}", clips.join(", "));
        Ok(BasisPlan {
            request: req,
            weight: Some(WeightPoses {
                poses: PoseSet::of(&poses, label),
                clips,
            }),
        })
    }
    // --- end basis ---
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
    /// The content's up axis used, and why.
    pub world_up: (Up, String),
    /// Warnings.
    pub warnings: Vec<String>,
    /// The eigen-corrective basis written, when one replaced the per-joint
    /// correctives (its error figures are in the map too).
    pub corrective_basis: Option<std::sync::Arc<crate::rig::basis::CorrectiveBasis>>,
}

/// The content's up axis: as given, else detected from the first clip.
fn world_up_of(given: Option<Up>, first_clip: Option<&Sampled>) -> (Up, String) {
    match (given, first_clip) {
        (Some(u), _) => (u, "--world-up".into()),
        (None, Some(c)) => {
            let (z, why) = c.content_up_is_z();
            (
                if z { Up::Z } else { Up::Y },
                format!("detected: {why}; override with --world-up"),
            )
        }
        (None, None) => (Up::Y, "the model's own axes (no clip)".into()),
    }
}

/// A warning when a clip says a gender that differs from the model's.
pub fn gender_warning(model: &BodyModel, clip: &Sampled) -> Option<String> {
    let norm = |g: &str| g.trim().to_ascii_lowercase();
    let (m, c) = (
        norm(model.gender.as_deref()?),
        norm(clip.gender.as_deref()?),
    );
    let known = |g: &str| matches!(g, "male" | "female" | "neutral");
    (known(&m) && known(&c) && m != c).then(|| {
        format!(
            "{}: the clip was recorded for a {c} body, but {} is {m}: its betas describe a              different shape on this model (use the {c} model, or override with --betas)",
            clip.source.display(),
            model.source().display()
        )
    })
}

/// Largest |Δ J_k| per unit weight over the shape morph targets of `avatar`.
fn shape_morph_joint_shift(model: &BodyModel, avatar: &crate::rig::Avatar) -> Option<f64> {
    model.range(ShapeKind::Shape)?;
    // load2 (issue 10): the targets carry their joint offsets (regressed
    // from the stored basis), so no f64 view of the shape basis is built.
    avatar
        .morphs
        .iter()
        .filter_map(|m| match m.kind {
            crate::rig::MorphKind::Shape { .. } => m
                .joint_offsets
                .iter()
                .map(|&d| nalgebra::Vector3::from(d).norm())
                .reduce(f64::max),
            _ => None,
        })
        .reduce(f64::max)
}

fn read_pose_file(p: &Path) -> Result<PoseArray> {
    if npz_kind(p) == Some("clip") {
        return Err(Error::setting(
            Setting::Pose,
            format!(
                "{}: this is a motion clip, not a pose array: pass it with --motion",
                p.display()
            ),
        ));
    }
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

/// `bodyport export`.
pub fn export(s: &ExportSettings) -> Result<ExportReport> {
    let uv: Vec<(&str, &Path)> = s.uv.iter().map(|u| ("--uv", u.as_path())).collect();
    refuse_input_overwrite(&s.input, &uv, &[("-o", s.output.path.as_path())])?;
    let model = load_model(s.input.model.as_deref(), s.input.dmpl.as_deref())?;
    export_with(&model, s)
}

/// `bodyport export` with a model already loaded.
pub fn export_with(model: &BodyModel, s: &ExportSettings) -> Result<ExportReport> {
    let t0 = std::time::Instant::now();
    let s = &s.with_preset();
    let i = &s.input;
    s.output.expect(
        "export",
        &[Format::Glb, Format::Gltf, Format::Usda, Format::Usdz],
    )?;
    if let (Some(c), false) = (
        s.compress,
        matches!(s.output.format, Format::Glb | Format::Gltf),
    ) {
        return Err(Error::output(
            &s.output.path,
            format!(
                "--compress {} applies to glTF (.glb, .gltf): KHR_mesh_quantization and \
                 EXT_meshopt_compression are glTF extensions; USD has no such encoding \
                 (drop --compress, or write .glb)",
                c.name()
            ),
        ));
    }
    if matches!(s.output.format, Format::Glb | Format::Gltf) {
        // glTF is Y-up metres by definition; importers convert axes themselves.
        for (bad, setting, what) in [
            (s.up != Up::Y, Setting::Up, "a Z-up glTF"),
            (
                s.units != Units::Metres,
                Setting::Units,
                "a centimetre glTF",
            ),
        ] {
            if bad {
                return Err(Error::setting(
                    setting,
                    format!(
                        "{}: glTF is Y-up and in metres by definition, and every importer \
                         converts to its own axes, so {what} imports wrong (lying down, 100x); \
                         --up/--units apply to USD (.usda/.usdz); for Unreal's centimetres use \
                         --root-motion unreal",
                        s.output
                    ),
                ));
            }
        }
    }
    let clips = &i.motion;
    let animate = s.frame.is_none() && !clips.is_empty();
    if s.frame.is_some() && clips.len() > 1 {
        return Err(Error::setting(
            Setting::Frame,
            "poses the avatar in one clip; give one --motion",
        ));
    }
    if s.frame.is_some() && i.pose.is_none() && clips.is_empty() {
        return Err(Error::setting(Setting::Frame, "needs --pose or --motion"));
    }
    if !animate && i.frames.is_some() {
        return Err(Error::setting(
            Setting::Frames,
            "selects animation frames: use --frame N to pose in one",
        ));
    }
    let range = match s.frame {
        Some(f) => FrameRange {
            start: Some(f),
            // harden2: saturating, so a huge --frame is out of range, not frame 0.
            end: Some(f.saturating_add(1)),
            step: None,
        },
        None => i.frames.unwrap_or_default(),
    };

    // The prepared frames: one for a posed avatar, whole clips for animations.
    let mut warnings = Vec::new();
    let mut prepared = Vec::new();
    let mut first_clip: Option<Sampled> = None;
    let sources: Vec<Option<&PathBuf>> = if clips.is_empty() {
        vec![None]
    } else {
        clips.iter().map(Some).collect()
    };
    for c in sources {
        let frames =
            read_frames(i, c.map(PathBuf::as_path), range).map_err(|e| match (&e, s.frame) {
                (
                    Error::Setting {
                        setting: Setting::Frames,
                        ..
                    },
                    Some(f),
                ) => Error::setting(
                    Setting::Frame,
                    format!("{f} is not a frame of the input ({e})"),
                ),
                // harden2: a clip's empty selection names the clip's frame count.
                (Error::Usage(m), Some(f)) if m.contains("selects no frames") => Error::setting(
                    Setting::Frame,
                    format!("{f} is not a frame of the input ({m})"),
                ),
                _ => e,
            })?;
        let (name, fps, times) = match &frames {
            Frames::Clip(sampled) => {
                warnings.extend(sampled.warnings.iter().cloned());
                warnings.extend(gender_warning(model, sampled));
                // fitspeed: per-frame β (fit --shape per-frame) on a skinned avatar.
                if animate && sampled.betas_per_frame.is_some() {
                    warnings.push(format!(
                        "{}: β varies per frame, but a skinned avatar has one rest shape: the \
                         first frame's β is baked into it (bake writes every frame's own shape)",
                        sampled.source.display()
                    ));
                }
                if first_clip.is_none() {
                    // Only the root rotations are needed to detect the up axis.
                    first_clip = Some(sampled.clone());
                }
                // Animations start at t = 0 whatever frames were selected.
                let t_first = sampled.times.first().copied().unwrap_or(0.0);
                (
                    c.and_then(|c| c.file_stem())
                        .map_or("clip".into(), |n| n.to_string_lossy().into_owned()),
                    sampled.fps,
                    sampled.times.iter().map(|t| t - t_first).collect(),
                )
            }
            Frames::Pose(_) => ("pose".to_string(), 0.0, Vec::new()),
            Frames::Rest => ("rest".to_string(), 0.0, Vec::new()),
        };
        let mut p = prepare(model, i, frames.source())?;
        warnings.append(&mut p.warnings);
        prepared.push((name, fps, times, p.batch));
    }
    let takes: Vec<Take> = prepared
        .iter()
        .map(|(name, fps, times, batch)| Take {
            name: name.clone(),
            fps: *fps,
            times: times.clone(),
            batch,
        })
        .collect();
    // harden2: the keyframe data of an animation is bounded before anything is evaluated.
    if animate {
        let frames: usize = takes.iter().map(|t| t.batch.n_frames).sum();
        let bytes = crate::model::limits::animation_bytes(
            frames,
            model.n_joints(),
            model.n_pose_features(),
            model.n_shape_total(),
        );
        crate::model::limits::check_animation(&s.output.path, frames, bytes)?;
    }
    let posed = !animate
        && (i.pose.is_some() || !clips.is_empty() || i.trans.is_some() || i.dmpl_coeffs.is_some());
    let world_up = world_up_of(s.world_up, first_clip.as_ref());
    drop(first_clip);
    let built = assemble(
        model,
        s.avatar_options(model, world_up.0)?,
        &takes,
        animate,
        posed,
        s.skeleton,
    )?;
    warnings.extend(built.warnings);
    let avatar = built.avatar;
    let positions: Vec<f64> = avatar
        .mesh
        .positions
        .as_flattened()
        .iter()
        .map(|&x| f64::from(x))
        .collect();
    crate::model::limits::check_output_f32(&s.output.path, "positions", &positions)?;
    make_parent(&s.output.path)?;
    let report = match s.output.format {
        Format::Usda | Format::Usdz => {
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
                compression: None,
            }
        }
        _ => crate::export::gltf::write_with(
            &avatar,
            &s.output,
            crate::export::gltf::GltfOptions {
                compress: s.compress.unwrap_or_default(),
            },
        )?,
    };
    Ok(ExportReport {
        file: report,
        max_dropped_weight: avatar.skin.max_dropped_weight,
        model_max_influences: avatar.skin.model_max_influences,
        animations: built.animations,
        fixed_skeleton_error: built.fixed_skeleton_error,
        shape_morph_joint_shift: shape_morph_joint_shift(model, &avatar),
        seconds: t0.elapsed().as_secs_f64(),
        world_up,
        warnings,
        corrective_basis: avatar.corrective_basis.clone(),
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

/// Convert every clip under `--motion DIR` into the output folder (same
/// relative paths, extension from `--format`), in parallel. A bad clip is
/// reported and skipped; what was written stays. `progress` is called
/// after each clip.
pub fn export_batch(
    s: &ExportSettings,
    progress: &(dyn Fn(&Path, bool) + Sync),
) -> Result<BatchReport> {
    use rayon::prelude::*;
    let clips_dir = s
        .batch_dir()
        .ok_or_else(|| Error::setting(Setting::Motion, "a batch needs --motion DIR"))?;
    if s.output.format != Format::Folder {
        return Err(Error::output(
            &s.output.path,
            format!(
                "--motion {} is a folder of clips: -o must name an output folder \
                 (each clip becomes <folder>/<clip>.{}; --format sets the kind)",
                clips_dir.display(),
                s.format.format().extension()
            ),
        ));
    }
    let out_dir = &s.output.path;
    let ext = s.format.format().extension();
    let model = load_model(s.input.model.as_deref(), s.input.dmpl.as_deref())?;
    // harden: walker + output collisions (walk.rs)
    let walk = crate::walk::find_clips(clips_dir)?;
    let clips = walk.clips;
    crate::walk::output_paths(&clips, clips_dir, out_dir, ext)?;
    if clips.is_empty() {
        return Err(Error::setting(
            Setting::Motion,
            format!("{}: no .npz or .smpl clips found", clips_dir.display()),
        ));
    }
    let results: Vec<(PathBuf, std::result::Result<PathBuf, String>)> = clips
        .par_iter()
        .map(|clip| {
            let rel = clip.strip_prefix(clips_dir).unwrap_or(clip);
            let out = out_dir.join(rel).with_extension(ext);
            let mut one = s.clone();
            one.input.motion = vec![clip.clone()];
            one.output = Output {
                path: out.clone(),
                format: s.format.format(),
            };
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
    let mut inputs = vec![("SRC", s.source.as_path())];
    inputs.extend(s.dmpl.as_deref().map(|d| ("--dmpl", d)));
    crate::io::refuse_overwrite(&inputs, &[("-o", &s.output)])?;
    if model::extension(&s.output) != "npz" {
        return Err(Error::output(&s.output, "bodyport model files are .npz"));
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

/// Which rest mesh `bake` takes offsets from (and writes as `OUT.rest.obj`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum RestBase {
    /// The clip's shaped rest body (small offsets).
    #[default]
    Shaped,
    /// The model's template.
    Template,
}

/// Settings of `bodyport bake`. The texture options apply to `.exr`
/// outputs only; giving one for another output is an error.
#[derive(Debug, Clone, clap::Args)]
pub struct BakeSettings {
    #[command(flatten)]
    #[allow(missing_docs)]
    pub input: Inputs,
    /// Output: .exr (vertex-animation texture), .npy or a folder.
    #[arg(short, long)]
    pub output: Output,
    /// Texel contents: absolute positions, or offsets from the rest body
    /// [default: positions].
    #[arg(long, value_enum)]
    pub mode: Option<crate::export::vat::VatMode>,
    /// Offsets relative to the clip's shaped body (shaped) or the model
    /// template [default: shaped].
    #[arg(long, value_enum)]
    pub offset_base: Option<RestBase>,
    /// Texel precision [default: f32].
    #[arg(long, value_enum)]
    pub precision: Option<crate::export::vat::VatPrecision>,
    /// Also write per-frame vertex normals (OUT.normals.exr).
    #[arg(long)]
    pub normals: bool,
    /// Texture width limit; wider frames wrap onto several rows [default: 8192].
    #[arg(long)]
    pub max_width: Option<usize>,
    /// EXR compression [default: none].
    #[arg(long, value_enum)]
    pub compression: Option<crate::export::vat::VatCompression>,
}

impl BakeSettings {
    /// Bake settings with every texture option at its default.
    pub fn new(input: Inputs, output: Output) -> BakeSettings {
        BakeSettings {
            input,
            output,
            mode: None,
            offset_base: None,
            precision: None,
            normals: false,
            max_width: None,
            compression: None,
        }
    }

    fn texture_options_given(&self) -> bool {
        self.mode.is_some()
            || self.offset_base.is_some()
            || self.precision.is_some()
            || self.normals
            || self.max_width.is_some()
            || self.compression.is_some()
    }
}

/// `bodyport bake`: a vertex cache of a clip.
pub fn bake(s: &BakeSettings) -> Result<PoseReport> {
    bake_chunked(s, CHUNK)
}

/// [`bake`], evaluating and writing `chunk` frames at a time.
pub fn bake_chunked(s: &BakeSettings, chunk: usize) -> Result<PoseReport> {
    s.output
        .expect("bake", &[Format::Exr, Format::Npy, Format::Folder])?;
    let (normals, rest, sidecar) = crate::export::vat::companion_paths(&s.output.path);
    let mut outputs = vec![("-o", s.output.path.as_path())];
    if s.output.format == Format::Exr {
        outputs.extend([
            ("OUT.normals.exr", normals.as_path()),
            ("OUT.rest.obj", rest.as_path()),
            ("OUT.json", sidecar.as_path()),
        ]);
    }
    refuse_input_overwrite(&s.input, &[], &outputs)?;
    if s.input.motion.is_empty() {
        return Err(Error::setting(
            Setting::Motion,
            "bake needs --motion CLIP (use `pose` for a single pose)",
        ));
    }
    if s.output.format != Format::Exr && s.texture_options_given() {
        return Err(Error::setting(
            Setting::Vat,
            format!(
                "texture options apply to .exr outputs; {} is not one (drop them, or write .exr)",
                s.output
            ),
        ));
    }
    let p = prepare_input(&s.input, "bake")?;
    make_parent(&s.output.path)?;
    if s.output.format != Format::Exr {
        return write_frames(&p, &s.output, None, chunk);
    }
    let defaults = VatOptions::default();
    let vat = VatOptions {
        mode: s.mode.unwrap_or_default(),
        precision: s.precision.unwrap_or_default(),
        normals: s.normals,
        max_width: s.max_width.unwrap_or(defaults.max_width),
        compression: s.compression.unwrap_or_default(),
        base: match s.offset_base.unwrap_or_default() {
            RestBase::Shaped => offset_base_of(
                &p.model,
                &crate::rig::frame_coeffs(&p.batch, 0, p.model.n_shape_total()),
            ),
            RestBase::Template => OffsetBase::Template,
        },
        content_up: p.content_up.clone(),
    };
    let rest = rest_mesh(&p.model, &vat.base)?;
    let source = Evaluator {
        model: &p.model,
        batch: &p.batch,
        chunk,
    };
    let ir = frames_ir(&p.model, &rest, p.batch.n_frames, p.fps, &source);
    let r = crate::export::vat::write_vat(&ir, &vat, &s.output.path)?;
    Ok(PoseReport {
        frames: p.batch.n_frames,
        vertices: p.model.n_verts(),
        written: r.written,
        warnings: p.warnings,
    })
}

/// The offset base of per-frame coefficients `coeffs` (length S): only the
/// β range is kept, since expression and DMPL coefficients are motion that
/// the texture stores.
pub fn offset_base_of(model: &BodyModel, coeffs: &[f64]) -> OffsetBase {
    let mut c = vec![0.0; model.n_shape_total()];
    if let Some(r) = model.range(ShapeKind::Shape) {
        let end = (r.start + r.len).min(coeffs.len()).min(c.len());
        if r.start < end {
            c[r.start..end].copy_from_slice(&coeffs[r.start..end]);
        }
    }
    OffsetBase::Shaped(c)
}

/// The rest mesh (V, 3) that `base` names.
pub fn rest_mesh(model: &BodyModel, base: &OffsetBase) -> Result<Vec<f64>> {
    match base {
        OffsetBase::Template => Ok(model.v_template.clone()),
        OffsetBase::Shaped(c) => {
            if c.len() != model.n_shape_total() || c.iter().any(|x| !x.is_finite()) {
                return Err(Error::Unsupported {
                    path: model.source().to_path_buf(),
                    detail: format!(
                        "the offset base needs {} finite shape coefficients, found {}",
                        model.n_shape_total(),
                        c.len()
                    ),
                });
            }
            let mut out = vec![0.0; model.v_template.len()];
            model.shapedirs.blend(&model.v_template, c, &mut out);
            Ok(out)
        }
    }
}

/// Write already evaluated frames of `model` as a vertex-animation texture
/// (the rest mesh is the one `opts.base` names).
pub fn write_vat(
    model: &BodyModel,
    posed: &Posed,
    fps: Option<f64>,
    opts: &VatOptions,
    path: &Path,
) -> Result<VatReport> {
    let rest = rest_mesh(model, &opts.base)?;
    let source = InMemory { model, posed };
    let ir = frames_ir(model, &rest, posed.n_frames, fps, &source);
    crate::export::vat::write_vat(&ir, opts, path)
}
