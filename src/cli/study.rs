//! `aod study`: the paper's numerical study.

/// Arguments of `aod study`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name (s1, s2, s3) or a scenario TOML file.
    #[arg(long, default_value = "s1")]
    pub scenario: String,
}

/// Runs the study.
pub fn run(_args: Args) -> anyhow::Result<u8> {
    anyhow::bail!("aod study is not implemented yet")
}
