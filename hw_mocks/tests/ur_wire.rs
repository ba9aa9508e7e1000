//! The mock controller's wire formats, spoken to with raw sockets, and its robustness against
//! garbage: whatever arrives, it answers new clients afterwards.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_hw_mocks::ur_mock::{MockUrConfig, MockUrController, MockUrHandle, ScriptRecord};
use aod_stages::ur::primary::{Message, SubPackage, decode_message, read_message};
use aod_stages::ur::rtde::{ClientMessage, ServerMessage, encode_packet, read_packet};
use proptest::prelude::*;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

fn connect(port: u16) -> TcpStream {
    let s = TcpStream::connect(SocketAddr::from(([127, 0, 0, 1], port))).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s
}

fn request(s: &mut TcpStream, m: ClientMessage) -> ServerMessage {
    s.write_all(&m.encode().unwrap()).unwrap();
    ServerMessage::decode(&read_packet(s).unwrap()).unwrap()
}

/// The scripts the mock has received, once there are at least `n` (waiting up to 2 s).
fn scripts_once(m: &MockUrHandle, n: usize) -> Vec<ScriptRecord> {
    for _ in 0..2000 {
        if m.scripts().len() >= n {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    m.scripts()
}

fn mock() -> MockUrHandle {
    MockUrController::spawn(MockUrConfig {
        powered: true,
        ..MockUrConfig::ephemeral()
    })
    .unwrap()
}

#[test]
fn rtde_handshake_types_and_not_found() {
    let m = mock();
    let mut s = connect(m.ports().rtde);
    assert_eq!(
        request(&mut s, ClientMessage::RequestProtocolVersion(2)),
        ServerMessage::ProtocolVersion(true)
    );
    assert_eq!(
        request(&mut s, ClientMessage::GetControllerVersion),
        ServerMessage::ControllerVersion {
            major: 5,
            minor: 11,
            bugfix: 1,
            build: 108318
        }
    );
    let names = [
        "timestamp",
        "actual_TCP_pose",
        "safety_status",
        "runtime_state",
        "no_such_thing",
        "output_int_register_3",
    ];
    let reply = request(
        &mut s,
        ClientMessage::SetupOutputs {
            frequency: 500.0,
            names: names.iter().map(|s| s.to_string()).collect(),
        },
    );
    let ServerMessage::OutputSetup { recipe_id, types } = reply else {
        panic!("{reply:?}")
    };
    // Only a recipe the controller could set up gets an id.
    assert_eq!(recipe_id, 0);
    assert_eq!(
        types,
        [
            "DOUBLE",
            "VECTOR6D",
            "INT32",
            "UINT32",
            "NOT_FOUND",
            "INT32"
        ]
    );
    // A recipe with NOT_FOUND does not start.
    assert_eq!(
        request(&mut s, ClientMessage::Start),
        ServerMessage::Started(false)
    );
    let ServerMessage::InputSetup { types, .. } = request(
        &mut s,
        ClientMessage::SetupInputs {
            names: vec!["input_double_register_0".into(), "bogus".into()],
        },
    ) else {
        panic!()
    };
    assert_eq!(types, ["DOUBLE", "NOT_FOUND"]);
    // Over 500 Hz: refused with recipe id 0.
    let ServerMessage::OutputSetup { recipe_id, .. } = request(
        &mut s,
        ClientMessage::SetupOutputs {
            frequency: 1000.0,
            names: vec!["timestamp".into()],
        },
    ) else {
        panic!()
    };
    assert_eq!(recipe_id, 0);
    // A good recipe streams data packages of the right size, then pauses.
    let ServerMessage::OutputSetup { recipe_id, .. } = request(
        &mut s,
        ClientMessage::SetupOutputs {
            frequency: 100.0,
            names: vec!["timestamp".into(), "actual_q".into()],
        },
    ) else {
        panic!()
    };
    assert_eq!(
        request(&mut s, ClientMessage::Start),
        ServerMessage::Started(true)
    );
    let mut last = -1.0;
    for _ in 0..5 {
        let ServerMessage::Data {
            recipe_id: id,
            payload,
        } = ServerMessage::decode(&read_packet(&mut s).unwrap()).unwrap()
        else {
            panic!()
        };
        assert_eq!(id, recipe_id);
        assert_eq!(payload.len(), 8 + 48);
        let t = f64::from_be_bytes(payload[..8].try_into().unwrap());
        assert!(t > last);
        last = t;
    }
    s.write_all(&ClientMessage::Pause.encode().unwrap())
        .unwrap();
    // Data packages may still be in flight before the pause reply.
    loop {
        match ServerMessage::decode(&read_packet(&mut s).unwrap()).unwrap() {
            ServerMessage::Data { .. } => continue,
            other => {
                assert_eq!(other, ServerMessage::Paused(true));
                break;
            }
        }
    }
}

#[test]
fn rtde_refuses_other_protocol_versions() {
    let m = mock();
    let mut s = connect(m.ports().rtde);
    assert_eq!(
        request(&mut s, ClientMessage::RequestProtocolVersion(3)),
        ServerMessage::ProtocolVersion(false)
    );
}

#[test]
fn secondary_sends_a_version_message_and_rejects_what_it_cannot_parse() {
    let m = mock();
    let mut s = connect(m.ports().secondary);
    let mut size = [0u8; 4];
    s.read_exact(&mut size).unwrap();
    let size = i32::from_be_bytes(size) as usize;
    let mut body = vec![0u8; size - 4];
    s.read_exact(&mut body).unwrap();
    assert_eq!(body[0], 20, "robot message");
    assert_eq!(body[10], 3, "version message");
    s.write_all(b"popup(\"hello\")\nmovel(p[0.5,0,0.4,0,3.1,0], a=1.2, t=2)\nmovel(p[0.5, 0.0, 0.4, 0.0, 3.1, 0.0], a=1.2, v=0.25)\n")
        .unwrap();
    let scripts = scripts_once(&m, 3);
    assert_eq!(scripts.len(), 3);
    assert!(scripts[0].rejected.is_some());
    assert!(scripts[1].rejected.is_some());
    assert!(scripts[2].rejected.is_none(), "{:?}", scripts[2]);
    assert!(m.is_moving());
    s.write_all(b"stopl(popup(\"x\"))\nstopl(2.0)\n").unwrap();
    let scripts = scripts_once(&m, 5);
    assert!(scripts[3].rejected.is_some(), "{:?}", scripts[3]);
    assert!(scripts[4].rejected.is_none(), "{:?}", scripts[4]);
    assert!(!m.is_moving(), "stopl halts the robot");
}

#[test]
fn dashboard_banner_and_unknown_commands() {
    let m = mock();
    let s = connect(m.ports().dashboard);
    let mut w = s.try_clone().unwrap();
    let mut r = BufReader::new(s);
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    assert_eq!(line, "Connected: Universal Robots Dashboard Server\n");
    w.write_all(b"robotmode\nsafetystatus\nis in remote control\nhello\nquit\n")
        .unwrap();
    let mut lines = Vec::new();
    for _ in 0..5 {
        let mut l = String::new();
        r.read_line(&mut l).unwrap();
        lines.push(l.trim_end().to_string());
    }
    assert_eq!(
        lines,
        [
            "Robotmode: RUNNING",
            "Safetystatus: NORMAL",
            "true",
            "could not understand: 'hello'",
            "Disconnected"
        ]
    );
    let mut rest = String::new();
    assert_eq!(r.read_line(&mut rest).unwrap(), 0, "closed after quit");
}

/// Sends raw bytes as one packet of `kind` and decodes the reply.
fn raw_request(s: &mut TcpStream, kind: u8, payload: &[u8]) -> ServerMessage {
    s.write_all(&encode_packet(kind, payload).unwrap()).unwrap();
    ServerMessage::decode(&read_packet(s).unwrap()).unwrap()
}

#[test]
fn rtde_takes_ur_rtde_style_lists_and_numbers_recipes_per_connection() {
    let m = mock();
    let mut a = connect(m.ports().rtde);
    assert_eq!(
        request(&mut a, ClientMessage::RequestProtocolVersion(2)),
        ServerMessage::ProtocolVersion(true)
    );
    // ur_rtde ends every name with a comma.
    let mut p = 500.0f64.to_be_bytes().to_vec();
    p.extend_from_slice(b"timestamp,actual_q,input_int_register_20,");
    assert_eq!(
        raw_request(&mut a, b'O', &p),
        ServerMessage::OutputSetup {
            recipe_id: 1,
            types: vec!["DOUBLE".into(), "VECTOR6D".into(), "INT32".into()]
        }
    );
    let setup = |s: &mut TcpStream, names: &[&str]| match raw_request(
        s,
        b'I',
        format!("{},", names.join(",")).as_bytes(),
    ) {
        ServerMessage::InputSetup { recipe_id, types } => (recipe_id, types),
        other => panic!("{other:?}"),
    };
    // Input recipes count from 1 on each connection; one client may name a field twice.
    assert_eq!(setup(&mut a, &["input_int_register_20"]).0, 1);
    let (id, types) = setup(
        &mut a,
        &[
            "input_int_register_20",
            "standard_digital_output_mask",
            "standard_digital_output",
        ],
    );
    assert_eq!(id, 2);
    assert_eq!(types, ["INT32", "UINT8", "UINT8"]);
    let mut b = connect(m.ports().rtde);
    request(&mut b, ClientMessage::RequestProtocolVersion(2));
    let (id, types) = setup(
        &mut b,
        &["input_int_register_20", "input_double_register_1", "nope"],
    );
    assert_eq!(id, 0);
    assert_eq!(types, ["IN_USE", "DOUBLE", "NOT_FOUND"]);
    assert_eq!(setup(&mut b, &["input_double_register_1"]).0, 1);
    // A's second recipe: int register 20 = 7, digital outputs 0 and 2 on.
    let mut payload = vec![2u8];
    payload.extend_from_slice(&7i32.to_be_bytes());
    payload.extend_from_slice(&[0b101, 0xff]);
    a.write_all(&encode_packet(b'U', &payload).unwrap())
        .unwrap();
    // A package for a recipe that does not exist: dropped, with a warning back.
    a.write_all(&encode_packet(b'U', &[9, 1]).unwrap()).unwrap();
    let ServerMessage::Text { level, .. } =
        ServerMessage::decode(&read_packet(&mut a).unwrap()).unwrap()
    else {
        panic!("expected a text message")
    };
    assert_eq!(level, 2);
    let io = m.io();
    assert_eq!((io.input_int[20], io.standard_outputs), (7, 0b101));
    // The stream shows the input register.
    assert_eq!(
        request(&mut a, ClientMessage::Start),
        ServerMessage::Started(true)
    );
    let ServerMessage::Data { payload, .. } =
        ServerMessage::decode(&read_packet(&mut a).unwrap()).unwrap()
    else {
        panic!()
    };
    assert_eq!(&payload[56..], &7i32.to_be_bytes());
    // Once A is gone, its fields are free.
    drop(a);
    let mut c = connect(m.ports().rtde);
    request(&mut c, ClientMessage::RequestProtocolVersion(2));
    for _ in 0..200 {
        if setup(&mut c, &["input_int_register_20"]).0 != 0 {
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("input_int_register_20 still in use after its client left");
}

#[test]
fn secondary_streams_robot_state_and_runs_programs_whole_or_not_at_all() {
    let m = mock();
    let mut s = connect(m.ports().secondary);
    let first = decode_message(&read_message(&mut s).unwrap()).unwrap();
    assert!(matches!(first, Message::Version(v) if v.major == 5 && v.source == -2));
    let Message::RobotState(subs) = decode_message(&read_message(&mut s).unwrap()).unwrap() else {
        panic!("expected robot state")
    };
    let pose = subs.iter().find_map(|p| match p {
        SubPackage::Cartesian(c) => Some(c.pose),
        _ => None,
    });
    assert_eq!(pose, Some(MockUrConfig::default().initial_pose));
    // A program the mock cannot run whole does not run in part.
    s.write_all(b"def prog():\n  popup(\"x\")\n  movel(p[0.5,0,0.4,0,3.1,0])\nend\n")
        .unwrap();
    // One move in a program runs.
    s.write_all(b"def one():\n  movel(p[0.5,0,0.4,0,3.1,0], a=1.2, v=0.25)\nend\n")
        .unwrap();
    let scripts = scripts_once(&m, 2);
    assert_eq!(scripts.len(), 2, "{scripts:?}");
    assert!(scripts[0].rejected.is_some() && scripts[0].text.starts_with("def prog"));
    assert!(scripts[1].rejected.is_none(), "{:?}", scripts[1]);
    assert!(m.is_moving());
}

/// The mock still serves a fresh client: dashboard banner and an RTDE version reply.
fn still_serving(m: &MockUrHandle) -> bool {
    let s = connect(m.ports().dashboard);
    let mut line = String::new();
    let ok = BufReader::new(s).read_line(&mut line).is_ok() && line.starts_with("Connected:");
    let mut r = connect(m.ports().rtde);
    ok && request(&mut r, ClientMessage::RequestProtocolVersion(2))
        == ServerMessage::ProtocolVersion(true)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Garbage on any port (including RTDE headers announcing huge packets) never takes the
    /// mock down, and nothing it could not parse moves the robot.
    #[test]
    fn garbage_never_breaks_the_mock(
        bytes in proptest::collection::vec(any::<u8>(), 0..2048),
        port in 0usize..3,
        big_header in any::<bool>(),
    ) {
        let m = mock();
        let ports = m.ports();
        let p = [ports.dashboard, ports.secondary, ports.rtde][port];
        let mut s = connect(p);
        if big_header {
            let _ = s.write_all(&[0xff, 0xff, b'O']);
        }
        let _ = s.write_all(&bytes);
        let _ = s.shutdown(std::net::Shutdown::Write);
        let mut sink = Vec::new();
        let _ = s.read_to_end(&mut sink);
        prop_assert!(still_serving(&m));
        for rec in m.scripts() {
            if rec.rejected.is_none() {
                prop_assert!(aod_stages::ur::urscript::parse_script_move(&rec.text).is_ok()
                    || rec.text.starts_with("stop") || rec.text.starts_with("def ")
                    || rec.text.starts_with("sec "));
            }
        }
    }
}
