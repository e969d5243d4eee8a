//! Reading what is fitted: vertex positions per frame from `.npy`
//! ((V, 3) or (F, V, 3)), `.obj` / `.ply` (one frame), a folder of OBJ
//! frames (natural order: `f2.obj` before `f10.obj`), or bodyport's own
//! vertex-animation texture (`.exr` with its `.json` sidecar); joint
//! positions (F, K, 3) from `.npy` for inverse kinematics.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::model::arrays::{shape_str, ArrayData};

/// Frames of points, as read (non-finite values are kept: the caller
/// reports the frames that hold them).
#[derive(Debug, Clone)]
pub struct Target {
    /// File or folder read.
    pub source: PathBuf,
    /// Points per frame.
    pub n_points: usize,
    /// One (N, 3) row-major vector per frame.
    pub frames: Vec<Vec<f64>>,
    /// Frame rate the source states (VAT sidecar), if any.
    pub fps: Option<f64>,
}

fn corrupt(path: &Path, format: &'static str, detail: String) -> Error {
    Error::Corrupt {
        path: path.to_path_buf(),
        format,
        detail,
    }
}

/// Read a target file or folder.
pub fn read_target(path: &Path) -> Result<Target> {
    if path.is_dir() {
        return read_folder(path);
    }
    let ext = crate::model::extension(path);
    match ext.as_str() {
        "npy" => read_npy_points(path, "vertex positions"),
        "obj" => {
            let v = read_obj_points(path)?;
            Ok(one(path, v))
        }
        "ply" => {
            let v = read_ply_points(path)?;
            Ok(one(path, v))
        }
        "exr" => read_vat(path),
        other => Err(Error::Unsupported {
            path: path.to_path_buf(),
            detail: format!(
                "fit targets are .npy, .obj, .ply, .exr (bodyport VAT) or a folder of .obj frames, not '.{other}'"
            ),
        }),
    }
}

fn one(path: &Path, v: Vec<f64>) -> Target {
    Target {
        source: path.to_path_buf(),
        n_points: v.len() / 3,
        frames: vec![v],
        fps: None,
    }
}

/// (N, 3) or (F, N, 3) float array.
pub fn read_npy_points(path: &Path, what: &str) -> Result<Target> {
    let a = crate::model::npy::read_npy(path)?;
    let expected = format!("{what} shaped (N, 3) or (F, N, 3)");
    let data = match a.data {
        ArrayData::Float(v) => v,
        ArrayData::Int(v) => v.into_iter().map(|x| x as f64).collect(),
        ArrayData::Text(_) => return Err(Error::bad(path, "array", expected, a.describe())),
    };
    let (f, n) = match a.shape[..] {
        [n, 3] => (1, n),
        [f, n, 3] => (f, n),
        _ => {
            return Err(Error::bad(
                path,
                "array",
                expected,
                format!("shape {}", shape_str(&a.shape)),
            ))
        }
    };
    if f == 0 || n == 0 {
        return Err(Error::bad(
            path,
            "array",
            format!("{expected} with at least one frame and one point"),
            format!("shape {}", shape_str(&a.shape)),
        ));
    }
    Ok(Target {
        source: path.to_path_buf(),
        n_points: n,
        frames: data.chunks_exact(3 * n).map(|c| c.to_vec()).collect(),
        fps: None,
    })
}

/// The `v` lines of an OBJ, in file order.
pub fn read_obj_points(path: &Path) -> Result<Vec<f64>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut out = Vec::new();
    for (lineno, line) in text.lines().enumerate() {
        let Some(rest) = line.trim_start().strip_prefix("v ") else {
            continue;
        };
        let mut it = rest.split_whitespace();
        for _ in 0..3 {
            let x = it
                .next()
                .ok_or_else(|| {
                    corrupt(
                        path,
                        "OBJ",
                        format!("line {}: vertex with fewer than 3 coordinates", lineno + 1),
                    )
                })?
                .parse::<f64>()
                .map_err(|e| corrupt(path, "OBJ", format!("line {}: {e}", lineno + 1)))?;
            out.push(x);
        }
    }
    if out.is_empty() {
        return Err(corrupt(path, "OBJ", "no vertices ('v' lines)".into()));
    }
    Ok(out)
}

/// Vertex x, y, z of a PLY (ascii or binary little/big endian).
pub fn read_ply_points(path: &Path) -> Result<Vec<f64>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let bad = |d: String| corrupt(path, "PLY", d);
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .ok_or_else(|| bad("no 'end_header' line".into()))?;
    let header =
        std::str::from_utf8(&bytes[..end]).map_err(|_| bad("header is not text".into()))?;
    let mut body = &bytes[end + 11..];
    let mut lines = header.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err(bad("does not start with 'ply'".into()));
    }
    let mut format = "";
    // Elements before the vertex element are not supported (none of the
    // usual writers put one there).
    let mut in_vertex = false;
    let mut n_verts = None;
    let mut props: Vec<(String, String)> = Vec::new();
    for line in lines {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", f, ..] => format = f,
            ["element", name, n] => {
                in_vertex = *name == "vertex";
                if in_vertex {
                    n_verts = Some(
                        n.parse::<usize>()
                            .map_err(|_| bad(format!("bad vertex count '{n}'")))?,
                    );
                } else if n_verts.is_none() {
                    return Err(bad(format!("element '{name}' before the vertices")));
                }
            }
            ["property", "list", ..] if in_vertex => {
                return Err(bad("list property on vertices".into()))
            }
            ["property", ty, name] if in_vertex => props.push((ty.to_string(), name.to_string())),
            _ => {}
        }
    }
    let n = n_verts.ok_or_else(|| bad("no vertex element".into()))?;
    let pos: Vec<usize> = ["x", "y", "z"]
        .iter()
        .map(|a| {
            props
                .iter()
                .position(|(_, p)| p == a)
                .ok_or_else(|| bad(format!("no vertex property '{a}'")))
        })
        .collect::<Result<_>>()?;
    let mut out = Vec::with_capacity(3 * n);
    if format == "ascii" {
        let text = std::str::from_utf8(body).map_err(|_| bad("body is not text".into()))?;
        let mut rows = text.lines();
        for i in 0..n {
            let row = rows
                .next()
                .ok_or_else(|| bad(format!("vertex {i} missing")))?;
            let vals: Vec<&str> = row.split_whitespace().collect();
            for &p in &pos {
                let x = vals
                    .get(p)
                    .and_then(|s| s.parse::<f64>().ok())
                    .ok_or_else(|| bad(format!("vertex {i}: bad value")))?;
                out.push(x);
            }
        }
        return Ok(out);
    }
    let little = match format {
        "binary_little_endian" => true,
        "binary_big_endian" => false,
        other => return Err(bad(format!("unknown format '{other}'"))),
    };
    let size = |ty: &str| -> Result<usize> {
        Ok(match ty {
            "char" | "uchar" | "int8" | "uint8" => 1,
            "short" | "ushort" | "int16" | "uint16" => 2,
            "int" | "uint" | "float" | "int32" | "uint32" | "float32" => 4,
            "double" | "float64" => 8,
            other => return Err(bad(format!("unknown property type '{other}'"))),
        })
    };
    let sizes: Vec<usize> = props.iter().map(|(t, _)| size(t)).collect::<Result<_>>()?;
    let stride: usize = sizes.iter().sum();
    if body.len() < n * stride {
        return Err(bad(format!(
            "{} bytes of vertex data for {n} vertices of {stride} bytes",
            body.len()
        )));
    }
    for _ in 0..n {
        let mut off = 0;
        let mut xyz = [0.0; 3];
        for (pi, (ty, _)) in props.iter().enumerate() {
            let b = &body[off..off + sizes[pi]];
            if let Some(axis) = pos.iter().position(|&p| p == pi) {
                xyz[axis] = match (ty.as_str(), sizes[pi]) {
                    ("float" | "float32", 4) => {
                        let a = [b[0], b[1], b[2], b[3]];
                        (if little {
                            f32::from_le_bytes(a)
                        } else {
                            f32::from_be_bytes(a)
                        }) as f64
                    }
                    ("double" | "float64", 8) => {
                        let mut a = [0u8; 8];
                        a.copy_from_slice(b);
                        if little {
                            f64::from_le_bytes(a)
                        } else {
                            f64::from_be_bytes(a)
                        }
                    }
                    _ => return Err(bad(format!("vertex coordinates of type '{ty}'"))),
                };
            }
            off += sizes[pi];
        }
        out.extend_from_slice(&xyz);
        body = &body[stride..];
    }
    Ok(out)
}

/// Natural order of file names: digit runs compare as numbers.
pub fn natural_key(name: &str) -> Vec<(u8, u128, String)> {
    let mut out = Vec::new();
    let mut chars = name.chars().peekable();
    while let Some(&c) = chars.peek() {
        let mut run = String::new();
        let digits = c.is_ascii_digit();
        while let Some(&d) = chars.peek() {
            if d.is_ascii_digit() != digits {
                break;
            }
            run.push(d);
            chars.next();
        }
        if digits {
            out.push((0, run.parse::<u128>().unwrap_or(u128::MAX), run));
        } else {
            out.push((1, 0, run));
        }
    }
    out
}

fn read_folder(dir: &Path) -> Result<Target> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && crate::model::extension(p) == "obj")
        .collect();
    if files.is_empty() {
        return Err(Error::Usage(format!(
            "{}: the folder holds no .obj frames",
            dir.display()
        )));
    }
    files.sort_by_cached_key(|p| {
        natural_key(
            &p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        )
    });
    let mut frames = Vec::with_capacity(files.len());
    let mut n = None;
    for f in &files {
        let v = read_obj_points(f)?;
        match n {
            None => n = Some(v.len() / 3),
            Some(n0) if n0 != v.len() / 3 => {
                return Err(Error::bad(
                    f,
                    "v",
                    format!(
                        "{n0} vertices, like the folder's first frame {}",
                        files[0].display()
                    ),
                    format!("{} vertices", v.len() / 3),
                ))
            }
            _ => {}
        }
        frames.push(v);
    }
    Ok(Target {
        source: dir.to_path_buf(),
        n_points: n.unwrap_or(0),
        frames,
        fps: None,
    })
}

/// A bodyport VAT: the EXR and its sidecar (and the rest mesh in offsets mode).
fn read_vat(path: &Path) -> Result<Target> {
    let (_, rest_path, sidecar_path) = crate::export::vat::companion_paths(path);
    let text = std::fs::read_to_string(&sidecar_path).map_err(|e| Error::io(&sidecar_path, e))?;
    let j: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| corrupt(&sidecar_path, "JSON", e.to_string()))?;
    let num = |key: &str| -> Result<usize> {
        j[key].as_u64().map(|x| x as usize).ok_or_else(|| {
            Error::bad(
                &sidecar_path,
                key,
                "a non-negative integer",
                j[key].to_string(),
            )
        })
    };
    if j["format"].as_str() != Some("bodyport-vat") {
        return Err(Error::bad(
            &sidecar_path,
            "format",
            "\"bodyport-vat\"",
            j["format"].to_string(),
        ));
    }
    let (frames_n, v, width, rows) = (
        num("frame_count")?,
        num("vertex_count")?,
        num("width")?,
        num("rows_per_frame")?,
    );
    let offsets = match j["mode"].as_str() {
        Some("positions") => false,
        Some("offsets") => true,
        _ => {
            return Err(Error::bad(
                &sidecar_path,
                "mode",
                "\"positions\" or \"offsets\"",
                j["mode"].to_string(),
            ))
        }
    };
    let img = exr::prelude::read_first_flat_layer_from_file(path)
        .map_err(|e| corrupt(path, "OpenEXR", e.to_string()))?;
    let layer = &img.layer_data;
    if layer.size.0 != width || layer.size.1 != frames_n * rows || width * rows < v {
        return Err(Error::bad(
            &sidecar_path,
            "width",
            format!(
                "a texture of {width} × {} pixels holding {v} vertices per frame",
                frames_n * rows
            ),
            format!("{} × {} pixels", layer.size.0, layer.size.1),
        ));
    }
    let plane = |name: &str| -> Result<Vec<f64>> {
        let ch = layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name.to_string() == name)
            .ok_or_else(|| corrupt(path, "OpenEXR", format!("no channel {name}")))?;
        Ok(match &ch.sample_data {
            exr::prelude::FlatSamples::F32(v) => v.iter().map(|&x| x as f64).collect(),
            exr::prelude::FlatSamples::F16(v) => v.iter().map(|x| x.to_f64()).collect(),
            exr::prelude::FlatSamples::U32(_) => {
                return Err(corrupt(path, "OpenEXR", format!("channel {name} is u32")))
            }
        })
    };
    let planes = [plane("R")?, plane("G")?, plane("B")?];
    let rest = if offsets {
        let r = read_obj_points(&rest_path)?;
        if r.len() != 3 * v {
            return Err(Error::bad(
                &rest_path,
                "v",
                format!("{v} vertices (the sidecar's vertex_count)"),
                format!("{}", r.len() / 3),
            ));
        }
        Some(r)
    } else {
        None
    };
    let frame_px = width * rows;
    let frames = (0..frames_n)
        .map(|f| {
            let mut out = vec![0.0; 3 * v];
            for i in 0..v {
                for c in 0..3 {
                    let mut x = planes[c][f * frame_px + i];
                    if let Some(r) = &rest {
                        // As the sidecar says: the f32 rest value plus the texel.
                        x += r[3 * i + c] as f32 as f64;
                    }
                    out[3 * i + c] = x;
                }
            }
            out
        })
        .collect();
    Ok(Target {
        source: path.to_path_buf(),
        n_points: v,
        frames,
        fps: j["fps"].as_f64(),
    })
}
