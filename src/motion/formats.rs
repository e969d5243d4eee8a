//! Readers from an [`ArrayMap`] to a [`Clip`]: AMASS (SMPL-H, SMPL-X,
//! generic `poses`) and Meshcapade `.smpl`. Layouts: see the module doc of
//! [`crate::motion`].

use crate::error::{Error, Result};
use crate::model::arrays::{shape_str, Array, ArrayData, ArrayMap, Entry};

use super::{normalize_rate, Clip, ClipFormat, MAX_RATE};

/// Keys only a Meshcapade `.smpl` file has.
const MESHCAPADE_KEYS: [&str; 6] = [
    "bodyPose",
    "bodyTranslation",
    "shapeParameters",
    "smplVersion",
    "frameRate",
    "codecVersion",
];

pub(super) fn from_arrays(map: &ArrayMap) -> Result<Clip> {
    if MESHCAPADE_KEYS.iter().any(|k| map.has(k)) {
        read_meshcapade(map)
    } else {
        read_amass(map)
    }
}

/// Poses as (T, J, axis-angle) flattened; accepts (T, 3·J) and (T, J, 3).
/// With `joints`, J must equal it.
fn pose_array(
    map: &ArrayMap,
    key: &str,
    expected: &str,
    joints: Option<usize>,
) -> Result<(usize, usize, Vec<f64>)> {
    let (shape, data) = map.floats(key, expected, |s| match s {
        [_, w] => w % 3 == 0 && *w > 0,
        [_, j, 3] => *j > 0,
        _ => false,
    })?;
    let t = shape[0];
    let j = if shape.len() == 2 {
        shape[1] / 3
    } else {
        shape[1]
    };
    if t == 0 {
        return Err(map.bad(
            key,
            "at least one frame",
            format!("shape {}", shape_str(&shape)),
        ));
    }
    if let Some(want) = joints {
        if j != want {
            return Err(map.bad(
                key,
                format!("{expected} with {want} joints"),
                format!("shape {} ({j} joints)", shape_str(&shape)),
            ));
        }
    }
    Ok((t, j, data))
}

/// A per-frame array with T rows, (T, W) (or (T, a, b) flattened to
/// W = a·b); `width` fixes W. `Ok(None)` when absent.
fn per_frame(
    map: &ArrayMap,
    key: &str,
    expected: &str,
    t: usize,
    width: Option<usize>,
) -> Result<Option<(usize, Vec<f64>)>> {
    let Some((shape, data)) = map.floats_opt(key, expected, |s| s.len() >= 2)? else {
        return Ok(None);
    };
    let w: usize = shape[1..].iter().product();
    if shape[0] != t || width.is_some_and(|want| want != w) || w == 0 {
        return Err(map.bad(
            key,
            format!("{expected}, with one row per pose frame (T = {t})"),
            format!("shape {}", shape_str(&shape)),
        ));
    }
    Ok(Some((w, data)))
}

/// β as a clip stores it: the first (or only) row, and all T rows when
/// they differ.
type ClipBetas = (Vec<f64>, Option<(usize, Vec<f64>)>);

/// β: (N,), or (1, N) / (T, N) with identical rows (constant), or (T, N)
/// with one row per pose frame (a shape per frame, as `fit --shape
/// per-frame` writes). Absent → empty.
fn betas(map: &ArrayMap, key: &str, t: usize) -> Result<ClipBetas> {
    let expected = "(N,) shape coefficients";
    let Some((shape, data)) = map.floats_opt(key, expected, |s| s.len() == 1 || s.len() == 2)?
    else {
        return Ok((Vec::new(), None));
    };
    if shape.len() == 1 {
        return Ok((data, None));
    }
    let n = shape[1];
    let first = &data[..n.min(data.len())];
    if shape[0] == 0 || n == 0 {
        return Err(map.bad(
            key,
            format!("{expected}, or (T, N) with one row per pose frame (T = {t})"),
            format!("shape {}", shape_str(&shape)),
        ));
    }
    if data.chunks(n).all(|row| row == first) {
        return Ok((first.to_vec(), None));
    }
    if shape[0] != t {
        return Err(map.bad(
            key,
            format!(
                "{expected} constant over the clip, or (T, N) with one row per pose frame (T = {t})"
            ),
            format!("shape {} with differing rows", shape_str(&shape)),
        ));
    }
    Ok((first.to_vec(), Some((n, data))))
}

/// A frame rate from the first of `keys` present; implausible → None and
/// a warning. A NaN rate is a warning, not an error, so it is read raw.
fn rate(map: &ArrayMap, keys: &[&str], warnings: &mut Vec<String>) -> Result<Option<f64>> {
    let Some(key) = keys.iter().copied().find(|k| map.has(k)) else {
        return Ok(None);
    };
    let expected = "a single number (frames per second)";
    let raw = match map.get(key, expected)? {
        Entry::Dense(Array {
            data: ArrayData::Float(v),
            ..
        }) if v.len() == 1 => v[0],
        Entry::Dense(Array {
            data: ArrayData::Int(v),
            ..
        }) if v.len() == 1 => v[0] as f64,
        Entry::Dense(a) => return Err(map.bad(key, expected, a.describe())),
        Entry::Sparse(_) => return Err(map.bad(key, expected, "a sparse matrix")),
        Entry::Str(s) => return Err(map.bad(key, expected, format!("string {s:?}"))),
    };
    let fps = normalize_rate(raw);
    if fps.is_none() {
        warnings.push(format!(
            "{}: key '{key}': implausible frame rate {raw} (expected a number in (0, {MAX_RATE}]); \
             ignoring it",
            map.path().display()
        ));
    }
    Ok(fps)
}

/// Gender as text (unicode or bytes) or as smplcodec's integer code.
fn gender(map: &ArrayMap, key: &str) -> Result<Option<String>> {
    if !map.has(key) {
        return Ok(None);
    }
    let expected = "a gender: text, or 0 neutral / 1 male / 2 female";
    if let Ok((_, v)) = map.ints(key, expected, |s| s.iter().product::<usize>() == 1) {
        return match v[0] {
            0 => Ok(Some("neutral".into())),
            1 => Ok(Some("male".into())),
            2 => Ok(Some("female".into())),
            other => Err(map.bad(key, expected, format!("{other}"))),
        };
    }
    let text = map.text(key, expected)?;
    Ok(Some(text.trim().to_ascii_lowercase()))
}

fn read_amass(map: &ArrayMap) -> Result<Clip> {
    let mut warnings = Vec::new();
    let (format, n_frames, n_joints, poses) = if map.has("poses") {
        let (t, j, poses) = pose_array(map, "poses", "(T, 3·J) axis-angle poses", None)?;
        let format = match j {
            52 => ClipFormat::AmassSmplH,
            55 => ClipFormat::AmassSmplX,
            _ => ClipFormat::Generic,
        };
        (format, t, j, poses)
    } else if map.has("root_orient") {
        assemble_parts(map)?
    } else {
        return Err(Error::MissingKey {
            path: map.path().to_path_buf(),
            key: "poses".into(),
            expected: "(T, 3·J) axis-angle poses, or the per-part keys root_orient, \
                       pose_body[, pose_jaw, pose_eye, pose_hand]"
                .into(),
        });
    };
    let trans = per_frame(map, "trans", "(T, 3) root translation", n_frames, Some(3))?
        .ok_or_else(|| Error::MissingKey {
            path: map.path().to_path_buf(),
            key: "trans".into(),
            expected: format!("(T, 3) root translation, T = {n_frames} frames"),
        })?
        .1;
    let betas = betas(map, "betas", n_frames)?;
    Ok(Clip {
        source: map.path().to_path_buf(),
        format,
        fps: rate(map, &["mocap_framerate", "mocap_frame_rate"], &mut warnings)?,
        n_frames,
        n_joints,
        poses,
        trans,
        betas: betas.0,
        betas_per_frame: betas.1,
        dmpls: per_frame(map, "dmpls", "(T, D) DMPL coefficients", n_frames, None)?,
        expression: per_frame(map, "expression", "(T, E) expression", n_frames, None)?,
        gender: gender(map, "gender")?,
        warnings,
    })
}

/// Join `root_orient`, `pose_body`, `pose_jaw`, `pose_eye`, `pose_hand`
/// into full poses in joint order.
fn assemble_parts(map: &ArrayMap) -> Result<(ClipFormat, usize, usize, Vec<f64>)> {
    let (t, _, root) = pose_array(map, "root_orient", "(T, 3) root rotation", Some(1))?;
    let smplx_type = map
        .text("surface_model_type", "text")
        .is_ok_and(|s| s.trim().eq_ignore_ascii_case("smplx"));
    let smplx = smplx_type || map.has("pose_jaw") || map.has("pose_eye");
    let (format, parts): (_, &[(&str, usize)]) = if smplx {
        let parts = &[
            ("pose_body", 21),
            ("pose_jaw", 1),
            ("pose_eye", 2),
            ("pose_hand", 30),
        ];
        (ClipFormat::AmassSmplX, parts)
    } else if map.has("pose_hand") {
        (
            ClipFormat::AmassSmplH,
            &[("pose_body", 21), ("pose_hand", 30)],
        )
    } else {
        (ClipFormat::Generic, &[("pose_body", 21)])
    };
    let n_joints = 1 + parts.iter().map(|p| p.1).sum::<usize>();
    let mut blocks = vec![(1, root)];
    for &(key, joints) in parts {
        let expected = format!("(T, {}) axis-angle poses", 3 * joints);
        match per_frame(map, key, &expected, t, Some(3 * joints))? {
            Some((_, data)) => blocks.push((joints, data)),
            None if key == "pose_body" => {
                return Err(Error::MissingKey {
                    path: map.path().to_path_buf(),
                    key: key.into(),
                    expected: format!("{expected}, needed with root_orient"),
                })
            }
            None => blocks.push((joints, vec![0.0; t * 3 * joints])),
        }
    }
    Ok((format, t, n_joints, interleave(t, &blocks)))
}

/// Concatenate per-frame blocks of (joints, (T, 3·joints) data) row by row.
fn interleave(t: usize, blocks: &[(usize, Vec<f64>)]) -> Vec<f64> {
    let width: usize = blocks.iter().map(|b| 3 * b.0).sum();
    let mut out = Vec::with_capacity(t * width);
    for f in 0..t {
        for (joints, data) in blocks {
            out.extend_from_slice(&data[f * 3 * joints..(f + 1) * 3 * joints]);
        }
    }
    out
}

fn read_meshcapade(map: &ArrayMap) -> Result<Clip> {
    let mut warnings = Vec::new();
    let version = if map.has("smplVersion") {
        let (_, v) = map.ints("smplVersion", "0-d integer model version", |s| {
            s.iter().product::<usize>() == 1
        })?;
        v[0]
    } else {
        2 // the codec's default: SMPL-X
    };
    // (body joints, has head, has hands) per smplcodec's SMPLParamStructure.
    let (body_joints, head, hands) = match version {
        0 => (24, false, false),
        1 => (22, false, true),
        2 | 3 => (22, true, true),
        4 | 5 => {
            return Err(Error::Unsupported {
                path: map.path().to_path_buf(),
                detail: format!(
                    "smplVersion {version} (SMPL++ / SKEL) stores bodyPose as 46 joint \
                     parameters, not axis-angle rotations"
                ),
            })
        }
        other => {
            return Err(Error::Unsupported {
                path: map.path().to_path_buf(),
                detail: format!(
                    "smplVersion {other}; bodyport reads 0 (SMPL), 1 (SMPL-H), 2 (SMPL-X) \
                     and 3 (SUPR)"
                ),
            })
        }
    };
    let body_expected = format!("(T, {body_joints}, 3) axis-angle body pose");
    if !map.has("bodyPose") {
        return Err(Error::MissingKey {
            path: map.path().to_path_buf(),
            key: "bodyPose".into(),
            expected: format!("{body_expected} (a .smpl without it holds a body shape only)"),
        });
    }
    let (t, _, body) = pose_array(map, "bodyPose", &body_expected, Some(body_joints))?;
    if map.has("frameCount") {
        let (_, v) = map.ints("frameCount", "0-d integer", |s| {
            s.iter().product::<usize>() == 1
        })?;
        if v[0] != t as i64 {
            return Err(map.bad(
                "frameCount",
                format!("the number of bodyPose frames, {t}"),
                format!("{}", v[0]),
            ));
        }
    }
    let mut parts: Vec<(&str, usize)> = Vec::new();
    if head {
        parts.push(("headPose", 3));
    }
    if hands {
        parts.extend([("leftHandPose", 15), ("rightHandPose", 15)]);
    }
    for key in ["headPose", "leftHandPose", "rightHandPose"] {
        if map.has(key) && !parts.iter().any(|p| p.0 == key) {
            warnings.push(format!(
                "{}: key '{key}' ignored: smplVersion {version} has no such joints",
                map.path().display()
            ));
        }
    }
    let mut blocks = vec![(body_joints, body)];
    for &(key, joints) in &parts {
        let expected = format!("(T, {joints}, 3) axis-angle poses");
        let data = per_frame(map, key, &expected, t, Some(3 * joints))?
            .map_or_else(|| vec![0.0; t * 3 * joints], |p| p.1);
        blocks.push((joints, data));
    }
    let n_joints = blocks.iter().map(|b| b.0).sum();
    let trans = per_frame(map, "bodyTranslation", "(T, 3) translation", t, Some(3))?
        .map_or_else(|| vec![0.0; t * 3], |p| p.1);
    let betas = betas(map, "shapeParameters", t)?;
    Ok(Clip {
        source: map.path().to_path_buf(),
        format: ClipFormat::Meshcapade,
        fps: rate(map, &["frameRate"], &mut warnings)?,
        n_frames: t,
        n_joints,
        poses: interleave(t, &blocks),
        trans,
        betas: betas.0,
        betas_per_frame: betas.1,
        expression: expression_params(map, t)?,
        dmpls: None,
        gender: gender(map, "gender")?,
        warnings,
    })
}

/// `expressionParameters`: (T, E), or (E,) held for every frame.
fn expression_params(map: &ArrayMap, t: usize) -> Result<Option<(usize, Vec<f64>)>> {
    let key = "expressionParameters";
    let expected = "(T, E) or (E,) expression coefficients";
    let Some((shape, v)) = map.floats_opt(key, expected, |s| s.len() == 1 || s.len() == 2)? else {
        return Ok(None);
    };
    match shape[..] {
        [e] if e > 0 => Ok(Some((e, v.repeat(t)))),
        [rows, e] if rows == t && e > 0 => Ok(Some((e, v))),
        _ => Err(map.bad(
            key,
            format!("{expected}, with one row per pose frame (T = {t})"),
            format!("shape {}", shape_str(&shape)),
        )),
    }
}
