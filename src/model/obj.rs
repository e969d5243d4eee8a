//! Wavefront OBJ input through `tobj`, keeping the file's vertex order
//! (tobj renumbers each object's vertices in order of use), and texture
//! coordinates for `bodyport export --uv FILE.obj`.

use std::collections::HashMap;
use std::path::Path;

use super::{BodyModel, Uvs};
use crate::error::{Error, Result};

/// One object of an OBJ file and the file index of each of its vertices.
pub(crate) struct FileOrderModel {
    /// The object as tobj reads it.
    pub model: tobj::Model,
    /// File index (0-based `v` line number) of each of the object's vertices.
    pub file_index: Vec<usize>,
}

/// Load `text` (the contents of `path`) with tobj and recover, for every
/// vertex of every object, its index in the file: each `v` line is tagged
/// with its index in the vertex-colour slot before parsing. Returns the
/// objects and the file's vertex count.
pub(crate) fn load_file_order(
    path: &Path,
    text: &str,
    triangulate: bool,
) -> Result<(Vec<FileOrderModel>, usize)> {
    let corrupt = |detail: String| Error::Corrupt {
        path: path.to_path_buf(),
        format: "OBJ",
        detail,
    };
    let mut tagged = String::with_capacity(text.len() + text.len() / 4);
    let mut n_verts = 0usize;
    for (lineno, line) in text.lines().enumerate() {
        let t = line.trim_start();
        // harden: `v` and `f` may be followed by any whitespace (tabs too).
        let keyword = |k: char| {
            t.strip_prefix(k)
                .filter(|r| r.starts_with(|c: char| c.is_ascii_whitespace()))
        };
        if let Some(rest) = keyword('f') {
            // OBJ indices are 1-based (negative: relative); 0 is no vertex.
            let zero = rest
                .split_whitespace()
                .flat_map(|corner| corner.split('/'))
                .any(|i| {
                    i.trim_start_matches(['+', '-']).bytes().all(|b| b == b'0') && !i.is_empty()
                });
            if zero {
                return Err(corrupt(format!(
                    "line {}: face index 0 (OBJ indices start at 1)",
                    lineno + 1
                )));
            }
        }
        if let Some(rest) = keyword('v') {
            let xyz: Vec<&str> = rest.split_whitespace().collect();
            if xyz.len() < 3 {
                return Err(corrupt(format!(
                    "line {}: vertex with fewer than 3 coordinates",
                    lineno + 1
                )));
            }
            tagged.push_str(&format!(
                "v {} {} {} {n_verts} 0 0\n",
                xyz[0], xyz[1], xyz[2]
            ));
            n_verts += 1;
        } else {
            tagged.push_str(line);
            tagged.push('\n');
        }
    }
    let opts = tobj::LoadOptions {
        single_index: false,
        triangulate,
        ignore_points: true,
        ignore_lines: true,
    };
    let (models, _) = tobj::load_obj_buf(&mut tagged.as_bytes(), &opts, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| corrupt(format!("tobj: {e}")))?;
    models
        .into_iter()
        .map(|model| {
            let m = &model.mesh;
            let nv = m.positions.len() / 3;
            if m.vertex_color.len() != 3 * nv {
                return Err(corrupt(format!(
                    "object '{}': vertex tags lost",
                    model.name
                )));
            }
            let file_index = (0..nv)
                .map(|k| {
                    let tag = m.vertex_color[3 * k];
                    if tag < 0.0 || tag.fract() != 0.0 || tag as usize >= n_verts {
                        Err(corrupt(format!(
                            "object '{}': bad vertex tag {tag}",
                            model.name
                        )))
                    } else {
                        Ok(tag as usize)
                    }
                })
                .collect::<Result<_>>()?;
            Ok(FileOrderModel { model, file_index })
        })
        .collect::<Result<Vec<_>>>()
        .map(|m| (m, n_verts))
}

/// UVs for `model` from `path`: the OBJ must have the model's vertex count
/// and its triangles (in any order and rotation); each model face takes the
/// texture indices of the matching OBJ face.
pub fn read_uvs(path: &Path, model: &BodyModel) -> Result<Uvs> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let (models, n_verts) = load_file_order(path, &text, true)?;
    let v = model.n_verts();
    if n_verts != v {
        return Err(Error::bad(
            path,
            "v",
            format!("{v} vertices, in the model's order"),
            format!("{n_verts}"),
        ));
    }
    // Texture coordinates of all objects, and faces in file vertex indices.
    let mut vt: Vec<[f64; 2]> = Vec::new();
    let mut faces: HashMap<[u32; 3], [(u32, u32); 3]> = HashMap::new();
    for obj in &models {
        let m = &obj.model.mesh;
        if m.texcoord_indices.len() != m.indices.len() {
            return Err(Error::bad(
                path,
                "vt",
                "texture coordinates on every face corner",
                "faces without them",
            ));
        }
        let base = vt.len() as u32;
        vt.extend(m.texcoords.chunks_exact(2).map(|c| [c[0], c[1]]));
        let file_index = |i: u32| obj.file_index[i as usize] as u32;
        for (f, t) in m
            .indices
            .chunks_exact(3)
            .zip(m.texcoord_indices.chunks_exact(3))
        {
            let g = [file_index(f[0]), file_index(f[1]), file_index(f[2])];
            let mut key = g;
            key.sort_unstable();
            faces.insert(
                key,
                [
                    (g[0], base + t[0]),
                    (g[1], base + t[1]),
                    (g[2], base + t[2]),
                ],
            );
        }
    }
    if vt.is_empty() {
        return Err(Error::bad(path, "vt", "texture coordinates", "none"));
    }
    // harden: UVs are written as f32: finite and in its range.
    if let Some(i) = vt
        .iter()
        .position(|t| t.iter().any(|x| !crate::model::limits::fits_f32(*x)))
    {
        return Err(Error::bad(
            path,
            "vt",
            "finite texture coordinates",
            format!("{:?} at vt line {}", vt[i], i + 1),
        ));
    }
    let mut ft = Vec::with_capacity(model.faces.len());
    for (i, f) in model.faces.iter().enumerate() {
        let mut key = *f;
        key.sort_unstable();
        let corners = faces.get(&key).ok_or_else(|| {
            Error::bad(
                path,
                "f",
                format!("the model's faces (face {i}: {f:?} is missing)"),
                "another topology",
            )
        })?;
        let mut t = [0u32; 3];
        for c in 0..3 {
            t[c] = corners
                .iter()
                .find(|(vi, _)| *vi == f[c])
                .map_or(0, |x| x.1);
        }
        ft.push(t);
    }
    Ok(Uvs { vt, ft })
}

/// Fuzzing entry point: parse `text` as an OBJ file in file vertex order.
#[doc(hidden)]
pub fn fuzz_obj(text: &str) -> bool {
    load_file_order(Path::new("fuzz.obj"), text, true).is_ok()
}
