//! Resampling a [`Clip`] onto the output grid t = i / N and selecting
//! output frames with a [`FrameRange`].

use std::fmt;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::error::{Error, Result};

use super::{Clip, Fps, FrameRange, Sampled, DEFAULT_RATE};

/// Source positions this close to a whole frame are that frame, so a
/// rate that divides the source rate copies frames instead of blending.
const FRAME_SNAP: f64 = 1e-9;
/// Most rotations a single call may produce (guards absurd rate requests).
const MAX_ROTATIONS: usize = 100_000_000;

impl FrameRange {
    /// Parse `A:B[:STEP]` (each part optional, as in a Python slice) or a
    /// single frame number `A` (meaning `A:A+1`).
    pub fn parse(text: &str) -> Result<FrameRange> {
        let bad = |why: &str| {
            Error::setting(
                crate::error::Setting::Frames,
                format!(
                    "'{text}': {why} (expected A:B[:STEP] with non-negative integers, \
                     e.g. 0:300 or ::2)"
                ),
            )
        };
        let num = |s: &str| -> Result<Option<usize>> {
            let s = s.trim();
            if s.is_empty() {
                return Ok(None);
            }
            s.parse::<usize>()
                .map(Some)
                .map_err(|_| bad(&format!("'{s}' is not a frame number")))
        };
        let parts: Vec<&str> = text.split(':').collect();
        let range = match parts[..] {
            [a] => {
                let a = num(a)?.ok_or_else(|| bad("empty"))?;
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
            _ => return Err(bad("too many ':'")),
        };
        if range.step == Some(0) {
            return Err(bad("the step must be at least 1"));
        }
        Ok(range)
    }

    /// (start, end, step) of the selection out of `n` frames, clamped as
    /// Python does; empty when start ≥ end.
    pub fn resolve(&self, n: usize) -> (usize, usize, usize) {
        let end = self.end.unwrap_or(n).min(n);
        let start = self.start.unwrap_or(0).min(end);
        (start, end, self.step.unwrap_or(1).max(1))
    }

    /// The selected frame indices out of `n` frames.
    pub fn indices(&self, n: usize) -> Vec<usize> {
        let (start, end, step) = self.resolve(n);
        (start..end).step_by(step).collect()
    }
}

impl std::str::FromStr for FrameRange {
    type Err = Error;
    fn from_str(s: &str) -> Result<FrameRange> {
        FrameRange::parse(s)
    }
}

impl fmt::Display for FrameRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let part = |v: Option<usize>| v.map_or(String::new(), |v| v.to_string());
        write!(f, "{}:{}", part(self.start), part(self.end))?;
        if let Some(step) = self.step {
            write!(f, ":{step}")?;
        }
        Ok(())
    }
}

/// Slerp from `a` (t = 0) to `b` (t = 1) along the shorter arc: `b` is
/// negated when the 4-d dot product is negative (q and −q are one rotation).
pub fn slerp_shortest(
    a: &UnitQuaternion<f64>,
    b: &UnitQuaternion<f64>,
    t: f64,
) -> UnitQuaternion<f64> {
    let qa = a.coords;
    let mut qb = b.coords;
    let mut dot = qa.dot(&qb);
    if dot < 0.0 {
        qb = -qb;
        dot = -dot;
    }
    let v = if dot > 1.0 - 1e-12 {
        // Nearly equal: sin θ ≈ 0, a normalised lerp is exact to rounding.
        qa * (1.0 - t) + qb * t
    } else {
        let theta = dot.min(1.0).acos();
        let s = theta.sin();
        qa * (((1.0 - t) * theta).sin() / s) + qb * ((t * theta).sin() / s)
    };
    UnitQuaternion::new_normalize(Quaternion::from(v))
}

/// Where output frame `i` falls in the source: (frame, fraction towards
/// the next frame), with near-whole positions snapped to the frame.
fn source_position(p: f64, n_frames: usize) -> (usize, f64) {
    let last = n_frames - 1;
    let s0 = p.floor();
    let frac = p - s0;
    let (s, frac) = if frac < FRAME_SNAP {
        (s0 as usize, 0.0)
    } else if frac > 1.0 - FRAME_SNAP {
        (s0 as usize + 1, 0.0)
    } else {
        (s0 as usize, frac)
    };
    if s >= last {
        (last, 0.0)
    } else {
        (s, frac)
    }
}

fn lerp_rows(out: &mut Vec<f64>, data: &[f64], width: usize, s: usize, frac: f64) {
    let a = &data[s * width..(s + 1) * width];
    if frac == 0.0 {
        out.extend_from_slice(a);
    } else {
        let b = &data[(s + 1) * width..(s + 2) * width];
        out.extend(a.iter().zip(b).map(|(x, y)| x + (y - x) * frac));
    }
}

fn rotation(poses: &[f64], n_joints: usize, s: usize, j: usize) -> UnitQuaternion<f64> {
    let k = 3 * (s * n_joints + j);
    UnitQuaternion::from_scaled_axis(Vector3::new(poses[k], poses[k + 1], poses[k + 2]))
}

/// Check that hand-built clips hold the lengths their fields claim.
fn check_clip(clip: &Clip) -> Result<()> {
    let (t, j) = (clip.n_frames, clip.n_joints);
    let per_frame_ok =
        |c: &Option<(usize, Vec<f64>)>| c.as_ref().is_none_or(|(w, v)| v.len() == t * w);
    let ok = t >= 1
        && clip.poses.len() == t * 3 * j
        && clip.trans.len() == t * 3
        && per_frame_ok(&clip.dmpls)
        && per_frame_ok(&clip.expression);
    if ok {
        Ok(())
    } else {
        Err(Error::Usage(format!(
            "{}: inconsistent clip: {t} frames, {j} joints, {} pose values, {} translation values \
             (a clip needs at least one frame)",
            clip.source.display(),
            clip.poses.len(),
            clip.trans.len()
        )))
    }
}

pub(super) fn sample(clip: &Clip, range: FrameRange, fps: Option<Fps>) -> Result<Sampled> {
    let fps = fps.map(Fps::get);
    check_clip(clip)?;
    let mut warnings = clip.warnings.clone();
    let (t, j) = (clip.n_frames, clip.n_joints);
    let src = match clip.fps {
        Some(r) => r,
        // A single pose has no timing to get wrong: no warning needed.
        None if t == 1 => fps.unwrap_or(DEFAULT_RATE),
        None => {
            let (r, warning) = clip.rate_or_default();
            warnings.extend(warning);
            r
        }
    };
    let out_rate = fps.unwrap_or(src);
    // Output frames i with i / N ≤ (T − 1) / src: the clip's duration.
    let n_out = match fps {
        None => t,
        Some(_) => ((t - 1) as f64 * out_rate / src + FRAME_SNAP).floor() as usize + 1,
    };
    let (start, end, step) = range.resolve(n_out);
    let count = (end - start).div_ceil(step);
    if count == 0 {
        return Err(Error::Usage(format!(
            "{}: frame range {range} selects no frames: the clip has {n_out} output frames \
             at {out_rate} fps",
            clip.source.display()
        )));
    }
    if count.saturating_mul(j.max(1)) > MAX_ROTATIONS {
        return Err(Error::Usage(format!(
            "{}: {count} output frames of {j} joints is too many; lower the frame rate or \
             select a range",
            clip.source.display()
        )));
    }
    let mut out = Sampled {
        source: clip.source.clone(),
        format: clip.format,
        fps: out_rate / step as f64,
        times: Vec::with_capacity(count),
        n_joints: j,
        rotations: Vec::with_capacity(count * j),
        trans: Vec::with_capacity(count * 3),
        betas: clip.betas.clone(),
        betas_per_frame: clip.betas_per_frame.as_ref().map(|(w, _)| (*w, Vec::new())),
        dmpls: clip.dmpls.as_ref().map(|(w, _)| (*w, Vec::new())),
        expression: clip.expression.as_ref().map(|(w, _)| (*w, Vec::new())),
        gender: clip.gender.clone(),
        warnings,
    };
    for i in (start..end).step_by(step) {
        let (s, frac) = match fps {
            None => (i, 0.0),
            Some(_) => source_position(i as f64 * src / out_rate, t),
        };
        out.times.push(i as f64 / out_rate);
        for k in 0..j {
            let q0 = rotation(&clip.poses, j, s, k);
            out.rotations.push(if frac == 0.0 {
                q0
            } else {
                slerp_shortest(&q0, &rotation(&clip.poses, j, s + 1, k), frac)
            });
        }
        lerp_rows(&mut out.trans, &clip.trans, 3, s, frac);
        for (src_rows, dst) in [
            (&clip.dmpls, &mut out.dmpls),
            (&clip.expression, &mut out.expression),
            (&clip.betas_per_frame, &mut out.betas_per_frame),
        ] {
            if let (Some((w, data)), Some((_, rows))) = (src_rows, dst) {
                lerp_rows(rows, data, *w, s, frac);
            }
        }
    }
    Ok(out)
}
