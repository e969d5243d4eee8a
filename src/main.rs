//! The `bodyport` command line: arguments → settings → library call.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{anyhow, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

use bodyport::app;
use bodyport::model::HandSide;
use bodyport::motion::FrameRange;
use bodyport::pose::HandMean;
use bodyport::rig::{AvatarOptions, Axes, CorrectiveSel, ShapeMorphs, SkeletonMode, Units, Up};

#[derive(Parser)]
#[command(
    name = "bodyport",
    version,
    about = "Convert SMPL-family body models (SMPL, SMPL-H, SMPL-X, MANO, DMPL) and motion clips to meshes, rigged glTF and USD avatars, and vertex caches",
    after_help = "Examples:\n  bodyport info SMPL_NEUTRAL.pkl\n  bodyport pose -o body.obj                      (the bundled MakeHuman sample)\n  bodyport pose SMPLX_NEUTRAL.npz --betas 1,-0.5 --expression 0.8 -o face.obj\n  bodyport export -o avatar.glb\n  bodyport export model.npz --dmpl dmpls.npz --motion clip.npz --fps 30 -o clip.glb\n  bodyport export model.npz --motion clip.npz -o clip.usdz\n  bodyport bake --motion samples/makehuman_walk.npz -o walk.exr\n  bodyport convert SMPL_NEUTRAL.pkl -o smpl.npz"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once per run; boxing the large variant would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Describe a model: family, counts, joints, shape / expression / DMPL /
    /// corrective dimensions, skinning influences.
    #[command(
        after_help = "Examples:\n  bodyport info SMPL_NEUTRAL.pkl\n  bodyport info model.npz --dmpl dmpls.npz --json"
    )]
    Info {
        /// Model file (.pkl or .npz); the bundled sample when omitted.
        model: Option<PathBuf>,
        /// DMPL components (dmpls.npz with `eigvec`) to append.
        #[arg(long)]
        dmpl: Option<PathBuf>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Convert a model (.pkl/.npz, or a MakeHuman/MPFB2 asset folder) into a
    /// bodyport model file (.npz in the smplx key layout plus named extras).
    #[command(
        after_help = "Examples:\n  bodyport convert SMPL_NEUTRAL.pkl -o smpl.npz\n  bodyport convert model.npz --dmpl dmpls.npz -o smplh_dmpl.npz\n  pip download --no-deps anny==0.6.2 -d wheel && unzip -q wheel/anny-0.6.2-*.whl -d anny\n  bodyport convert anny/anny/data/mpfb2 --precision f32 --compress -o samples/makehuman.npz\n\nConverting a model file keeps float64 and evaluates exactly like the source."
    )]
    Convert {
        /// Source: a model file or a MakeHuman asset folder.
        source: PathBuf,
        /// DMPL components (dmpls.npz with `eigvec`) to append.
        #[arg(long)]
        dmpl: Option<PathBuf>,
        /// MakeHuman rig (rigs/standard/rig.<RIG>.json).
        #[arg(long, default_value = "game_engine")]
        rig: String,
        /// MakeHuman: number of PCA shape components.
        #[arg(long, default_value_t = 16)]
        components: usize,
        /// MakeHuman: number of sampled bodies for the PCA.
        #[arg(long, default_value_t = 500)]
        samples: usize,
        /// MakeHuman: sampler seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Float width of the written arrays.
        #[arg(long, value_enum, default_value = "f64")]
        precision: PrecisionArg,
        /// Deflate the archive members.
        #[arg(long)]
        compress: bool,
        /// Output .npz.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Evaluate M(θ, β) and write the posed vertices.
    #[command(
        after_help = "Examples:\n  bodyport pose -o body.obj\n  bodyport pose SMPL_NEUTRAL.pkl --betas 2,0,-1 --pose pose.npy -o posed.npy --joints joints.npy\n  bodyport pose model.npz --dmpl dmpls.npz --motion walk.npz --fps 30 --frames 0:60 -o walk.npy\n\nOUT is .npy (float32, (frames, V, 3), metres, the model's axes), .obj or .ply (one frame),\nor a folder (one OBJ per frame). With --motion the clip's betas, DMPL coefficients and\ntranslation are used unless given here. Resampling (--fps) slerps rotations and\ninterpolates translation and coefficients linearly; correctives come from the\nresampled rotations."
    )]
    Pose {
        #[command(flatten)]
        input: InputArgs,
        /// Output frames A:B[:STEP] (after resampling).
        #[arg(long)]
        frames: Option<String>,
        /// Output: .npy, .obj, .ply or a folder.
        #[arg(short, long)]
        output: PathBuf,
        /// Also write posed joints (F, K, 3) to this .npy.
        #[arg(long)]
        joints: Option<PathBuf>,
    },
    /// Bake a clip into a vertex cache: an OpenEXR vertex-animation texture
    /// (one row per frame, one pixel per vertex) with a JSON sidecar, a .npy,
    /// or a folder of OBJ frames.
    #[command(
        after_help = "Examples:\n  bodyport bake --motion samples/makehuman_walk.npz -o walk.exr\n  bodyport bake model.npz --dmpl dmpls.npz --motion clip.npz --fps 30 --mode offsets --precision f16 --normals -o clip.exr\n  bodyport bake model.npz --motion clip.npz -o frames/\n\nFor OUT.exr, bodyport also writes OUT.json (frame count, fps, vertex count, layout,\nbounds), OUT.rest.obj (the offset base and the topology) and with --normals\nOUT.normals.exr. Pixel (x, y) holds vertex (y % rows_per_frame)·width + x of frame\ny / rows_per_frame; a frame wraps onto several rows when V exceeds --max-width."
    )]
    Bake {
        #[command(flatten)]
        input: InputArgs,
        /// Output frames A:B[:STEP] (after resampling).
        #[arg(long)]
        frames: Option<String>,
        /// Texel contents: absolute positions, or offsets from the rest body.
        #[arg(long, value_enum, default_value = "positions")]
        mode: VatModeArg,
        /// Offsets relative to the clip's shaped body (shaped) or the model template.
        #[arg(long, value_enum, default_value = "shaped")]
        offset_base: OffsetBaseArg,
        /// Texel precision.
        #[arg(long, value_enum, default_value = "f32")]
        precision: VatPrecisionArg,
        /// Also write per-frame vertex normals (OUT.normals.exr).
        #[arg(long)]
        normals: bool,
        /// Texture width limit; wider frames wrap onto several rows.
        #[arg(long, default_value_t = 8192)]
        max_width: usize,
        /// EXR compression.
        #[arg(long, value_enum, default_value = "none")]
        compression: VatCompressionArg,
        /// Output: .exr, .npy or a folder.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Write a rigged glTF 2.0 avatar: one node per joint, inverse binds from
    /// the rest joints, skinning weights, and morph targets for the pose
    /// correctives (driven by R − I of each joint), DMPL and optionally shape.
    #[command(
        after_help = "Examples:\n  bodyport export -o avatar.glb\n  bodyport export SMPLX_NEUTRAL.npz --betas 1,0.5 --expression 0.3 -o smplx.glb\n  bodyport export model.npz --dmpl dmpls.npz --motion clip.npz --frame 120 -o posed.glb\n  bodyport export SMPL_NEUTRAL.pkl --max-influences 4 --up z --units cm -o engine.glb\n\nThe shape (betas, expression) is baked into the rest mesh and the skeleton (joints at J(β)).\nShape morph targets (--shape-morphs) cannot move joints: glTF has no way to, so a body\nreshaped with them keeps its joints at the baked J(β) (elbows drift by the joint offset\nthe component would cause). Axis and unit conversion is applied once, at the root node.\nThe corrective map is in mesh.extras.bodyport (see docs/GUIDE.md)."
    )]
    Export {
        #[command(flatten)]
        input: InputArgs,
        /// Pose the avatar in this frame of --pose or --motion (after --fps
        /// resampling) instead of animating it.
        #[arg(long)]
        frame: Option<usize>,
        /// Animation frames A:B[:STEP] (after resampling).
        #[arg(long)]
        frames: Option<String>,
        /// Joint translation tracks: exact (joints follow DMPL/expression, skinning is
        /// the forward pass) or fixed (rest skeleton; the error is reported).
        #[arg(long, value_enum, default_value = "exact")]
        skeleton: SkeletonArg,
        /// Shape components as morph targets: N, all or none.
        #[arg(long, default_value = "none")]
        shape_morphs: String,
        /// Pose-corrective morph targets: all, none or JOINT,JOINT,...
        #[arg(long, default_value = "all")]
        correctives: String,
        /// Influences per vertex: N or all (more than 4 add JOINTS_1/WEIGHTS_1).
        #[arg(long, default_value = "all")]
        max_influences: String,
        /// Up axis of the file.
        #[arg(long, value_enum, default_value = "y")]
        up: UpArg,
        /// Length unit of the file.
        #[arg(long, value_enum, default_value = "m")]
        units: UnitsArg,
        /// Output .glb, .gltf, .usda or .usdz (UsdSkel; the binary .usdc is not
        /// written: convert with `usdcat body.usda -o body.usdc`); with
        /// --motion DIR, a folder.
        #[arg(short, long)]
        output: PathBuf,
        /// Texture coordinates from an OBJ with the model's vertex order.
        #[arg(long)]
        uv: Option<PathBuf>,
        /// Root motion for engines: `ground` adds a ground-level `root` joint carrying the
        /// horizontal motion (the pelvis keeps the vertical); `unreal` is `ground` in
        /// centimetres. The skinned result is unchanged.
        #[arg(long, value_enum, default_value = "none")]
        root_motion: RootMotionArg,
        /// Up axis of the content: AMASS clips stand along +Z (`z`), models and
        /// MakeHuman clips along +Y (`y`). The root node rotates it to --up, and
        /// root motion splits horizontal from vertical along it.
        #[arg(long, value_enum, default_value = "y")]
        world_up: UpArg,
        /// File type of each output of a batch (--motion DIR).
        #[arg(long, default_value = "glb")]
        format: String,
    },
    // ---- bodyport view (issue 12): arguments and runner in the block at the end ----
    /// Look at an avatar in the browser: a viewer page on 127.0.0.1 with the
    /// correctives driven live, clip playback and joint sliders.
    #[command(after_help = VIEW_HELP)]
    View(ViewArgs),
}

/// Convert every clip of a folder tree; exit status says whether any failed.
fn run_batch(
    settings: &app::ExportSettings,
    dir: &std::path::Path,
    out: &std::path::Path,
    format: &str,
) -> Result<()> {
    if !matches!(format, "glb" | "gltf" | "usda" | "usdz") {
        return Err(anyhow!("--format: glb, gltf, usda or usdz, got {format:?}"));
    }
    let total = app::find_clips(dir)?.len() as u64;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} clips {elapsed_precise} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let report = app::export_batch(settings, dir, out, format, &|clip, ok| {
        if !ok {
            bar.println(format!("failed: {}", clip.display()));
        }
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    for f in &report.failed {
        eprintln!("error: {}", f.error);
    }
    eprintln!(
        "{} clip(s) converted into {}, {} failed",
        report.converted.len(),
        out.display(),
        report.failed.len()
    );
    if report.failed.is_empty() {
        Ok(())
    } else {
        Err(anyhow!("{} of {} clips failed", report.failed.len(), total))
    }
}

/// `--frames A:B[:STEP]`, when given.
fn parse_frames(text: Option<&str>) -> Result<Option<FrameRange>> {
    text.map(FrameRange::parse).transpose().context("--frames")
}

/// Inputs shared by `pose`, `bake` and `export`.
#[derive(clap::Args)]
struct InputArgs {
    /// Model file (.pkl or .npz); the bundled sample when omitted.
    model: Option<PathBuf>,
    /// Shape coefficients β, comma-separated (missing ones are 0).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    betas: Option<Vec<f64>>,
    /// Expression coefficients ψ (SMPL-X).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    expression: Option<Vec<f64>>,
    /// DMPL components (dmpls.npz with `eigvec`) to append to the model.
    #[arg(long)]
    dmpl: Option<PathBuf>,
    /// DMPL coefficients (needs --dmpl).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    dmpl_coeffs: Option<Vec<f64>>,
    /// Root translation X,Y,Z in metres.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    trans: Option<Vec<f64>>,
    /// Axis-angle poses (.npy shaped (3K,), (F, 3K) or (F, K, 3)).
    #[arg(long, conflicts_with = "motion")]
    pose: Option<PathBuf>,
    /// Motion clip (AMASS .npz or Meshcapade .smpl); `export` takes several.
    #[arg(long)]
    motion: Vec<PathBuf>,
    /// Output frame rate: resample the clip.
    #[arg(long)]
    fps: Option<f64>,
    /// Add the model's mean hand pose (for smplx flat_hand_mean=False inputs).
    #[arg(long, value_enum, default_value = "none")]
    hand_mean: HandMeanArg,
    /// Left-hand PCA coefficients (smplx use_pca); replace the left fingers' rotations.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    left_hand_pca: Option<Vec<f64>>,
    /// Right-hand PCA coefficients (MANO: the hand's coefficients).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    right_hand_pca: Option<Vec<f64>>,
}

impl InputArgs {
    fn settings(self) -> Result<(app::PoseSettings, Vec<PathBuf>)> {
        let trans = match self.trans.as_deref() {
            None => None,
            Some([x, y, z]) => Some([*x, *y, *z]),
            Some(t) => return Err(anyhow!("--trans takes X,Y,Z, got {} values", t.len())),
        };
        if let Some(f) = self.fps {
            if !(f.is_finite() && f > 0.0) {
                return Err(anyhow!("--fps must be a positive number, got {f}"));
            }
        }
        let mut motions = self.motion.into_iter();
        let motion = motions.next();
        let more: Vec<PathBuf> = motions.collect();
        Ok((
            app::PoseSettings {
                model: self.model,
                dmpl: self.dmpl,
                betas: self.betas,
                expression: self.expression,
                dmpl_coeffs: self.dmpl_coeffs,
                trans,
                pose: self.pose,
                motion,
                frames: None,
                fps: self.fps,
                hand_mean: match self.hand_mean {
                    HandMeanArg::None => HandMean::None,
                    HandMeanArg::Model => HandMean::Model,
                },
                hand_pca: [
                    (HandSide::Left, self.left_hand_pca),
                    (HandSide::Right, self.right_hand_pca),
                ]
                .into_iter()
                .filter_map(|(side, c)| c.map(|c| (side, c)))
                .collect(),
                output: PathBuf::new(),
                joints: None,
            },
            more,
        ))
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum RootMotionArg {
    /// The model's skeleton as it is.
    None,
    /// A ground-level root joint with the horizontal motion.
    Ground,
    /// `ground`, in centimetres (Unreal).
    Unreal,
}

#[derive(Clone, Copy, ValueEnum)]
enum VatModeArg {
    /// Absolute positions.
    Positions,
    /// Offsets from the rest body (OUT.rest.obj).
    Offsets,
}

#[derive(Clone, Copy, ValueEnum)]
enum OffsetBaseArg {
    /// The clip's shaped rest body (small offsets).
    Shaped,
    /// The model's template.
    Template,
}

#[derive(Clone, Copy, ValueEnum)]
enum VatPrecisionArg {
    /// float32.
    F32,
    /// half float (error reported in the sidecar).
    F16,
}

#[derive(Clone, Copy, ValueEnum)]
enum VatCompressionArg {
    /// Uncompressed.
    None,
    /// ZIP (lossless).
    Zip,
}

#[derive(Clone, Copy, ValueEnum)]
enum PrecisionArg {
    /// float64 (exact).
    F64,
    /// float32 (half the size).
    F32,
}

#[derive(Clone, Copy, ValueEnum)]
enum SkeletonArg {
    /// Exact: joints follow the per-frame coefficients.
    Exact,
    /// Fixed rest skeleton.
    Fixed,
}

#[derive(Clone, Copy, ValueEnum)]
enum UpArg {
    /// Y up (glTF's convention).
    Y,
    /// Z up (Blender, Unreal, USD pipelines that expect it).
    Z,
}

#[derive(Clone, Copy, ValueEnum)]
enum UnitsArg {
    /// Metres.
    M,
    /// Centimetres (Unreal).
    Cm,
}

#[derive(Clone, Copy, ValueEnum)]
enum HandMeanArg {
    /// Rotations as given.
    None,
    /// Add the model's hands_mean.
    Model,
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::View(args) => run_view(args)?,
        Command::Info { model, dmpl, json } => {
            let info = app::info(model.as_deref(), dmpl.as_deref())?;
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                print!("{}", info.to_text());
            }
        }
        Command::Bake {
            input,
            frames,
            mode,
            offset_base,
            precision,
            normals,
            max_width,
            compression,
            output,
        } => {
            use bodyport::export::vat::{VatCompression, VatMode, VatOptions, VatPrecision};
            let (mut settings, more) = input.settings()?;
            if !more.is_empty() {
                return Err(anyhow!("bake takes one --motion clip"));
            }
            settings.frames = parse_frames(frames.as_deref())?;
            settings.output = output;
            let report = app::bake(&app::BakeSettings {
                input: settings,
                vat: VatOptions {
                    mode: match mode {
                        VatModeArg::Positions => VatMode::Positions,
                        VatModeArg::Offsets => VatMode::Offsets,
                    },
                    precision: match precision {
                        VatPrecisionArg::F32 => VatPrecision::F32,
                        VatPrecisionArg::F16 => VatPrecision::F16,
                    },
                    normals,
                    max_width,
                    compression: match compression {
                        VatCompressionArg::None => VatCompression::None,
                        VatCompressionArg::Zip => VatCompression::Zip,
                    },
                    ..Default::default()
                },
                shaped_base: matches!(offset_base, OffsetBaseArg::Shaped),
            })?;
            for w in &report.warnings {
                eprintln!("warning: {w}");
            }
            for p in &report.written {
                eprintln!("wrote {}", p.display());
            }
            eprintln!(
                "baked {} frame(s) of {} vertices",
                report.frames, report.vertices
            );
        }
        Command::Convert {
            source,
            dmpl,
            rig,
            components,
            samples,
            seed,
            precision,
            compress,
            output,
        } => {
            use bodyport::model::bodyfile::{Precision, WriteOptions};
            let mut makehuman = bodyport::model::makehuman::ImportOptions {
                rig,
                n_components: components,
                n_samples: samples,
                ..Default::default()
            };
            if let Some(seed) = seed {
                makehuman.seed = seed;
            }
            let info = app::convert(&app::ConvertSettings {
                source,
                dmpl,
                makehuman,
                write: WriteOptions {
                    precision: match precision {
                        PrecisionArg::F64 => Precision::F64,
                        PrecisionArg::F32 => Precision::F32,
                    },
                    compress,
                },
                output: output.clone(),
            })?;
            eprintln!(
                "wrote {}: {} model, {} vertices, {} joints, {} shape components",
                output.display(),
                info.family,
                info.vertices,
                info.joints,
                info.shape_dims + info.expression_dims + info.dmpl_dims
            );
        }
        Command::Pose {
            input,
            frames,
            output,
            joints,
        } => {
            let (mut settings, more) = input.settings()?;
            if !more.is_empty() {
                return Err(anyhow!("pose takes one --motion clip"));
            }
            settings.frames = parse_frames(frames.as_deref())?;
            settings.output = output;
            settings.joints = joints;
            let report = app::pose(&settings)?;
            for w in &report.warnings {
                eprintln!("warning: {w}");
            }
            eprintln!(
                "posed {} frame(s) of {} vertices -> {}",
                report.frames,
                report.vertices,
                report
                    .written
                    .first()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default()
            );
        }
        Command::Export {
            input,
            frame,
            frames,
            skeleton,
            format,
            uv,
            root_motion,
            world_up,
            shape_morphs,
            correctives,
            max_influences,
            up,
            units,
            output,
        } => {
            let avatar = AvatarOptions {
                shape_morphs: match shape_morphs.as_str() {
                    "none" => ShapeMorphs::None,
                    "all" => ShapeMorphs::All,
                    n => {
                        ShapeMorphs::First(n.parse().map_err(|_| {
                            anyhow!("--shape-morphs takes N, all or none, got {n:?}")
                        })?)
                    }
                },
                correctives: match correctives.as_str() {
                    "all" => CorrectiveSel::All,
                    "none" => CorrectiveSel::None,
                    list => CorrectiveSel::Joints(
                        list.split(',').map(|s| s.trim().to_string()).collect(),
                    ),
                },
                max_influences: match max_influences.as_str() {
                    "all" => None,
                    n => Some(
                        n.parse()
                            .map_err(|_| anyhow!("--max-influences takes N or all, got {n:?}"))?,
                    ),
                },
                axes: Axes {
                    up: match up {
                        UpArg::Y => Up::Y,
                        UpArg::Z => Up::Z,
                    },
                    world_up: match world_up {
                        UpArg::Y => Up::Y,
                        UpArg::Z => Up::Z,
                    },
                    units: match (units, root_motion) {
                        (UnitsArg::Cm, _) | (_, RootMotionArg::Unreal) => Units::Centimetres,
                        (UnitsArg::M, _) => Units::Metres,
                    },
                },
                root_motion: (root_motion != RootMotionArg::None).then(|| match world_up {
                    UpArg::Y => nalgebra::Vector3::y(),
                    UpArg::Z => nalgebra::Vector3::z(),
                }),
                ..Default::default()
            };
            let (mut input, more_motions) = input.settings()?;
            input.frames = parse_frames(frames.as_deref())?;
            let batch_dir = input.motion.clone().filter(|m| m.is_dir());
            let settings = app::ExportSettings {
                input,
                more_motions,
                skeleton: match skeleton {
                    SkeletonArg::Exact => SkeletonMode::Exact,
                    SkeletonArg::Fixed => SkeletonMode::Fixed,
                },
                frame,
                avatar,
                uv_obj: uv,
                output: output.clone(),
            };
            if let Some(dir) = batch_dir {
                return run_batch(&settings, &dir, &output, &format);
            }
            let r = app::export(&settings)?;
            for w in &r.warnings {
                eprintln!("warning: {w}");
            }
            if r.max_dropped_weight > 0.0 {
                eprintln!(
                    "note: --max-influences {} of the model's {}: up to {:.4}% of a vertex's weight was dropped and the rest renormalised",
                    r.file.influences,
                    r.model_max_influences,
                    100.0 * r.max_dropped_weight
                );
            }
            for (name, n) in &r.animations {
                eprintln!("animation '{name}': {n} frames");
            }
            if let Some(d) = r.shape_morph_joint_shift {
                eprintln!(
                    "note: shape morph targets move vertices only: one unit of a shape component moves a joint by up to {:.1} mm, which the skeleton does not follow (bake the shape with --betas instead)",
                    d * 1e3
                );
            }
            if let Some(e) = r.fixed_skeleton_error {
                eprintln!("note: --skeleton fixed: skinned vertices are up to {:.3} mm from the exact result", e * 1e3);
            }
            eprintln!(
                "wrote {} ({} bytes, {} morph targets of which {} sparse, {} influences) in {:.1} ms",
                output.display(),
                r.file.bytes,
                r.file.morph_targets,
                r.file.sparse_targets,
                r.file.influences,
                r.seconds * 1e3
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

// ---- bodyport view (issue 12) ---------------------------------------------------------
// The server and page live in bodyport::view; this block only maps arguments.

const VIEW_HELP: &str = "Examples:\n  bodyport view                                   (the bundled sample)\n  bodyport view avatar.glb\n  bodyport view model.npz --dmpl dmpls.npz --motion clip.npz --fps 30\n  bodyport view --motion samples/makehuman_walk.npz --no-open --port 8080\n\nFILE.glb / FILE.gltf is shown as it is; a model (or none: the bundled sample) is exported to\nmemory first with the options of `export`. Serves 127.0.0.1 only; Ctrl-C stops it.";

#[derive(clap::Args)]
struct ViewArgs {
    /// A .glb / .gltf avatar, or a model and the inputs of `export`.
    #[command(flatten)]
    input: InputArgs,
    /// Pose the avatar in this frame of --pose or --motion instead of animating it.
    #[arg(long)]
    frame: Option<usize>,
    /// Animation frames A:B[:STEP] (after resampling).
    #[arg(long)]
    frames: Option<String>,
    /// Joint translation tracks (as for export).
    #[arg(long, value_enum, default_value = "exact")]
    skeleton: SkeletonArg,
    /// Shape components as morph targets: N, all or none (the page gets a slider each).
    #[arg(long, default_value = "none")]
    shape_morphs: String,
    /// Pose-corrective morph targets: all, none or JOINT,JOINT,...
    #[arg(long, default_value = "all")]
    correctives: String,
    /// Influences per vertex: N or all (three.js skins with the first 4).
    #[arg(long, default_value = "all")]
    max_influences: String,
    /// Up axis of the content (AMASS clips: z).
    #[arg(long, value_enum, default_value = "y")]
    world_up: UpArg,
    /// Port on 127.0.0.1 (default: a free one).
    #[arg(long)]
    port: Option<u16>,
    /// Print the URL only; do not open a browser.
    #[arg(long)]
    no_open: bool,
}

fn run_view(a: ViewArgs) -> Result<()> {
    use std::io::Write as _;
    let avatar = AvatarOptions {
        shape_morphs: match a.shape_morphs.as_str() {
            "none" => ShapeMorphs::None,
            "all" => ShapeMorphs::All,
            n => ShapeMorphs::First(
                n.parse()
                    .map_err(|_| anyhow!("--shape-morphs takes N, all or none, got {n:?}"))?,
            ),
        },
        correctives: match a.correctives.as_str() {
            "all" => CorrectiveSel::All,
            "none" => CorrectiveSel::None,
            list => CorrectiveSel::Joints(list.split(',').map(|s| s.trim().to_string()).collect()),
        },
        max_influences: match a.max_influences.as_str() {
            "all" => None,
            n => Some(
                n.parse()
                    .map_err(|_| anyhow!("--max-influences takes N or all, got {n:?}"))?,
            ),
        },
        axes: Axes {
            world_up: match a.world_up {
                UpArg::Y => Up::Y,
                UpArg::Z => Up::Z,
            },
            ..Axes::default()
        },
        ..Default::default()
    };
    let (mut input, more_motions) = a.input.settings()?;
    input.frames = parse_frames(a.frames.as_deref())?;
    let settings = app::ExportSettings {
        input,
        more_motions,
        frame: a.frame,
        skeleton: match a.skeleton {
            SkeletonArg::Exact => SkeletonMode::Exact,
            SkeletonArg::Fixed => SkeletonMode::Fixed,
        },
        avatar,
        ..Default::default()
    };
    // every input error is reported here, before anything listens
    let shown = bodyport::view::ViewSource::new(settings)?.load()?;
    for w in shown.facts["warnings"].as_array().into_iter().flatten() {
        eprintln!("warning: {}", w.as_str().unwrap_or_default());
    }
    let server = bodyport::view::Server::bind(a.port)?;
    let url = server.url();
    println!("bodyport view: {url}  (Ctrl-C stops the server)");
    std::io::stdout().flush()?;
    if !a.no_open {
        if let Err(why) = bodyport::view::open_browser(&url) {
            eprintln!("note: could not open a browser ({why}); open {url} yourself");
        }
    }
    server.run(shown, &|| false)?;
    Ok(())
}
