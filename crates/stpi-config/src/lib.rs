//! What a config file is, for every tool that reads one. It owns two things: the layering of
//! TOML files ([`layers`]: `include`, the merge, paths relative to the file that sets them, and
//! errors that name the file, the line and the field), and the sample shape ([`shape`]: the
//! SPEC §1 symbols W, V, K, H, the action width and the image side, with the named presets the
//! model's presets are built from), so that `stpi-train` and `stpi-data` read one file the same
//! way and the data cannot disagree with the model about what a sample is. It knows no section
//! beyond `[model]`'s shape fields: each tool types the rest. It must not depend on any other
//! stpi crate, since the model, the data crate and the trainer all depend on it.

pub mod error;
pub mod field;
pub mod layers;
pub mod shape;

pub use error::{ConfigError, Invalid};
pub use field::{FieldPath, Key};
pub use layers::Layers;
pub use shape::{ModelShape, Preset, Shape, StateInput};
