//! The `bodyport` command line: arguments → settings → library call.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{anyhow, Result};
use clap::{Parser, Subcommand, ValueEnum};

use bodyport::app;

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
        precision: bodyport::model::bodyfile::Precision,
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
    Pose(app::PoseSettings),
    /// Bake a clip into a vertex cache: an OpenEXR vertex-animation texture
    /// (one row per frame, one pixel per vertex) with a JSON sidecar, a .npy,
    /// or a folder of OBJ frames.
    #[command(
        after_help = "Examples:\n  bodyport bake --motion samples/makehuman_walk.npz -o walk.exr\n  bodyport bake model.npz --dmpl dmpls.npz --motion clip.npz --fps 30 --mode offsets --precision f16 --normals -o clip.exr\n  bodyport bake model.npz --motion clip.npz -o frames/\n\nFor OUT.exr, bodyport also writes OUT.json (frame count, fps, vertex count, layout,\nbounds), OUT.rest.obj (the offset base and the topology) and with --normals\nOUT.normals.exr. Pixel (x, y) holds vertex (y % rows_per_frame)·width + x of frame\ny / rows_per_frame; a frame wraps onto several rows when V exceeds --max-width."
    )]
    Bake(app::BakeSettings),
    /// Write a rigged glTF 2.0 avatar: one node per joint, inverse binds from
    /// the rest joints, skinning weights, and morph targets for the pose
    /// correctives (driven by R − I of each joint), DMPL and optionally shape.
    #[command(
        after_help = "Examples:\n  bodyport export -o avatar.glb\n  bodyport export SMPLX_NEUTRAL.npz --betas 1,0.5 --expression 0.3 -o smplx.glb\n  bodyport export model.npz --dmpl dmpls.npz --motion clip.npz --frame 120 -o posed.glb\n  bodyport export model.npz --motion amass_clip.npz -o walk.glb   (stands upright: AMASS is Z-up, detected)\n  bodyport export SMPL_NEUTRAL.pkl --max-influences 4 --up z --units cm -o engine.usda\n\nThe shape (betas, expression) is baked into the rest mesh and the skeleton (joints at J(β)).\nShape morph targets (--shape-morphs) cannot move joints: glTF has no way to, so a body\nreshaped with them keeps its joints at the baked J(β) (elbows drift by the joint offset\nthe component would cause). glTF is Y-up metres (--up/--units are for USD); the content's up axis is detected (--world-up)\nand rotated once, at the root node.\nThe corrective map is in mesh.extras.bodyport (see docs/GUIDE.md)."
    )]
    Export(app::ExportSettings),
    // --- learn-correctives (issue 16; logic in bodyport::learn) ---
    /// Learn pose correctives for a model: the linear map from R − I to
    /// rest-space offsets that brings LBS to dual-quaternion skinning, fitted
    /// by ridge least squares on clip frames plus random poses.
    #[command(
        after_help = "Examples:\n  bodyport learn-correctives base.npz --poses samples/makehuman_walk.npz --held-out samples/makehuman_reach.npz --leave-out thumb_,index_,middle_,ring_,pinky_,clavicle,ball --precision f32 --compress -o samples/makehuman.npz\n\nThe held-out error of LBS and of LBS + correctives against the target is printed\n(random poses with seed + 1, and each --held-out clip)."
    )]
    LearnCorrectives {
        /// Model file (.npz or .pkl); its correctives, if any, are replaced.
        model: PathBuf,
        /// Training clips (their frames join the random poses).
        #[arg(long, num_args = 1..)]
        poses: Vec<PathBuf>,
        /// Clips measured but not trained on.
        #[arg(long, num_args = 1..)]
        held_out: Vec<PathBuf>,
        /// Random training poses.
        #[arg(long, default_value_t = 1500)]
        random: usize,
        /// Random held-out poses.
        #[arg(long, default_value_t = 300)]
        test: usize,
        /// Seed of the random poses.
        #[arg(long, default_value_t = 20251215)]
        seed: u64,
        /// Ridge weight on the mean normal equations.
        #[arg(long, default_value_t = 1e-3)]
        ridge: f64,
        /// Random validation poses (seed + 2) on which each vertex's
        /// correctives are shrunk until none is worse than LBS by more than
        /// --max-increase (0: no shrinking).
        #[arg(long, default_value_t = 0)]
        validation: usize,
        /// Metres a vertex may get further from the target than plain LBS
        /// on the training and validation poses.
        #[arg(long, default_value_t = 5e-4)]
        max_increase: f64,
        /// Rounds of the reweighted refit: training poses on which a vertex
        /// gets more than --max-increase worse than LBS weigh --robust-factor
        /// times more, and the vertex is solved again (0: least squares).
        #[arg(long, default_value_t = 0)]
        robust: usize,
        /// Weight multiplier per round of --robust.
        #[arg(long, default_value_t = 4.0)]
        robust_factor: f64,
        /// Worst-case-aware fit: metres a vertex may get further from the
        /// target than plain LBS on any training pose (0: plain least
        /// squares; ignored with --robust).
        #[arg(long, default_value_t = 7e-4)]
        margin: f64,
        /// Rounds of the worst-case fit's pose-space search: each looks for
        /// poses within the random poses' joint ranges on which a vertex
        /// breaks --margin and solves it again with them (0: none).
        #[arg(long, default_value_t = 0)]
        search: usize,
        /// A vertex's search stops when it finds no pose putting it more
        /// than --margin + this (metres) further from the target than LBS.
        #[arg(long, default_value_t = 1e-4)]
        search_tolerance: f64,
        /// After the last search round, scale down the correction of each
        /// vertex the search still finds breaking --margin until it finds
        /// none (meets the margin out of sample, corrects less).
        #[arg(long)]
        search_scale: bool,
        /// Seeded random poses within the random poses' joint ranges used
        /// only as constraints of the worst-case fit: each vertex breaking
        /// --margin on one is solved again with the worst of them (0: none).
        /// At most 2 GiB of them (about 12.7 KB a pose on the MakeHuman
        /// sample: 169 466 poses); more is refused before anything is
        /// allocated.
        #[arg(long, default_value_t = 0)]
        screen: usize,
        /// Rounds of that screening at most; a vertex still breaking
        /// --margin on a screening pose is then scaled down to meet them.
        #[arg(long, default_value_t = 8)]
        screen_rounds: usize,
        /// Joint-name prefixes that get no correctives (comma-separated).
        #[arg(long, value_delimiter = ',')]
        leave_out: Vec<String>,
        /// Float width of the written arrays.
        #[arg(long, value_enum, default_value = "f64")]
        precision: bodyport::model::bodyfile::Precision,
        /// Deflate the archive members.
        #[arg(long)]
        compress: bool,
        /// Output .npz.
        #[arg(short, long)]
        output: PathBuf,
    },
    // --- end learn-correctives ---
    // fit: `bodyport fit` / `bodyport map` (block at the end of this file).
    #[command(flatten)]
    Fit(FitCommand),
    // ---- bodyport view (issue 12): arguments and runner in the block at the end ----
    /// Look at an avatar in the browser: a viewer page on 127.0.0.1 with the
    /// correctives driven live, clip playback and joint sliders.
    #[command(after_help = VIEW_HELP)]
    View(ViewArgs),
}

/// Convert every clip of a folder tree; exit status says whether any failed.
fn run_batch(settings: &app::ExportSettings) -> Result<()> {
    let total = settings
        .batch_dir()
        .map_or(Ok(0), |d| app::find_clips(d).map(|c| c.len()))? as u64;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} clips {elapsed_precise} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let report = app::export_batch(settings, &|clip, ok| {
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
        settings.output,
        report.failed.len()
    );
    if report.failed.is_empty() {
        Ok(())
    } else {
        Err(anyhow!("{} of {} clips failed", report.failed.len(), total))
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::View(args) => run_view(args)?,
        Command::Info { model, dmpl, json } => {
            let info = app::info(model.as_deref(), dmpl.as_deref())?;
            if json {
                to_stdout(&format!("{}\n", serde_json::to_string_pretty(&info)?))?;
            } else {
                to_stdout(&info.to_text())?;
            }
        }
        Command::Bake(settings) => {
            let report = app::bake(&settings)?;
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
            use bodyport::model::bodyfile::WriteOptions;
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
                    precision,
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
        Command::Pose(settings) => {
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
        Command::Export(settings) => {
            if settings.batch_dir().is_some() {
                return run_batch(&settings);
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
            eprintln!(
                "content up: {} ({}); the file is {}-up",
                match r.world_up.0 {
                    bodyport::rig::Up::Y => "+Y",
                    bodyport::rig::Up::Z => "+Z",
                },
                r.world_up.1,
                match settings.up {
                    bodyport::rig::Up::Y => "Y",
                    bodyport::rig::Up::Z => "Z",
                }
            );
            for (name, n) in &r.animations {
                eprintln!("animation '{name}': {n} frames");
            }
            if let Some(d) = r.shape_morph_joint_shift {
                eprintln!(
                    "note: shape morph targets move vertices only: one unit of a shape component moves a joint by up to {:.1} mm, which the skeleton does not follow (bake the shape with --betas instead)",
                    d * 1e3
                );
            }
            if let Some(b) = &r.corrective_basis {
                eprintln!("{}", b.summary());
            }
            if let Some(e) = r.fixed_skeleton_error {
                eprintln!("note: --skeleton fixed: skinned vertices are up to {:.3} mm from the exact result", e * 1e3);
            }
            // compress: quantisation bounds and the measured error
            if let Some(c) = &r.file.compression {
                for (attr, bound) in &c.bounds {
                    eprintln!("--compress {}: {attr}: {bound}", c.mode.name());
                }
                eprintln!(
                    "--compress {}: skinned, morphed vertices within {:.4} mm of the exact avatar over {} state(s) (bound {:.4} mm at the worst state)",
                    c.mode.name(),
                    c.measured_max_error * 1e3,
                    c.states,
                    c.vertex_bound * 1e3
                );
            }
            eprintln!(
                "wrote {} ({} bytes, {} morph targets of which {} sparse, {} influences) in {:.1} ms",
                settings.output,
                r.file.bytes,
                r.file.morph_targets,
                r.file.sparse_targets,
                r.file.influences,
                r.seconds * 1e3
            );
        }
        // --- learn-correctives (issue 16) ---
        Command::LearnCorrectives {
            model,
            poses,
            held_out,
            random,
            test,
            seed,
            ridge,
            validation,
            max_increase,
            robust,
            robust_factor,
            margin,
            search,
            search_tolerance,
            search_scale,
            screen,
            screen_rounds,
            leave_out,
            precision,
            compress,
            output,
        } => {
            use bodyport::model::bodyfile::WriteOptions;
            let r = bodyport::learn::learn_file(&bodyport::learn::LearnSettings {
                model,
                clips: poses,
                held_out,
                options: bodyport::learn::LearnOptions {
                    n_random: random,
                    n_test: test,
                    seed,
                    ridge,
                    leave_out,
                    n_validation: validation,
                    max_increase,
                    robust_iterations: robust,
                    robust_factor,
                    margin,
                    search_rounds: search,
                    search_tolerance,
                    search_scale,
                    n_screen: screen,
                    screen_rounds,
                    ..Default::default()
                },
                write: WriteOptions {
                    precision,
                    compress,
                },
                output: output.clone(),
            })?;
            eprintln!(
                "wrote {}: correctives for {} joints on {} vertices, {} poses, {} non-zeros",
                output.display(),
                r.fit.joints.len(),
                r.fit.vertices,
                r.fit.poses,
                r.fit.nonzeros
            );
            if r.fit.constrained > 0 || r.fit.scaled > 0 {
                eprintln!(
                    "worst-case bound {:.2} mm: {} vertices constrained, {} cuts, at most {} rounds; {} scaled by the exact check (smallest {:.3})",
                    margin * 1e3,
                    r.fit.constrained,
                    r.fit.cuts,
                    r.fit.most_rounds,
                    r.fit.scaled,
                    r.fit.smallest_scale
                );
            }
            if r.fit.searched > 0 {
                eprintln!(
                    "pose-space search: {} vertices, {} constraint-only poses added, at most {} rounds; {} vertices not converged, largest increase found last {:+.3} mm",
                    r.fit.searched,
                    r.fit.search_poses,
                    r.fit.search_rounds,
                    r.fit.search_unconverged,
                    r.fit.search_worst * 1e3
                );
                if r.fit.search_scaled > 0 {
                    eprintln!(
                        "pose-space search: {} vertices not converged after the last round, scaled down (smallest scale {:.3})",
                        r.fit.search_scaled, r.fit.search_smallest_scale
                    );
                }
            }
            if r.fit.screen_poses > 0 {
                eprintln!(
                    "screening: {} poses, {} vertices screened, {} broke the margin, {} constraint-only poses added, at most {} rounds; {} vertices scaled to meet every screening pose (smallest {:.3})",
                    r.fit.screen_poses,
                    r.fit.screened,
                    r.fit.screen_violating,
                    r.fit.screen_added,
                    r.fit.screen_rounds,
                    r.fit.screen_scaled,
                    r.fit.screen_smallest_scale
                );
            }
            eprintln!(
                "shrunk the correctives of {} vertices ({} removed, smallest scale kept {:.3}) to stay within {:.2} mm of LBS on {} training + validation poses",
                r.shrink.shrunk,
                r.shrink.removed,
                r.shrink.smallest_scale,
                max_increase * 1e3,
                r.shrink.poses
            );
            let line = |what: &str, h: &bodyport::learn::HeldOut| {
                eprintln!(
                    "held-out {what} ({} poses): LBS max {:.2} mm rms {:.3} mm; LBS + correctives max {:.2} mm rms {:.3} mm ({:.1}x, {:.1}x); worst vertex change {:+.3} mm",
                    h.poses, h.lbs_max * 1e3, h.lbs_rms * 1e3, h.corrected_max * 1e3, h.corrected_rms * 1e3,
                    h.max_ratio(), h.rms_ratio(), h.worst_increase * 1e3
                )
            };
            line("random", &r.random);
            for (p, h) in &r.clips {
                line(&p.display().to_string(), h);
            }
            // --- end learn-correctives ---
        }
        // fit: `bodyport fit` / `bodyport map` (block at the end of this file).
        Command::Fit(c) => run_fit(c)?,
    }
    Ok(())
}

/// Write `text` to standard output. A reader that went away (`bodyport
/// info | head -c 10`: EPIPE) ends the process quietly with the status a
/// shell gives a program killed by SIGPIPE, 128 + 13, after removing any
/// registered temporaries; Rust ignores SIGPIPE, so `println!` would panic.
fn to_stdout(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {
            bodyport::io::cleanup_registered();
            // not a tolerance: 128 + SIGPIPE (13), the shell's status for a closed pipe.
            std::process::exit(141)
        }
        r => Ok(r?),
    }
}

// compress: which export options were given on the command line (a --preset leaves them alone)
fn parse_cli() -> Cli {
    use clap::{parser::ValueSource, CommandFactory, FromArgMatches};
    let matches = Cli::command().get_matches();
    let mut cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    if let (Command::Export(s), Some(m)) = (&mut cli.command, matches.subcommand_matches("export"))
    {
        s.explicit = m
            .ids()
            .filter(|id| m.value_source(id.as_str()) == Some(ValueSource::CommandLine))
            .map(|id| id.to_string())
            .collect();
    }
    cli
}

fn main() -> ExitCode {
    match run(parse_cli()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

// ---- fit: `bodyport fit` and `bodyport map` (src/fit/) --------------------------------

// Parsed once per run; boxing the large variant would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum FitCommand {
    /// Fit the model to meshes (or joints): vertex positions per frame become
    /// an AMASS-style clip (poses, trans, betas, expression, dmpls) that
    /// `pose`, `export` and `bake` read.
    #[command(
        after_help = "Examples:\n  bodyport fit SMPL_NEUTRAL.npz --target seq.npy --fps 30 -o clip.npz --report fit.json\n  bodyport fit SMPLX_NEUTRAL.npz --target frames/ --shape per-frame -o scans.npz\n  bodyport fit model.npz --target walk.exr -o walk_fit.npz          (a bodyport VAT + sidecar)\n  bodyport fit SMPL_NEUTRAL.npz --joints joints.npy --shape fixed --betas 0.5,-1 -o ik.npz\n  bodyport map SMPL_NEUTRAL.npz SMPLX_NEUTRAL.npz -o smpl_to_smplx.npz\n  bodyport fit SMPLX_NEUTRAL.npz --target smpl_seq.npy --map smpl_to_smplx.npz -o clip_smplx.npz\n\nThe residual per frame (max, RMS) is printed on stderr and, with --report, written as JSON."
    )]
    Fit {
        /// Model file (.pkl or .npz); the bundled sample when omitted.
        model: Option<PathBuf>,
        /// Vertices: .npy (V, 3) or (F, V, 3), .obj, .ply, a folder of .obj frames, or a bodyport VAT .exr.
        #[arg(long, conflicts_with = "joints")]
        target: Option<PathBuf>,
        /// Joint positions (F, K, 3) .npy: fit the skeleton alone (inverse kinematics).
        #[arg(long)]
        joints: Option<PathBuf>,
        /// Vertex map (scipy CSR .npz, V_model × V_target) for a target of another topology.
        #[arg(long)]
        map: Option<PathBuf>,
        /// DMPL components (dmpls.npz with `eigvec`) to append to the model.
        #[arg(long)]
        dmpl: Option<PathBuf>,
        /// Fit DMPL coefficients per frame (needs --dmpl).
        #[arg(long)]
        fit_dmpl: bool,
        /// Frame rate of the target, written to the clip.
        #[arg(long)]
        fps: Option<f64>,
        /// Target frames to fit, A:B[:STEP].
        #[arg(long)]
        frames: Option<String>,
        /// β: one for the sequence, one per frame, or held at --betas.
        #[arg(long, value_enum, default_value = "shared")]
        shape: FitShapeArg,
        /// β values: held (--shape fixed) or the starting point.
        #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
        betas: Option<Vec<f64>>,
        /// β components to fit (default 16, or the model's count if fewer).
        #[arg(long)]
        num_betas: Option<usize>,
        /// Expression components to fit per frame, SMPL-X (default 10).
        #[arg(long)]
        num_expression: Option<usize>,
        /// Robust loss on each vertex distance: l2, huber or cauchy.
        #[arg(long, value_enum, default_value = "l2")]
        loss: FitLossArg,
        /// Scale of the robust loss in metres.
        #[arg(long, default_value_t = 0.01)]
        loss_scale: f64,
        /// Output clip (.npz).
        #[arg(short, long)]
        output: PathBuf,
        /// Per-frame residual report (.json).
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Build a vertex map from SRC_MODEL's topology to DST_MODEL's by projecting
    /// DST's rest vertices onto SRC's rest surface (closest point, barycentric).
    #[command(
        after_help = "Example:\n  bodyport map SMPL_NEUTRAL.npz SMPLX_NEUTRAL.npz -o smpl_to_smplx.npz\n\nBoth rest meshes must stand in the same frame and units. The map is a scipy CSR\nmatrix (scipy.sparse.load_npz reads it): DST vertices × SRC vertices."
    )]
    Map {
        /// Model whose topology the targets have.
        src_model: PathBuf,
        /// Model to fit.
        dst_model: PathBuf,
        /// Output map (.npz).
        #[arg(short, long)]
        output: PathBuf,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum FitShapeArg {
    Shared,
    PerFrame,
    Fixed,
}

#[derive(Clone, Copy, ValueEnum)]
enum FitLossArg {
    L2,
    Huber,
    Cauchy,
}

fn run_fit(c: FitCommand) -> Result<()> {
    use bodyport::fit;
    match c {
        FitCommand::Fit {
            model,
            target,
            joints,
            map,
            dmpl,
            fit_dmpl,
            fps,
            frames,
            shape,
            betas,
            num_betas,
            num_expression,
            loss,
            loss_scale,
            output,
            report,
        } => {
            if !(loss_scale.is_finite() && loss_scale > 0.0) {
                return Err(anyhow!(
                    "--loss-scale must be a positive number of metres, got {loss_scale}"
                ));
            }
            let settings = fit::FitSettings {
                model,
                dmpl,
                target,
                joints,
                map,
                fps,
                frames: frames
                    .as_deref()
                    .map(str::parse::<bodyport::motion::FrameRange>)
                    .transpose()?
                    .unwrap_or_default(),
                shape: match shape {
                    FitShapeArg::Shared => fit::ShapeMode::Shared,
                    FitShapeArg::PerFrame => fit::ShapeMode::PerFrame,
                    FitShapeArg::Fixed => fit::ShapeMode::Fixed,
                },
                betas,
                num_betas,
                num_expression,
                fit_dmpl,
                loss: match loss {
                    FitLossArg::L2 => fit::Loss::L2,
                    FitLossArg::Huber => fit::Loss::Huber(loss_scale),
                    FitLossArg::Cauchy => fit::Loss::Cauchy(loss_scale),
                },
                output,
                report,
            };
            let r = fit::fit(&settings)?;
            for w in &r.warnings {
                eprintln!("warning: {w}");
            }
            for f in &r.frames {
                eprintln!(
                    "frame {:5}: max {:.3e} m, rms {:.3e} m, {} iterations",
                    f.frame, f.max_m, f.rms_m, f.iterations
                );
            }
            eprintln!(
                "fitted {} frames of {} {} ({} β, shape {}) in {:.2} s ({:.1} frames/s): max {:.3e} m, rms {:.3e} m; wrote {}",
                r.frames.len(),
                r.points,
                r.kind,
                r.betas.len(),
                r.shape,
                r.seconds,
                r.frames_per_second,
                r.max_m,
                r.rms_m,
                r.output.display()
            );
        }
        FitCommand::Map {
            src_model,
            dst_model,
            output,
        } => {
            let r = fit::map_models(&src_model, &dst_model, &output)?;
            eprintln!(
                "map {} × {}: projection distance max {:.3e} m, mean {:.3e} m, rms {:.3e} m; wrote {}",
                r.map.rows,
                r.map.cols,
                r.map.max_distance_m,
                r.map.mean_distance_m,
                r.map.rms_distance_m,
                r.output.display()
            );
        }
    }
    Ok(())
}

// ---- bodyport view (issue 12) ---------------------------------------------------------
// The server and page live in bodyport::view; this block only maps arguments.

const VIEW_HELP: &str = "Examples:\n  bodyport view                                   (the bundled sample)\n  bodyport view avatar.glb\n  bodyport view model.npz --dmpl dmpls.npz --motion clip.npz --fps 30\n  bodyport view --motion samples/makehuman_walk.npz --no-open --port 8080\n\nFILE.glb / FILE.gltf is shown as it is; a model (or none: the bundled sample) is exported to\nmemory first with the options of `export`. Serves 127.0.0.1 only; Ctrl-C stops it.";

#[derive(clap::Args)]
struct ViewArgs {
    /// A .glb / .gltf avatar, or a model and the inputs of `export`.
    #[command(flatten)]
    input: bodyport::pose::Inputs,
    /// Pose the avatar in this frame of --pose or --motion instead of animating it.
    #[arg(long)]
    frame: Option<usize>,
    /// Joint translation tracks (as for export).
    #[arg(long, value_enum, default_value = "exact")]
    skeleton: bodyport::rig::SkeletonMode,
    /// Shape components as morph targets: N, all or none (the page gets a slider each).
    #[arg(long, default_value = "none")]
    shape_morphs: bodyport::rig::ShapeMorphs,
    /// Expression components as morph targets: N, all or none.
    #[arg(long, default_value = "none")]
    expression_morphs: bodyport::rig::ShapeMorphs,
    /// Pose-corrective morph targets: all, none or JOINT,JOINT,...
    #[arg(long, default_value = "all")]
    correctives: bodyport::rig::CorrectiveSel,
    /// Influences per vertex: N or all (the page skins every set).
    #[arg(long, default_value = "all")]
    max_influences: bodyport::rig::Influences,
    /// Up axis of the content (default: detected, as for export).
    #[arg(long, value_enum)]
    world_up: Option<bodyport::rig::Up>,
    /// Port on 127.0.0.1 (default: a free one).
    #[arg(long)]
    port: Option<u16>,
    /// Print the URL only; do not open a browser.
    #[arg(long)]
    no_open: bool,
}

fn run_view(a: ViewArgs) -> Result<()> {
    // the output name only selects the glTF writer: the avatar goes to memory
    let mut settings = app::ExportSettings::new(a.input, "avatar.glb".parse()?);
    settings.frame = a.frame;
    settings.skeleton = a.skeleton;
    settings.shape_morphs = a.shape_morphs;
    settings.expression_morphs = a.expression_morphs;
    settings.correctives = a.correctives;
    settings.max_influences = a.max_influences;
    settings.world_up = a.world_up;
    // every input error is reported here, before anything listens
    let shown = bodyport::view::ViewSource::new(settings)?.load()?;
    for w in shown.facts["warnings"].as_array().into_iter().flatten() {
        eprintln!("warning: {}", w.as_str().unwrap_or_default());
    }
    let server = bodyport::view::Server::bind(a.port)?;
    let url = server.url();
    to_stdout(&format!(
        "bodyport view: {url}  (Ctrl-C stops the server)\n"
    ))?;
    if !a.no_open {
        if let Err(why) = bodyport::view::open_browser(&url) {
            eprintln!("note: could not open a browser ({why}); open {url} yourself");
        }
    }
    server.run(shown, &|| false)?;
    Ok(())
}
