//! [`UrDriver`]: the UR client behind the arm stage's [`ArmDriver`] trait.
//!
//! - `connect`: dashboard (banner, remote control, robot mode, optional power-on and brake
//!   release, safety status), RTDE handshake (protocol 2, controller version, output recipe
//!   built from the types the controller returns, start), secondary interface for URScript.
//! - `poll`: drains the RTDE stream without threads (non-blocking reads, waiting at most
//!   `poll_timeout_s` for a new sample) and reports the latest state. A safety status other
//!   than normal/reduced gives [`ArmError::SafetyStop`] and cancels the move in progress; a
//!   lost connection gives [`ArmError::Disconnected`]; no fresh sample for `stale_timeout_s`
//!   (or a controller clock that stops) gives [`ArmError::Stale`]. After a lost connection or
//!   stale data the driver reconnects with exponential backoff on later polls.
//! - `move_to`: only on a fresh sample, in normal safety, robot running, and through the
//!   [`CommandGate`]: one script line per move, a sequence number never executed twice. The
//!   driver never re-sends a move on its own: after any interruption the arm stage must send a
//!   fresh command.
//! - `settled` in [`ArmStatus`]: at rest (TCP speed under the tolerances) within the position
//!   and angle tolerances of the last command, for `tolerances.samples` consecutive samples;
//!   before the first command, at rest anywhere; after an interrupted move, never (until a
//!   fresh command settles).

use super::dashboard::Dashboard;
use aod_stages::pose::TcpPose;
use aod_stages::pose::pose_distance;
use aod_stages::robot::{ArmDriver, ArmError, ArmStatus, SafetyStatus};
use aod_stages::ur::primary::KinematicsInfo;
use aod_stages::ur::rtde::{self, ClientMessage, Packet, ServerMessage, split_packet};
use aod_stages::ur::sample::{OUTPUT_VARIABLES, RtdeSample, SampleDecoder};
use aod_stages::ur::{CommandGate, OnProtectiveStop, RobotMode, UrConfig};
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

/// Bytes read from a socket in one poll, at most (bounds the receive buffer).
const MAX_DRAIN_BYTES: usize = 1 << 20;

/// What a probe of the controller found (for `aod check`).
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeReport {
    /// The dashboard banner.
    pub banner: String,
    /// Robot mode.
    pub robot_mode: RobotMode,
    /// Safety status.
    pub safety: SafetyStatus,
    /// Remote control (`None`: the controller has no remote mode).
    pub remote_control: Option<bool>,
    /// Controller version (major, minor, bugfix, build).
    pub controller_version: [u32; 4],
    /// The output recipe's types as the controller named them.
    pub recipe_types: Vec<String>,
    /// The robot's calibration hash from the primary interface's kinematics info (`Err`:
    /// why it could not be read).
    pub kinematics: Result<String, String>,
}

fn resolve(host: &str, port: u16) -> Result<SocketAddr, ArmError> {
    (host, port)
        .to_socket_addrs()
        .map_err(|e| ArmError::Disconnected(format!("cannot resolve {host}:{port}: {e}")))?
        .next()
        .ok_or_else(|| ArmError::Disconnected(format!("no address for {host}:{port}")))
}

fn secs(s: f64) -> Duration {
    Duration::from_secs_f64(s.clamp(0.0, 3600.0))
}

/// The controller's kinematics info: read from the primary interface (its robot state
/// messages carry it) within the connect timeout, as UR's Client Library reads it.
pub fn read_kinematics(config: &UrConfig) -> Result<KinematicsInfo, ArmError> {
    use aod_stages::ur::primary::{Message, SubPackage, decode_message, read_message};
    let addr = resolve(&config.host, config.ports.primary)?;
    let timeout = secs(config.connect_timeout_s);
    let mut s = TcpStream::connect_timeout(&addr, timeout)
        .map_err(|e| ArmError::Disconnected(format!("primary connect {addr}: {e}")))?;
    s.set_read_timeout(Some(timeout))
        .map_err(|e| ArmError::Disconnected(format!("primary socket: {e}")))?;
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        let bytes = read_message(&mut s)
            .map_err(|e| ArmError::Protocol(format!("primary interface {addr}: {e}")))?;
        let message = decode_message(&bytes)
            .map_err(|e| ArmError::Protocol(format!("primary interface {addr}: {e}")))?;
        if let Message::RobotState(packages) = message
            && let Some(k) = packages.iter().find_map(|p| match p {
                SubPackage::Kinematics(k) => Some(*k),
                _ => None,
            })
        {
            return Ok(k);
        }
    }
    Err(ArmError::Protocol(format!(
        "primary interface {addr}: no kinematics info within {timeout:?}"
    )))
}

/// The calibration check: the controller's hash against `kinematics_checksum`, when one is
/// configured (otherwise the robot's hash is only logged).
fn check_calibration(config: &UrConfig) -> Result<(), ArmError> {
    let Some(expected) = &config.kinematics_checksum else {
        match read_kinematics(config) {
            Ok(k) => tracing::info!(
                hash = k.hash(),
                "the robot's calibration (set [arm.ur] kinematics_checksum to check it)"
            ),
            Err(e) => tracing::warn!("the robot's kinematics info: {e}"),
        }
        return Ok(());
    };
    let actual = read_kinematics(config)?.hash();
    if &actual != expected {
        return Err(ArmError::Calibration {
            expected: expected.clone(),
            actual,
        });
    }
    Ok(())
}

/// Connects the dashboard and reports what it says; no motion, no power change.
fn dashboard_state(
    config: &UrConfig,
) -> Result<(Dashboard, RobotMode, SafetyStatus, Option<bool>), ArmError> {
    let addr = resolve(&config.host, config.ports.dashboard)?;
    let mut dash = Dashboard::connect(addr, secs(config.connect_timeout_s))?;
    let remote = dash.is_in_remote_control()?;
    let mode = dash.robot_mode()?;
    let safety = dash.safety_status()?;
    Ok((dash, mode, safety, remote))
}

/// An RTDE connection after the handshake.
struct RtdeLink {
    stream: TcpStream,
    buf: Vec<u8>,
    decoder: SampleDecoder,
    version: [u32; 4],
    types: Vec<String>,
}

fn rtde_err(what: &str, e: impl std::fmt::Display) -> ArmError {
    ArmError::Disconnected(format!("RTDE {what}: {e}"))
}

impl RtdeLink {
    /// Connects and runs the handshake up to (and with `start`, including) the start request.
    fn connect(config: &UrConfig, start: bool) -> Result<Self, ArmError> {
        let addr = resolve(&config.host, config.ports.rtde)?;
        let timeout = secs(config.connect_timeout_s);
        let mut stream = super::connect(addr, timeout).map_err(|(what, e)| rtde_err(&what, e))?;
        let mut request = |msg: ClientMessage, kind: u8| -> Result<ServerMessage, ArmError> {
            let bytes = msg
                .encode()
                .map_err(|e| ArmError::Protocol(format!("RTDE encode: {e}")))?;
            stream.write_all(&bytes).map_err(|e| rtde_err("write", e))?;
            // Skip text messages; anything else must be the reply.
            for _ in 0..16 {
                let packet = rtde::read_packet(&mut stream).map_err(|e| rtde_err("read", e))?;
                let reply = ServerMessage::decode(&packet)
                    .map_err(|e| ArmError::Protocol(format!("RTDE reply: {e}")))?;
                match reply {
                    ServerMessage::Text { message, .. } => {
                        tracing::info!(message, "RTDE controller message");
                    }
                    r if packet.kind == kind => return Ok(r),
                    r => {
                        return Err(ArmError::Protocol(format!(
                            "RTDE: expected a {:?} reply, got {r:?}",
                            char::from(kind)
                        )));
                    }
                }
            }
            Err(ArmError::Protocol("RTDE: no reply among 16 packets".into()))
        };
        match request(
            ClientMessage::RequestProtocolVersion(rtde::PROTOCOL_VERSION),
            rtde::REQUEST_PROTOCOL_VERSION,
        )? {
            ServerMessage::ProtocolVersion(true) => {}
            r => {
                return Err(ArmError::Protocol(format!(
                    "controller refused RTDE protocol version 2 ({r:?})"
                )));
            }
        }
        let version = match request(
            ClientMessage::GetControllerVersion,
            rtde::GET_URCONTROL_VERSION,
        )? {
            ServerMessage::ControllerVersion {
                major,
                minor,
                bugfix,
                build,
            } => [major, minor, bugfix, build],
            r => return Err(ArmError::Protocol(format!("RTDE version reply {r:?}"))),
        };
        let names = OUTPUT_VARIABLES.iter().map(|s| s.to_string()).collect();
        let (recipe_id, types) = match request(
            ClientMessage::SetupOutputs {
                frequency: config.rtde_frequency,
                names,
            },
            rtde::SETUP_OUTPUTS,
        )? {
            ServerMessage::OutputSetup { recipe_id, types } => (recipe_id, types),
            r => return Err(ArmError::Protocol(format!("RTDE recipe reply {r:?}"))),
        };
        let decoder = SampleDecoder::new(recipe_id, &types)?;
        if start {
            match request(ClientMessage::Start, rtde::START)? {
                ServerMessage::Started(true) => {}
                r => {
                    return Err(ArmError::Protocol(format!(
                        "controller refused to start RTDE ({r:?})"
                    )));
                }
            }
        }
        Ok(RtdeLink {
            stream,
            buf: Vec::new(),
            decoder,
            version,
            types,
        })
    }

    /// Reads what has arrived, waiting until `deadline` for at least one complete packet.
    /// Returns the decoded samples in order.
    fn read(&mut self, deadline: Instant) -> Result<Vec<RtdeSample>, ArmError> {
        let mut samples = Vec::new();
        let mut chunk = [0u8; 16 * 1024];
        let mut drained = 0usize;
        loop {
            // Non-blocking drain.
            self.stream
                .set_nonblocking(true)
                .map_err(|e| rtde_err("socket", e))?;
            loop {
                match self.stream.read(&mut chunk) {
                    Ok(0) => return Err(rtde_err("read", "controller closed the connection")),
                    Ok(n) => {
                        self.buf.extend_from_slice(&chunk[..n]);
                        drained += n;
                        if drained >= MAX_DRAIN_BYTES {
                            break;
                        }
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == ErrorKind::Interrupted => {}
                    Err(e) => return Err(rtde_err("read", e)),
                }
            }
            self.parse(&mut samples)?;
            let now = Instant::now();
            if !samples.is_empty() || now >= deadline || drained >= MAX_DRAIN_BYTES {
                break;
            }
            // Wait for more, at most until the deadline.
            self.stream
                .set_nonblocking(false)
                .and_then(|_| self.stream.set_read_timeout(Some(deadline - now)))
                .map_err(|e| rtde_err("socket", e))?;
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err(rtde_err("read", "controller closed the connection")),
                Ok(n) => {
                    self.buf.extend_from_slice(&chunk[..n]);
                    drained += n;
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(rtde_err("read", e)),
            }
        }
        Ok(samples)
    }

    fn parse(&mut self, samples: &mut Vec<RtdeSample>) -> Result<(), ArmError> {
        let mut used = 0;
        while let Some((packet, n)) = split_packet(&self.buf[used..])
            .map_err(|e| ArmError::Protocol(format!("RTDE stream: {e}")))?
        {
            used += n;
            self.handle(packet, samples)?;
        }
        self.buf.drain(..used);
        Ok(())
    }

    fn handle(&self, packet: Packet, samples: &mut Vec<RtdeSample>) -> Result<(), ArmError> {
        match ServerMessage::decode(&packet)
            .map_err(|e| ArmError::Protocol(format!("RTDE stream: {e}")))?
        {
            ServerMessage::Data { recipe_id, payload } if recipe_id == self.decoder.recipe_id => {
                samples.push(self.decoder.decode(&payload)?);
            }
            ServerMessage::Text { message, .. } => {
                tracing::info!(message, "RTDE controller message");
            }
            other => tracing::debug!(?other, "RTDE: ignored packet"),
        }
        Ok(())
    }
}

/// Live connections to one controller.
struct Link {
    rtde: RtdeLink,
    secondary: TcpStream,
    connected_at: Instant,
}

/// The move in progress.
#[derive(Debug, Clone, Copy)]
struct Target {
    pose: TcpPose,
    seq: u64,
}

/// A protective stop the client is clearing (`on_protective_stop = "recover"`).
#[derive(Debug, Clone, Copy)]
struct Clearing {
    /// When the client first saw the stop.
    since: Instant,
    /// The move it interrupted, sent again once the stop is cleared.
    target: Option<Target>,
    /// Whether the controller took the unlock.
    unlocked: bool,
    /// When the next unlock may be tried.
    next_try: Instant,
    /// Unlocks the controller refused so far.
    refused: u32,
}

/// Unlocks refused before the client gives up and halts.
const UNLOCK_TRIES: u32 = 5;

/// The UR client: implements [`ArmDriver`] over the dashboard, URScript and RTDE.
pub struct UrDriver {
    config: UrConfig,
    gate: CommandGate,
    link: Option<Link>,
    failures: u32,
    next_attempt: Instant,
    last_error: String,
    latest: Option<(RtdeSample, Instant)>,
    last_clock_change: Instant,
    target: Option<Target>,
    settle_count: u32,
    version: [u32; 4],
    /// The protective stop being cleared.
    clearing: Option<Clearing>,
    /// When the last protective stop was cleared.
    recovered_at: Option<Instant>,
}

impl UrDriver {
    /// Validates the config, connects to the controller (powering on and releasing the brakes
    /// when `power_on` is set) and starts the RTDE stream.
    pub fn connect(config: &UrConfig) -> Result<UrDriver, ArmError> {
        let gate = CommandGate::new(config)?;
        let link = Self::open(config)?;
        let now = Instant::now();
        let version = link.rtde.version;
        tracing::info!(
            host = config.host,
            ?version,
            "connected to the UR controller"
        );
        Ok(UrDriver {
            config: config.clone(),
            gate,
            link: Some(link),
            failures: 0,
            next_attempt: now,
            last_error: String::new(),
            latest: None,
            last_clock_change: now,
            target: None,
            settle_count: 0,
            version,
            clearing: None,
            recovered_at: None,
        })
    }

    /// Connects the dashboard and runs an RTDE handshake without starting the stream, moving
    /// or powering anything: what `aod check` reports.
    pub fn probe(config: &UrConfig) -> Result<ProbeReport, ArmError> {
        config.validate().map_err(ArmError::Refused)?;
        let (dash, robot_mode, safety, remote_control) = dashboard_state(config)?;
        let banner = dash.banner().to_string();
        dash.quit();
        let rtde = RtdeLink::connect(config, false)?;
        let kinematics = read_kinematics(config)
            .map(|k| k.hash())
            .map_err(|e| e.to_string());
        Ok(ProbeReport {
            banner,
            robot_mode,
            safety,
            remote_control,
            controller_version: rtde.version,
            recipe_types: rtde.types,
            kinematics,
        })
    }

    fn open(config: &UrConfig) -> Result<Link, ArmError> {
        // Before anything can move: a robot whose calibration is not the cell's is refused.
        check_calibration(config)?;
        let (mut dash, mut mode, safety, remote) = dashboard_state(config)?;
        match remote {
            Some(false) => {
                return Err(ArmError::Refused(
                    "the robot is in local control: switch the teach pendant to remote control"
                        .into(),
                ));
            }
            None => tracing::warn!("controller has no remote-control mode (CB-series?)"),
            Some(true) => {}
        }
        if !safety.allows_motion() {
            tracing::warn!(
                ?safety,
                "robot is in a safety stop; it will not move until cleared"
            );
        }
        if mode != RobotMode::Running {
            if !config.power_on {
                return Err(ArmError::Refused(format!(
                    "robot mode is {}; release the brakes on the pendant or set power_on = true",
                    mode.name()
                )));
            }
            let deadline = Instant::now() + secs(config.power_timeout_s);
            let wait_for =
                |dash: &mut Dashboard, want: &[RobotMode]| -> Result<RobotMode, ArmError> {
                    loop {
                        let m = dash.robot_mode()?;
                        if want.contains(&m) {
                            return Ok(m);
                        }
                        if Instant::now() >= deadline {
                            return Err(ArmError::Refused(format!(
                                "robot stayed in mode {} (waiting for {want:?})",
                                m.name()
                            )));
                        }
                        std::thread::sleep(Duration::from_millis(50));
                    }
                };
            if matches!(
                mode,
                RobotMode::PowerOff | RobotMode::PowerOn | RobotMode::Booting
            ) {
                if mode == RobotMode::PowerOff {
                    tracing::info!("powering the robot on");
                    dash.power_on()?;
                }
                mode = wait_for(&mut dash, &[RobotMode::Idle, RobotMode::Running])?;
            }
            if mode == RobotMode::Idle {
                tracing::info!("releasing the brakes");
                dash.brake_release()?;
                wait_for(&mut dash, &[RobotMode::Running])?;
            } else if mode != RobotMode::Running {
                return Err(ArmError::Refused(format!(
                    "robot mode {} cannot be powered on from the dashboard",
                    mode.name()
                )));
            }
        }
        dash.quit();
        let rtde = RtdeLink::connect(config, true)?;
        let addr = resolve(&config.host, config.ports.secondary)?;
        let timeout = secs(config.connect_timeout_s);
        let secondary = TcpStream::connect_timeout(&addr, timeout)
            .map_err(|e| ArmError::Disconnected(format!("secondary connect {addr}: {e}")))?;
        secondary
            .set_write_timeout(Some(timeout))
            .and_then(|_| secondary.set_nodelay(true))
            .and_then(|_| secondary.set_nonblocking(true))
            .map_err(|e| ArmError::Disconnected(format!("secondary socket: {e}")))?;
        Ok(Link {
            rtde,
            secondary,
            connected_at: Instant::now(),
        })
    }

    /// The controller version from the last handshake.
    pub fn controller_version(&self) -> [u32; 4] {
        self.version
    }

    /// The latest RTDE sample, if any since the last (re)connect.
    pub fn latest_sample(&self) -> Option<RtdeSample> {
        self.latest.map(|(s, _)| s)
    }

    /// The configuration.
    pub fn config(&self) -> &UrConfig {
        &self.config
    }

    /// Consecutive failed connection attempts since the last good connection (the backoff
    /// doubles with each, up to `backoff.max_s`).
    pub fn reconnect_failures(&self) -> u32 {
        self.failures
    }

    /// Whether the driver holds live connections.
    pub fn is_connected(&self) -> bool {
        self.link.is_some()
    }

    /// Drops the connections, cancels the move in progress and schedules a reconnect.
    fn lose(&mut self, error: &ArmError) {
        if self.link.take().is_some() {
            tracing::warn!(%error, "UR connection dropped; the move in progress is cancelled");
        }
        self.target = None;
        self.settle_count = 0;
        self.latest = None;
        let wait = (self.config.backoff.initial_s * 2f64.powi(self.failures.min(16) as i32))
            .min(self.config.backoff.max_s);
        self.failures = self.failures.saturating_add(1);
        self.next_attempt = Instant::now() + secs(wait);
        self.last_error = error.to_string();
    }

    fn ensure_link(&mut self) -> Result<(), ArmError> {
        if self.link.is_some() {
            return Ok(());
        }
        let now = Instant::now();
        if now < self.next_attempt {
            return Err(ArmError::Disconnected(format!(
                "{} (reconnecting in {:.1} s)",
                self.last_error,
                (self.next_attempt - now).as_secs_f64()
            )));
        }
        match Self::open(&self.config) {
            Ok(link) => {
                tracing::info!(attempt = self.failures, "reconnected to the UR controller");
                self.version = link.rtde.version;
                self.link = Some(link);
                self.failures = 0;
                self.last_clock_change = Instant::now();
                Ok(())
            }
            Err(e) => {
                self.lose(&e);
                Err(ArmError::Disconnected(format!("reconnect failed: {e}")))
            }
        }
    }

    /// Reads the stream (waiting at most `wait`) and folds new samples into the state.
    fn refresh(&mut self, wait: Duration) -> Result<(), ArmError> {
        self.ensure_link()?;
        let read = match self.link.as_mut() {
            Some(link) => drain_secondary(&mut link.secondary)
                .and_then(|_| link.rtde.read(Instant::now() + wait)),
            None => return Err(ArmError::Disconnected("no connection".into())),
        };
        let samples = match read {
            Ok(s) => s,
            Err(e) => {
                self.lose(&e);
                return Err(e);
            }
        };
        let now = Instant::now();
        for s in samples {
            let clock_moved = self
                .latest
                .is_none_or(|(prev, _)| s.timestamp > prev.timestamp);
            if clock_moved {
                self.last_clock_change = now;
            }
            self.update_settle(&s);
            self.latest = Some((s, now));
        }
        // Staleness: no sample for too long, or a controller clock that stands still.
        let stale = secs(self.config.stale_timeout_s);
        let since = match (&self.latest, &self.link) {
            (Some(_), _) => now.duration_since(self.last_clock_change),
            (None, Some(link)) => now.duration_since(link.connected_at),
            (None, None) => Duration::ZERO,
        };
        if since > stale {
            let e = ArmError::Stale(format!(
                "no new RTDE sample for {:.3} s (limit {} s)",
                since.as_secs_f64(),
                self.config.stale_timeout_s
            ));
            self.lose(&e);
            return Err(e);
        }
        Ok(())
    }

    /// Counts consecutive samples at rest at the target; before the first command of this
    /// driver, at rest anywhere (the arm "stands still at start"). After a cancelled move
    /// (safety stop, lost connection, stale data) nothing counts until a fresh command.
    fn update_settle(&mut self, s: &RtdeSample) {
        let tol = &self.config.tolerances;
        let in_place = match self.target {
            Some(t) => {
                let (d, a) = pose_distance(&TcpPose(s.pose), &t.pose);
                d <= tol.position_m && a <= tol.angle_rad
            }
            None if self.gate.last_seq() == 0 => s.pose.iter().all(|v| v.is_finite()),
            None => false,
        };
        let lin = (s.speed[0].powi(2) + s.speed[1].powi(2) + s.speed[2].powi(2)).sqrt();
        let ang = (s.speed[3].powi(2) + s.speed[4].powi(2) + s.speed[5].powi(2)).sqrt();
        let at_rest = in_place && lin <= tol.speed_m_s && ang <= tol.angular_speed_rad_s;
        self.settle_count = if at_rest {
            self.settle_count.saturating_add(1)
        } else {
            0
        };
    }

    fn safety_of(s: &RtdeSample) -> SafetyStatus {
        SafetyStatus::from_code(i32::try_from(s.safety_status).unwrap_or(-1))
    }

    fn status(&self) -> Result<ArmStatus, ArmError> {
        let (s, _) = self
            .latest
            .ok_or_else(|| ArmError::Stale("no RTDE sample since connecting".into()))?;
        Ok(ArmStatus {
            timestamp: s.timestamp,
            pose: TcpPose(s.pose),
            settled: self.settle_count >= self.config.tolerances.samples,
            safety: Self::safety_of(&s),
            last_command_seq: self.gate.last_seq(),
        })
    }

    /// The safety status of the latest sample: `Ok(false)` when the robot may move,
    /// `Ok(true)` while a protective stop is being cleared (`on_protective_stop =
    /// "recover"`), an error for a stop that halts.
    fn check_safety(&mut self) -> Result<bool, ArmError> {
        let Some((s, _)) = self.latest else {
            return Ok(self.clearing.is_some());
        };
        let safety = Self::safety_of(&s);
        if self.clearing.is_some() {
            return self.clear(safety);
        }
        if safety.allows_motion() {
            return Ok(false);
        }
        let recover = self.config.on_protective_stop == OnProtectiveStop::Recover;
        let window = secs(self.config.recover_window_s);
        if safety == SafetyStatus::ProtectiveStop
            && recover
            && self.recovered_at.is_none_or(|t| t.elapsed() > window)
        {
            let now = Instant::now();
            tracing::warn!(
                wait_s = self.config.protective_stop_wait_s,
                "protective stop: the client clears it after the controller's wait \
                 (on_protective_stop = recover)"
            );
            self.clearing = Some(Clearing {
                since: now,
                target: self.target.take(),
                unlocked: false,
                next_try: now + secs(self.config.protective_stop_wait_s),
                refused: 0,
            });
            self.settle_count = 0;
            return Ok(true);
        }
        if let Some(t) = self.target.take() {
            tracing::warn!(
                ?safety,
                seq = t.seq,
                "safety stop: move cancelled, not resent"
            );
        }
        self.settle_count = 0;
        Err(ArmError::SafetyStop(safety))
    }

    /// One step of clearing a protective stop: the unlock once the wait is over, then, once
    /// the controller says NORMAL again, the interrupted move sent again.
    fn clear(&mut self, safety: SafetyStatus) -> Result<bool, ArmError> {
        let Some(mut c) = self.clearing else {
            return Ok(false);
        };
        let now = Instant::now();
        match safety {
            // Cleared: by the unlock, or by an operator before it.
            s if s.allows_motion() => {
                self.clearing = None;
                self.recovered_at = Some(now);
                tracing::info!(
                    after_s = c.since.elapsed().as_secs_f64(),
                    "protective stop cleared; the interrupted move is sent again"
                );
                if let Some(t) = c.target {
                    let line = self.gate.readmit(&t.pose, t.seq)?;
                    self.send_line(&line)?;
                    self.target = Some(t);
                }
                self.settle_count = 0;
                Ok(false)
            }
            SafetyStatus::ProtectiveStop => {
                if !c.unlocked && now >= c.next_try {
                    match self.unlock() {
                        Ok(()) => {
                            tracing::info!(
                                after_s = c.since.elapsed().as_secs_f64(),
                                "unlock protective stop sent"
                            );
                            c.unlocked = true;
                        }
                        Err(e) if c.refused + 1 < UNLOCK_TRIES => {
                            tracing::warn!("unlock protective stop refused: {e}; trying again");
                            c.refused += 1;
                            c.next_try = now + Duration::from_secs(1);
                        }
                        Err(e) => {
                            tracing::warn!(
                                "unlock protective stop refused {UNLOCK_TRIES} times: {e}; halting"
                            );
                            self.clearing = None;
                            return Err(ArmError::SafetyStop(SafetyStatus::ProtectiveStop));
                        }
                    }
                }
                self.clearing = Some(c);
                Ok(true)
            }
            // Anything else (an emergency stop, a fault) is never cleared by the client.
            other => {
                self.clearing = None;
                self.settle_count = 0;
                Err(ArmError::SafetyStop(other))
            }
        }
    }

    /// `unlock protective stop` on a dashboard connection of its own.
    fn unlock(&self) -> Result<(), ArmError> {
        let addr = resolve(&self.config.host, self.config.ports.dashboard)?;
        let mut dash = Dashboard::connect(addr, secs(self.config.connect_timeout_s))?;
        let r = dash.unlock_protective_stop();
        dash.quit();
        r
    }

    /// Writes one URScript line on the secondary interface.
    fn send_line(&mut self, line: &str) -> Result<(), ArmError> {
        let write = match self.link.as_mut() {
            Some(link) => {
                let r = link
                    .secondary
                    .set_nonblocking(false)
                    .and_then(|_| link.secondary.write_all(line.as_bytes()));
                let _ = link.secondary.set_nonblocking(true);
                r
            }
            None => return Err(ArmError::Disconnected("no connection".into())),
        };
        if let Err(e) = write {
            let e = ArmError::Disconnected(format!("secondary write: {e}"));
            self.lose(&e);
            return Err(e);
        }
        Ok(())
    }
}

/// Discards what the secondary interface sends (robot state at 10 Hz); detects a closed socket.
fn drain_secondary(s: &mut TcpStream) -> Result<(), ArmError> {
    let mut chunk = [0u8; 4096];
    let mut total = 0;
    loop {
        match s.read(&mut chunk) {
            Ok(0) => {
                return Err(ArmError::Disconnected(
                    "secondary: controller closed the connection".into(),
                ));
            }
            Ok(n) => {
                total += n;
                if total >= MAX_DRAIN_BYTES {
                    return Ok(());
                }
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(()),
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(ArmError::Disconnected(format!("secondary: {e}"))),
        }
    }
}

impl ArmDriver for UrDriver {
    fn move_to(&mut self, target: &TcpPose, seq: u64) -> Result<(), ArmError> {
        // Refuse replays before touching the network.
        self.gate.check(target, seq)?;
        self.refresh(Duration::ZERO)?;
        if self.check_safety()? {
            return Err(ArmError::SafetyStop(SafetyStatus::Clearing));
        }
        let (s, received) = self
            .latest
            .ok_or_else(|| ArmError::Stale("no RTDE sample since connecting".into()))?;
        if received.elapsed() > secs(self.config.stale_timeout_s) {
            return Err(ArmError::Stale(
                "the latest RTDE sample is too old to move on".into(),
            ));
        }
        if s.robot_mode != i64::from(RobotMode::Running.code()) {
            let mode = RobotMode::from_code(s.robot_mode).map_or("unknown", |m| m.name());
            return Err(ArmError::Refused(format!(
                "robot mode is {mode}, not RUNNING"
            )));
        }
        let line = self.gate.admit(target, seq)?;
        self.send_line(&line)?;
        tracing::debug!(seq, script = line.trim_end(), "move sent");
        self.target = Some(Target { pose: *target, seq });
        self.settle_count = 0;
        Ok(())
    }

    fn poll(&mut self) -> Result<ArmStatus, ArmError> {
        self.refresh(secs(self.config.poll_timeout_s))?;
        let clearing = self.check_safety()?;
        let status = self.status()?;
        Ok(if clearing {
            ArmStatus {
                safety: SafetyStatus::Clearing,
                settled: false,
                ..status
            }
        } else {
            status
        })
    }
}
