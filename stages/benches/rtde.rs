//! Benchmarks of the RTDE codec (`aod_stages::ur::rtde`): `cargo bench -p aod-stages --bench rtde`.
//!
//! The workload is what the UR client handles in its control loop: the controller's output
//! data package (TCP pose, joint positions, TCP speed, robot mode, safety status, runtime
//! state, a timestamp: the recipe the driver subscribes to, 500 Hz on a UR5e), and the input
//! data package a client writes (six double registers and a watchdog integer).
//!
//! - `rtde/output/encode`: values → `U` packet bytes (what the mock controller sends);
//! - `rtde/output/decode`: packet bytes → framed packet → `ServerMessage::Data` → values;
//! - `rtde/input/encode`, `rtde/input/decode`: the same for the client's input package;
//! - `rtde/stream/split_100`: splitting 100 back-to-back output packets off a read buffer;
//! - `rtde/setup/encode_decode`: an output recipe request, encoded and decoded again.

use aod_stages::ur::rtde::{
    ClientMessage, RtdeType, ServerMessage, Value, decode_data, decode_packet, encode_data,
    split_packet,
};
use aod_stages::ur::sample::OUTPUT_VARIABLES;
use criterion::{Criterion, Throughput};
use std::hint::black_box;

fn output_values(i: u64) -> Vec<Value> {
    let x = i as f64 * 1e-3;
    vec![
        Value::Double(x),
        Value::Vector6D([0.1 + x, -0.4, 0.3, 2.2, -2.2, 0.0]),
        Value::Vector6D([0.0, -1.57, 1.57, -1.57, -1.57, x]),
        Value::Vector6D([0.0; 6]),
        Value::Int32(7),
        Value::Int32(1),
        Value::Uint32(2),
        Value::Uint32(0),
        Value::Bool(false),
    ]
}

fn output_types() -> Vec<RtdeType> {
    output_values(0).iter().map(Value::rtde_type).collect()
}

fn input_values() -> Vec<Value> {
    let mut v: Vec<Value> = (0..6).map(|i| Value::Double(f64::from(i) * 0.5)).collect();
    v.push(Value::Int32(42));
    v
}

fn output_packet(i: u64) -> Vec<u8> {
    let msg = ServerMessage::Data {
        recipe_id: 1,
        payload: encode_data(&output_values(i)),
    };
    msg.encode().unwrap_or_default()
}

fn benches(c: &mut Criterion) {
    let types = output_types();
    let mut g = c.benchmark_group("rtde");
    g.throughput(Throughput::Elements(1));
    g.bench_function("output/encode", |b| {
        let values = output_values(1);
        b.iter(|| {
            let msg = ServerMessage::Data {
                recipe_id: 1,
                payload: encode_data(black_box(&values)),
            };
            black_box(msg.encode())
        })
    });
    let bytes = output_packet(1);
    g.bench_function("output/decode", |b| {
        b.iter(|| {
            let packet = decode_packet(black_box(&bytes)).ok()?;
            match ServerMessage::decode(&packet).ok()? {
                ServerMessage::Data { payload, .. } => {
                    black_box(decode_data(&payload, &types).ok())
                }
                _ => None,
            }
        })
    });
    let input = input_values();
    let input_types: Vec<RtdeType> = input.iter().map(Value::rtde_type).collect();
    g.bench_function("input/encode", |b| {
        b.iter(|| {
            let msg = ClientMessage::Data {
                recipe_id: 2,
                payload: encode_data(black_box(&input)),
            };
            black_box(msg.encode())
        })
    });
    let input_bytes = ClientMessage::Data {
        recipe_id: 2,
        payload: encode_data(&input),
    }
    .encode()
    .unwrap_or_default();
    g.bench_function("input/decode", |b| {
        b.iter(|| {
            let packet = decode_packet(black_box(&input_bytes)).ok()?;
            match ClientMessage::decode(&packet).ok()? {
                ClientMessage::Data { payload, .. } => {
                    black_box(decode_data(&payload, &input_types).ok())
                }
                _ => None,
            }
        })
    });
    let stream: Vec<u8> = (0..100).flat_map(output_packet).collect();
    g.throughput(Throughput::Elements(100));
    g.bench_function("stream/split_100", |b| {
        b.iter(|| {
            let mut rest = black_box(&stream[..]);
            let mut n = 0;
            while let Ok(Some((p, used))) = split_packet(rest) {
                black_box(&p);
                rest = &rest[used..];
                n += 1;
            }
            n
        })
    });
    g.throughput(Throughput::Elements(1));
    // The driver's recipe and two registers.
    let names: Vec<String> = OUTPUT_VARIABLES
        .iter()
        .chain(&["output_int_register_0", "output_bit_register_64"])
        .map(|s| s.to_string())
        .collect();
    g.bench_function("setup/encode_decode", |b| {
        b.iter(|| {
            let msg = ClientMessage::SetupOutputs {
                frequency: 500.0,
                names: black_box(names.clone()),
            };
            let bytes = msg.encode().ok()?;
            let packet = decode_packet(&bytes).ok()?;
            black_box(ClientMessage::decode(&packet).ok())
        })
    });
    g.finish();
}

fn main() {
    // The workload is valid: every packet decodes back to what was encoded.
    let bytes = output_packet(3);
    let ok = decode_packet(&bytes)
        .ok()
        .and_then(|p| ServerMessage::decode(&p).ok())
        .and_then(|m| match m {
            ServerMessage::Data { payload, .. } => decode_data(&payload, &output_types()).ok(),
            _ => None,
        })
        .is_some_and(|v| v == output_values(3));
    if !ok {
        eprintln!("rtde bench: the output package does not round-trip");
        std::process::exit(1);
    }
    let mut c = Criterion::default().configure_from_args();
    benches(&mut c);
    c.final_summary();
}
