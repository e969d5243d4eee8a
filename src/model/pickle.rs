//! A safe pickle parser: reads the opcode stream into values and never
//! executes anything. Only the globals listed in [`ALLOWED_GLOBALS`] are
//! recognised; any other is an error naming it.
//!
//! (Stub: the full reader is being written.)

/// Globals a SMPL-family pickle may reference.
pub const ALLOWED_GLOBALS: &[&str] = &[
    "numpy.core.multiarray._reconstruct",
    "numpy.ndarray",
    "numpy.dtype",
    "_codecs.encode",
    "chumpy.ch.Ch",
    "chumpy.reordering.Select",
    "scipy.sparse.csc.csc_matrix",
    "__builtin__.set",
];
