//! MakeHuman rigs (`rigs/standard/rig.<name>.json`) and their skinning
//! weights (`weights.<name>.json`). A bone's head is defined from mesh
//! vertices: `MEAN` of `vertex_indices`, `VERTEX` at `vertex_index`, or
//! `CUBE`, the mean of the named joint cube's vertices.

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};

/// One joint of the rig, in skeleton order.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Bone {
    /// Bone name as in the rig.
    pub name: String,
    /// Parent in skeleton order (`None` for the root).
    pub parent: Option<usize>,
    /// Full-mesh vertices whose mean is the joint, sorted.
    pub head: Vec<usize>,
}

fn json_file(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::Corrupt {
        path: path.to_path_buf(),
        format: "JSON",
        detail: e.to_string(),
    })
}

/// Read a rig; `groups` gives the vertices of the joint cubes.
/// Bones come out parents first: a depth-first walk from the root that
/// visits children in key order (the rig files list bones sorted by name).
pub(crate) fn read_rig(
    path: &Path,
    groups: &BTreeMap<String, Vec<usize>>,
    n_verts: usize,
) -> Result<Vec<Bone>> {
    let json = json_file(path)?;
    let obj = json
        .as_object()
        .ok_or_else(|| Error::bad(path, "(root)", "an object of bones", "another JSON value"))?;
    let mut names = Vec::new();
    let mut parents = Vec::new();
    let mut heads = Vec::new();
    for (name, bone) in obj {
        let key = |k: &str| format!("{name}.{k}");
        let parent =
            bone.get("parent")
                .and_then(|p| p.as_str())
                .ok_or_else(|| Error::MissingKey {
                    path: path.to_path_buf(),
                    key: key("parent"),
                    expected: "the parent bone name (\"\" for the root)".into(),
                })?;
        let head = bone.get("head").ok_or_else(|| Error::MissingKey {
            path: path.to_path_buf(),
            key: key("head"),
            expected: "the head definition".into(),
        })?;
        let strategy = head.get("strategy").and_then(|s| s.as_str()).unwrap_or("");
        let index_list = |k: &str| -> Option<Vec<usize>> {
            let a = head.get(k)?.as_array()?;
            a.iter().map(|v| v.as_u64().map(|x| x as usize)).collect()
        };
        let verts = match strategy {
            "MEAN" => index_list("vertex_indices").filter(|v| !v.is_empty()),
            "VERTEX" => head
                .get("vertex_index")
                .and_then(|v| v.as_u64())
                .map(|x| vec![x as usize]),
            "CUBE" => head
                .get("cube_name")
                .and_then(|c| c.as_str())
                .and_then(|c| groups.get(c))
                .cloned(),
            _ => None,
        };
        let mut verts = verts.ok_or_else(|| {
            Error::bad(
                path,
                key("head"),
                "strategy MEAN with vertex_indices, VERTEX with vertex_index, or CUBE with the name of a joint-cube group of base.obj",
                format!("{head}").chars().take(120).collect::<String>(),
            )
        })?;
        if let Some(v) = verts.iter().find(|&&v| v >= n_verts) {
            return Err(Error::bad(
                path,
                key("head"),
                format!("vertex indices < {n_verts}"),
                format!("{v}"),
            ));
        }
        verts.sort_unstable();
        verts.dedup();
        names.push(name.clone());
        parents.push(parent.to_string());
        heads.push(verts);
    }
    // Depth-first order from the root, children in key order.
    let roots: Vec<usize> = (0..names.len())
        .filter(|&i| parents[i].is_empty())
        .collect();
    if roots.len() != 1 {
        return Err(Error::bad(
            path,
            "parent",
            "exactly one root bone (parent \"\")",
            format!("{} roots", roots.len()),
        ));
    }
    if let Some(i) =
        (0..names.len()).find(|&i| !parents[i].is_empty() && !names.contains(&parents[i]))
    {
        return Err(Error::bad(
            path,
            format!("{}.parent", names[i]),
            "the name of another bone",
            format!("'{}'", parents[i]),
        ));
    }
    let mut order = Vec::with_capacity(names.len());
    let mut stack = vec![roots[0]];
    while let Some(i) = stack.pop() {
        order.push(i);
        let kids: Vec<usize> = (0..names.len())
            .filter(|&c| parents[c] == names[i])
            .collect();
        stack.extend(kids.into_iter().rev());
    }
    if order.len() != names.len() {
        return Err(Error::bad(
            path,
            "parent",
            "a tree reachable from the root",
            format!(
                "{} of {} bones reachable (a cycle?)",
                order.len(),
                names.len()
            ),
        ));
    }
    let mut pos = vec![0usize; names.len()];
    for (k, &i) in order.iter().enumerate() {
        pos[i] = k;
    }
    Ok(order
        .iter()
        .map(|&i| Bone {
            name: names[i].clone(),
            parent: names.iter().position(|n| *n == parents[i]).map(|p| pos[p]),
            head: heads[i].clone(),
        })
        .collect())
}

/// Read skinning weights: per kept vertex (indexed by `body_index`), the
/// (joint, weight) pairs in joint order, duplicates summed, zeros dropped.
/// A vertex index must name one of the `n_full` vertices of the base mesh
/// (helper geometry included): anything else is an error, not skipped.
pub(crate) fn read_weights(
    path: &Path,
    bones: &[Bone],
    body_index: impl Fn(usize) -> Option<usize>,
    n_body: usize,
    n_full: usize,
) -> Result<Vec<Vec<(usize, f64)>>> {
    let json = json_file(path)?;
    let w = json
        .get("weights")
        .and_then(|w| w.as_object())
        .ok_or_else(|| Error::MissingKey {
            path: path.to_path_buf(),
            key: "weights".into(),
            expected: "an object of bone name -> [[vertex, weight], ...]".into(),
        })?;
    let mut per_vertex: Vec<BTreeMap<usize, f64>> = vec![BTreeMap::new(); n_body];
    for (bone, list) in w {
        let key = format!("weights.{bone}");
        let j = bones
            .iter()
            .position(|b| b.name == *bone)
            .ok_or_else(|| Error::bad(path, &key, "a bone of the rig", format!("'{bone}'")))?;
        let list = list.as_array().ok_or_else(|| {
            Error::bad(path, &key, "an array of [vertex, weight]", "another value")
        })?;
        for pair in list {
            let p = pair.as_array().filter(|p| p.len() == 2);
            let (v, x) = match p.map(|p| (p[0].as_u64(), p[1].as_f64())) {
                Some((Some(v), Some(x))) if x.is_finite() && x >= 0.0 => (v, x),
                _ => {
                    return Err(Error::bad(
                        path,
                        &key,
                        "[vertex index, non-negative weight] pairs",
                        pair.to_string(),
                    ))
                }
            };
            if v >= n_full as u64 {
                return Err(Error::bad(
                    path,
                    &key,
                    format!("vertex indices below {n_full} (the vertices of base.obj)"),
                    format!("vertex {v}"),
                ));
            }
            // Helper geometry carries weights too; only the body is kept.
            if let Some(b) = body_index(v as usize) {
                *per_vertex[b].entry(j).or_insert(0.0) += x;
            }
        }
    }
    Ok(per_vertex
        .into_iter()
        .map(|m| m.into_iter().filter(|&(_, x)| x > 0.0).collect())
        .collect())
}
