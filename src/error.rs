//! The library's one error type. Every variant names the file it is about,
//! and where it applies the key and what was expected, so a user can fix
//! the input without reading the source.

use std::path::PathBuf;

/// Result alias used across the library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong while reading, evaluating or writing.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused a read or write.
    // The I/O error is shown in the message, not chained as a source, so
    // it is printed once.
    #[error("{path}: {cause}")]
    Io {
        /// File that was being read or written.
        path: PathBuf,
        /// The underlying error.
        cause: std::io::Error,
    },
    /// The file is not a well-formed instance of its container format
    /// (truncated, bad magic, inconsistent header).
    #[error("{path}: not a valid {format} file: {detail}")]
    Corrupt {
        /// File being parsed.
        path: PathBuf,
        /// Container format, e.g. "pickle", "npy", "npz".
        format: &'static str,
        /// What was wrong, with the byte offset where known.
        detail: String,
    },
    /// A pickle asked for a global that bodyport never loads.
    #[error(
        "{path}: the pickle references the global '{global}', which bodyport does not accept \
         (pickles are parsed, never executed; accepted globals: {allowed})"
    )]
    ForbiddenGlobal {
        /// File being parsed.
        path: PathBuf,
        /// `module.name` of the rejected global.
        global: String,
        /// The accepted globals, for the message.
        allowed: String,
    },
    /// A required key is absent.
    #[error("{path}: missing key '{key}' (expected {expected})")]
    MissingKey {
        /// File being read.
        path: PathBuf,
        /// The absent key.
        key: String,
        /// What the key should hold.
        expected: String,
    },
    /// A key is present but its value has the wrong type, shape or content.
    #[error("{path}: key '{key}': expected {expected}, found {found}")]
    BadValue {
        /// File being read.
        path: PathBuf,
        /// Offending key.
        key: String,
        /// What was expected.
        expected: String,
        /// What was found.
        found: String,
    },
    /// The input is valid but asks for something bodyport does not do.
    #[error("{path}: unsupported: {detail}")]
    Unsupported {
        /// File concerned.
        path: PathBuf,
        /// What is unsupported.
        detail: String,
    },
    /// Command-line or API arguments that cannot be honoured.
    #[error("{0}")]
    Usage(String),
    // -- settings and outputs (stream) --
    /// A setting that cannot be honoured (with the others, or by the model).
    #[error("{setting}: {detail}")]
    Setting {
        /// The setting concerned.
        setting: Setting,
        /// What is wrong and what to do instead.
        detail: String,
    },
    /// An output the command cannot write (wrong kind, too many frames, ...).
    #[error("{path}: {detail}")]
    Output {
        /// The output path as given.
        path: PathBuf,
        /// What is wrong and what to do instead.
        detail: String,
    },
}

/// The settings of the commands, by the names users give them (the library's
/// input structs are the command line's, so a setting's name is its flag).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Setting {
    /// Shape coefficients β.
    Betas,
    /// Expression coefficients ψ.
    Expression,
    /// DMPL components file.
    Dmpl,
    /// DMPL coefficients.
    DmplCoeffs,
    /// Root translation.
    Trans,
    /// Pose file.
    Pose,
    /// Motion clips.
    Motion,
    /// Output frame rate.
    Fps,
    /// Output frame selection.
    Frames,
    /// The one frame of a posed export.
    Frame,
    /// Hand mean convention.
    HandMean,
    /// Hand PCA coefficients.
    HandPca,
    /// Joints output.
    Joints,
    /// Shape morph targets.
    ShapeMorphs,
    /// Expression morph targets.
    ExpressionMorphs,
    /// Corrective morph targets.
    Correctives,
    /// Influence cap.
    MaxInfluences,
    /// Up axis of the file.
    Up,
    /// Units of the file.
    Units,
    /// Up axis of the content.
    WorldUp,
    /// Root motion joint.
    RootMotion,
    /// File type of batch outputs.
    Format,
    /// The vertex-animation texture options.
    Vat,
    /// Texture coordinates file.
    Uv,
    // --- basis (issue 11) ---
    /// Eigen-corrective basis size or tolerance.
    CorrectiveBasis,
    /// Clips that weight the basis.
    BasisPoses,
    /// How those clips weight it.
    BasisWeighting,
    /// Total morph-target budget.
    MorphBudget,
    // --- end basis ---
    /// Screening poses of `learn-correctives`.
    Screen,
}

impl std::fmt::Display for Setting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Setting::Betas => "--betas",
            Setting::Expression => "--expression",
            Setting::Dmpl => "--dmpl",
            Setting::DmplCoeffs => "--dmpl-coeffs",
            Setting::Trans => "--trans",
            Setting::Pose => "--pose",
            Setting::Motion => "--motion",
            Setting::Fps => "--fps",
            Setting::Frames => "--frames",
            Setting::Frame => "--frame",
            Setting::HandMean => "--hand-mean",
            Setting::HandPca => "--left-hand-pca/--right-hand-pca",
            Setting::Joints => "--joints",
            Setting::ShapeMorphs => "--shape-morphs",
            Setting::ExpressionMorphs => "--expression-morphs",
            Setting::Correctives => "--correctives",
            Setting::MaxInfluences => "--max-influences",
            Setting::Up => "--up",
            Setting::Units => "--units",
            Setting::WorldUp => "--world-up",
            Setting::RootMotion => "--root-motion",
            Setting::Format => "--format",
            Setting::Vat => "--mode/--offset-base/--precision/--normals/--max-width/--compression",
            Setting::Uv => "--uv",
            Setting::CorrectiveBasis => "--corrective-basis/--corrective-tolerance",
            Setting::BasisPoses => "--basis-poses",
            Setting::BasisWeighting => "--basis-weighting",
            Setting::MorphBudget => "--morph-budget",
            Setting::Screen => "--screen",
        })
    }
}

impl Error {
    /// Shorthand for [`Error::BadValue`].
    pub fn bad(
        path: impl Into<PathBuf>,
        key: impl Into<String>,
        expected: impl Into<String>,
        found: impl Into<String>,
    ) -> Self {
        // harden: a message quotes at most 200 characters of a key or value
        // (a hostile pickle can hold a 1 MB key).
        let short = |s: String| {
            if s.chars().count() > 200 {
                format!(
                    "{}... ({} characters)",
                    s.chars().take(200).collect::<String>(),
                    s.chars().count()
                )
            } else {
                s
            }
        };
        Error::BadValue {
            path: path.into(),
            key: short(key.into()),
            expected: expected.into(),
            found: short(found.into()),
        }
    }

    /// Shorthand for [`Error::Setting`].
    pub fn setting(setting: Setting, detail: impl Into<String>) -> Self {
        Error::Setting {
            setting,
            detail: detail.into(),
        }
    }

    /// Shorthand for [`Error::Output`].
    pub fn output(path: impl Into<PathBuf>, detail: impl Into<String>) -> Self {
        Error::Output {
            path: path.into(),
            detail: detail.into(),
        }
    }

    /// Shorthand for [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, cause: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            cause,
        }
    }
}
