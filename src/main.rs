//! The `bodyport` command line: arguments → settings → library call.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{anyhow, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

use bodyport::app;
use bodyport::motion::FrameRange;
use bodyport::pose::HandMean;

#[derive(Parser)]
#[command(
    name = "bodyport",
    version,
    about = "Convert SMPL-family body models (SMPL, SMPL-H, SMPL-X, MANO, DMPL) and motion clips",
    after_help = "Examples:\n  bodyport info SMPL_NEUTRAL.pkl\n  bodyport pose -o body.obj                      (the bundled MakeHuman sample)\n  bodyport pose SMPLX_NEUTRAL.npz --betas 1,-0.5 --expression 0.8 -o face.obj\n  bodyport pose model.npz --dmpl dmpls.npz --motion clip.npz --fps 30 -o frames/"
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
    /// Evaluate M(θ, β) and write the posed vertices.
    #[command(
        after_help = "Examples:\n  bodyport pose -o body.obj\n  bodyport pose SMPL_NEUTRAL.pkl --betas 2,0,-1 --pose pose.npy -o posed.npy --joints joints.npy\n  bodyport pose model.npz --dmpl dmpls.npz --motion walk.npz --fps 30 --frames 0:60 -o walk.npy\n\nOUT is .npy (float32, (frames, V, 3), metres, the model's axes), .obj or .ply (one frame),\nor a folder (one OBJ per frame). With --motion the clip's betas, DMPL coefficients and\ntranslation are used unless given here. Resampling (--fps) slerps rotations and\ninterpolates translation and coefficients linearly; correctives come from the\nresampled rotations."
    )]
    Pose {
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
        #[arg(
            long,
            value_delimiter = ',',
            allow_negative_numbers = true,
            num_args = 1
        )]
        trans: Option<Vec<f64>>,
        /// Axis-angle poses (.npy shaped (3K,), (F, 3K) or (F, K, 3)).
        #[arg(long, conflicts_with = "motion")]
        pose: Option<PathBuf>,
        /// Motion clip (AMASS .npz or Meshcapade .smpl).
        #[arg(long)]
        motion: Option<PathBuf>,
        /// Output frames A:B[:STEP] (after resampling).
        #[arg(long)]
        frames: Option<String>,
        /// Output frame rate: resample the clip.
        #[arg(long)]
        fps: Option<f64>,
        /// Add the model's mean hand pose (for smplx flat_hand_mean=False inputs).
        #[arg(long, value_enum, default_value = "none")]
        hand_mean: HandMeanArg,
        /// Output: .npy, .obj, .ply or a folder.
        #[arg(short, long)]
        output: PathBuf,
        /// Also write posed joints (F, K, 3) to this .npy.
        #[arg(long)]
        joints: Option<PathBuf>,
    },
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
        Command::Info { model, dmpl, json } => {
            let info = app::info(model.as_deref(), dmpl.as_deref())?;
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                print!("{}", info.to_text());
            }
        }
        Command::Pose {
            model,
            betas,
            expression,
            dmpl,
            dmpl_coeffs,
            trans,
            pose,
            motion,
            frames,
            fps,
            hand_mean,
            output,
            joints,
        } => {
            let trans = match trans.as_deref() {
                None => None,
                Some([x, y, z]) => Some([*x, *y, *z]),
                Some(t) => return Err(anyhow!("--trans takes X,Y,Z, got {} values", t.len())),
            };
            let frames = frames
                .as_deref()
                .map(FrameRange::parse)
                .transpose()
                .context("--frames")?;
            if let Some(f) = fps {
                if !(f.is_finite() && f > 0.0) {
                    return Err(anyhow!("--fps must be a positive number, got {f}"));
                }
            }
            let settings = app::PoseSettings {
                model,
                dmpl,
                betas,
                expression,
                dmpl_coeffs,
                trans,
                pose,
                motion,
                frames,
                fps,
                hand_mean: match hand_mean {
                    HandMeanArg::None => HandMean::None,
                    HandMeanArg::Model => HandMean::Model,
                },
                output,
                joints,
            };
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
