//! Texture coordinates from a Wavefront OBJ with the model's vertex order
//! (`bodyport export --uv FILE.obj`), read with `tobj`.

use std::collections::HashMap;
use std::path::Path;

use super::{BodyModel, Uvs};
use crate::error::{Error, Result};

/// UVs for `model` from `path`: the OBJ must have the model's vertex count
/// and its triangles (in any order and rotation); each model face takes the
/// texture indices of the matching OBJ face.
pub fn read_uvs(path: &Path, model: &BodyModel) -> Result<Uvs> {
    let corrupt = |detail: String| Error::Corrupt {
        path: path.to_path_buf(),
        format: "OBJ",
        detail,
    };
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    // tobj renumbers vertices per object in order of use; tag each `v` with
    // its file index in the colour slot to get the file order back.
    let mut tagged = String::with_capacity(text.len() + text.len() / 4);
    let mut n_verts = 0usize;
    for line in text.lines() {
        let t = line.trim_start();
        if let Some(rest) = t.strip_prefix("v ") {
            let xyz: Vec<&str> = rest.split_whitespace().take(3).collect();
            tagged.push_str(&format!("v {} {n_verts} 0 0\n", xyz.join(" ")));
            n_verts += 1;
        } else {
            tagged.push_str(line);
            tagged.push('\n');
        }
    }
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ..Default::default()
    };
    let (models, _) = tobj::load_obj_buf(&mut tagged.as_bytes(), &opts, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| corrupt(format!("tobj: {e}")))?;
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
        let m = &obj.mesh;
        if m.vertex_color.len() != m.positions.len() {
            return Err(corrupt(format!("object '{}': vertex tags lost", obj.name)));
        }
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
        let file_index = |i: u32| m.vertex_color[3 * i as usize] as u32;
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
