//! Motion clips: readers (AMASS SMPL-H / SMPL-X `.npz`, Meshcapade
//! `.smpl`) and resampling to an output frame rate.
//!
//! A reader turns an [`ArrayMap`] into a [`Clip`]: axis-angle poses per
//! source frame, root translation, β and optional per-frame DMPL and
//! expression coefficients. [`sample`] then evaluates the clip at the
//! output instants (slerp for rotations, linear for the rest).
//!
//! # Layouts read
//!
//! - **AMASS SMPL-H**: `poses` (T, 156) = 52 joints × 3, `trans` (T, 3),
//!   `betas` (N,), optional `dmpls` (T, D), `mocap_framerate`, `gender`.
//! - **AMASS SMPL-X "G"**: `poses` (T, 165), `mocap_frame_rate`,
//!   `surface_model_type`, `betas`, optional `expression` (T, E) and
//!   `dmpls`. Without `poses`, the per-part keys are assembled in joint
//!   order: `root_orient` (T, 3), `pose_body` (T, 63), `pose_jaw` (T, 3),
//!   `pose_eye` (T, 6), `pose_hand` (T, 90); absent jaw/eye/hand parts
//!   are zero. Per-part files with `pose_hand` but neither jaw, eyes nor
//!   `surface_model_type` = smplx are SMPL-H (root, body, hands: 52
//!   joints); root and body alone give a 22-joint generic clip.
//! - Any other `poses` width 3·J (or a (T, J, 3) array) is
//!   [`ClipFormat::Generic`].
//! - `betas` may also be (T, N) with a row per frame (a shape per frame,
//!   as `bodyport fit --shape per-frame` writes): identical rows read as
//!   one β, differing rows as [`Clip::betas_per_frame`], which `pose` and
//!   `bake` evaluate frame by frame (joints included); `export` bakes the
//!   first frame's β into the avatar's one rest shape, with a warning.
//! - **Meshcapade `.smpl`**, as written by Meshcapade's `smplcodec`
//!   package (checked against its source): an npz of int32/float32 arrays
//!   with camelCase keys. `smplVersion` 0-d int (0 SMPL, 1 SMPL-H,
//!   2 SMPL-X, 3 SUPR, 4 SMPL++, 5 SKEL; absent means SMPL-X), `gender`
//!   0-d int (0 neutral, 1 male, 2 female), `shapeParameters` (N,),
//!   `expressionParameters` (T, E), `frameCount` 0-d int, `frameRate` 0-d
//!   float (absent for single poses), `bodyTranslation` (T, 3) (absent for
//!   single poses: read as zero), `bodyPose` (T, 22, 3) pelvis..right wrist
//!   (SMPL: (T, 24, 3)), `headPose` (T, 3, 3) jaw, left eye, right eye,
//!   `leftHandPose` / `rightHandPose` (T, 15, 3). Absent parts are zero, as
//!   in the codec's `full_pose`. Full pose order: body, head, left hand,
//!   right hand (55 joints for SMPL-X and SUPR, 52 for SMPL-H). SMPL++ and
//!   SKEL store 46 non-axis-angle parameters and are refused. Flattened
//!   (T, 3·J) pose parts are accepted too.
//!
//! # Frame rates
//!
//! A stored rate that is non-finite, ≤ 0 or above [`MAX_RATE`] is ignored
//! with a warning. A rate within [`RATE_SNAP_REL`] (relative) of a whole
//! number is taken as that number: AMASS stores 120 fps as the float32
//! value 120.00004577, and snapping makes 120 → 30 land exactly on every
//! fourth source frame. A clip without a usable rate is played at
//! [`DEFAULT_RATE`] with a warning unless the caller sets one
//! ([`Clip::with_rate`]).

mod formats;
mod resample;

use std::path::{Path, PathBuf};

use nalgebra::UnitQuaternion;

use crate::error::{Error, Result};
use crate::model::arrays::ArrayMap;

pub use resample::slerp_shortest;

/// Rates this close (relative) to a whole number are snapped to it.
pub const RATE_SNAP_REL: f64 = 1e-4;
/// Highest plausible frame rate, source or output.
pub const MAX_RATE: f64 = 1000.0;
/// The lowest output frame rate: below it key times leave what f32 holds
/// (one frame in 1000 s).
pub const MIN_RATE: f64 = crate::model::limits::RATE_RANGE.0;
/// Source rate assumed when the file gives none.
pub const DEFAULT_RATE: f64 = 30.0;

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
    /// Source frame rate after the plausibility and snapping rules, if the
    /// file gives a usable one.
    pub fps: Option<f64>,
    /// Number of frames T (at least 1).
    pub n_frames: usize,
    /// Joints per frame J (poses are (T, 3·J)).
    pub n_joints: usize,
    /// Axis-angle poses, (T, 3·J) row-major.
    pub poses: Vec<f64>,
    /// Root translation, (T, 3).
    pub trans: Vec<f64>,
    /// Shape coefficients β: constant over the clip, or the first frame's
    /// when [`Clip::betas_per_frame`] is set.
    pub betas: Vec<f64>,
    /// β per frame, (T, N), when the clip stores differing rows.
    pub betas_per_frame: Option<(usize, Vec<f64>)>,
    /// DMPL coefficients per frame, (T, D), if present.
    pub dmpls: Option<(usize, Vec<f64>)>,
    /// Expression coefficients per frame, (T, E), if present.
    pub expression: Option<(usize, Vec<f64>)>,
    /// Gender, lower case, if the file says.
    pub gender: Option<String>,
    /// Warnings found while reading (implausible rate, ignored parts).
    pub warnings: Vec<String>,
}

impl Clip {
    /// Build a clip from the arrays of a motion file (see the module doc
    /// for the layouts).
    pub fn from_arrays(map: &ArrayMap) -> Result<Clip> {
        formats::from_arrays(map)
    }

    /// The source rate, or [`DEFAULT_RATE`] and a warning saying so.
    pub fn rate_or_default(&self) -> (f64, Option<String>) {
        match self.fps {
            Some(r) => (r, None),
            None => (
                DEFAULT_RATE,
                Some(format!(
                    "{}: no usable frame rate in the file; assuming {DEFAULT_RATE} fps \
                     (give the source rate explicitly to override)",
                    self.source.display()
                )),
            ),
        }
    }

    /// The same clip with its source rate set by the caller (same rules as
    /// a stored rate, but an implausible value is an error).
    pub fn with_rate(mut self, fps: f64) -> Result<Clip> {
        self.fps = Some(normalize_rate(Fps::new(fps)?.get()).unwrap_or(fps));
        Ok(self)
    }

    /// Duration from the first to the last frame, in seconds, at the
    /// source rate (or the default).
    pub fn duration(&self) -> f64 {
        (self.n_frames.saturating_sub(1)) as f64 / self.rate_or_default().0
    }
}

/// Apply the rate rules: `None` for an implausible rate, else the rate with
/// float32 noise around a whole number removed.
pub fn normalize_rate(raw: f64) -> Option<f64> {
    if !raw.is_finite() || raw <= 0.0 || raw > MAX_RATE {
        return None;
    }
    let whole = raw.round();
    if whole >= 1.0 && (raw - whole).abs() <= RATE_SNAP_REL * raw {
        Some(whole)
    } else {
        Some(raw)
    }
}

/// An output frame rate: finite, in [[`MIN_RATE`], [`MAX_RATE`]]. The one place the
/// rule is checked; every reader of a rate takes this type.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Fps(f64);

impl Fps {
    /// Check `x`.
    pub fn new(x: f64) -> Result<Fps> {
        if x.is_finite() && (MIN_RATE..=MAX_RATE).contains(&x) {
            Ok(Fps(x))
        } else {
            Err(Error::setting(
                crate::error::Setting::Fps,
                format!("expected frames per second in [{MIN_RATE}, {MAX_RATE}], got {x}"),
            ))
        }
    }

    /// The rate in frames per second.
    pub fn get(self) -> f64 {
        self.0
    }
}

impl std::str::FromStr for Fps {
    type Err = Error;
    fn from_str(s: &str) -> Result<Fps> {
        let x: f64 = s.trim().parse().map_err(|_| {
            Error::setting(
                crate::error::Setting::Fps,
                format!("'{s}' is not a number (frames per second, e.g. 30)"),
            )
        })?;
        Fps::new(x)
    }
}

/// Which output frames to keep: `A:B[:STEP]` with Python slice semantics
/// (start inclusive, end exclusive, both clamped to the frame count),
/// applied to the frames **after** resampling to the output rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameRange {
    /// First frame (inclusive); default 0.
    pub start: Option<usize>,
    /// End frame (exclusive); default the frame count.
    pub end: Option<usize>,
    /// Step, at least 1; default 1.
    pub step: Option<usize>,
}

/// A clip sampled at the output instants.
#[derive(Debug, Clone)]
pub struct Sampled {
    /// The clip file, for messages.
    pub source: PathBuf,
    /// Format the clip was read as.
    pub format: ClipFormat,
    /// Rate of the returned frames: the output rate divided by the range
    /// step (the source rate when not resampled).
    pub fps: f64,
    /// Time of each returned frame in seconds from the clip start
    /// (output frame i is at i / output rate).
    pub times: Vec<f64>,
    /// Joints per frame J.
    pub n_joints: usize,
    /// Joint rotations, (F, J), slerped between source frames.
    pub rotations: Vec<UnitQuaternion<f64>>,
    /// Root translation, (F, 3), linearly interpolated.
    pub trans: Vec<f64>,
    /// β: constant, or the first frame's when `betas_per_frame` is set.
    pub betas: Vec<f64>,
    /// β per output frame, (F, N), linearly interpolated.
    pub betas_per_frame: Option<(usize, Vec<f64>)>,
    /// DMPL coefficients per output frame, (F, D), linearly interpolated.
    pub dmpls: Option<(usize, Vec<f64>)>,
    /// Expression per output frame, (F, E), linearly interpolated.
    pub expression: Option<(usize, Vec<f64>)>,
    /// Gender from the clip, if it says.
    pub gender: Option<String>,
    /// Warnings for the user (implausible rate and the like).
    pub warnings: Vec<String>,
}

impl Sampled {
    /// Whether the content stands along +Z (true) or +Y, and why: AMASS
    /// clips are recorded in a Z-up world; any other clip shows its up axis
    /// through its root orientation (the model's +Y after the root rotation,
    /// averaged over the frames).
    pub fn content_up_is_z(&self) -> (bool, &'static str) {
        if matches!(self.format, ClipFormat::AmassSmplH | ClipFormat::AmassSmplX) {
            return (true, "AMASS clips are Z-up");
        }
        let j = self.n_joints.max(1);
        let mut up = nalgebra::Vector3::zeros();
        for f in 0..self.n_frames() {
            up += self.rotations[f * j] * nalgebra::Vector3::y();
        }
        if up.z > up.y.abs() {
            (true, "the clip's root orientation stands the body along +Z")
        } else {
            (
                false,
                "the clip's root orientation stands the body along +Y",
            )
        }
    }

    /// Number of frames F.
    pub fn n_frames(&self) -> usize {
        self.times.len()
    }

    /// Axis-angle vector (log map, angle in [0, π]) of `joint` at `frame`.
    /// Panics if either index is out of range.
    pub fn axis_angle(&self, frame: usize, joint: usize) -> [f64; 3] {
        assert!(joint < self.n_joints, "joint {joint} of {}", self.n_joints);
        let v = self.rotations[frame * self.n_joints + joint].scaled_axis();
        [v.x, v.y, v.z]
    }
}

/// Read a motion clip (`.npz` or `.smpl`, both npz archives).
pub fn read_clip(path: &Path) -> Result<Clip> {
    Clip::from_arrays(&crate::model::npy::read_npz(path)?)
}

/// Parse a clip from the bytes of its npz archive (`path` names it in errors).
pub fn parse_clip(path: &Path, bytes: &[u8]) -> Result<Clip> {
    Clip::from_arrays(&crate::model::npy::parse_npz(path, bytes)?) // harden: fuzz entry
}

/// Resample `clip` to `fps` (None: keep the source frames, no
/// interpolation), then keep the output frames `range` selects.
pub fn sample(clip: &Clip, range: FrameRange, fps: Option<Fps>) -> Result<Sampled> {
    resample::sample(clip, range, fps)
}
