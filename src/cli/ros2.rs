//! `aod ros2 --config FILE`: publishes a running loop on ROS 2 topics over DDS as its `[ros2]`
//! section says (what `aod run` starts beside the stages when the section is there; also
//! usable alone, in another terminal). See docs/ros2.md.

use anyhow::Context;
use std::path::PathBuf;

/// Arguments of `aod ros2`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline configuration of the loop to publish (its `[ipc]` domain and `[ros2]`).
    #[arg(long, default_value = "config/mock-ros2.toml")]
    pub config: PathBuf,
    /// The loop starts after the publisher is ready (`aod run` says so): frames missing
    /// before the first one received count as missed too.
    #[arg(long)]
    pub from_start: bool,
    /// Run on these CPUs only, comma-separated (`aod run` passes the CPUs its pinned stages
    /// leave free; empty: anywhere).
    #[arg(long, default_value = "", value_name = "LIST")]
    pub cpus: String,
    /// The topics' namespace (instead of `[ros2] namespace`; with it, a config without
    /// `[ros2]` is published with the section's defaults: what `aod bench --observers ros2`
    /// does).
    #[arg(long, value_name = "NS")]
    pub namespace: Option<String>,
}

/// The line `aod ros2` prints once its participant is up and it is subscribed to the loop.
pub const READY: &str = "ros2 ready";

/// An `aod ros2` process beside a run.
pub struct Ros2(super::record::Observer);

impl Ros2 {
    /// Starts `exe ros2` on `config` (on `cpus`; empty: anywhere) and waits until it is ready.
    pub fn start(
        exe: &std::path::Path,
        config: &std::path::Path,
        cpus: &[usize],
    ) -> anyhow::Result<Self> {
        super::record::Observer::beside_run(exe, "ros2", config, cpus, READY).map(Ros2)
    }

    /// Stops the publisher (SIGTERM) and returns its figures.
    pub fn finish(self) -> anyhow::Result<crate::ros2::Ros2Stats> {
        self.0.finish()
    }
}

/// The DDS domain: `[ros2] domain_id`, else `ROS_DOMAIN_ID` (the variable every ROS 2 tool
/// honours), else 0.
fn domain(config: &aod_pipeline::config::Ros2Config) -> anyhow::Result<u16> {
    if let Some(d) = config.domain_id {
        return Ok(d);
    }
    match std::env::var("ROS_DOMAIN_ID") {
        Ok(v) if !v.trim().is_empty() => v
            .trim()
            .parse::<u16>()
            .ok()
            .filter(|d| *d <= 232)
            .with_context(|| format!("ROS_DOMAIN_ID={v:?} is not a domain 0..=232")),
        _ => Ok(0),
    }
}

/// Publishes until SIGTERM/SIGINT, then prints what it published.
pub fn run(args: Args) -> anyhow::Result<u8> {
    super::record::pin_to(&args.cpus)?;
    let (config, _) = super::resolve::load(&args.config)?;
    let mut section = match (&config.file.ros2, &args.namespace) {
        (Some(s), _) => s.clone(),
        (None, Some(_)) => toml::from_str::<aod_pipeline::config::Ros2Config>("")
            .context("the [ros2] section's defaults")?,
        (None, None) => anyhow::bail!(
            "{}: no [ros2] section (config/mock-ros2.toml has one) and no --namespace",
            config.path.display()
        ),
    };
    if let Some(ns) = &args.namespace {
        section.namespace = ns.clone();
    }
    {
        use aod_stages::config_file::Validate;
        section
            .validate()
            .map_err(|e| anyhow::anyhow!("ros2: {}", e.within("ros2")))?;
    }
    let output = crate::ros2::Ros2Output::new(
        domain(&section)?,
        &section,
        config.hand_eye,
        config.scenario.hemisphere,
    )
    .context("ros2: starting the DDS participant")?;
    if section.wait_for_subscriber_s > 0.0
        && !output.wait_for_subscriber(std::time::Duration::from_secs_f64(
            section.wait_for_subscriber_s,
        ))
    {
        tracing::warn!("ros2: no subscriber of the colour images yet; publishing anyway");
    }
    let options = crate::record::ObserveOptions {
        every: section.images_every,
        // One frame being published, one waiting: more would only be older.
        frame_queue: 2,
        frame_width: None,
        frame_interval: std::time::Duration::ZERO,
        small_queue: Some(section.queue),
        from_start: args.from_start,
        poll: crate::record::POLL,
    };
    let observed =
        super::record::observe_domain(&config, "aod-ros2", None, output, options, READY)?;
    let mut stats = observed.output.finish();
    stats.dropped = observed.small_dropped;
    stats.frames_dropped = observed.frames_dropped;
    stats.frames_missed = observed.frames_missed;
    stats.frames_skipped = observed.frames_skipped;
    eprintln!("ros2 {}: {}", section.namespace, stats.render());
    println!(
        "{}",
        serde_json::to_string(&stats).context("encoding the publisher's figures")?
    );
    Ok(0)
}
