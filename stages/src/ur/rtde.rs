//! RTDE (Real-Time Data Exchange, TCP 30004), protocol version 2: pure encode/decode.
//!
//! Every packet is `u16 size` (the whole packet, header included) + `u8 type` + payload, all
//! big-endian. Nothing here does I/O: [`read_packet`] frames a packet from any reader with the
//! size bounded by the header, and the encode/decode functions are plain functions on bytes,
//! so they can be benchmarked and property-tested. Both directions are here: the client's
//! requests (the mock controller decodes them) and the controller's replies.

use super::wire::{ReadError, Reader};
use std::io::Read;

/// Size of the packet header: `u16 size` + `u8 type`.
pub const HEADER_LEN: usize = 3;
/// The largest packet the size field can describe.
pub const MAX_PACKET_LEN: usize = u16::MAX as usize;
/// The most variables a recipe may name (bounds the recipe and the decoder).
pub const MAX_RECIPE_VARIABLES: usize = 128;
/// The longest variable name accepted.
pub const MAX_NAME_LEN: usize = 64;
/// The RTDE protocol version this implementation speaks.
pub const PROTOCOL_VERSION: u16 = 2;
/// The highest output frequency of an e-Series controller, Hz.
pub const MAX_FREQUENCY_HZ: f64 = 500.0;

/// Packet type `V`: request protocol version.
pub const REQUEST_PROTOCOL_VERSION: u8 = b'V';
/// Packet type `v`: get URControl version.
pub const GET_URCONTROL_VERSION: u8 = b'v';
/// Packet type `M`: text message.
pub const TEXT_MESSAGE: u8 = b'M';
/// Packet type `U`: data package.
pub const DATA_PACKAGE: u8 = b'U';
/// Packet type `O`: control package setup outputs.
pub const SETUP_OUTPUTS: u8 = b'O';
/// Packet type `I`: control package setup inputs.
pub const SETUP_INPUTS: u8 = b'I';
/// Packet type `S`: control package start.
pub const START: u8 = b'S';
/// Packet type `P`: control package pause.
pub const PAUSE: u8 = b'P';

/// Why bytes are not a valid RTDE packet.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RtdeError {
    /// The input ended before the packet or field did.
    #[error("truncated RTDE packet: {0}")]
    Truncated(String),
    /// The size field is below the header size.
    #[error("RTDE packet size {0} is below the 3-byte header")]
    BadSize(usize),
    /// The payload would not fit the 16-bit size field.
    #[error("RTDE packet of {0} bytes does not fit the u16 size field")]
    TooLarge(usize),
    /// A packet of an unexpected or unknown type.
    #[error("unexpected RTDE packet type {0:?} ({1})")]
    UnexpectedType(char, String),
    /// A field has a value outside its domain.
    #[error("invalid RTDE field: {0}")]
    Invalid(String),
    /// An I/O error while reading a packet.
    #[error("RTDE I/O: {0}")]
    Io(String),
}

/// One framed packet: type and payload (without the header).
#[derive(Debug, Clone, PartialEq)]
pub struct Packet {
    /// The packet type byte.
    pub kind: u8,
    /// The payload.
    pub payload: Vec<u8>,
}

/// An RTDE variable type, as the controller names it in a recipe reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RtdeType {
    /// `DOUBLE`: f64.
    Double,
    /// `VECTOR6D`: 6 × f64.
    Vector6D,
    /// `VECTOR3D`: 3 × f64.
    Vector3D,
    /// `INT32`.
    Int32,
    /// `UINT32`.
    Uint32,
    /// `UINT64`.
    Uint64,
    /// `UINT8`.
    Uint8,
    /// `BOOL` (one byte).
    Bool,
    /// `VECTOR6INT32`: 6 × i32.
    Vector6Int32,
    /// `VECTOR6UINT32`: 6 × u32.
    Vector6Uint32,
}

impl RtdeType {
    /// Every type, for tests and lookups.
    pub const ALL: [RtdeType; 10] = [
        RtdeType::Double,
        RtdeType::Vector6D,
        RtdeType::Vector3D,
        RtdeType::Int32,
        RtdeType::Uint32,
        RtdeType::Uint64,
        RtdeType::Uint8,
        RtdeType::Bool,
        RtdeType::Vector6Int32,
        RtdeType::Vector6Uint32,
    ];

    /// The controller's name for the type.
    pub fn name(self) -> &'static str {
        match self {
            RtdeType::Double => "DOUBLE",
            RtdeType::Vector6D => "VECTOR6D",
            RtdeType::Vector3D => "VECTOR3D",
            RtdeType::Int32 => "INT32",
            RtdeType::Uint32 => "UINT32",
            RtdeType::Uint64 => "UINT64",
            RtdeType::Uint8 => "UINT8",
            RtdeType::Bool => "BOOL",
            RtdeType::Vector6Int32 => "VECTOR6INT32",
            RtdeType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// The type with the controller's name, or `None`.
    pub fn from_name(name: &str) -> Option<Self> {
        RtdeType::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Encoded size in bytes.
    pub fn size(self) -> usize {
        match self {
            RtdeType::Double | RtdeType::Uint64 => 8,
            RtdeType::Vector6D => 48,
            RtdeType::Vector3D | RtdeType::Vector6Int32 | RtdeType::Vector6Uint32 => 24,
            RtdeType::Int32 | RtdeType::Uint32 => 4,
            RtdeType::Uint8 | RtdeType::Bool => 1,
        }
    }
}

/// One value of a data package.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// `DOUBLE`.
    Double(f64),
    /// `VECTOR6D`.
    Vector6D([f64; 6]),
    /// `VECTOR3D`.
    Vector3D([f64; 3]),
    /// `INT32`.
    Int32(i32),
    /// `UINT32`.
    Uint32(u32),
    /// `UINT64`.
    Uint64(u64),
    /// `UINT8`.
    Uint8(u8),
    /// `BOOL`.
    Bool(bool),
    /// `VECTOR6INT32`.
    Vector6Int32([i32; 6]),
    /// `VECTOR6UINT32`.
    Vector6Uint32([u32; 6]),
}

impl Value {
    /// The value's type.
    pub fn rtde_type(&self) -> RtdeType {
        match self {
            Value::Double(_) => RtdeType::Double,
            Value::Vector6D(_) => RtdeType::Vector6D,
            Value::Vector3D(_) => RtdeType::Vector3D,
            Value::Int32(_) => RtdeType::Int32,
            Value::Uint32(_) => RtdeType::Uint32,
            Value::Uint64(_) => RtdeType::Uint64,
            Value::Uint8(_) => RtdeType::Uint8,
            Value::Bool(_) => RtdeType::Bool,
            Value::Vector6Int32(_) => RtdeType::Vector6Int32,
            Value::Vector6Uint32(_) => RtdeType::Vector6Uint32,
        }
    }

    /// The value as an f64, where it is a scalar number.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Double(v) => Some(v),
            Value::Int32(v) => Some(f64::from(v)),
            Value::Uint32(v) => Some(f64::from(v)),
            Value::Uint64(v) => Some(v as f64),
            Value::Uint8(v) => Some(f64::from(v)),
            Value::Bool(v) => Some(f64::from(u8::from(v))),
            _ => None,
        }
    }

    /// The value as an i64, where it is an integer.
    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            Value::Int32(v) => Some(i64::from(v)),
            Value::Uint32(v) => Some(i64::from(v)),
            Value::Uint64(v) => i64::try_from(v).ok(),
            Value::Uint8(v) => Some(i64::from(v)),
            Value::Bool(v) => Some(i64::from(v)),
            _ => None,
        }
    }

    /// The value as six f64s, where it is a `VECTOR6D`.
    pub fn as_vector6(&self) -> Option<[f64; 6]> {
        match *self {
            Value::Vector6D(v) => Some(v),
            _ => None,
        }
    }

    fn encode(&self, out: &mut Vec<u8>) {
        match *self {
            Value::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Vector6D(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector3D(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint8(v) => out.push(v),
            Value::Bool(v) => out.push(u8::from(v)),
            Value::Vector6Int32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Uint32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }
}

impl From<ReadError> for RtdeError {
    fn from(e: ReadError) -> Self {
        match e {
            ReadError::Short { .. } => RtdeError::Truncated(e.to_string()),
            ReadError::Trailing { .. } => RtdeError::Invalid(e.to_string()),
        }
    }
}

/// Decodes the payload of `packet` (named `what` in errors) with `fields`, which reads the
/// fields of its type, or says `None` for a type this side does not take (`not`); no byte
/// may be left over.
fn decode_with<T>(
    packet: &Packet,
    what: &'static str,
    not: &str,
    fields: impl FnOnce(&mut Reader<'_>) -> Result<Option<T>, RtdeError>,
) -> Result<T, RtdeError> {
    let mut c = Reader::new(&packet.payload, what);
    let msg = fields(&mut c)?
        .ok_or_else(|| RtdeError::UnexpectedType(char::from(packet.kind), not.into()))?;
    c.finish()?;
    Ok(msg)
}

/// The next value of type `t`.
fn value(c: &mut Reader<'_>, t: RtdeType) -> Result<Value, RtdeError> {
    Ok(match t {
        RtdeType::Double => Value::Double(c.f64()?),
        RtdeType::Vector6D => Value::Vector6D(c.array(Reader::f64)?),
        RtdeType::Vector3D => Value::Vector3D(c.array(Reader::f64)?),
        RtdeType::Int32 => Value::Int32(c.i32()?),
        RtdeType::Uint32 => Value::Uint32(c.u32()?),
        RtdeType::Uint64 => Value::Uint64(c.u64()?),
        RtdeType::Uint8 => Value::Uint8(c.u8()?),
        RtdeType::Bool => match c.u8()? {
            0 => Value::Bool(false),
            1 => Value::Bool(true),
            b => return Err(RtdeError::Invalid(format!("BOOL byte {b}"))),
        },
        RtdeType::Vector6Int32 => Value::Vector6Int32(c.array(Reader::i32)?),
        RtdeType::Vector6Uint32 => Value::Vector6Uint32(c.array(Reader::u32)?),
    })
}

/// Frames `payload` as a packet of type `kind`.
pub fn encode_packet(kind: u8, payload: &[u8]) -> Result<Vec<u8>, RtdeError> {
    let len = payload.len() + HEADER_LEN;
    let size = u16::try_from(len).map_err(|_| RtdeError::TooLarge(len))?;
    let mut out = Vec::with_capacity(len);
    out.extend_from_slice(&size.to_be_bytes());
    out.push(kind);
    out.extend_from_slice(payload);
    Ok(out)
}

/// Splits one packet off the front of `buf`: `Ok(None)` when `buf` does not yet hold a whole
/// packet, else the packet and the number of bytes it took.
pub fn split_packet(buf: &[u8]) -> Result<Option<(Packet, usize)>, RtdeError> {
    if buf.len() < HEADER_LEN {
        return Ok(None);
    }
    let size = usize::from(u16::from_be_bytes([buf[0], buf[1]]));
    if size < HEADER_LEN {
        return Err(RtdeError::BadSize(size));
    }
    if buf.len() < size {
        return Ok(None);
    }
    Ok(Some((
        Packet {
            kind: buf[2],
            payload: buf[HEADER_LEN..size].to_vec(),
        },
        size,
    )))
}

/// Decodes exactly one packet from `buf` (no trailing bytes).
pub fn decode_packet(buf: &[u8]) -> Result<Packet, RtdeError> {
    match split_packet(buf)? {
        Some((p, n)) if n == buf.len() => Ok(p),
        Some((_, n)) => Err(RtdeError::Invalid(format!(
            "{} bytes after a {n}-byte packet",
            buf.len() - n
        ))),
        None => Err(RtdeError::Truncated(format!(
            "{} bytes do not hold a packet",
            buf.len()
        ))),
    }
}

fn io(e: std::io::Error) -> RtdeError {
    match e.kind() {
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => {
            RtdeError::Io("no reply in time".into())
        }
        std::io::ErrorKind::UnexpectedEof => RtdeError::Io("connection closed".into()),
        _ => RtdeError::Io(e.to_string()),
    }
}

/// Reads one packet from a stream. The allocation is bounded by the 16-bit size field.
pub fn read_packet(reader: &mut impl Read) -> Result<Packet, RtdeError> {
    let mut header = [0u8; HEADER_LEN];
    reader.read_exact(&mut header).map_err(io)?;
    let size = usize::from(u16::from_be_bytes([header[0], header[1]]));
    if size < HEADER_LEN {
        return Err(RtdeError::BadSize(size));
    }
    let mut payload = vec![0u8; size - HEADER_LEN];
    reader.read_exact(&mut payload).map_err(io)?;
    Ok(Packet {
        kind: header[2],
        payload,
    })
}

/// A request from a client to the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientMessage {
    /// `V`: the protocol version the client wants.
    RequestProtocolVersion(u16),
    /// `v`: the controller's version.
    GetControllerVersion,
    /// `O`: output recipe at a frequency (Hz), variable names.
    SetupOutputs {
        /// Output frequency, Hz.
        frequency: f64,
        /// Variable names in recipe order.
        names: Vec<String>,
    },
    /// `I`: input recipe, variable names.
    SetupInputs {
        /// Variable names in recipe order.
        names: Vec<String>,
    },
    /// `S`: start the output stream.
    Start,
    /// `P`: pause the output stream.
    Pause,
    /// `U`: an input data package (recipe id, raw fields).
    Data {
        /// Input recipe id.
        recipe_id: u8,
        /// The encoded fields.
        payload: Vec<u8>,
    },
}

/// A reply or stream packet from the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum ServerMessage {
    /// `V`: whether the requested protocol version is accepted.
    ProtocolVersion(bool),
    /// `v`: the controller's version.
    ControllerVersion {
        /// Major version.
        major: u32,
        /// Minor version.
        minor: u32,
        /// Bugfix version.
        bugfix: u32,
        /// Build number.
        build: u32,
    },
    /// `O`: the output recipe: id (0 on failure) and one type name per variable
    /// (`NOT_FOUND` for unknown names).
    OutputSetup {
        /// Recipe id.
        recipe_id: u8,
        /// Type names as sent.
        types: Vec<String>,
    },
    /// `I`: the input recipe: id and type names (`NOT_FOUND`, `IN_USE`).
    InputSetup {
        /// Recipe id.
        recipe_id: u8,
        /// Type names as sent.
        types: Vec<String>,
    },
    /// `S`: whether the stream started.
    Started(bool),
    /// `P`: whether the stream paused.
    Paused(bool),
    /// `U`: a data package (recipe id, raw fields; decode with [`decode_data`]).
    Data {
        /// Output recipe id.
        recipe_id: u8,
        /// The encoded fields.
        payload: Vec<u8>,
    },
    /// `M`: a text message.
    Text {
        /// The message.
        message: String,
        /// Its source.
        source: String,
        /// Warning level (0 exception, 1 error, 2 warning, 3 info).
        level: u8,
    },
}

fn utf8(bytes: &[u8], what: &str) -> Result<String, RtdeError> {
    String::from_utf8(bytes.to_vec()).map_err(|_| RtdeError::Invalid(format!("{what}: not UTF-8")))
}

/// Splits a comma-separated name list as a controller reads it. A list may end in a comma
/// (ur_rtde always sends `a,b,`, and real controllers accept it): that one trailing empty name is
/// a terminator and is dropped. Any other empty name stays (the controller answers `NOT_FOUND`
/// for it); nothing is refused here but an empty or oversized list.
fn split_names(bytes: &[u8], what: &str) -> Result<Vec<String>, RtdeError> {
    let text = utf8(bytes, what)?;
    let body = text.strip_suffix(',').unwrap_or(&text);
    if body.is_empty() {
        return Err(RtdeError::Invalid(format!("{what}: empty list")));
    }
    let names: Vec<String> = body.split(',').map(str::to_owned).collect();
    if names.len() > MAX_RECIPE_VARIABLES {
        return Err(RtdeError::Invalid(format!(
            "{what}: {} variables, at most {MAX_RECIPE_VARIABLES}",
            names.len()
        )));
    }
    Ok(names)
}

fn join_names(names: &[String], what: &str) -> Result<Vec<u8>, RtdeError> {
    if names.is_empty() || names.len() > MAX_RECIPE_VARIABLES {
        return Err(RtdeError::Invalid(format!(
            "{what}: {} variables (1..={MAX_RECIPE_VARIABLES})",
            names.len()
        )));
    }
    if let Some(bad) = names
        .iter()
        .find(|n| n.is_empty() || n.len() > MAX_NAME_LEN || n.contains(','))
    {
        return Err(RtdeError::Invalid(format!("{what}: bad name {bad:?}")));
    }
    Ok(names.join(",").into_bytes())
}

impl ClientMessage {
    /// The framed packet.
    pub fn encode(&self) -> Result<Vec<u8>, RtdeError> {
        match self {
            ClientMessage::RequestProtocolVersion(v) => {
                encode_packet(REQUEST_PROTOCOL_VERSION, &v.to_be_bytes())
            }
            ClientMessage::GetControllerVersion => encode_packet(GET_URCONTROL_VERSION, &[]),
            ClientMessage::SetupOutputs { frequency, names } => {
                let mut p = frequency.to_be_bytes().to_vec();
                p.extend(join_names(names, "output recipe")?);
                encode_packet(SETUP_OUTPUTS, &p)
            }
            ClientMessage::SetupInputs { names } => {
                encode_packet(SETUP_INPUTS, &join_names(names, "input recipe")?)
            }
            ClientMessage::Start => encode_packet(START, &[]),
            ClientMessage::Pause => encode_packet(PAUSE, &[]),
            ClientMessage::Data { recipe_id, payload } => {
                let mut p = vec![*recipe_id];
                p.extend_from_slice(payload);
                encode_packet(DATA_PACKAGE, &p)
            }
        }
    }

    /// Decodes a packet a client sent (what the controller reads).
    pub fn decode(packet: &Packet) -> Result<Self, RtdeError> {
        decode_with(packet, "client packet", "not a client request", |c| {
            Ok(Some(match packet.kind {
                REQUEST_PROTOCOL_VERSION => ClientMessage::RequestProtocolVersion(c.u16()?),
                GET_URCONTROL_VERSION => ClientMessage::GetControllerVersion,
                SETUP_OUTPUTS => {
                    let frequency = c.f64()?;
                    let names = split_names(c.rest(), "output recipe")?;
                    ClientMessage::SetupOutputs { frequency, names }
                }
                SETUP_INPUTS => ClientMessage::SetupInputs {
                    names: split_names(c.rest(), "input recipe")?,
                },
                START => ClientMessage::Start,
                PAUSE => ClientMessage::Pause,
                DATA_PACKAGE => ClientMessage::Data {
                    recipe_id: c.u8()?,
                    payload: c.rest().to_vec(),
                },
                _ => return Ok(None),
            }))
        })
    }
}

impl ServerMessage {
    /// The framed packet.
    pub fn encode(&self) -> Result<Vec<u8>, RtdeError> {
        match self {
            ServerMessage::ProtocolVersion(ok) => {
                encode_packet(REQUEST_PROTOCOL_VERSION, &[u8::from(*ok)])
            }
            ServerMessage::ControllerVersion {
                major,
                minor,
                bugfix,
                build,
            } => {
                let mut p = Vec::with_capacity(16);
                for v in [major, minor, bugfix, build] {
                    p.extend_from_slice(&v.to_be_bytes());
                }
                encode_packet(GET_URCONTROL_VERSION, &p)
            }
            ServerMessage::OutputSetup { recipe_id, types }
            | ServerMessage::InputSetup { recipe_id, types } => {
                let kind = if matches!(self, ServerMessage::OutputSetup { .. }) {
                    SETUP_OUTPUTS
                } else {
                    SETUP_INPUTS
                };
                let mut p = vec![*recipe_id];
                p.extend(join_names(types, "recipe types")?);
                encode_packet(kind, &p)
            }
            ServerMessage::Started(ok) => encode_packet(START, &[u8::from(*ok)]),
            ServerMessage::Paused(ok) => encode_packet(PAUSE, &[u8::from(*ok)]),
            ServerMessage::Data { recipe_id, payload } => {
                let mut p = Vec::with_capacity(payload.len() + 1);
                p.push(*recipe_id);
                p.extend_from_slice(payload);
                encode_packet(DATA_PACKAGE, &p)
            }
            ServerMessage::Text {
                message,
                source,
                level,
            } => {
                let short = |s: &str, what: &str| {
                    u8::try_from(s.len())
                        .map_err(|_| RtdeError::Invalid(format!("{what} longer than 255 bytes")))
                };
                let mut p = vec![short(message, "text message")?];
                p.extend_from_slice(message.as_bytes());
                p.push(short(source, "text source")?);
                p.extend_from_slice(source.as_bytes());
                p.push(*level);
                encode_packet(TEXT_MESSAGE, &p)
            }
        }
    }

    /// Decodes a packet the controller sent (what the client reads).
    pub fn decode(packet: &Packet) -> Result<Self, RtdeError> {
        decode_with(
            packet,
            "controller packet",
            "not a controller packet",
            |c| {
                Ok(Some(match packet.kind {
                    REQUEST_PROTOCOL_VERSION => ServerMessage::ProtocolVersion(c.u8()? != 0),
                    GET_URCONTROL_VERSION => ServerMessage::ControllerVersion {
                        major: c.u32()?,
                        minor: c.u32()?,
                        bugfix: c.u32()?,
                        build: c.u32()?,
                    },
                    SETUP_OUTPUTS | SETUP_INPUTS => {
                        let recipe_id = c.u8()?;
                        let types = split_names(c.rest(), "recipe types")?;
                        if packet.kind == SETUP_OUTPUTS {
                            ServerMessage::OutputSetup { recipe_id, types }
                        } else {
                            ServerMessage::InputSetup { recipe_id, types }
                        }
                    }
                    START => ServerMessage::Started(c.u8()? != 0),
                    PAUSE => ServerMessage::Paused(c.u8()? != 0),
                    DATA_PACKAGE => ServerMessage::Data {
                        recipe_id: c.u8()?,
                        payload: c.rest().to_vec(),
                    },
                    TEXT_MESSAGE => {
                        let n = usize::from(c.u8()?);
                        let message = utf8(c.bytes(n)?, "text message")?;
                        let n = usize::from(c.u8()?);
                        let source = utf8(c.bytes(n)?, "text source")?;
                        let level = c.u8()?;
                        ServerMessage::Text {
                            message,
                            source,
                            level,
                        }
                    }
                    _ => return Ok(None),
                }))
            },
        )
    }
}

/// Parses the type names of a recipe reply: `Err` names the first variable the controller
/// did not know (`NOT_FOUND`, `IN_USE`, or any other unknown type).
pub fn parse_recipe_types(names: &[String], types: &[String]) -> Result<Vec<RtdeType>, RtdeError> {
    if names.len() != types.len() {
        return Err(RtdeError::Invalid(format!(
            "recipe of {} variables answered with {} types",
            names.len(),
            types.len()
        )));
    }
    names
        .iter()
        .zip(types)
        .map(|(n, t)| {
            RtdeType::from_name(t)
                .ok_or_else(|| RtdeError::Invalid(format!("variable {n:?}: controller says {t}")))
        })
        .collect()
}

/// Encodes the fields of a data package (without recipe id).
pub fn encode_data(values: &[Value]) -> Vec<u8> {
    let mut out = Vec::with_capacity(values.iter().map(|v| v.rtde_type().size()).sum());
    values.iter().for_each(|v| v.encode(&mut out));
    out
}

/// Decodes the fields of a data package by the recipe's types; the payload must match exactly.
pub fn decode_data(payload: &[u8], types: &[RtdeType]) -> Result<Vec<Value>, RtdeError> {
    let expected: usize = types.iter().map(|t| t.size()).sum();
    if payload.len() != expected {
        return Err(RtdeError::Invalid(format!(
            "data package of {} bytes, the recipe needs {expected}",
            payload.len()
        )));
    }
    let mut c = Reader::new(payload, "data package");
    let values = types
        .iter()
        .map(|t| value(&mut c, *t))
        .collect::<Result<Vec<_>, _>>()?;
    c.finish()?;
    Ok(values)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_protocol_version_request_is_its_documented_bytes() {
        let bytes = ClientMessage::RequestProtocolVersion(2).encode().unwrap();
        assert_eq!(bytes, vec![0, 5, b'V', 0, 2]);
    }

    #[test]
    fn a_protocol_version_reply_is_its_documented_bytes() {
        let bytes = ServerMessage::ProtocolVersion(true).encode().unwrap();
        assert_eq!(bytes, vec![0, 4, b'V', 1]);
    }

    fn setup_outputs() -> ClientMessage {
        ClientMessage::SetupOutputs {
            frequency: 125.0,
            names: vec!["timestamp".into(), "actual_TCP_pose".into()],
        }
    }

    #[test]
    fn a_trailing_comma_ends_the_list_and_other_empty_names_stay() {
        let decode = |list: &[u8]| {
            let mut p = 500.0f64.to_be_bytes().to_vec();
            p.extend_from_slice(list);
            let packet = decode_packet(&encode_packet(SETUP_OUTPUTS, &p).unwrap()).unwrap();
            ClientMessage::decode(&packet).map(|m| match m {
                ClientMessage::SetupOutputs { names, .. } => names,
                other => panic!("{other:?}"),
            })
        };
        // What ur_rtde sends: every name followed by a comma.
        assert_eq!(
            decode(b"timestamp,actual_q,").unwrap(),
            ["timestamp", "actual_q"]
        );
        assert_eq!(decode(b"timestamp").unwrap(), ["timestamp"]);
        assert_eq!(decode(b"a,,b").unwrap(), ["a", "", "b"]);
        assert_eq!(decode(b"a,,").unwrap(), ["a", ""]);
        assert!(decode(b",").is_err());
        assert!(decode(b"").is_err());
    }

    #[test]
    fn setup_outputs_carry_the_frequency_then_the_comma_separated_names() {
        let bytes = setup_outputs().encode().unwrap();
        assert_eq!(&bytes[3..11], &125.0f64.to_be_bytes());
        assert_eq!(&bytes[11..], b"timestamp,actual_TCP_pose");
    }

    #[test]
    fn setup_outputs_round_trip() {
        let bytes = setup_outputs().encode().unwrap();
        let back = ClientMessage::decode(&decode_packet(&bytes).unwrap()).unwrap();
        assert_eq!(back, setup_outputs());
    }

    #[test]
    fn a_recipe_reply_with_not_found_is_refused_naming_the_field() {
        let names = vec!["timestamp".to_string(), "bogus".to_string()];
        let types = vec!["DOUBLE".to_string(), "NOT_FOUND".to_string()];
        let err = parse_recipe_types(&names, &types).unwrap_err();
        assert!(err.to_string().contains("bogus"), "{err}");
    }

    #[test]
    fn a_recipe_reply_gives_the_types_of_the_fields() {
        let ok = parse_recipe_types(&["timestamp".to_string()], &["DOUBLE".to_string()]).unwrap();
        assert_eq!(ok, vec![RtdeType::Double]);
    }

    /// One value of each type.
    fn every_type() -> Vec<Value> {
        vec![
            Value::Double(1.5),
            Value::Vector6D([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
            Value::Vector3D([-1.0, 0.0, 1.0]),
            Value::Int32(-3),
            Value::Uint32(7),
            Value::Uint64(u64::MAX),
            Value::Uint8(9),
            Value::Bool(true),
            Value::Vector6Int32([1, -2, 3, -4, 5, -6]),
            Value::Vector6Uint32([1, 2, 3, 4, 5, 6]),
        ]
    }

    #[test]
    fn data_of_every_type_round_trips() {
        let values = every_type();
        let types: Vec<_> = values.iter().map(Value::rtde_type).collect();
        assert_eq!(decode_data(&encode_data(&values), &types).unwrap(), values);
    }

    #[test]
    fn data_short_of_its_types_is_an_error() {
        let values = every_type();
        let types: Vec<_> = values.iter().map(Value::rtde_type).collect();
        let bytes = encode_data(&values);
        assert!(decode_data(&bytes[..bytes.len() - 1], &types).is_err());
    }

    #[test]
    fn an_oversized_packet_is_refused() {
        assert!(matches!(
            encode_packet(b'U', &vec![0; MAX_PACKET_LEN]),
            Err(RtdeError::TooLarge(_))
        ));
    }

    #[test]
    fn a_packet_size_below_its_header_is_refused() {
        assert!(matches!(
            split_packet(&[0, 2, b'U']),
            Err(RtdeError::BadSize(2))
        ));
    }

    #[test]
    fn text_message_round_trip() {
        let m = ServerMessage::Text {
            message: "hello".into(),
            source: "RTDE".into(),
            level: 3,
        };
        let back = ServerMessage::decode(&decode_packet(&m.encode().unwrap()).unwrap()).unwrap();
        assert_eq!(back, m);
    }

    fn arb_type() -> impl Strategy<Value = RtdeType> {
        (0usize..RtdeType::ALL.len()).prop_map(|i| RtdeType::ALL[i])
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            if let Ok(Some((p, n))) = split_packet(&bytes) {
                prop_assert!(n <= bytes.len() && n >= HEADER_LEN);
                let _ = ClientMessage::decode(&p);
                let _ = ServerMessage::decode(&p);
            }
            let _ = decode_packet(&bytes);
            let mut r = bytes.as_slice();
            if let Ok(p) = read_packet(&mut r) {
                prop_assert!(p.payload.len() + HEADER_LEN <= bytes.len());
            }
        }

        #[test]
        fn arbitrary_payloads_never_panic(
            kind in any::<u8>(), payload in proptest::collection::vec(any::<u8>(), 0..200),
            types in proptest::collection::vec(arb_type(), 0..8),
        ) {
            let p = Packet { kind, payload: payload.clone() };
            let _ = ClientMessage::decode(&p);
            let _ = ServerMessage::decode(&p);
            if let Ok(values) = decode_data(&payload, &types) {
                prop_assert_eq!(values.len(), types.len());
                prop_assert_eq!(encode_data(&values), payload);
            }
        }

        #[test]
        fn truncated_packets_are_errors(
            names in proptest::collection::vec("[a-zA-Z_]{1,20}", 1..10), cut in 0usize..1000,
        ) {
            let m = ClientMessage::SetupOutputs { frequency: 500.0, names };
            let bytes = m.encode().unwrap();
            let cut = cut % bytes.len();
            prop_assert!(decode_packet(&bytes[..cut]).is_err());
            let mut r = &bytes[..cut];
            prop_assert!(read_packet(&mut r).is_err());
            prop_assert_eq!(ClientMessage::decode(&decode_packet(&bytes).unwrap()).unwrap(), m);
        }

        #[test]
        fn data_round_trips(vals in proptest::collection::vec((any::<f64>(), any::<i32>(), any::<u32>()), 0..10)) {
            let values: Vec<Value> = vals.iter().flat_map(|(f, i, u)| {
                [Value::Double(*f), Value::Int32(*i), Value::Uint32(*u)]
            }).collect();
            let types: Vec<_> = values.iter().map(Value::rtde_type).collect();
            let bytes = encode_data(&values);
            let back = decode_data(&bytes, &types).unwrap();
            prop_assert_eq!(encode_data(&back), bytes);
        }
    }
}
