//! bodyport: SMPL-family parametric body models and their motion, read
//! exactly and evaluated exactly, for conversion to rigged avatars.
//!
//! Pipeline: [`model`] (load) → [`eval`] (evaluate) → writers.
#![deny(missing_docs)]

pub mod app;
pub mod error;
pub mod eval;
pub mod export;
pub mod fit;
pub mod io;
pub mod learn;
pub mod model;
pub mod motion;
pub mod pose;
pub mod rig;
pub mod view; // bodyport view (issue 12)
              // harden: the clip-folder walker
pub mod walk;

pub use error::{Error, Result};
