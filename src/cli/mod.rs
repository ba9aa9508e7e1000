//! The subcommands of `aod`. Each module has an `Args` (clap) and a `run(args)` returning the
//! process exit status.

use clap::{Parser, Subcommand};

pub mod bench;
pub mod bridge;
pub mod check;
pub mod collect;
pub mod eval;
pub mod identify;
pub mod mock_ur;
pub mod monitor;
pub mod record;
pub mod replay;
pub mod resolve;
pub mod ros2;
pub mod run;
pub mod soak;
pub mod stage;
pub mod study;

/// Active object detection: a camera on a robot arm moves to the viewpoint where a detector
/// recognises an object best (DCEE).
#[derive(Debug, Parser)]
#[command(name = "aod", version, about)]
pub struct Cli {
    /// More log output (-v info, -vv debug, -vvv trace); `RUST_LOG` overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// Every `aod` command.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// The paper's Monte-Carlo comparison of planners on a scenario.
    Study(study::Args),
    /// The paper's data set: every grid viewpoint of a rendered scene through the detector.
    Collect(collect::Args),
    /// A model's precision, recall and mAP@0.5 on a labelled set, through the Rust detector.
    Eval(eval::Args),
    /// Least-squares identification of the reward model from a data set.
    Identify(identify::Args),
    /// The whole loop: five stage processes over shared memory, live progress, a summary.
    Run(run::Args),
    /// One stage of the loop as a process (what `aod run` starts; also for systemd).
    Stage(stage::Args),
    /// Latency of the pipeline per hop and end to end, zero-copy against copying transports.
    Bench(bench::Args),
    /// A mock UR controller (dashboard, URScript, RTDE) on real sockets.
    MockUr(mock_ur::Args),
    /// Checks the robot, camera and model a config names.
    Check(check::Args),
    /// Kills random stages at random times over a long mock run; exactly-once figures.
    Soak(soak::Args),
    /// Records a running loop's services into an MCAP file (Foxglove's format).
    Record(record::Args),
    /// Re-runs estimate and plan on a recording's detections; every decision must match.
    Replay(replay::Args),
    /// Publishes a running loop's services on Zenoh (`aod/<cell>/<service>`; docs/remote.md).
    Bridge(bridge::Args),
    /// Watches cells from afar: the progress and latencies of every cell heard on Zenoh.
    Monitor(monitor::Args),
    /// Publishes a running loop on ROS 2 topics over DDS (`[ros2]`; docs/ros2.md).
    Ros2(ros2::Args),
}

/// Runs a command; the `u8` is the exit status.
pub fn dispatch(command: Command) -> anyhow::Result<u8> {
    match command {
        Command::Study(a) => study::run(a),
        Command::Collect(a) => collect::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Identify(a) => identify::run(a),
        Command::MockUr(a) => mock_ur::run(a),
        Command::Check(a) => check::run(a),
        Command::Run(a) => run::run(a),
        Command::Stage(a) => stage::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Soak(a) => soak::run(a),
        Command::Record(a) => record::run(a),
        Command::Replay(a) => replay::run(a),
        Command::Bridge(a) => bridge::run(a),
        Command::Monitor(a) => monitor::run(a),
        Command::Ros2(a) => ros2::run(a),
    }
}

/// Logs to stderr, `warn` by default.
pub fn init_tracing(verbose: u8) {
    let level = match verbose {
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    // rustdds warns of every UDP datagram the kernel's send buffer refused (a best-effort
    // image to a slow subscriber: ~40 lines a frame) and errs on every leave of a multicast
    // group at exit: its own lines are off below -vv (`RUST_LOG` overrides). AOD counts what
    // it publishes and what DDS refuses itself.
    let dds = if verbose >= 2 { level } else { "off" };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("{level},rustdds={dds}")));
    // Colour codes only where a person reads them: a log file or a pipe gets plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .try_init();
}
