//! stpi-train's config file: TOML with includes, merged, typed and validated.

use stpi_train::config::{ConfigError, LoadedConfig};

use crate::scratch;

/// What `stpi-train` does with a config before it touches data or weights (`setup.rs`), less
/// the check that its input paths exist.
pub fn config(bytes: &[u8]) -> Result<(), ConfigError> {
    let path = scratch::write("config.toml", bytes);
    let loaded = LoadedConfig::load(&path)?;
    loaded.validate()?;
    let stage = loaded.stage(None)?;
    loaded.phases(stage)?;
    loaded.model()?;
    let _ = (loaded.run_dir(None), loaded.resolved_toml());
    Ok(())
}
