//! What the viewer shows: a glTF file as given, or a model (with clips and
//! shape inputs) exported to memory with the options of `bodyport export`.

use std::path::{Path, PathBuf};

use serde_json::json;

use crate::app::{self, ExportSettings};
use crate::error::{Error, Result};
use crate::model;

/// The avatar the server hands to the page, with the facts bodyport knows
/// about it (the page reads the rest from the file itself).
#[derive(Debug, Clone)]
pub struct ViewAvatar {
    /// `.glb` or self-contained `.gltf` bytes.
    pub bytes: Vec<u8>,
    /// `Content-Type` of `bytes`.
    pub mime: &'static str,
    /// `/facts.json`: source, size, export report, warnings.
    pub facts: serde_json::Value,
}

/// Where the avatar comes from.
#[derive(Debug, Clone)]
pub enum ViewSource {
    /// An existing `.glb` / `.gltf`.
    File(PathBuf),
    /// A model and inputs, exported as `bodyport export` would (the
    /// settings' `output` is ignored).
    Export(Box<ExportSettings>),
}

impl ViewSource {
    /// A file ending in `.glb` / `.gltf` is shown as it is; anything else
    /// (or nothing: the bundled sample) is a model to export.
    pub fn new(settings: ExportSettings) -> Result<Self> {
        let Some(path) = settings.input.model.clone() else {
            return Ok(ViewSource::Export(Box::new(settings)));
        };
        if !matches!(model::extension(&path).as_str(), "glb" | "gltf") {
            return Ok(ViewSource::Export(Box::new(settings)));
        }
        let i = &settings.input;
        let given = [
            ("--betas", i.betas.is_some()),
            ("--expression", i.expression.is_some()),
            ("--dmpl", i.dmpl.is_some()),
            ("--dmpl-coeffs", i.dmpl_coeffs.is_some()),
            ("--trans", i.trans.is_some()),
            ("--pose", i.pose.is_some()),
            ("--motion", !i.motion.is_empty()),
            ("--fps", i.fps.is_some()),
            ("--frames", i.frames.is_some()),
            ("--frame", settings.frame.is_some()),
            (
                "--left/right-hand-pca",
                i.left_hand_pca.is_some() || i.right_hand_pca.is_some(),
            ),
            ("--uv", settings.uv.is_some()),
        ];
        let used: Vec<&str> = given.iter().filter(|g| g.1).map(|g| g.0).collect();
        if !used.is_empty() {
            return Err(Error::Usage(format!(
                "{}: a glTF file is shown as it is; {} appl{} to models (give the model file instead)",
                path.display(),
                used.join(", "),
                if used.len() == 1 { "ies" } else { "y" }
            )));
        }
        Ok(ViewSource::File(path))
    }

    /// Read or export the avatar; every input error surfaces here, before
    /// any server starts.
    pub fn load(&self) -> Result<ViewAvatar> {
        match self {
            ViewSource::File(p) => from_file(p),
            ViewSource::Export(s) => from_export(s),
        }
    }
}

/// A `.glb` or self-contained `.gltf`, checked by the glTF reader.
pub fn from_file(path: &Path) -> Result<ViewAvatar> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let ext = model::extension(path);
    let format = if ext == "glb" {
        "glTF binary (.glb)"
    } else {
        "glTF (.gltf)"
    };
    let corrupt = |detail: String| Error::Corrupt {
        path: path.to_path_buf(),
        format: if ext == "glb" { "glb" } else { "gltf" },
        detail,
    };
    if ext == "glb" && !bytes.starts_with(b"glTF") {
        let head: Vec<String> = bytes.iter().take(4).map(|b| format!("{b:02x}")).collect();
        return Err(corrupt(format!(
            "expected the magic 'glTF' at byte 0, found [{}]",
            head.join(" ")
        )));
    }
    let doc = gltf::Gltf::from_slice(&bytes)
        .map_err(|e| corrupt(format!("the {format} reader says: {e}")))?;
    if ext == "gltf" {
        if let Some(b) = doc
            .buffers()
            .find(|b| !matches!(b.source(), gltf::buffer::Source::Uri(u) if u.starts_with("data:")))
        {
            return Err(Error::Unsupported {
                path: path.to_path_buf(),
                detail: format!(
                    "buffer {} is stored in a side file; the viewer serves one file: export a .glb (or a .gltf with the buffer embedded)",
                    b.index()
                ),
            });
        }
    }
    if doc.meshes().len() == 0 {
        return Err(corrupt("the file has no mesh to show".into()));
    }
    let has_map = doc.meshes().any(|m| {
        m.extras()
            .as_ref()
            .is_some_and(|x| x.get().contains("\"bodyport\""))
    });
    let mut warnings = Vec::new();
    if !has_map {
        warnings.push(
            "no mesh.extras.bodyport map: not a bodyport avatar, correctives cannot be driven"
                .to_string(),
        );
    }
    Ok(ViewAvatar {
        mime: mime_of(&ext),
        facts: json!({
            "source": path.display().to_string(),
            "exported": false,
            "bytes": bytes.len(),
            "warnings": warnings,
        }),
        bytes,
    })
}

fn mime_of(ext: &str) -> &'static str {
    if ext == "gltf" {
        "model/gltf+json"
    } else {
        "model/gltf-binary"
    }
}

/// The model exported as `bodyport export` does, into memory.
pub fn from_export(s: &ExportSettings) -> Result<ViewAvatar> {
    let (bytes, r) = export_to_memory(s)?;
    let mut warnings = r.warnings.clone();
    if r.max_dropped_weight > 0.0 {
        warnings.push(format!(
            "--max-influences {}: up to {:.4}% of a vertex's weight was dropped",
            r.file.influences,
            100.0 * r.max_dropped_weight
        ));
    }
    if let Some(d) = r.shape_morph_joint_shift {
        warnings.push(format!(
            "shape morph targets move vertices only: one unit moves a joint by up to {:.1} mm, which the skeleton does not follow",
            d * 1e3
        ));
    }
    if let Some(e) = r.fixed_skeleton_error {
        warnings.push(format!(
            "--skeleton fixed: skinned vertices are up to {:.3} mm from the exact result",
            e * 1e3
        ));
    }
    let model = s
        .input
        .model
        .clone()
        .unwrap_or_else(app::default_model_path);
    Ok(ViewAvatar {
        mime: mime_of("glb"),
        facts: json!({
            "source": model.display().to_string(),
            "exported": true,
            "bytes": bytes.len(),
            "morphTargets": r.file.morph_targets,
            "sparseTargets": r.file.sparse_targets,
            "influences": r.file.influences,
            "modelInfluences": r.model_max_influences,
            "animations": r.animations.iter().map(|(n, f)| json!({"name": n, "frames": f})).collect::<Vec<_>>(),
            "exportMs": r.seconds * 1e3,
            "warnings": warnings,
        }),
        bytes,
    })
}

/// `bodyport export` into memory: the one call into the export path.
///
/// `app::export` writes a file; until it offers a bytes-returning variant
/// the GLB goes through a private temporary folder that is removed again
/// before the server starts.
pub fn export_to_memory(s: &ExportSettings) -> Result<(Vec<u8>, app::ExportReport)> {
    let dir = std::env::temp_dir().join(format!("bodyport-view-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let out = dir.join("avatar.glb");
    let result = (|| {
        let mut one = s.clone();
        one.output = crate::export::Output::new(&out)?;
        let report = app::export(&one)?;
        let bytes = std::fs::read(&out).map_err(|e| Error::io(&out, e))?;
        Ok((bytes, report))
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
