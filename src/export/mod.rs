//! Stage 4, write. Each writer reads evaluated or assembled data and never
//! reaches back into readers.

pub mod frames;
pub mod gltf;
pub mod mesh;
pub mod output;
pub mod preset; // compress: engine presets
pub mod usd;
pub mod vat;

pub use output::{Format, Output};
