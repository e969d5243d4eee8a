//! A summary of a model for `bodyport info`.

use serde::Serialize;

use super::{BodyModel, ShapeKind};

/// What `bodyport info` reports.
#[derive(Debug, Clone, Serialize)]
pub struct ModelInfo {
    /// The file.
    pub path: String,
    /// Family (inferred from the data).
    pub family: &'static str,
    /// Gender, where the file says.
    pub gender: Option<String>,
    /// Vertex count V.
    pub vertices: usize,
    /// Face count.
    pub faces: usize,
    /// Joint count K.
    pub joints: usize,
    /// Joint names with their parents.
    pub joint_names: Vec<String>,
    /// Parent index per joint (-1 for the root).
    pub parents: Vec<i64>,
    /// Shape components β.
    pub shape_dims: usize,
    /// Expression components ψ.
    pub expression_dims: usize,
    /// DMPL components.
    pub dmpl_dims: usize,
    /// Pose-corrective features (0 when the model has none).
    pub corrective_dims: usize,
    /// Largest number of skinning influences of any vertex.
    pub max_influences: usize,
    /// `influence_histogram[n]` = vertices with exactly n influences.
    pub influence_histogram: Vec<usize>,
    /// Whether the model has texture coordinates.
    pub uvs: bool,
    /// PCA components per hand, where present.
    pub hand_pca: Vec<(String, usize)>,
    /// Singular-value spectrum of the correctives: how many eigen-corrective
    /// components reach 1 mm and 0.1 mm max vertex error on the default
    /// pose set (`rig::basis`); null without correctives.
    pub corrective_spectrum: Option<crate::rig::basis::Spectrum>,
}

impl ModelInfo {
    /// Summarise `model`.
    pub fn of(model: &BodyModel) -> ModelInfo {
        let v = model.n_verts();
        let counts: Vec<usize> = (0..v).map(|r| model.weights.row_len(r)).collect();
        let max = counts.iter().copied().max().unwrap_or(0);
        let mut hist = vec![0; max + 1];
        for c in counts {
            hist[c] += 1;
        }
        ModelInfo {
            path: model.source().display().to_string(),
            family: model.family.name(),
            gender: model.gender.clone(),
            vertices: v,
            faces: model.faces.len(),
            joints: model.n_joints(),
            joint_names: model.joint_names.clone(),
            parents: model
                .parents
                .iter()
                .map(|p| p.map_or(-1, |p| p as i64))
                .collect(),
            shape_dims: model.n_of(ShapeKind::Shape),
            expression_dims: model.n_of(ShapeKind::Expression),
            dmpl_dims: model.n_of(ShapeKind::Dmpl),
            corrective_dims: model.n_pose_features(),
            max_influences: max,
            influence_histogram: hist,
            uvs: model.uvs.is_some(),
            hand_pca: model
                .hands
                .iter()
                .map(|h| (format!("{:?}", h.side).to_lowercase(), h.n_components()))
                .collect(),
            // the plain factorisation cannot fail (only a pose weighting can)
            corrective_spectrum: crate::rig::basis::spectrum(model).ok().flatten(),
        }
    }

    /// Human-readable text.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let mut line = |k: &str, v: String| s.push_str(&format!("{k:<20} {v}\n"));
        line("file", self.path.clone());
        line("family", self.family.to_string());
        if let Some(g) = &self.gender {
            line("gender", g.clone());
        }
        line("vertices", self.vertices.to_string());
        line("faces", self.faces.to_string());
        line("joints", self.joints.to_string());
        line("shape components", self.shape_dims.to_string());
        line("expression", self.expression_dims.to_string());
        line("DMPL components", self.dmpl_dims.to_string());
        line("pose correctives", self.corrective_dims.to_string());
        if let Some(sp) = &self.corrective_spectrum {
            line(
                "corrective basis",
                format!(
                    "rank {} of {}; {} components for max 1 mm, {} for 0.1 mm (none: {:.2} mm), on {}",
                    sp.rank,
                    sp.features,
                    sp.components_for_1mm,
                    sp.components_for_0_1mm,
                    sp.no_correctives_max_m * 1e3,
                    sp.pose_set
                ),
            );
            let sv: Vec<String> = sp
                .leading_singular_values
                .iter()
                .map(|x| format!("{x:.4}"))
                .collect();
            line(
                "  singular values",
                format!("{} ... (m per unit feature)", sv.join(" ")),
            );
        }
        line("max influences", self.max_influences.to_string());
        let hist: Vec<String> = self
            .influence_histogram
            .iter()
            .enumerate()
            .filter(|(_, &c)| c > 0)
            .map(|(n, c)| format!("{n}:{c}"))
            .collect();
        line("influences (n:verts)", hist.join(" "));
        line("uvs", if self.uvs { "yes" } else { "no" }.into());
        for (side, n) in &self.hand_pca {
            line(&format!("hand PCA ({side})"), n.to_string());
        }
        let names: Vec<String> = self
            .joint_names
            .iter()
            .zip(&self.parents)
            .enumerate()
            .map(|(i, (n, p))| format!("  {i:>3} {n:<22} parent {p}"))
            .collect();
        s.push_str("joint names:\n");
        s.push_str(&names.join("\n"));
        s.push('\n');
        s
    }
}
