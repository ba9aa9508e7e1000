//! The primary (30001) and secondary (30002) client interfaces, e-Series (5.x) layout: pure
//! encode/decode of the messages a controller sends. Nothing here does I/O but
//! [`read_message`], which frames one message from any reader with its allocation bounded.
//!
//! Every message is `i32 size` (the whole message, size field included) + `u8 type` + body,
//! big-endian. Type 20 (robot message) carries a `u64` timestamp, an `i8` source and a `u8`
//! robot-message type; the version message (robot-message type 3) is what a controller sends
//! first on every new connection. Type 16 (robot state) is a list of sub-packages, each
//! `i32 size` (its own 5-byte header included) + `u8 type` + data; a reader skips the types it
//! does not know by their size, which is how clients survive controller upgrades.

use super::wire::{ReadError, Reader};
use std::io::Read;

/// Message type: robot state (sub-packages).
pub const ROBOT_STATE: u8 = 16;
/// Message type: robot message (version, text, error codes, ...).
pub const ROBOT_MESSAGE: u8 = 20;
/// Robot-message type: version.
pub const VERSION_MESSAGE: u8 = 3;
/// The source byte of the version message a controller sends (−2).
pub const VERSION_SOURCE: i8 = -2;
/// Sub-package type: robot mode data.
pub const ROBOT_MODE_DATA: u8 = 0;
/// Sub-package type: joint data.
pub const JOINT_DATA: u8 = 1;
/// Sub-package type: cartesian info.
pub const CARTESIAN_INFO: u8 = 4;
/// Sub-package type: kinematics info (the robot's calibrated DH parameters).
pub const KINEMATICS_INFO: u8 = 5;
/// The largest message [`read_message`] accepts (real ones are a few kB).
pub const MAX_MESSAGE_LEN: usize = 1 << 16;

/// Size of the robot mode data sub-package on 5.x, header included.
pub const ROBOT_MODE_DATA_LEN: usize = 47;
/// Size of the joint data sub-package (6 joints × 41 bytes + header).
pub const JOINT_DATA_LEN: usize = 5 + 6 * 41;
/// Size of the cartesian info sub-package (pose and TCP offset + header).
pub const CARTESIAN_INFO_LEN: usize = 5 + 12 * 8;
/// Size of the kinematics info sub-package (6 checksums, 4 × 6 DH values, the calibration
/// status + header).
pub const KINEMATICS_INFO_LEN: usize = 5 + 6 * 4 + 24 * 8 + 4;

/// Why bytes are not a valid primary/secondary message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PrimaryError {
    /// The bytes end before the message or field does.
    #[error("truncated primary-interface message: {0}")]
    Truncated(String),
    /// A size field is outside what the layout allows.
    #[error("bad primary-interface size: {0}")]
    BadSize(String),
    /// A field has a value outside its domain.
    #[error("invalid primary-interface field: {0}")]
    Invalid(String),
    /// An I/O error while reading a message.
    #[error("primary interface I/O: {0}")]
    Io(String),
}

/// The version message (robot message type 3).
#[derive(Debug, Clone, PartialEq)]
pub struct VersionMessage {
    /// Controller time stamp.
    pub timestamp: u64,
    /// Message source (−2 on the controllers seen).
    pub source: i8,
    /// Project name (`URControl`).
    pub project_name: String,
    /// Major version.
    pub major: u8,
    /// Minor version.
    pub minor: u8,
    /// Bugfix version.
    pub bugfix: i32,
    /// Build number.
    pub build: i32,
    /// Build date, free text to the end of the message.
    pub build_date: String,
}

/// Robot mode data (sub-package 0), 5.x layout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotModeData {
    /// Controller time stamp.
    pub timestamp: u64,
    /// Whether a real robot is connected (false on URSim).
    pub real_robot_connected: bool,
    /// Whether the real robot is enabled.
    pub real_robot_enabled: bool,
    /// Whether the arm is powered.
    pub power_on: bool,
    /// Whether an emergency stop is active.
    pub emergency_stopped: bool,
    /// Whether a protective stop is active.
    pub protective_stopped: bool,
    /// Whether a program runs.
    pub program_running: bool,
    /// Whether the program is paused.
    pub program_paused: bool,
    /// Robot mode code (−1..=8, as RTDE's `robot_mode`).
    pub robot_mode: i8,
    /// Control mode (0 position, 1 teach, 2 force, 3 torque).
    pub control_mode: u8,
    /// Target speed fraction (the speed slider).
    pub target_speed_fraction: f64,
    /// Speed scaling.
    pub speed_scaling: f64,
    /// Target speed fraction limit.
    pub target_speed_fraction_limit: f64,
}

/// One joint of the joint data sub-package.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Joint {
    /// Actual position, rad.
    pub q_actual: f64,
    /// Target position, rad.
    pub q_target: f64,
    /// Actual velocity, rad/s.
    pub qd_actual: f64,
    /// Actual current, A.
    pub current: f32,
    /// Actual voltage, V.
    pub voltage: f32,
    /// Motor temperature, °C.
    pub motor_temperature: f32,
    /// Micro-controller temperature (deprecated, kept for the layout).
    pub micro_temperature: f32,
    /// Joint mode (253 running, 255 idle, 239 power off, ...).
    pub mode: u8,
}

/// Cartesian info (sub-package 4): the TCP pose and the TCP offset on the flange.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartesianInfo {
    /// TCP pose in the base frame (m, rotation vector).
    pub pose: [f64; 6],
    /// TCP offset (m, rotation vector).
    pub tcp_offset: [f64; 6],
}

/// Kinematics info (sub-package 5): the robot's calibrated Denavit–Hartenberg parameters, as
/// the controller reports them. UR's Client Library and ROS 2 driver compare
/// [`KinematicsInfo::hash`] with the hash of the calibration they were given
/// (`checkCalibration`; the `kinematics: hash:` of a ur_calibration file): a robot swapped or
/// recalibrated since has another.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicsInfo {
    /// Per-joint checksums of the controller's calibration.
    pub checksum: [u32; 6],
    /// DH θ offsets, rad.
    pub dh_theta: [f64; 6],
    /// DH a, m.
    pub dh_a: [f64; 6],
    /// DH d, m.
    pub dh_d: [f64; 6],
    /// DH α, rad.
    pub dh_alpha: [f64; 6],
    /// The calibration status.
    pub calibration_status: u32,
}

impl KinematicsInfo {
    /// A UR5e's nominal parameters (UR's published DH table), uncalibrated: what the mock
    /// controller reports by default.
    pub const UR5E: KinematicsInfo = KinematicsInfo {
        checksum: [0; 6],
        dh_theta: [0.0; 6],
        dh_a: [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0],
        dh_d: [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996],
        dh_alpha: [
            std::f64::consts::FRAC_PI_2,
            0.0,
            0.0,
            std::f64::consts::FRAC_PI_2,
            -std::f64::consts::FRAC_PI_2,
            0.0,
        ],
        calibration_status: 0,
    };

    /// The calibration's hash as UR's Client Library computes it (`KinematicsInfo::toHash`):
    /// `calib_` and the decimal of libstdc++'s `std::hash<std::string>` of θ, d, a and α of
    /// each joint in turn, each written as a C++ stream writes a double by default (six
    /// significant digits, `%g`). So the hash in a ur_calibration file is the hash AOD
    /// compares.
    pub fn hash(&self) -> String {
        let mut s = String::with_capacity(256);
        for i in 0..6 {
            for v in [
                self.dh_theta[i],
                self.dh_d[i],
                self.dh_a[i],
                self.dh_alpha[i],
            ] {
                s.push_str(&cpp_default_float(v));
            }
        }
        format!("calib_{}", libstdcxx_hash(s.as_bytes()))
    }
}

/// A double as a C++ output stream writes it by default: `printf("%g")`, six significant
/// digits, trailing zeros dropped, scientific below 1e-4 and from 1e6.
pub fn cpp_default_float(v: f64) -> String {
    const P: i32 = 6;
    if v.is_nan() {
        return if v.is_sign_negative() { "-nan" } else { "nan" }.into();
    }
    if v.is_infinite() {
        return if v < 0.0 { "-inf" } else { "inf" }.into();
    }
    if v == 0.0 {
        return if v.is_sign_negative() { "-0" } else { "0" }.into();
    }
    // The exponent after rounding to P significant digits decides the style, as %g does.
    let sci = format!("{:.*e}", (P - 1) as usize, v);
    let (mantissa, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
    let x: i32 = exp.parse().unwrap_or(0);
    let strip = |t: &str| -> String {
        if t.contains('.') {
            t.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            t.to_string()
        }
    };
    if (-4..P).contains(&x) {
        strip(&format!("{:.*}", (P - 1 - x) as usize, v))
    } else {
        let sign = if x < 0 { '-' } else { '+' };
        format!("{}e{sign}{:02}", strip(mantissa), x.abs())
    }
}

/// libstdc++'s `std::_Hash_bytes` on a 64-bit target (a MurmurHash2 variant), with the seed
/// `std::hash<std::string>` passes (0xc70f6907).
pub fn libstdcxx_hash(bytes: &[u8]) -> u64 {
    const MUL: u64 = (0xc6a4_a793_u64 << 32) + 0x5bd1_e995;
    let shift_mix = |v: u64| v ^ (v >> 47);
    let len = bytes.len() as u64;
    let mut hash = 0xc70f_6907_u64 ^ len.wrapping_mul(MUL);
    let mut chunks = bytes.chunks_exact(8);
    for c in &mut chunks {
        let mut w = [0u8; 8];
        w.copy_from_slice(c);
        let data = shift_mix(u64::from_le_bytes(w).wrapping_mul(MUL)).wrapping_mul(MUL);
        hash ^= data;
        hash = hash.wrapping_mul(MUL);
    }
    let tail = chunks.remainder();
    if !tail.is_empty() {
        let data = tail
            .iter()
            .rev()
            .fold(0u64, |acc, b| (acc << 8) + u64::from(*b));
        hash ^= data;
        hash = hash.wrapping_mul(MUL);
    }
    hash = shift_mix(hash).wrapping_mul(MUL);
    shift_mix(hash)
}

/// A robot-state sub-package.
#[derive(Debug, Clone, PartialEq)]
pub enum SubPackage {
    /// Type 0.
    RobotMode(RobotModeData),
    /// Type 1.
    Joints([Joint; 6]),
    /// Type 4.
    Cartesian(CartesianInfo),
    /// Type 5.
    Kinematics(KinematicsInfo),
    /// Any other type, skipped by its size.
    Other {
        /// The sub-package type.
        kind: u8,
        /// Its data (after the 5-byte header).
        data: Vec<u8>,
    },
}

/// A decoded message.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// Type 20, robot-message type 3.
    Version(VersionMessage),
    /// Type 16.
    RobotState(Vec<SubPackage>),
    /// Any other message (type and body after the type byte).
    Other {
        /// Message type.
        kind: u8,
        /// Body.
        body: Vec<u8>,
    },
}

fn frame(kind: u8, body: &[u8]) -> Result<Vec<u8>, PrimaryError> {
    let len = body.len() + 5;
    let size = i32::try_from(len)
        .map_err(|_| PrimaryError::BadSize(format!("{len} bytes do not fit the size field")))?;
    let mut out = Vec::with_capacity(len);
    out.extend_from_slice(&size.to_be_bytes());
    out.push(kind);
    out.extend_from_slice(body);
    Ok(out)
}

fn short_string(s: &str, what: &str) -> Result<u8, PrimaryError> {
    u8::try_from(s.len()).map_err(|_| PrimaryError::Invalid(format!("{what} over 255 bytes")))
}

impl VersionMessage {
    /// The whole message, size header included.
    pub fn encode(&self) -> Result<Vec<u8>, PrimaryError> {
        let mut b = Vec::with_capacity(64);
        b.extend_from_slice(&self.timestamp.to_be_bytes());
        b.extend_from_slice(&self.source.to_be_bytes());
        b.push(VERSION_MESSAGE);
        b.push(short_string(&self.project_name, "project name")?);
        b.extend_from_slice(self.project_name.as_bytes());
        b.push(self.major);
        b.push(self.minor);
        b.extend_from_slice(&self.bugfix.to_be_bytes());
        b.extend_from_slice(&self.build.to_be_bytes());
        b.extend_from_slice(self.build_date.as_bytes());
        frame(ROBOT_MESSAGE, &b)
    }
}

impl SubPackage {
    fn encode(&self, out: &mut Vec<u8>) -> Result<(), PrimaryError> {
        let start = out.len();
        out.extend_from_slice(&[0; 4]);
        match self {
            SubPackage::RobotMode(m) => {
                out.push(ROBOT_MODE_DATA);
                out.extend_from_slice(&m.timestamp.to_be_bytes());
                for b in [
                    m.real_robot_connected,
                    m.real_robot_enabled,
                    m.power_on,
                    m.emergency_stopped,
                    m.protective_stopped,
                    m.program_running,
                    m.program_paused,
                ] {
                    out.push(u8::from(b));
                }
                out.extend_from_slice(&m.robot_mode.to_be_bytes());
                out.push(m.control_mode);
                for v in [
                    m.target_speed_fraction,
                    m.speed_scaling,
                    m.target_speed_fraction_limit,
                ] {
                    out.extend_from_slice(&v.to_be_bytes());
                }
                // 5.x appends one byte "reserved for internal use".
                out.push(0);
            }
            SubPackage::Joints(joints) => {
                out.push(JOINT_DATA);
                for j in joints {
                    for v in [j.q_actual, j.q_target, j.qd_actual] {
                        out.extend_from_slice(&v.to_be_bytes());
                    }
                    for v in [
                        j.current,
                        j.voltage,
                        j.motor_temperature,
                        j.micro_temperature,
                    ] {
                        out.extend_from_slice(&v.to_be_bytes());
                    }
                    out.push(j.mode);
                }
            }
            SubPackage::Cartesian(c) => {
                out.push(CARTESIAN_INFO);
                for v in c.pose.iter().chain(&c.tcp_offset) {
                    out.extend_from_slice(&v.to_be_bytes());
                }
            }
            SubPackage::Kinematics(k) => {
                out.push(KINEMATICS_INFO);
                for c in k.checksum {
                    out.extend_from_slice(&c.to_be_bytes());
                }
                for v in k
                    .dh_theta
                    .iter()
                    .chain(&k.dh_a)
                    .chain(&k.dh_d)
                    .chain(&k.dh_alpha)
                {
                    out.extend_from_slice(&v.to_be_bytes());
                }
                out.extend_from_slice(&k.calibration_status.to_be_bytes());
            }
            SubPackage::Other { kind, data } => {
                out.push(*kind);
                out.extend_from_slice(data);
            }
        }
        let len = out.len() - start;
        let size = i32::try_from(len)
            .map_err(|_| PrimaryError::BadSize(format!("sub-package of {len} bytes")))?;
        out[start..start + 4].copy_from_slice(&size.to_be_bytes());
        Ok(())
    }
}

/// A robot-state message (type 16) with these sub-packages, size header included.
pub fn encode_robot_state(packages: &[SubPackage]) -> Result<Vec<u8>, PrimaryError> {
    let mut body = Vec::with_capacity(512);
    for p in packages {
        p.encode(&mut body)?;
    }
    frame(ROBOT_STATE, &body)
}

impl From<ReadError> for PrimaryError {
    fn from(e: ReadError) -> Self {
        match e {
            ReadError::Short { .. } => PrimaryError::Truncated(e.to_string()),
            ReadError::Trailing { .. } => PrimaryError::Invalid(e.to_string()),
        }
    }
}

/// `Ok(v != 0)`: the primary interface's booleans are one byte.
fn bool(c: &mut Reader<'_>) -> Result<bool, ReadError> {
    Ok(c.u8()? != 0)
}

fn text(bytes: &[u8], what: &str) -> Result<String, PrimaryError> {
    String::from_utf8(bytes.to_vec())
        .map_err(|_| PrimaryError::Invalid(format!("{what}: not UTF-8")))
}

fn decode_sub_package(kind: u8, data: &[u8]) -> Result<SubPackage, PrimaryError> {
    let mut c = Reader::new(data, "robot state sub-package");
    Ok(match kind {
        // Older or newer controllers may append fields: read the known prefix, skip the rest.
        ROBOT_MODE_DATA => SubPackage::RobotMode(RobotModeData {
            timestamp: c.u64()?,
            real_robot_connected: bool(&mut c)?,
            real_robot_enabled: bool(&mut c)?,
            power_on: bool(&mut c)?,
            emergency_stopped: bool(&mut c)?,
            protective_stopped: bool(&mut c)?,
            program_running: bool(&mut c)?,
            program_paused: bool(&mut c)?,
            robot_mode: c.i8()?,
            control_mode: c.u8()?,
            target_speed_fraction: c.f64()?,
            speed_scaling: c.f64()?,
            target_speed_fraction_limit: c.f64()?,
        }),
        JOINT_DATA => {
            let mut joints = [Joint::default(); 6];
            for j in &mut joints {
                *j = Joint {
                    q_actual: c.f64()?,
                    q_target: c.f64()?,
                    qd_actual: c.f64()?,
                    current: c.f32()?,
                    voltage: c.f32()?,
                    motor_temperature: c.f32()?,
                    micro_temperature: c.f32()?,
                    mode: c.u8()?,
                };
            }
            SubPackage::Joints(joints)
        }
        CARTESIAN_INFO => SubPackage::Cartesian(CartesianInfo {
            pose: c.array(Reader::f64)?,
            tcp_offset: c.array(Reader::f64)?,
        }),
        KINEMATICS_INFO => SubPackage::Kinematics(KinematicsInfo {
            checksum: c.array(Reader::u32)?,
            dh_theta: c.array(Reader::f64)?,
            dh_a: c.array(Reader::f64)?,
            dh_d: c.array(Reader::f64)?,
            dh_alpha: c.array(Reader::f64)?,
            calibration_status: c.u32()?,
        }),
        kind => SubPackage::Other {
            kind,
            data: data.to_vec(),
        },
    })
}

/// Decodes one whole message (size header included, no trailing bytes).
pub fn decode_message(bytes: &[u8]) -> Result<Message, PrimaryError> {
    let mut c = Reader::new(bytes, "message");
    let size = c.i32()?;
    if usize::try_from(size).ok() != Some(bytes.len()) {
        return Err(PrimaryError::BadSize(format!(
            "size field {size}, message of {} bytes",
            bytes.len()
        )));
    }
    let kind = c.u8()?;
    let body = c.remaining();
    match kind {
        ROBOT_STATE => {
            let mut packages = Vec::new();
            let mut rest = body;
            while !rest.is_empty() {
                let mut h = Reader::new(rest, "sub-package header");
                let len = h.i32()?;
                let sub_kind = h.u8()?;
                let len = usize::try_from(len)
                    .ok()
                    .filter(|l| (5..=rest.len()).contains(l))
                    .ok_or_else(|| {
                        PrimaryError::BadSize(format!(
                            "sub-package size {len} with {} bytes left",
                            rest.len()
                        ))
                    })?;
                packages.push(decode_sub_package(sub_kind, &rest[5..len])?);
                rest = &rest[len..];
            }
            Ok(Message::RobotState(packages))
        }
        ROBOT_MESSAGE => {
            let timestamp = c.u64()?;
            let source = c.i8()?;
            let message_type = c.u8()?;
            if message_type != VERSION_MESSAGE {
                return Ok(Message::Other {
                    kind,
                    body: body.to_vec(),
                });
            }
            let n = usize::from(c.u8()?);
            let project_name = text(c.bytes(n)?, "project name")?;
            let major = c.u8()?;
            let minor = c.u8()?;
            let bugfix = c.i32()?;
            let build = c.i32()?;
            let build_date = text(c.rest(), "build date")?;
            Ok(Message::Version(VersionMessage {
                timestamp,
                source,
                project_name,
                major,
                minor,
                bugfix,
                build,
                build_date,
            }))
        }
        kind => Ok(Message::Other {
            kind,
            body: body.to_vec(),
        }),
    }
}

/// Reads one whole message (size header included) from a stream; the allocation is bounded by
/// [`MAX_MESSAGE_LEN`].
pub fn read_message(reader: &mut impl Read) -> Result<Vec<u8>, PrimaryError> {
    let io = |e: std::io::Error| PrimaryError::Io(e.to_string());
    let mut size = [0u8; 4];
    reader.read_exact(&mut size).map_err(io)?;
    let len = i32::from_be_bytes(size);
    let len = usize::try_from(len)
        .ok()
        .filter(|l| (5..=MAX_MESSAGE_LEN).contains(l))
        .ok_or_else(|| PrimaryError::BadSize(format!("message size {len}")))?;
    let mut out = vec![0u8; len];
    out[..4].copy_from_slice(&size);
    reader.read_exact(&mut out[4..]).map_err(io)?;
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn state() -> Vec<SubPackage> {
        let joint = Joint {
            q_actual: 0.5,
            q_target: 0.5,
            qd_actual: 0.0,
            current: 0.25,
            voltage: 48.0,
            motor_temperature: 30.0,
            micro_temperature: 0.0,
            mode: 253,
        };
        vec![
            SubPackage::RobotMode(RobotModeData {
                timestamp: 123_456,
                real_robot_connected: true,
                real_robot_enabled: true,
                power_on: true,
                emergency_stopped: false,
                protective_stopped: true,
                program_running: false,
                program_paused: false,
                robot_mode: 7,
                control_mode: 0,
                target_speed_fraction: 1.0,
                speed_scaling: 1.0,
                target_speed_fraction_limit: 1.0,
            }),
            SubPackage::Joints([joint; 6]),
            SubPackage::Other {
                kind: 3,
                data: vec![1, 2, 3],
            },
            SubPackage::Cartesian(CartesianInfo {
                pose: [0.5, 0.0, 0.45, 0.0, 3.0, 0.0],
                tcp_offset: [0.0; 6],
            }),
        ]
    }

    #[test]
    fn kinematics_info_has_its_documented_size_and_round_trips() {
        let mut k = KinematicsInfo::UR5E;
        k.checksum = [1, 2, 3, 4, 5, u32::MAX];
        k.calibration_status = 2;
        let bytes = encode_robot_state(&[SubPackage::Kinematics(k)]).unwrap();
        assert_eq!(bytes.len(), 5 + KINEMATICS_INFO_LEN);
        assert_eq!(bytes[9], KINEMATICS_INFO);
        assert_eq!(
            decode_message(&bytes).unwrap(),
            Message::RobotState(vec![SubPackage::Kinematics(k)])
        );
    }

    #[test]
    fn a_truncated_kinematics_info_is_an_error() {
        let bytes = encode_robot_state(&[SubPackage::Kinematics(KinematicsInfo::UR5E)]).unwrap();
        let mut cut = bytes[..bytes.len() - 8].to_vec();
        let n = cut.len() as i32;
        cut[..4].copy_from_slice(&n.to_be_bytes());
        cut[5..9].copy_from_slice(&(n - 5).to_be_bytes());
        assert!(matches!(
            decode_message(&cut),
            Err(PrimaryError::Truncated(_))
        ));
    }

    /// Golden values from g++ 12 and libstdc++ (tests/third_party/ur_calibration_hash.cpp
    /// checks more in the end-to-end tests): a C++ stream's default double formatting.
    #[test]
    fn doubles_are_written_as_a_cxx_stream_writes_them() {
        let cases = [
            (std::f64::consts::FRAC_PI_2, "1.5708"),
            (-0.425, "-0.425"),
            (0.1625, "0.1625"),
            (0.0, "0"),
            (1e-5, "1e-05"),
            (123_456.7, "123457"),
            (1_234_567.0, "1.23457e+06"),
            (0.0001, "0.0001"),
            (0.000_123_456_78, "0.000123457"),
            (-2.345_678_91, "-2.34568"),
            (999_999.5, "1e+06"),
            (0.5, "0.5"),
            (1e300, "1e+300"),
            (2.5e-300, "2.5e-300"),
        ];
        for (v, want) in cases {
            assert_eq!(cpp_default_float(v), want, "{v}");
        }
    }

    /// The hash of UR's own example calibration for a nominal UR5e (g++ 12: the same).
    #[test]
    fn a_nominal_ur5e_hashes_as_urs_client_library_hashes_it() {
        assert_eq!(KinematicsInfo::UR5E.hash(), "calib_12788084448423163542");
        let mut moved = KinematicsInfo::UR5E;
        moved.dh_theta[0] = 0.001;
        assert_eq!(moved.hash(), "calib_8348896260172432921");
    }

    #[test]
    fn robot_state_layout_and_round_trip() {
        let bytes = encode_robot_state(&state()).unwrap();
        // Header, then sub-packages of the documented sizes.
        assert_eq!(bytes[4], ROBOT_STATE);
        assert_eq!(
            bytes.len(),
            5 + ROBOT_MODE_DATA_LEN + JOINT_DATA_LEN + (5 + 3) + CARTESIAN_INFO_LEN
        );
        assert_eq!(&bytes[5..9], &(ROBOT_MODE_DATA_LEN as i32).to_be_bytes());
        assert_eq!(bytes[9], ROBOT_MODE_DATA);
        // robot mode byte: after size, type, timestamp and 7 bools.
        assert_eq!(bytes[5 + 5 + 8 + 7], 7);
        // The TCP x of cartesian info: the last sub-package's first double.
        let cart = bytes.len() - CARTESIAN_INFO_LEN;
        assert_eq!(bytes[cart + 4], CARTESIAN_INFO);
        assert_eq!(&bytes[cart + 5..cart + 13], &0.5f64.to_be_bytes());
        assert_eq!(
            decode_message(&bytes).unwrap(),
            Message::RobotState(state())
        );
    }

    #[test]
    fn version_message_round_trips() {
        let v = VersionMessage {
            timestamp: 7,
            source: VERSION_SOURCE,
            project_name: "URControl".into(),
            major: 5,
            minor: 11,
            bugfix: 1,
            build: 108318,
            build_date: "06-12-2021, 11:45:25".into(),
        };
        let bytes = v.encode().unwrap();
        assert_eq!(bytes[4], ROBOT_MESSAGE);
        assert_eq!(bytes[13] as i8, -2);
        assert_eq!(bytes[14], VERSION_MESSAGE);
        assert_eq!(decode_message(&bytes).unwrap(), Message::Version(v.clone()));
        let mut r = bytes.as_slice();
        assert_eq!(read_message(&mut r).unwrap(), bytes);
    }

    #[test]
    fn bad_sizes_are_errors() {
        let mut bytes = encode_robot_state(&state()).unwrap();
        assert!(decode_message(&bytes[..bytes.len() - 1]).is_err());
        // A sub-package claiming more than there is.
        bytes[5..9].copy_from_slice(&10_000i32.to_be_bytes());
        assert!(decode_message(&bytes).is_err());
        let mut r: &[u8] = &[0x7f, 0, 0, 0, 16];
        assert!(read_message(&mut r).is_err());
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = decode_message(&bytes);
            let mut r = bytes.as_slice();
            if let Ok(m) = read_message(&mut r) {
                prop_assert!(m.len() <= bytes.len());
                let _ = decode_message(&m);
            }
        }
    }
}
