//! The mock RTDE server (30004), protocol version 2: version negotiation, controller version,
//! output and input recipes answered with the controller's real type names (`NOT_FOUND` for
//! unknown names), start/pause, and a data stream at the recipe's frequency built from the
//! simulation.

use super::Shared;
use super::sim::Snapshot;
use aod_stages::ur::rtde::{
    ClientMessage, MAX_FREQUENCY_HZ, PROTOCOL_VERSION, ServerMessage, Value, encode_data,
    read_packet,
};
use std::io::Write;
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The value of an output variable in a snapshot (its variant is the variable's real type).
pub fn output_value(name: &str, s: &Snapshot) -> Option<Value> {
    let v6 = |p: [f64; 6]| Some(Value::Vector6D(p));
    let status_bits = {
        let powered = !matches!(
            s.robot_mode,
            aod_stages::ur::RobotMode::PowerOff | aod_stages::ur::RobotMode::Disconnected
        );
        u32::from(powered) | (u32::from(s.runtime_state == super::sim::runtime::PLAYING) << 1)
    };
    match name {
        "timestamp" => Some(Value::Double(s.timestamp)),
        "actual_TCP_pose" => v6(s.pose.0),
        "target_TCP_pose" => v6(s.target.0),
        "actual_TCP_speed" | "target_TCP_speed" => v6(s.speed),
        "actual_q" | "target_q" => v6(s.q),
        "actual_qd" | "target_qd" | "actual_qdd" | "target_qdd" => v6([0.0; 6]),
        "actual_current" | "target_current" | "actual_TCP_force" => v6([0.0; 6]),
        "robot_mode" => Some(Value::Int32(s.robot_mode.code())),
        "safety_mode" | "safety_status" => Some(Value::Int32(s.safety)),
        "joint_mode" => Some(Value::Vector6Int32([255; 6])),
        "runtime_state" => Some(Value::Uint32(s.runtime_state)),
        "robot_status_bits" => Some(Value::Uint32(status_bits)),
        "safety_status_bits" => Some(Value::Uint32(u32::from(s.safety == 1))),
        "speed_scaling" | "target_speed_fraction" => Some(Value::Double(1.0)),
        "actual_execution_time" => Some(Value::Double(0.0)),
        "actual_digital_input_bits" | "actual_digital_output_bits" => Some(Value::Uint64(0)),
        "tcp_offset" => v6([0.0; 6]),
        _ => register(name, "output_"),
    }
}

/// General purpose registers `{prefix}int_register_N`, `..double_register_N`,
/// `..bit_register_N` (N < 48 for int/double, 64..127 for bits as on 5.x controllers).
fn register(name: &str, prefix: &str) -> Option<Value> {
    let rest = name.strip_prefix(prefix)?;
    let index = |s: &str| s.parse::<u32>().ok();
    if let Some(n) = rest.strip_prefix("int_register_").and_then(index) {
        return (n < 48).then_some(Value::Int32(0));
    }
    if let Some(n) = rest.strip_prefix("double_register_").and_then(index) {
        return (n < 48).then_some(Value::Double(0.0));
    }
    if let Some(n) = rest.strip_prefix("bit_register_").and_then(index) {
        return (64..128).contains(&n).then_some(Value::Bool(false));
    }
    None
}

/// The type name of an input variable, `None` when the controller does not have it.
fn input_type(name: &str) -> Option<&'static str> {
    match name {
        "speed_slider_mask" | "standard_digital_output_mask" | "standard_digital_output" => {
            Some(if name == "standard_digital_output" {
                "UINT8"
            } else {
                "UINT32"
            })
        }
        "speed_slider_fraction" => Some("DOUBLE"),
        _ => register(name, "input_").map(|v| v.rtde_type().name()),
    }
}

struct Recipe {
    id: u8,
    names: Vec<String>,
    frequency: f64,
    valid: bool,
}

type Writer = Arc<Mutex<TcpStream>>;

fn send(writer: &Writer, msg: &ServerMessage) -> bool {
    let Ok(bytes) = msg.encode() else {
        return false;
    };
    let mut w = writer.lock().unwrap_or_else(|e| e.into_inner());
    w.write_all(&bytes).is_ok()
}

pub(crate) fn serve(stream: TcpStream, shared: Arc<Shared>) {
    let _guard = shared.register(&stream);
    let Ok(w) = stream.try_clone() else {
        return;
    };
    let writer: Writer = Arc::new(Mutex::new(w));
    let mut reader = stream;
    let mut version_ok = false;
    let mut recipe: Option<Recipe> = None;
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
                version_ok = v == PROTOCOL_VERSION;
                ServerMessage::ProtocolVersion(version_ok)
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
                let defaults = Snapshot::default();
                let types: Vec<String> = names
                    .iter()
                    .map(|n| {
                        output_value(n, &defaults)
                            .map_or("NOT_FOUND", |v| v.rtde_type().name())
                            .to_string()
                    })
                    .collect();
                let freq_ok =
                    frequency.is_finite() && frequency > 0.0 && frequency <= MAX_FREQUENCY_HZ;
                let valid = version_ok && freq_ok && types.iter().all(|t| t != "NOT_FOUND");
                let id = if version_ok && freq_ok {
                    (shared.next_recipe.fetch_add(1, Ordering::Relaxed) % 255 + 1) as u8
                } else {
                    0
                };
                recipe = Some(Recipe {
                    id,
                    names,
                    frequency,
                    valid,
                });
                ServerMessage::OutputSetup {
                    recipe_id: id,
                    types,
                }
            }
            ClientMessage::SetupInputs { names } => {
                let types = names
                    .iter()
                    .map(|n| input_type(n).unwrap_or("NOT_FOUND").to_string())
                    .collect();
                let id = (shared.next_recipe.fetch_add(1, Ordering::Relaxed) % 255 + 1) as u8;
                ServerMessage::InputSetup {
                    recipe_id: id,
                    types,
                }
            }
            ClientMessage::Start => match &recipe {
                Some(r) if r.valid => {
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
                _ => ServerMessage::Started(false),
            },
            ClientMessage::Pause => {
                stop_stream(&streaming, &mut streamer);
                ServerMessage::Paused(true)
            }
            ClientMessage::Data { .. } => continue,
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
                    let values: Vec<Value> = names
                        .iter()
                        .filter_map(|n| output_value(n, &snap))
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
