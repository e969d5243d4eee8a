//! The one resource policy of the readers: how much memory a file may
//! make bodyport allocate, checked from declared sizes *before* anything
//! is allocated or decompressed.
//!
//! The defaults come from what legitimate files can be: the largest
//! official model (SMPL-X with 400 shape and 486 corrective components)
//! decodes to about 250 MB, its largest array (`posedirs`, f64) to 122 MB;
//! a 10-minute AMASS clip at 120 fps to under 100 MB; a MakeHuman target
//! is well under 1 MB of text. The defaults leave an order of magnitude of
//! room above that and stay far below what a laptop can hold.
//!
//! Override: the environment variable `BODYPORT_MAX_DECODED_BYTES` (a byte
//! count, `k`/`M`/`G` suffixes allowed) sets all three limits to that value.

use crate::error::{Error, Result};
use std::path::Path;

/// Environment variable that overrides every limit.
pub const ENV_VAR: &str = "BODYPORT_MAX_DECODED_BYTES";

/// Default limit for one decoded array (1 GiB).
pub const DEFAULT_ARRAY: u64 = 1 << 30;
/// Default limit for everything decoded from one file (2 GiB).
pub const DEFAULT_FILE: u64 = 2 << 30;
/// Default limit for one decompressed text target (64 MiB).
pub const DEFAULT_TEXT: u64 = 64 << 20;

/// Memory limits, in decoded bytes (what the in-memory arrays take: every
/// number is widened to 8 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// One array (an npy payload, an npz member, a pickled array).
    pub array: u64,
    /// Everything decoded from one file (all members of an npz together).
    pub file: u64,
    /// One decompressed text file (a MakeHuman `.target.gz`).
    pub text: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            array: DEFAULT_ARRAY,
            file: DEFAULT_FILE,
            text: DEFAULT_TEXT,
        }
    }
}

impl Limits {
    /// Every limit set to `bytes`.
    pub fn uniform(bytes: u64) -> Self {
        Limits {
            array: bytes,
            file: bytes,
            text: bytes,
        }
    }

    /// The defaults, or `BODYPORT_MAX_DECODED_BYTES` when it is set.
    /// An unparsable value is an error (silently ignoring it would hide a typo).
    pub fn from_env() -> Result<Self> {
        match std::env::var(ENV_VAR) {
            Ok(v) => parse_bytes(&v).map(Limits::uniform).ok_or_else(|| {
                Error::Usage(format!(
                    "{ENV_VAR}={v:?}: expected a byte count such as 4000000000 or 4G"
                ))
            }),
            Err(_) => Ok(Limits::default()),
        }
    }

    /// Check a declared size against `limit` before allocating.
    pub fn check(path: &Path, what: &str, declared: u64, limit: u64) -> Result<()> {
        if declared > limit {
            return Err(Error::Unsupported {
                path: path.to_path_buf(),
                detail: format!(
                    "{what} would decode to {declared} bytes, above the limit of {limit} \
                     (no legitimate model or clip is this large; raise it with {ENV_VAR} \
                     if this file is genuine)"
                ),
            });
        }
        Ok(())
    }
}

/// Whether `x` is finite and within f32's range, so writing it as f32
/// gives a finite number.
pub fn fits_f32(x: f64) -> bool {
    x.is_finite() && x.abs() <= f32::MAX as f64
}

/// Largest magnitude of a user-given number (pose angle in radians,
/// shape / expression / DMPL coefficient, translation in metres): far
/// beyond any meaningful value, small enough that nothing downstream
/// overflows (a pose of 1e300 would overflow |r|² and give NaN).
pub const MAX_INPUT: f64 = 1e6;

/// Output frame rates accepted (frames per second): below the minimum,
/// key times leave f32's precision; the maximum matches the clip reader's.
pub const RATE_RANGE: (f64, f64) = (1e-3, 1e6);

/// Every value of the input `key` (from `source`, e.g. a file or "command
/// line") is finite and within ±[`MAX_INPUT`].
pub fn check_input(source: &Path, key: &str, v: &[f64]) -> Result<()> {
    match v
        .iter()
        .position(|x| !(x.is_finite() && x.abs() <= MAX_INPUT))
    {
        Some(i) => Err(Error::bad(
            source,
            key,
            format!("finite numbers within ±{MAX_INPUT:e}"),
            format!("{} at flat index {i}", v[i]),
        )),
        None => Ok(()),
    }
}

/// Every value about to be written as f32 to `output` is finite in f32;
/// else an error naming the output and the inputs that led there.
pub fn check_output_f32(output: &Path, what: &str, v: &[f64]) -> Result<()> {
    match v.iter().position(|&x| !fits_f32(x)) {
        Some(i) => Err(Error::bad(
            output,
            what,
            "finite values in float32 (check the model values, betas, pose and translation)",
            format!("{} at flat index {i}", v[i]),
        )),
        None => Ok(()),
    }
}

/// Environment variable that overrides [`DEFAULT_ANIMATION`].
pub const ANIMATION_ENV_VAR: &str = "BODYPORT_MAX_ANIMATION_BYTES";

/// Default bound on the keyframe data of one glTF or USD animation export
/// (1 GiB). glTF and USD writers hold every keyframe in memory and a GLB
/// cannot exceed 4 GiB; a 10-minute SMPL-X clip at 120 fps needs about
/// 0.4 GiB by [`animation_bytes`].
pub const DEFAULT_ANIMATION: u64 = 1 << 30;

/// Keyframe bytes of an animation of `frames` frames (all takes) for a
/// rig of `joints` joints, `pose_features` corrective weights and
/// `shape` shape/expression/DMPL weights, as float32: per frame a time, a
/// rotation, translation and scale per joint and every morph weight (an
/// upper bound: writers may leave constant tracks out).
pub fn animation_bytes(frames: usize, joints: usize, pose_features: usize, shape: usize) -> u64 {
    let per_frame = 1 + 10 * joints as u64 + pose_features as u64 + shape as u64;
    (frames as u64).saturating_mul(per_frame).saturating_mul(4)
}

/// Refuse, before anything is evaluated, an animation export to `output`
/// whose keyframe data ([`animation_bytes`]) exceeds the bound: the
/// default, or [`ANIMATION_ENV_VAR`] when set.
pub fn check_animation(output: &Path, frames: usize, bytes: u64) -> Result<()> {
    let limit = match std::env::var(ANIMATION_ENV_VAR) {
        Ok(v) => parse_bytes(&v).ok_or_else(|| {
            Error::Usage(format!(
                "{ANIMATION_ENV_VAR}={v:?}: expected a byte count such as 2000000000 or 2G"
            ))
        })?,
        Err(_) => DEFAULT_ANIMATION,
    };
    if bytes > limit {
        return Err(Error::output(
            output,
            format!(
                "an animation of {frames} frames needs about {bytes} bytes of keyframes, above \
                 the limit of {limit}: select frames (--frames A:B), lower the rate (--fps), \
                 bake a vertex cache (bodyport bake) or raise the limit with {ANIMATION_ENV_VAR}"
            ),
        ));
    }
    Ok(())
}

/// `123`, `4k`, `5M`, `2G` (powers of 1024).
pub fn parse_bytes(s: &str) -> Option<u64> {
    let s = s.trim();
    let (digits, mult) = match s.char_indices().last()? {
        (i, 'k' | 'K') => (&s[..i], 1u64 << 10),
        (i, 'm' | 'M') => (&s[..i], 1 << 20),
        (i, 'g' | 'G') => (&s[..i], 1 << 30),
        _ => (s, 1),
    };
    digits.trim().parse::<u64>().ok()?.checked_mul(mult)
}

/// A running total of decoded bytes for one file.
#[derive(Debug)]
pub struct Budget<'a> {
    path: &'a Path,
    limits: Limits,
    used: u64,
}

impl<'a> Budget<'a> {
    /// A fresh budget for `path`.
    pub fn new(path: &'a Path, limits: Limits) -> Self {
        Budget {
            path,
            limits,
            used: 0,
        }
    }

    /// The limits in force.
    pub fn limits(&self) -> Limits {
        self.limits
    }

    /// Reserve `bytes` for one array called `what`: checks the array limit
    /// and the file's running total.
    pub fn take(&mut self, what: &str, bytes: u64) -> Result<()> {
        Limits::check(self.path, what, bytes, self.limits.array)?;
        let total = self.used.saturating_add(bytes);
        Limits::check(
            self.path,
            &format!("the file (with {what})"),
            total,
            self.limits.file,
        )?;
        self.used = total;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn byte_counts_parse_with_suffixes() {
        assert_eq!(parse_bytes("123"), Some(123));
        assert_eq!(parse_bytes("4k"), Some(4096));
        assert_eq!(parse_bytes(" 2G "), Some(2 << 30));
        assert_eq!(parse_bytes("x"), None);
        assert_eq!(parse_bytes("99999999999999999999G"), None);
    }

    #[test]
    fn budget_bounds_the_total_not_just_each_array() {
        let p = Path::new("f.npz");
        let mut b = Budget::new(
            p,
            Limits {
                array: 100,
                file: 150,
                text: 10,
            },
        );
        b.take("a", 100).unwrap();
        assert!(b.take("b", 101).is_err());
        assert!(b.take("b", 60).is_err());
        b.take("b", 50).unwrap();
    }
}
