//! What the subcommands share: a pipeline config loaded and resolved once, the same way for
//! every command. Subcommand modules import this module, never `cli/mod.rs`, so that no
//! import runs back up the CLI's layers.

/// Loads a pipeline config as every command does: parsed and checked, the environment's
/// iceoryx2 domain overrides applied, and its hardware tables parsed by their backends.
pub fn load(
    path: &std::path::Path,
) -> anyhow::Result<(
    aod_pipeline::config::PipelineConfig,
    crate::hardware::ConfiguredHardware,
)> {
    use anyhow::Context;
    let mut config = aod_pipeline::config::PipelineConfig::load(path)
        .with_context(|| format!("loading {}", path.display()))?;
    aod_pipeline::context::ipc_overrides_from_env(&mut config.file.ipc);
    let hardware = crate::hardware::ConfiguredHardware::new(&config)?;
    Ok((config, hardware))
}
