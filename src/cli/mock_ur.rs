//! `aod mock-ur`: a mock UR e-Series controller (dashboard 29999, primary 30001, secondary
//! 30002, RTDE 30004) on real sockets, for running the pipeline or a UR client without a robot.

use anyhow::Context;
use aod_hw_mocks::ur_mock::{MockUrConfig, MockUrController, ScheduledFault};
use std::io::Write;
use std::net::IpAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Arguments of `aod mock-ur`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address to listen on (keep it on loopback unless the robot network is isolated);
    /// default: the config's `bind`, else 127.0.0.1.
    #[arg(long)]
    pub bind: Option<IpAddr>,
    /// A mock controller TOML (`MockUrConfig`); the flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Dashboard port (0: a free one).
    #[arg(long)]
    pub dashboard_port: Option<u16>,
    /// Primary interface port (0: a free one).
    #[arg(long)]
    pub primary_port: Option<u16>,
    /// Secondary (URScript) port (0: a free one).
    #[arg(long)]
    pub secondary_port: Option<u16>,
    /// RTDE port (0: a free one).
    #[arg(long)]
    pub rtde_port: Option<u16>,
    /// Start powered with brakes released (RUNNING) instead of POWER_OFF.
    #[arg(long)]
    pub powered: bool,
    /// Start with the pendant in local control (URScript is refused).
    #[arg(long)]
    pub local_control: bool,
    /// A fault at a time after start, `FAULT@SECONDS` (repeatable): protective-stop, estop,
    /// clear, drop, slow=F, freeze-rtde, resume-rtde, local, remote.
    #[arg(long = "fault")]
    pub faults: Vec<ScheduledFault>,
    /// Exit after this many seconds (default: run until killed).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Print the ports as one JSON line on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The mock configuration the arguments describe.
pub fn mock_config(args: &Args) -> anyhow::Result<MockUrConfig> {
    let mut cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            toml::from_str::<MockUrConfig>(&text)
                .with_context(|| format!("{}: invalid mock controller config", path.display()))?
        }
        None => MockUrConfig::default(),
    };
    if let Some(bind) = args.bind {
        cfg.bind = bind;
    }
    if let Some(p) = args.dashboard_port {
        cfg.dashboard_port = p;
    }
    if let Some(p) = args.primary_port {
        cfg.primary_port = p;
    }
    if let Some(p) = args.secondary_port {
        cfg.secondary_port = p;
    }
    if let Some(p) = args.rtde_port {
        cfg.rtde_port = p;
    }
    cfg.powered |= args.powered;
    if args.local_control {
        cfg.remote_control = false;
    }
    if !(cfg.power_delay_s.is_finite() && cfg.power_delay_s >= 0.0) {
        anyhow::bail!("power_delay_s must be >= 0, got {}", cfg.power_delay_s);
    }
    if let Some(v) = cfg.calibration_offset_rad.iter().find(|v| !v.is_finite()) {
        anyhow::bail!("calibration_offset_rad must be finite, got {v}");
    }
    let unlock = cfg.protective_stop_unlock_delay_s;
    if !(unlock.is_finite() && unlock >= 0.0) {
        anyhow::bail!("protective_stop_unlock_delay_s must be >= 0, got {unlock}");
    }
    if !cfg.initial_pose.iter().all(|v| v.is_finite()) {
        anyhow::bail!("initial_pose must be finite, got {:?}", cfg.initial_pose);
    }
    Ok(cfg)
}

/// Runs the mock until `--duration-s` has passed or the process is killed.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let cfg = mock_config(&args)?;
    if let Some(d) = args.duration_s
        && !(d.is_finite() && d >= 0.0)
    {
        anyhow::bail!("--duration-s must be >= 0, got {d}");
    }
    let bind = cfg.bind;
    let mock = MockUrController::spawn(cfg)
        .with_context(|| format!("cannot listen on {bind} (ports in use? try port 0)"))?;
    let p = mock.ports();
    let mut out = std::io::stdout().lock();
    if args.json {
        writeln!(
            out,
            "{}",
            serde_json::json!({
                "dashboard": p.dashboard,
                "primary": p.primary,
                "secondary": p.secondary,
                "rtde": p.rtde,
            })
        )?;
    } else {
        writeln!(
            out,
            "mock UR controller on {bind}: dashboard {}, primary {}, secondary {}, rtde {}",
            p.dashboard, p.primary, p.secondary, p.rtde
        )?;
    }
    out.flush()?;
    drop(out);
    let start = Instant::now();
    let mut faults = args.faults.clone();
    faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let mut faults = faults.into_iter().peekable();
    loop {
        let t = start.elapsed().as_secs_f64();
        while let Some(f) = faults.next_if(|f| f.at_s <= t) {
            tracing::info!(fault = ?f.fault, at_s = f.at_s, "injecting");
            mock.inject(f.fault);
        }
        if args.duration_s.is_some_and(|d| t >= d) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    mock.shutdown();
    Ok(0)
}
