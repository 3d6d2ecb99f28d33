//! Flag values the binaries share, parsed as the config spells them.

use stpi_model::dual_generator::Generators;
use stpi_model::prompts::PromptMask;

/// `--prompt-mask`: none, bidirectional or causal.
pub fn parse_prompt_mask(s: &str) -> Result<PromptMask, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("`{s}`: expected none, bidirectional or causal"))
}

/// `--generators`: spatial, temporal or both.
pub fn parse_generators(s: &str) -> Result<Generators, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("`{s}`: expected spatial, temporal or both"))
}
