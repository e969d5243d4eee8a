//! `mesh.extras`: the target names and the machine-readable map
//! (`mesh.extras.bodyport`) that tells a runtime what drives each morph
//! target. The schema is versioned and documented in docs/GUIDE.md; this is
//! its one writer (readers: `rig::driver`, docs/three-corrective-driver.js,
//! the Blender add-on's `io/bodymap.py`).
//!
//! Version 3 adds the basis form of the correctives: `correctives.form` is
//! `"joints"` (one target per entry of each joint's R − I, listed in
//! `correctives.targets`, as in version 2) or `"basis"` (`targets` empty;
//! `correctives.basis` holds the matrix A with w = A f, the targets its rows
//! drive, the feature order and the error figures). Everything else is
//! unchanged from version 2.
//!
//! Version 3 files written with `--compress quantize|meshopt` also carry
//! `compression` (the quantisation bounds and the measured error, see
//! [`CompressionReport::json`]); it is additive (null in plain files), so
//! the version stays 3 and version-3 readers, which ignore unknown keys,
//! read these files unchanged.

use serde_json::{json, Value};

use super::compact::CompressionReport;
use crate::error::{Error, Result};
use crate::rig::{Avatar, MorphKind};

/// Version of the map this writer produces.
pub const MAP_VERSION: u32 = 3;

/// The text of the pose feature, as stored in `correctives.feature`.
pub const FEATURE: &str = "R - I of the joint's local rotation, row-major";

/// `correctives`: the per-joint list, or the basis.
fn correctives(avatar: &Avatar) -> Value {
    let mut per_joint = Vec::new();
    let mut basis_targets = Vec::new();
    for (i, m) in avatar.morphs.iter().enumerate() {
        match m.kind {
            MorphKind::Corrective { joint, row, col } => {
                per_joint.push(json!({"target": i, "joint": joint, "row": row, "col": col}))
            }
            MorphKind::Basis { component } => basis_targets.push((component, i)),
            _ => {}
        }
    }
    let Some(b) = &avatar.corrective_basis else {
        return json!({"form": "joints", "feature": FEATURE, "targets": per_joint});
    };
    basis_targets.sort();
    let k = avatar.skeleton.names.len();
    json!({
        "form": "basis",
        "feature": FEATURE,
        "targets": [],
        "basis": {
            // target driven by row i of the matrix
            "targets": basis_targets.iter().map(|&(_, t)| t).collect::<Vec<_>>(),
            // column c is entry c % 9 (= 3·row + col) of R − I of joint featureJoints[c / 9]
            "featureJoints": (1..k).collect::<Vec<_>>(),
            "rows": b.len(),
            "cols": b.n_features,
            // f32 values (the rig computes its weights from the same rounded matrix)
            "matrix": b.matrix.iter().map(|&x| x as f32).collect::<Vec<f32>>(),
            "rank": b.rank,
            "weightedBy": b.weighted_by,
            // --basis-weighting; null for the plain basis (absent before 2026-12-22)
            "weighting": b.weighting.map(|w| w.name()),
            "error": {
                "maxMetres": b.error.max_m,
                "rmsMetres": b.error.rms_m,
                "poseSet": b.pose_set,
                "poses": b.pose_count,
            },
        },
    })
}

/// `mesh.extras` for `avatar`: target names and the map (with the
/// compression record of a compact file).
pub(super) fn mesh_extras(
    avatar: &Avatar,
    first_joint: u32,
    motion_node: Option<usize>,
    compression: Option<&CompressionReport>,
) -> Result<Box<serde_json::value::RawValue>> {
    let names: Vec<&str> = avatar.morphs.iter().map(|m| m.name.as_str()).collect();
    let (mut shape, mut dmpl, mut expression) = (Vec::new(), Vec::new(), Vec::new());
    // 𝒥 · S_c per target: how far one unit of the component moves each joint
    let joints = |m: &crate::rig::Morph| {
        m.joint_offsets
            .iter()
            .flatten()
            .copied()
            .collect::<Vec<f64>>()
    };
    for (i, m) in avatar.morphs.iter().enumerate() {
        match m.kind {
            MorphKind::Shape { component } => {
                shape.push(json!({"target": i, "component": component, "jointOffsets": joints(m)}))
            }
            MorphKind::Dmpl { component } => {
                dmpl.push(json!({"target": i, "component": component, "jointOffsets": joints(m)}))
            }
            MorphKind::Expression { component } => expression
                .push(json!({"target": i, "component": component, "jointOffsets": joints(m)})),
            MorphKind::Corrective { .. } | MorphKind::Basis { .. } => {}
        }
    }
    let n_model = avatar.mesh.n_model_verts();
    let extras = json!({
        "targetNames": names,
        "bodyport": {
            "version": MAP_VERSION,
            "family": avatar.family.name(),
            "joints": avatar.skeleton.names,
            "jointNodes": (0..avatar.skeleton.names.len()).map(|j| first_joint as usize + j).collect::<Vec<_>>(),
            "parents": avatar.skeleton.parents.iter().map(|p| p.map_or(-1, |p| p as i64)).collect::<Vec<_>>(),
            "betas": avatar.betas,
            "expression": avatar.expression,
            "up": avatar.axes.up,
            "worldUp": avatar.axes.world_up,
            "units": avatar.axes.units,
            "correctives": correctives(avatar),
            "shape": {
                "note": "glTF does not move joints with a target: a runtime adds jointOffsets (K x 3, model space) times the weight to the rest joints",
                "targets": shape,
            },
            "expression_targets": expression,
            "dmpl": {"targets": dmpl},
            "rootMotion": avatar.root_motion.map(|u| json!({"node": motion_node, "up": [u.x, u.y, u.z]})),
            "modelVertices": n_model,
            "seamSources": avatar.mesh.source[n_model..],
            "compression": compression.map(CompressionReport::json),
        }
    });
    serde_json::value::RawValue::from_string(extras.to_string())
        .map_err(|e| Error::Usage(format!("internal: extras did not serialise: {e}")))
}
