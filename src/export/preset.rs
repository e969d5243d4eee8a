//! Engine presets (`--preset`): named bundles of existing export options,
//! applied only to the options the user did not give on the command line.
//! The README's presets table says what each sets and why.

use crate::export::gltf::Compress;
use crate::rig::{Influences, RootMotion, Units, Up};

/// A target engine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// three.js / Babylon / model-viewer: 4 influences, meshopt.
    Web,
    /// Unity (glTFast): 4 influences, ground root motion, plain f32.
    Unity,
    /// Unreal (glTF / Interchange): 8 influences, root motion in cm; USD Z-up cm.
    Unreal,
    /// Blender's importer: every influence, plain f32.
    Blender,
}

/// The options a preset sets (each only when not given explicitly).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PresetValues {
    /// `--max-influences`.
    pub max_influences: Influences,
    /// `--root-motion`.
    pub root_motion: RootMotion,
    /// `--compress` (glTF outputs only).
    pub compress: Compress,
    /// `--up` (USD outputs only: glTF is Y-up by definition).
    pub up: Up,
    /// `--units` (USD outputs only: glTF is metres by definition).
    pub units: Units,
    /// `--morph-budget` (total morph targets; the correctives become an
    /// eigen-corrective basis when the per-joint targets do not fit), set
    /// only when no basis option is given; `None`: no budget.
    pub morph_budget: Option<usize>,
}

impl Preset {
    /// The options of the preset.
    pub fn values(self) -> PresetValues {
        match self {
            Preset::Web => PresetValues {
                max_influences: Influences(Some(4)),
                root_motion: RootMotion::None,
                compress: Compress::Meshopt,
                up: Up::Y,
                units: Units::Metres,
                morph_budget: Some(200),
            },
            Preset::Unity => PresetValues {
                max_influences: Influences(Some(4)),
                root_motion: RootMotion::Ground,
                compress: Compress::None,
                up: Up::Y,
                units: Units::Metres,
                morph_budget: Some(256),
            },
            Preset::Unreal => PresetValues {
                max_influences: Influences(Some(8)),
                root_motion: RootMotion::Unreal,
                compress: Compress::None,
                up: Up::Z,
                units: Units::Centimetres,
                morph_budget: Some(256),
            },
            Preset::Blender => PresetValues {
                max_influences: Influences(None),
                root_motion: RootMotion::None,
                compress: Compress::None,
                up: Up::Z,
                units: Units::Metres,
                morph_budget: None,
            },
        }
    }
}
