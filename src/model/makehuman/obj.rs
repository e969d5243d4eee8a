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
    // Targets and rigs use the full-mesh (file) vertex index; quads are
    // kept (triangulated below with their UV faces).
    let (models, n_verts) = crate::model::obj::load_file_order(path, &text, false)?;

    let mut positions: Vec<Option<[f64; 3]>> = vec![None; n_verts];
    let mut groups: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    let mut body: Option<BodyParts> = None;
    for tagged in &models {
        let (model, global) = (&tagged.model, &tagged.file_index);
        let mesh = &model.mesh;
        for (k, &g) in global.iter().enumerate() {
            let p = [
                mesh.positions[3 * k] * METRES_PER_UNIT,
                mesh.positions[3 * k + 1] * METRES_PER_UNIT,
                mesh.positions[3 * k + 2] * METRES_PER_UNIT,
            ];
            positions[g] = Some(p);
        }
        let entry = groups.entry(model.name.clone()).or_default();
        entry.extend(global.iter().copied());
        if model.name == BODY_GROUP {
            let parts = body.get_or_insert_with(BodyParts::default);
            parts.add(model, global).map_err(corrupt)?;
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
