//! MakeHuman's `3dobjs/base.obj`: the full mesh (body, helper geometry and
//! joint cubes as OBJ groups), read with `tobj`, converted from decimetres
//! to metres (both frames are Y-up).

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};

/// MakeHuman files are in decimetres; bodyport models are in metres.
pub(crate) const METRES_PER_UNIT: f64 = 0.1;

/// The OBJ group holding the skin surface; every other group is helper
/// geometry (eyes, teeth, tongue, tights, skirt, hair, eyelashes, genital
/// proxy) or a joint cube.
pub(crate) const BODY_GROUP: &str = "body";

/// The base mesh as needed by the importer.
#[derive(Debug, Clone)]
pub(crate) struct BaseMesh {
    /// Position of every OBJ vertex (metres), `None` for vertices no face uses.
    pub positions: Vec<Option<[f64; 3]>>,
    /// Full-mesh index of each kept body vertex, increasing.
    pub body_vertices: Vec<usize>,
    /// Body triangles, in body-vertex indices.
    pub faces: Vec<[u32; 3]>,
    /// Texture coordinates of the body.
    pub vt: Vec<[f64; 2]>,
    /// Per-triangle UV indices, split like `faces`.
    pub ft: Vec<[u32; 3]>,
    /// Full-mesh vertex indices of each group (joint cubes included).
    pub groups: BTreeMap<String, Vec<usize>>,
}

impl BaseMesh {
    /// Body vertex index of a full-mesh vertex, if it is kept.
    pub fn body_index(&self, full: usize) -> Option<usize> {
        self.body_vertices.binary_search(&full).ok()
    }
}

/// Read `path` (MakeHuman's base.obj).
pub(crate) fn read_base_obj(path: &Path) -> Result<BaseMesh> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let corrupt = |detail: String| Error::Corrupt {
        path: path.to_path_buf(),
        format: "OBJ",
        detail,
    };
    // tobj re-indexes the vertices of each group from 0; to keep the
    // full-mesh index that targets and rigs use, tag every vertex with its
    // index through the vertex-colour slot ("v x y z index 0 0").
    let mut tagged = String::with_capacity(text.len() + text.len() / 4);
    let mut n_verts = 0usize;
    for (lineno, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        if let Some(rest) = trimmed.strip_prefix("v ") {
            if rest.split_whitespace().count() != 3 {
                return Err(Error::Unsupported {
                    path: path.to_path_buf(),
                    detail: format!(
                        "line {}: vertex with other than 3 coordinates (colours or w)",
                        lineno + 1
                    ),
                });
            }
            tagged.push_str(trimmed);
            tagged.push_str(&format!(" {n_verts} 0 0\n"));
            n_verts += 1;
        } else {
            tagged.push_str(line);
            tagged.push('\n');
        }
    }
    let opts = tobj::LoadOptions {
        single_index: false,
        triangulate: false,
        ignore_points: true,
        ignore_lines: true,
    };
    let (models, _) = tobj::load_obj_buf(&mut tagged.as_bytes(), &opts, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| corrupt(format!("tobj: {e}")))?;

    let mut positions: Vec<Option<[f64; 3]>> = vec![None; n_verts];
    let mut groups: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    let mut body: Option<BodyParts> = None;
    for model in &models {
        let mesh = &model.mesh;
        let nv = mesh.positions.len() / 3;
        if mesh.vertex_color.len() != nv * 3 {
            return Err(corrupt(format!(
                "group '{}': vertex tags lost ({} colours for {nv} vertices)",
                model.name,
                mesh.vertex_color.len() / 3
            )));
        }
        let mut global = Vec::with_capacity(nv);
        for k in 0..nv {
            let tag = mesh.vertex_color[3 * k];
            if tag < 0.0 || tag.fract() != 0.0 || tag as usize >= n_verts {
                return Err(corrupt(format!(
                    "group '{}': bad vertex tag {tag}",
                    model.name
                )));
            }
            let g = tag as usize;
            let p = [
                mesh.positions[3 * k] * METRES_PER_UNIT,
                mesh.positions[3 * k + 1] * METRES_PER_UNIT,
                mesh.positions[3 * k + 2] * METRES_PER_UNIT,
            ];
            positions[g] = Some(p);
            global.push(g);
        }
        let entry = groups.entry(model.name.clone()).or_default();
        entry.extend(global.iter().copied());
        if model.name == BODY_GROUP {
            let parts = body.get_or_insert_with(BodyParts::default);
            parts.add(model, &global).map_err(corrupt)?;
        }
    }
    for v in groups.values_mut() {
        v.sort_unstable();
        v.dedup();
    }
    let parts = body.ok_or_else(|| Error::MissingKey {
        path: path.to_path_buf(),
        key: format!("g {BODY_GROUP}"),
        expected: "the MakeHuman body group".into(),
    })?;
    let mut body_vertices: Vec<usize> = parts.tris.iter().flatten().copied().collect();
    body_vertices.sort_unstable();
    body_vertices.dedup();
    let faces = parts
        .tris
        .iter()
        .map(|t| {
            // Every triangle corner is in body_vertices by construction.
            t.map(|g| body_vertices.binary_search(&g).unwrap_or(0) as u32)
        })
        .collect();
    Ok(BaseMesh {
        positions,
        body_vertices,
        faces,
        vt: parts.vt,
        ft: parts.ft,
        groups,
    })
}

/// Triangles and UVs of the body group(s), accumulated per tobj model.
#[derive(Default)]
struct BodyParts {
    tris: Vec<[usize; 3]>,
    vt: Vec<[f64; 2]>,
    ft: Vec<[u32; 3]>,
}

impl BodyParts {
    fn add(&mut self, model: &tobj::Model, global: &[usize]) -> std::result::Result<(), String> {
        let mesh = &model.mesh;
        let uv_base = self.vt.len() as u32;
        self.vt
            .extend(mesh.texcoords.chunks_exact(2).map(|c| [c[0], c[1]]));
        let has_uv = !mesh.texcoords.is_empty();
        if has_uv && mesh.texcoord_indices.len() != mesh.indices.len() {
            return Err(format!(
                "body: {} UV indices for {} vertex indices",
                mesh.texcoord_indices.len(),
                mesh.indices.len()
            ));
        }
        let arities: Vec<usize> = if mesh.face_arities.is_empty() {
            vec![3; mesh.indices.len() / 3]
        } else {
            mesh.face_arities.iter().map(|&a| a as usize).collect()
        };
        let mut at = 0usize;
        for n in arities {
            if n < 3 || at + n > mesh.indices.len() {
                return Err(format!("body: face of {n} corners at index {at}"));
            }
            let vi = &mesh.indices[at..at + n];
            // Fan triangulation (a quad a b c d gives a b c, a c d); the UV
            // face is split the same way so corners stay paired.
            for k in 1..n - 1 {
                let corners = [0, k, k + 1];
                let tri = corners.map(|c| global[vi[c] as usize]);
                self.tris.push(tri);
                if has_uv {
                    let ti = &mesh.texcoord_indices[at..at + n];
                    self.ft.push(corners.map(|c| uv_base + ti[c]));
                }
            }
            at += n;
        }
        if !has_uv {
            return Err("body: no texture coordinates".into());
        }
        Ok(())
    }
}
