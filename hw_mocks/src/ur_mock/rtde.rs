//! The mock RTDE server (30004), protocol version 2, as an e-Series controller answers it:
//!
//! - `V` version negotiation (2 only), `v` controller version.
//! - `O` output recipe: one type per name from UR's field table ([`super::fields`]),
//!   `NOT_FOUND` for a name the controller does not have; a list that ends in a comma (as
//!   ur_rtde sends it) is accepted. A recipe with a `NOT_FOUND`, or a frequency outside
//!   (0, 500] Hz, gets id 0 and does not start. A new `O` replaces the connection's output
//!   recipe.
//! - `I` input recipes, any number per connection, numbered 1, 2, ... on each connection (ur_rtde
//!   counts on that: its IO interface sends data packages to ids it never reads back). A field
//!   already set up by another live connection is `IN_USE` (the recipe then gets id 0); one
//!   connection may name a field in several of its recipes. Fields are released when the
//!   connection closes.
//! - `U` input data packages, accepted whether or not the output stream is started (ur_rtde's
//!   IO interface never starts it), applied to the controller's I/O ([`super::io`]). A package
//!   for a recipe that does not exist, or of the wrong size, is dropped with an `M` text
//!   message (warning) back to the client.
//! - `S` start (refused without a valid output recipe), `P` pause; the data stream runs on its
//!   own thread at the recipe's frequency, built from the simulation and the I/O.

use super::fields::{self, Register};
use super::io::IoState;
use super::sim::{Snapshot, runtime};
use super::{Shared, lock};
use aod_stages::pose::tcp_to_isometry;
use aod_stages::ur::RobotMode;
use aod_stages::ur::rtde::{
    ClientMessage, MAX_FREQUENCY_HZ, PROTOCOL_VERSION, RtdeType, ServerMessage, Value, decode_data,
    encode_data, read_packet,
};
use nalgebra::Vector3;
use std::io::Write;
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Joint mode codes (RTDE `joint_mode`, primary interface joint data).
pub mod joint_mode {
    /// Backdrive.
    pub const BACKDRIVE: u8 = 238;
    /// Power off.
    pub const POWER_OFF: u8 = 239;
    /// Motor initialisation (powering on).
    pub const MOTOR_INITIALISATION: u8 = 246;
    /// Booting.
    pub const BOOTING: u8 = 247;
    /// Running (brakes released).
    pub const RUNNING: u8 = 253;
    /// Idle (powered, brakes on).
    pub const IDLE: u8 = 255;
}

/// The joint mode of every joint in a robot mode.
pub fn joint_mode_of(mode: RobotMode) -> u8 {
    match mode {
        RobotMode::Running => joint_mode::RUNNING,
        RobotMode::Idle => joint_mode::IDLE,
        RobotMode::PowerOn => joint_mode::MOTOR_INITIALISATION,
        RobotMode::Booting => joint_mode::BOOTING,
        RobotMode::Backdrive => joint_mode::BACKDRIVE,
        _ => joint_mode::POWER_OFF,
    }
}

/// Whether the arm is powered in this robot mode.
pub fn powered(mode: RobotMode) -> bool {
    matches!(
        mode,
        RobotMode::PowerOn | RobotMode::Idle | RobotMode::Running | RobotMode::Backdrive
    )
}

/// `safety_status_bits` for a safety status code (bit 0 normal, 1 reduced, 2 protective stop,
/// 3 recovery, 4 safeguard stop, 5 system e-stop, 6 robot e-stop, 7 any e-stop, 8 violation,
/// 9 fault, 10 stopped due to safety).
pub fn safety_status_bits(code: i32) -> u32 {
    const STOPPED: u32 = 1 << 10;
    match code {
        1 => 1,
        2 => 1 << 1,
        3 => (1 << 2) | STOPPED,
        4 => 1 << 3,
        5 => (1 << 4) | STOPPED,
        6 => (1 << 5) | (1 << 7) | STOPPED,
        7 => (1 << 6) | (1 << 7) | STOPPED,
        8 => (1 << 8) | STOPPED,
        9 => (1 << 9) | STOPPED,
        _ => STOPPED,
    }
}

fn zero(t: RtdeType) -> Value {
    match t {
        RtdeType::Double => Value::Double(0.0),
        RtdeType::Vector6D => Value::Vector6D([0.0; 6]),
        RtdeType::Vector3D => Value::Vector3D([0.0; 3]),
        RtdeType::Int32 => Value::Int32(0),
        RtdeType::Uint32 => Value::Uint32(0),
        RtdeType::Uint64 => Value::Uint64(0),
        RtdeType::Uint8 => Value::Uint8(0),
        RtdeType::Bool => Value::Bool(false),
        RtdeType::Vector6Int32 => Value::Vector6Int32([0; 6]),
        RtdeType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
    }
}

/// Gravity as the tool flange's accelerometer reads it (m/s², tool frame).
fn tool_accelerometer(s: &Snapshot) -> [f64; 3] {
    let up = tcp_to_isometry(&s.pose).rotation.inverse() * Vector3::new(0.0, 0.0, 9.82);
    [up.x, up.y, up.z]
}

/// The value of an output variable (its variant is the variable's real type), `None` for a
/// name the controller does not have. Fields the mock does not simulate (currents,
/// temperatures, voltages, analog inputs, ...) read as constant, plausible values or zero.
pub fn output_value(name: &str, s: &Snapshot, io: &IoState) -> Option<Value> {
    let t = fields::output_type(name)?;
    let on = powered(s.robot_mode);
    let volts = if on { 48.0 } else { 0.0 };
    let v6 = Value::Vector6D;
    let status_bits = u32::from(on) | (u32::from(s.runtime_state == runtime::PLAYING) << 1);
    let value = match name {
        "timestamp" => Value::Double(s.timestamp),
        "actual_TCP_pose" => v6(s.pose.0),
        "target_TCP_pose" => v6(s.target.0),
        "actual_TCP_speed" | "target_TCP_speed" => v6(s.speed),
        "actual_q" => v6(s.q),
        "target_q" => v6(s.target_q),
        "actual_qd" | "target_qd" => v6(s.qd),
        "robot_mode" => Value::Int32(s.robot_mode.code()),
        "safety_mode" | "safety_status" => Value::Int32(s.safety),
        "joint_mode" => Value::Vector6Int32([i32::from(joint_mode_of(s.robot_mode)); 6]),
        "runtime_state" => Value::Uint32(s.runtime_state),
        "robot_status_bits" => Value::Uint32(status_bits),
        "safety_status_bits" => Value::Uint32(safety_status_bits(s.safety)),
        "speed_scaling" => Value::Double(1.0),
        "target_speed_fraction" => Value::Double(io.speed_slider),
        "actual_digital_output_bits" => Value::Uint64(io.digital_output_bits()),
        "actual_configurable_digital_output_bits" => {
            Value::Uint64(u64::from(io.configurable_outputs))
        }
        "standard_analog_output0" => Value::Double(io.analog_output(0)),
        "standard_analog_output1" => Value::Double(io.analog_output(1)),
        "analog_io_types" => Value::Uint32(io.analog_io_types()),
        "input_bit_registers0_to_31" => Value::Uint32(io.input_bits_low as u32),
        "input_bit_registers32_to_63" => Value::Uint32((io.input_bits_low >> 32) as u32),
        "joint_temperatures" => v6([30.0; 6]),
        "tool_temperature" => Value::Double(30.0),
        "actual_main_voltage" => Value::Double(48.0),
        "actual_robot_voltage" => Value::Double(volts),
        "actual_joint_voltage" => v6([volts; 6]),
        "actual_robot_current" => Value::Double(if on { 0.3 } else { 0.0 }),
        "actual_tool_accelerometer" => Value::Vector3D(tool_accelerometer(s)),
        "target_gravity" => Value::Vector3D([0.0, 0.0, -9.82]),
        "control_step" => Value::Uint64((s.timestamp * 500.0) as u64),
        _ => match Register::parse(name, "input_") {
            Some(r) => io.input_register(r),
            // Output registers are written by URScript only; the mock runs none.
            None => zero(t),
        },
    };
    Some(value)
}

struct OutputRecipe {
    id: u8,
    names: Vec<String>,
    frequency: f64,
}

struct InputRecipe {
    id: u8,
    names: Vec<String>,
    types: Vec<RtdeType>,
}

type Writer = Arc<Mutex<TcpStream>>;

fn send(writer: &Writer, msg: &ServerMessage) -> bool {
    let Ok(bytes) = msg.encode() else {
        return false;
    };
    let mut w = lock(writer);
    w.write_all(&bytes).is_ok()
}

/// Releases the input fields a connection set up when it ends.
struct InputClaims {
    shared: Arc<Shared>,
    conn: u64,
}

impl Drop for InputClaims {
    fn drop(&mut self) {
        lock(&self.shared.input_owners).retain(|_, owner| *owner != self.conn);
    }
}

/// What a connection has set up.
struct Session {
    shared: Arc<Shared>,
    conn: u64,
    version_ok: bool,
    output: Option<OutputRecipe>,
    next_output_id: u16,
    inputs: Vec<InputRecipe>,
}

/// The next recipe id from a per-connection counter, 0 once 255 are used.
fn take_id(next: &mut u16) -> u8 {
    match u8::try_from(*next) {
        Ok(id) => {
            *next += 1;
            id
        }
        Err(_) => 0,
    }
}

impl Session {
    fn setup_outputs(&mut self, frequency: f64, names: Vec<String>) -> ServerMessage {
        let types: Vec<String> = names
            .iter()
            .map(|n| {
                fields::output_type(n)
                    .map_or("NOT_FOUND", RtdeType::name)
                    .to_string()
            })
            .collect();
        let freq_ok = frequency.is_finite() && frequency > 0.0 && frequency <= MAX_FREQUENCY_HZ;
        let ok = self.version_ok && freq_ok && types.iter().all(|t| t != "NOT_FOUND");
        let id = if ok {
            take_id(&mut self.next_output_id)
        } else {
            0
        };
        self.output = (id != 0).then_some(OutputRecipe {
            id,
            names,
            frequency,
        });
        ServerMessage::OutputSetup {
            recipe_id: id,
            types,
        }
    }

    fn setup_inputs(&mut self, names: Vec<String>) -> ServerMessage {
        let mut owners = lock(&self.shared.input_owners);
        let looked_up: Vec<Result<RtdeType, &str>> = names
            .iter()
            .map(|n| match fields::input_type(n) {
                None => Err("NOT_FOUND"),
                Some(_) if owners.get(n).is_some_and(|c| *c != self.conn) => Err("IN_USE"),
                Some(t) => Ok(t),
            })
            .collect();
        let types: Vec<String> = looked_up
            .iter()
            .map(|r| r.map_or_else(str::to_string, |t| t.name().to_string()))
            .collect();
        let ok = self.version_ok && looked_up.iter().all(Result::is_ok);
        let id = if ok {
            // Input recipe ids count 1, 2, ... per connection, apart from the output recipe's.
            u8::try_from(self.inputs.len() + 1).unwrap_or(0)
        } else {
            0
        };
        if id != 0 {
            for n in &names {
                owners.insert(n.clone(), self.conn);
            }
            self.inputs.push(InputRecipe {
                id,
                names,
                types: looked_up.into_iter().flatten().collect(),
            });
        }
        ServerMessage::InputSetup {
            recipe_id: id,
            types,
        }
    }

    /// Applies an input data package; `Some(text)` is the warning to send back.
    fn input_data(&self, recipe_id: u8, payload: &[u8]) -> Option<String> {
        let Some(recipe) = self.inputs.iter().find(|r| r.id == recipe_id) else {
            return Some(format!(
                "RTDE data package for input recipe {recipe_id}, which is not set up"
            ));
        };
        match decode_data(payload, &recipe.types) {
            Ok(values) => {
                let fields: Vec<(&str, Value)> = recipe
                    .names
                    .iter()
                    .map(String::as_str)
                    .zip(values)
                    .collect();
                tracing::debug!(recipe_id, ?fields, "mock RTDE: input package");
                lock(&self.shared.io).apply(&fields);
                None
            }
            Err(e) => Some(format!("RTDE input recipe {recipe_id}: {e}")),
        }
    }
}

pub(crate) fn serve(stream: TcpStream, shared: Arc<Shared>) {
    let guard = shared.register(&stream);
    let _claims = InputClaims {
        shared: Arc::clone(&shared),
        conn: guard.id(),
    };
    let Ok(w) = stream.try_clone() else {
        return;
    };
    let writer: Writer = Arc::new(Mutex::new(w));
    let mut reader = stream;
    let mut session = Session {
        shared: Arc::clone(&shared),
        conn: guard.id(),
        version_ok: false,
        output: None,
        next_output_id: 1,
        inputs: Vec::new(),
    };
    let streaming = Arc::new(AtomicBool::new(false));
    let mut streamer: Option<std::thread::JoinHandle<()>> = None;
    let stop_stream = |streaming: &AtomicBool,
                       streamer: &mut Option<std::thread::JoinHandle<()>>| {
        streaming.store(false, Ordering::SeqCst);
        if let Some(t) = streamer.take() {
            let _ = t.join();
        }
    };
    while let Ok(packet) = read_packet(&mut reader) {
        let msg = match ClientMessage::decode(&packet) {
            Ok(m) => m,
            Err(e) => {
                tracing::info!(error = %e, "mock RTDE: bad packet, closing");
                break;
            }
        };
        let reply = match msg {
            ClientMessage::RequestProtocolVersion(v) => {
                session.version_ok = v == PROTOCOL_VERSION;
                ServerMessage::ProtocolVersion(session.version_ok)
            }
            ClientMessage::GetControllerVersion => {
                let [major, minor, bugfix, build] = shared.config.controller_version;
                ServerMessage::ControllerVersion {
                    major,
                    minor,
                    bugfix,
                    build,
                }
            }
            ClientMessage::SetupOutputs { frequency, names } => {
                tracing::debug!(?names, frequency, "mock RTDE: output recipe");
                session.setup_outputs(frequency, names)
            }
            ClientMessage::SetupInputs { names } => {
                tracing::debug!(?names, "mock RTDE: input recipe");
                session.setup_inputs(names)
            }
            ClientMessage::Start => match &session.output {
                Some(r) => {
                    stop_stream(&streaming, &mut streamer);
                    streaming.store(true, Ordering::SeqCst);
                    // Reply before the first data package.
                    if !send(&writer, &ServerMessage::Started(true)) {
                        break;
                    }
                    streamer = spawn_stream(
                        &shared,
                        &writer,
                        &streaming,
                        r.id,
                        r.names.clone(),
                        r.frequency,
                    );
                    continue;
                }
                None => ServerMessage::Started(false),
            },
            ClientMessage::Pause => {
                stop_stream(&streaming, &mut streamer);
                ServerMessage::Paused(true)
            }
            ClientMessage::Data { recipe_id, payload } => {
                match session.input_data(recipe_id, &payload) {
                    None => continue,
                    Some(message) => {
                        tracing::info!(message, "mock RTDE: input package dropped");
                        ServerMessage::Text {
                            message,
                            source: "RTDE".into(),
                            level: 2,
                        }
                    }
                }
            }
        };
        if !send(&writer, &reply) {
            break;
        }
    }
    stop_stream(&streaming, &mut streamer);
}

fn spawn_stream(
    shared: &Arc<Shared>,
    writer: &Writer,
    streaming: &Arc<AtomicBool>,
    recipe_id: u8,
    names: Vec<String>,
    frequency: f64,
) -> Option<std::thread::JoinHandle<()>> {
    let (shared, writer, streaming) = (
        Arc::clone(shared),
        Arc::clone(writer),
        Arc::clone(streaming),
    );
    let period = Duration::from_secs_f64(1.0 / frequency);
    std::thread::Builder::new()
        .name("mock-ur-rtde".into())
        .spawn(move || {
            let mut next = Instant::now();
            while streaming.load(Ordering::SeqCst) && !shared.stop.load(Ordering::SeqCst) {
                if !shared.rtde_frozen.load(Ordering::SeqCst) {
                    let snap = shared.snapshot();
                    let io = lock(&shared.io).clone();
                    let values: Vec<Value> = names
                        .iter()
                        .filter_map(|n| output_value(n, &snap, &io))
                        .collect();
                    let msg = ServerMessage::Data {
                        recipe_id,
                        payload: encode_data(&values),
                    };
                    if !send(&writer, &msg) {
                        return;
                    }
                }
                next += period;
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                } else {
                    next = now;
                }
            }
        })
        .ok()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn every_output_has_a_value_of_its_type() {
        let s = Snapshot::default();
        let io = IoState::default();
        for (name, t) in fields::OUTPUTS {
            assert_eq!(
                output_value(name, &s, &io).unwrap().rtde_type(),
                *t,
                "{name}"
            );
        }
        for n in 0..fields::REGISTERS {
            for name in [
                format!("output_int_register_{n}"),
                format!("input_double_register_{n}"),
            ] {
                assert!(output_value(&name, &s, &io).is_some(), "{name}");
            }
        }
        assert!(output_value("standard_digital_output", &s, &io).is_none());
        assert_eq!(safety_status_bits(1), 1);
        assert_eq!(safety_status_bits(3) & 0b100, 0b100);
    }
}
