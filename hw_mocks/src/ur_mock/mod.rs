//! A mock Universal Robots e-Series controller on real TCP sockets, speaking the real wire
//! formats: the dashboard server (29999), the primary and secondary interfaces (30001, 30002:
//! version message and robot state out, URScript in) and RTDE protocol 2 (30004, every field
//! of UR's RTDE guide). It simulates motion ([`sim`]), robot and safety modes, the I/O that
//! RTDE inputs set, and takes injected faults ([`Fault`]). Threads and `std::net` only.
//! Third-party clients check it: `tests/e2e/ur_third_party.rs` runs ur_rtde against it.
//!
//! ```no_run
//! use aod_hw_mocks::ur_mock::{Fault, MockUrConfig, MockUrController};
//! let mock = MockUrController::spawn(MockUrConfig::ephemeral()).unwrap();
//! let ports = mock.ports();
//! mock.inject(Fault::ProtectiveStop);
//! # let _ = ports;
//! ```

use aod_stages::pose::TcpPose;
use aod_stages::ur::RobotMode;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

mod dashboard;
pub mod fields;
pub mod io;
pub mod rtde;
mod secondary;
pub mod sim;

use sim::{RobotSim, Snapshot};

/// Configuration of the mock controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// A field left out takes its value from `Default`, the one place the defaults are written.
#[serde(default, deny_unknown_fields)]
pub struct MockUrConfig {
    /// Address to listen on (loopback in tests).
    pub bind: IpAddr,
    /// Dashboard port (29999; 0 picks a free one).
    pub dashboard_port: u16,
    /// Primary interface port (30001; 0 picks a free one).
    pub primary_port: u16,
    /// Secondary (URScript) port (30002; 0 picks a free one).
    pub secondary_port: u16,
    /// RTDE port (30004; 0 picks a free one).
    pub rtde_port: u16,
    /// Initial TCP pose.
    pub initial_pose: [f64; 6],
    /// Whether the robot starts powered with brakes released (RUNNING) instead of POWER_OFF.
    pub powered: bool,
    /// Whether the pendant is in remote control.
    pub remote_control: bool,
    /// Seconds from `power on` to IDLE and from `brake release` to RUNNING.
    pub power_delay_s: f64,
    /// Seconds after a protective stop before `unlock protective stop` is allowed (5 on a
    /// real e-Series controller).
    pub protective_stop_unlock_delay_s: f64,
    /// Controller version reported over RTDE (major, minor, bugfix, build).
    pub controller_version: [u32; 4],
    /// Every move takes this many times as long as at the commanded speed (0.1: ten times
    /// faster, for quick end-to-end runs; 1: real time).
    pub motion_time_scale: f64,
    /// The robot's calibration, as offsets to a nominal UR5e's DH θ, rad: the kinematics info
    /// the primary and secondary interfaces report (zeros: the nominal robot, whose hash is
    /// `calib_12788084448423163542`; anything else: another robot, or the same recalibrated).
    pub calibration_offset_rad: [f64; 6],
}

impl Default for MockUrConfig {
    fn default() -> Self {
        MockUrConfig {
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            dashboard_port: 29999,
            primary_port: 30001,
            secondary_port: 30002,
            rtde_port: 30004,
            initial_pose: [0.5, 0.0, 0.45, 0.0, std::f64::consts::PI, 0.0],
            powered: false,
            remote_control: true,
            power_delay_s: 0.1,
            protective_stop_unlock_delay_s: 5.0,
            controller_version: [5, 11, 1, 108318],
            motion_time_scale: 1.0,
            calibration_offset_rad: [0.0; 6],
        }
    }
}

impl MockUrConfig {
    /// The kinematics info this controller reports.
    pub fn kinematics(&self) -> aod_stages::ur::primary::KinematicsInfo {
        let mut k = aod_stages::ur::primary::KinematicsInfo::UR5E;
        for (t, o) in k.dh_theta.iter_mut().zip(self.calibration_offset_rad) {
            *t += o;
        }
        k
    }

    /// Loopback, every port picked by the OS (for tests running in parallel).
    pub fn ephemeral() -> Self {
        MockUrConfig {
            dashboard_port: 0,
            primary_port: 0,
            secondary_port: 0,
            rtde_port: 0,
            ..Self::default()
        }
    }
}

/// A fault to inject.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// Protective stop: the robot halts, safety status PROTECTIVE_STOP until the dashboard's
    /// `unlock protective stop` (or [`Fault::ClearSafety`]).
    ProtectiveStop,
    /// Robot emergency stop: halts, ROBOT_EMERGENCY_STOP until [`Fault::ClearSafety`].
    EmergencyStop,
    /// Back to normal safety status.
    ClearSafety,
    /// Closes every open connection (clients may reconnect).
    DropConnections,
    /// Moves started from now on take `factor` times as long (1 = normal).
    SlowMotion(f64),
    /// RTDE keeps its connections but sends no more data packages.
    FreezeRtde,
    /// RTDE sends data again.
    ResumeRtde,
    /// The pendant switches to local (false) or remote (true) control.
    RemoteControl(bool),
}

impl std::str::FromStr for Fault {
    type Err = String;

    /// `protective-stop`, `estop`, `clear`, `drop`, `slow=F`, `freeze-rtde`, `resume-rtde`,
    /// `local`, `remote`.
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "protective-stop" => Fault::ProtectiveStop,
            "estop" => Fault::EmergencyStop,
            "clear" => Fault::ClearSafety,
            "drop" => Fault::DropConnections,
            "freeze-rtde" => Fault::FreezeRtde,
            "resume-rtde" => Fault::ResumeRtde,
            "local" => Fault::RemoteControl(false),
            "remote" => Fault::RemoteControl(true),
            other => match other.strip_prefix("slow=").map(str::parse::<f64>) {
                Some(Ok(f)) if f.is_finite() && f > 0.0 => Fault::SlowMotion(f),
                _ => {
                    return Err(format!(
                        "unknown fault {other:?} (protective-stop, estop, clear, drop, slow=F, \
                         freeze-rtde, resume-rtde, local, remote)"
                    ));
                }
            },
        })
    }
}

/// A fault at a time after start: `FAULT@SECONDS`, e.g. `protective-stop@5`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduledFault {
    /// Seconds after the controller started.
    pub at_s: f64,
    /// The fault.
    pub fault: Fault,
}

impl std::str::FromStr for ScheduledFault {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (f, t) = s
            .split_once('@')
            .ok_or_else(|| format!("fault {s:?} must be FAULT@SECONDS"))?;
        let at_s: f64 = t
            .parse()
            .map_err(|_| format!("fault {s:?}: {t:?} is not a number of seconds"))?;
        if !(at_s.is_finite() && at_s >= 0.0) {
            return Err(format!("fault {s:?}: time must be >= 0"));
        }
        Ok(ScheduledFault {
            at_s,
            fault: f.parse()?,
        })
    }
}

/// The ports the mock listens on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MockUrPorts {
    /// Dashboard.
    pub dashboard: u16,
    /// Primary interface (state out, URScript in).
    pub primary: u16,
    /// Secondary (URScript).
    pub secondary: u16,
    /// RTDE.
    pub rtde: u16,
}

impl From<MockUrPorts> for aod_stages::ur::UrPorts {
    /// The client's ports for this mock.
    fn from(p: MockUrPorts) -> Self {
        aod_stages::ur::UrPorts {
            dashboard: p.dashboard,
            primary: p.primary,
            secondary: p.secondary,
            rtde: p.rtde,
        }
    }
}

/// What the mock has received on the secondary port.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptRecord {
    /// The line as received (without the newline).
    pub text: String,
    /// `None`: accepted and executed; `Some(reason)`: rejected.
    pub rejected: Option<String>,
}

/// State shared by the mock's threads.
pub(crate) struct Shared {
    pub(crate) config: MockUrConfig,
    pub(crate) epoch: Instant,
    pub(crate) sim: Mutex<RobotSim>,
    pub(crate) stop: AtomicBool,
    pub(crate) rtde_frozen: AtomicBool,
    pub(crate) scripts: Mutex<Vec<ScriptRecord>>,
    /// The I/O and registers RTDE inputs set.
    pub(crate) io: Mutex<io::IoState>,
    /// Input fields set up by a live RTDE connection: name → connection id.
    pub(crate) input_owners: Mutex<HashMap<String, u64>>,
    conns: Mutex<HashMap<u64, TcpStream>>,
    next_conn: AtomicU64,
}

pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Shared {
    pub(crate) fn now(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// Runs `f` on the simulation, advanced to now.
    pub(crate) fn with_sim<R>(&self, f: impl FnOnce(&mut RobotSim, f64) -> R) -> R {
        let now = self.now();
        let mut sim = lock(&self.sim);
        sim.advance(now);
        f(&mut sim, now)
    }

    pub(crate) fn snapshot(&self) -> Snapshot {
        self.with_sim(|sim, now| sim.snapshot(now))
    }

    pub(crate) fn record_script(&self, text: &str, rejected: Option<String>) {
        let mut s = lock(&self.scripts);
        if s.len() < 100_000 {
            s.push(ScriptRecord {
                text: text.to_string(),
                rejected,
            });
        }
    }

    /// Registers a connection so [`Fault::DropConnections`] can close it; the guard removes it.
    pub(crate) fn register(self: &Arc<Self>, stream: &TcpStream) -> ConnGuard {
        let id = self.next_conn.fetch_add(1, Ordering::Relaxed);
        if let Ok(clone) = stream.try_clone() {
            lock(&self.conns).insert(id, clone);
        }
        ConnGuard {
            shared: Arc::clone(self),
            id,
        }
    }

    fn drop_connections(&self) {
        for (_, s) in lock(&self.conns).drain() {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
    }

    fn inject(&self, fault: Fault) {
        tracing::info!(?fault, "mock UR: fault injected");
        match fault {
            Fault::ProtectiveStop => self.with_sim(|s, now| s.safety_stop(3, now)),
            Fault::EmergencyStop => self.with_sim(|s, now| s.safety_stop(7, now)),
            Fault::ClearSafety => self.with_sim(|s, _| s.safety = 1),
            Fault::DropConnections => self.drop_connections(),
            Fault::SlowMotion(f) => self.with_sim(|s, _| s.slow_factor = f),
            Fault::FreezeRtde => self.rtde_frozen.store(true, Ordering::SeqCst),
            Fault::ResumeRtde => self.rtde_frozen.store(false, Ordering::SeqCst),
            Fault::RemoteControl(on) => self.with_sim(|s, _| s.remote_control = on),
        }
    }
}

/// Unregisters a connection when its thread ends.
pub(crate) struct ConnGuard {
    shared: Arc<Shared>,
    id: u64,
}

impl ConnGuard {
    /// The connection's id (unique for the controller's lifetime).
    pub(crate) fn id(&self) -> u64 {
        self.id
    }
}

impl Drop for ConnGuard {
    fn drop(&mut self) {
        lock(&self.shared.conns).remove(&self.id);
    }
}

/// The mock controller (see [`MockUrController::spawn`]).
pub struct MockUrController;

impl MockUrController {
    /// Binds the three ports and starts serving; the controller runs until the handle drops.
    pub fn spawn(config: MockUrConfig) -> std::io::Result<MockUrHandle> {
        let mode = if config.powered {
            RobotMode::Running
        } else {
            RobotMode::PowerOff
        };
        if !(config.motion_time_scale.is_finite() && config.motion_time_scale > 0.0) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "motion_time_scale must be positive, got {}",
                    config.motion_time_scale
                ),
            ));
        }
        let delays = [config.power_delay_s, config.protective_stop_unlock_delay_s];
        if !delays.iter().all(|d| d.is_finite() && *d >= 0.0) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("delays must be finite and >= 0, got {delays:?}"),
            ));
        }
        if !config.initial_pose.iter().all(|v| v.is_finite()) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("initial_pose must be finite, got {:?}", config.initial_pose),
            ));
        }
        let mut sim = RobotSim::new(TcpPose(config.initial_pose), mode, config.remote_control);
        sim.slow_factor = config.motion_time_scale;
        let bind = |port| TcpListener::bind(SocketAddr::new(config.bind, port));
        let dash = bind(config.dashboard_port)?;
        let primary = bind(config.primary_port)?;
        let sec = bind(config.secondary_port)?;
        let rtde = bind(config.rtde_port)?;
        let ports = MockUrPorts {
            dashboard: dash.local_addr()?.port(),
            primary: primary.local_addr()?.port(),
            secondary: sec.local_addr()?.port(),
            rtde: rtde.local_addr()?.port(),
        };
        let shared = Arc::new(Shared {
            config,
            epoch: Instant::now(),
            sim: Mutex::new(sim),
            stop: AtomicBool::new(false),
            rtde_frozen: AtomicBool::new(false),
            scripts: Mutex::new(Vec::new()),
            io: Mutex::new(io::IoState::default()),
            input_owners: Mutex::new(HashMap::new()),
            conns: Mutex::new(HashMap::new()),
            next_conn: AtomicU64::new(1),
        });
        let threads = vec![
            listen(dash, &shared, dashboard::serve)?,
            listen(primary, &shared, secondary::serve)?,
            listen(sec, &shared, secondary::serve)?,
            listen(rtde, &shared, rtde::serve)?,
        ];
        tracing::info!(?ports, "mock UR controller listening");
        Ok(MockUrHandle {
            shared,
            ports,
            threads,
        })
    }
}

fn listen(
    listener: TcpListener,
    shared: &Arc<Shared>,
    serve: fn(TcpStream, Arc<Shared>),
) -> std::io::Result<JoinHandle<()>> {
    listener.set_nonblocking(true)?;
    let shared = Arc::clone(shared);
    std::thread::Builder::new()
        .name("mock-ur-listen".into())
        .spawn(move || {
            while !shared.stop.load(Ordering::SeqCst) {
                match listener.accept() {
                    Ok((stream, _)) => {
                        if stream.set_nonblocking(false).is_err() {
                            continue;
                        }
                        let _ = stream.set_nodelay(true);
                        let s = Arc::clone(&shared);
                        let _ = std::thread::Builder::new()
                            .name("mock-ur-conn".into())
                            .spawn(move || serve(stream, s));
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "mock UR: accept failed");
                        std::thread::sleep(Duration::from_millis(50));
                    }
                }
            }
        })
}

/// A running mock controller; dropping it stops it and closes every connection.
pub struct MockUrHandle {
    shared: Arc<Shared>,
    ports: MockUrPorts,
    threads: Vec<JoinHandle<()>>,
}

impl MockUrHandle {
    /// The ports it listens on.
    pub fn ports(&self) -> MockUrPorts {
        self.ports
    }

    /// Injects a fault now.
    pub fn inject(&self, fault: Fault) {
        self.shared.inject(fault);
    }

    /// Every script line received on the secondary port, in order.
    pub fn scripts(&self) -> Vec<ScriptRecord> {
        lock(&self.shared.scripts).clone()
    }

    /// The robot right now.
    pub fn snapshot(&self) -> Snapshot {
        self.shared.snapshot()
    }

    /// The I/O and input registers right now.
    pub fn io(&self) -> io::IoState {
        lock(&self.shared.io).clone()
    }

    /// Whether a move is in progress.
    pub fn is_moving(&self) -> bool {
        self.shared.with_sim(|s, _| s.is_moving())
    }

    /// Seconds since the controller started.
    pub fn uptime_s(&self) -> f64 {
        self.shared.now()
    }

    /// Stops serving and closes every connection.
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.drop_connections();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for MockUrHandle {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn faults_parse() {
        assert_eq!("drop".parse::<Fault>().unwrap(), Fault::DropConnections);
        assert_eq!("slow=4".parse::<Fault>().unwrap(), Fault::SlowMotion(4.0));
        assert!("slow=-1".parse::<Fault>().is_err());
        assert!("boom".parse::<Fault>().is_err());
        let s: ScheduledFault = "protective-stop@2.5".parse().unwrap();
        assert_eq!(s.at_s, 2.5);
        assert_eq!(s.fault, Fault::ProtectiveStop);
        assert!("drop".parse::<ScheduledFault>().is_err());
        assert!("drop@x".parse::<ScheduledFault>().is_err());
    }
}
