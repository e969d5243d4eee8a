//! Motion clips: readers (AMASS SMPL-H / SMPL-X `.npz`, Meshcapade
//! `.smpl`) and resampling to an output frame rate.
//!
//! (Stub: the full readers are being written.)

use std::path::{Path, PathBuf};

use nalgebra::UnitQuaternion;

use crate::error::{Error, Result};

/// What kind of file a clip came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClipFormat {
    /// AMASS SMPL-H (`poses` of 156 = 52 joints × 3).
    AmassSmplH,
    /// AMASS SMPL-X "G" (`poses` of 165 = 55 joints × 3, or per-part keys).
    AmassSmplX,
    /// Meshcapade `.smpl`.
    Meshcapade,
    /// Any other `poses` width (3·J).
    Generic,
}

/// A motion clip as stored: axis-angle poses per frame at the source rate.
#[derive(Debug, Clone)]
pub struct Clip {
    /// File the clip came from.
    pub source: PathBuf,
    /// Format it was read as.
    pub format: ClipFormat,
    /// Source frame rate, if the file gives one.
    pub fps: Option<f64>,
    /// Number of frames T.
    pub n_frames: usize,
    /// Joints per frame J (poses are (T, 3·J)).
    pub n_joints: usize,
    /// Axis-angle poses, (T, 3·J) row-major.
    pub poses: Vec<f64>,
    /// Root translation, (T, 3).
    pub trans: Vec<f64>,
    /// Shape coefficients β (constant over the clip).
    pub betas: Vec<f64>,
    /// DMPL coefficients per frame, (T, D), if present.
    pub dmpls: Option<(usize, Vec<f64>)>,
    /// Expression coefficients per frame, (T, E), if present.
    pub expression: Option<(usize, Vec<f64>)>,
    /// Gender, if the file says.
    pub gender: Option<String>,
}

/// Which source frames to use: `A:B[:STEP]` (Python slice semantics on
/// the output frames).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameRange {
    /// First frame (inclusive).
    pub start: Option<usize>,
    /// End frame (exclusive).
    pub end: Option<usize>,
    /// Step.
    pub step: Option<usize>,
}

/// A clip sampled at the output instants.
#[derive(Debug, Clone)]
pub struct Sampled {
    /// Output frame rate (the source rate when not resampled).
    pub fps: f64,
    /// Time of each output frame in seconds from the clip start.
    pub times: Vec<f64>,
    /// Joints per frame J.
    pub n_joints: usize,
    /// Joint rotations, (F, J), slerped between source frames.
    pub rotations: Vec<UnitQuaternion<f64>>,
    /// Root translation, (F, 3), linearly interpolated.
    pub trans: Vec<f64>,
    /// β, constant.
    pub betas: Vec<f64>,
    /// DMPL coefficients per output frame, (F, D), linearly interpolated.
    pub dmpls: Option<(usize, Vec<f64>)>,
    /// Expression per output frame, (F, E), linearly interpolated.
    pub expression: Option<(usize, Vec<f64>)>,
    /// Warnings for the user (implausible rate and the like).
    pub warnings: Vec<String>,
}

/// Read a motion clip.
pub fn read_clip(path: &Path) -> Result<Clip> {
    Err(Error::Unsupported {
        path: path.to_path_buf(),
        detail: "clip reading is not implemented yet".into(),
    })
}

/// Select frames and resample `clip` to `fps` (None: keep the source rate).
pub fn sample(clip: &Clip, range: FrameRange, fps: Option<f64>) -> Result<Sampled> {
    let _ = (range, fps);
    Err(Error::Unsupported {
        path: clip.source.clone(),
        detail: "resampling is not implemented yet".into(),
    })
}

impl FrameRange {
    /// The selected indices among `n` frames.
    pub fn indices(&self, n: usize) -> Vec<usize> {
        let start = self.start.unwrap_or(0).min(n);
        let end = self.end.unwrap_or(n).min(n);
        let step = self.step.unwrap_or(1).max(1);
        (start..end).step_by(step).collect()
    }
}

impl FrameRange {
    /// Parse `A:B[:STEP]`, `A:` or `N` (one frame).
    pub fn parse(s: &str) -> Result<FrameRange> {
        let bad = || {
            Error::Usage(format!(
                "--frames: expected A:B[:STEP] with whole numbers, got {s:?}"
            ))
        };
        let num = |p: &str| -> Result<Option<usize>> {
            if p.trim().is_empty() {
                Ok(None)
            } else {
                p.trim().parse().map(Some).map_err(|_| bad())
            }
        };
        let parts: Vec<&str> = s.split(':').collect();
        let r = match parts.as_slice() {
            [a] => {
                let a = num(a)?.ok_or_else(bad)?;
                FrameRange {
                    start: Some(a),
                    end: Some(a + 1),
                    step: None,
                }
            }
            [a, b] => FrameRange {
                start: num(a)?,
                end: num(b)?,
                step: None,
            },
            [a, b, c] => FrameRange {
                start: num(a)?,
                end: num(b)?,
                step: num(c)?,
            },
            _ => return Err(bad()),
        };
        if r.step == Some(0) {
            return Err(bad());
        }
        Ok(r)
    }
}
