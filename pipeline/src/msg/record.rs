//! The JSON record of a message, its reading back and its JSON schema, all from the message's
//! one field list.
//!
//! A struct declared through [`record_struct!`](crate::record_struct) names each field once;
//! the macro declares the struct as written and implements [`Record`] (and through it serde's
//! `Serialize` and `Deserialize`) from the same list. How a field is recorded is its
//! [`Encoding`]: [`Plain`] (one property, the field's name) unless the list says otherwise
//! (`pub _pad: [u8; 3] as Skip`). The recorder (`aod record`), the bridge and `aod replay`
//! write and read these records, and the recorder publishes [`Record::schema`] for each
//! channel, so a field added to a message reaches the file, its reader and its schema at once.
//!
//! ```
//! use aod_pipeline::msg::record::Record;
//! aod_pipeline::record_struct! {
//!     /// A pair.
//!     #[derive(Debug, Clone, Default, PartialEq)]
//!     pub struct Pair {
//!         /// The left one.
//!         pub a: u32,
//!         /// The right one.
//!         pub b: [f64; 2],
//!     }
//! }
//! let p = Pair { a: 7, b: [0.5, -1.0] };
//! let text = serde_json::to_string(&p).unwrap();
//! assert_eq!(text, r#"{"a":7,"b":[0.5,-1.0]}"#);
//! assert_eq!(serde_json::from_str::<Pair>(&text).unwrap(), p);
//! assert_eq!(Pair::schema("Pair")["required"], serde_json::json!(["a", "b"]));
//! ```

use super::{BeliefHeader, MAX_DIM, StageId};
use serde_json::{Map, Value, json};
use std::collections::BTreeMap;

#[doc(hidden)]
pub use serde;

/// The properties of one record, by name.
pub type Fields = Map<String, Value>;

/// Why a record could not be read back.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RecordError {
    /// The record is not a JSON object.
    #[error("a record is a JSON object, found {found}")]
    NotAnObject {
        /// What was found instead.
        found: String,
    },
    /// A field of the record is absent.
    #[error("field `{field}` missing")]
    Missing {
        /// The field.
        field: String,
    },
    /// A field holds a value of the wrong type or range.
    #[error("field `{field}`: {message}")]
    Invalid {
        /// The field.
        field: String,
        /// What is wrong with its value.
        message: String,
    },
}

/// The properties and required names of a record's JSON schema, as its fields add them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Schema {
    properties: Fields,
    required: Vec<Value>,
}

impl Schema {
    /// Adds the required property `name` of schema `schema`, described by `doc` (the field's
    /// doc comment; none when empty).
    pub fn property(&mut self, name: impl Into<String>, mut schema: Value, doc: &str) {
        let name = name.into();
        let doc = doc.trim();
        if let (false, Some(o)) = (doc.is_empty(), schema.as_object_mut()) {
            o.insert("description".into(), doc.into());
        }
        self.required.push(name.clone().into());
        self.properties.insert(name, schema);
    }
}

/// A type whose JSON record follows from its one field list: what
/// [`record_struct!`](crate::record_struct) implements.
pub trait Record: Sized {
    /// Writes the record's properties into `out`.
    fn write(&self, out: &mut Fields);
    /// Reads a value back from a record's properties.
    fn read(fields: &Fields) -> Result<Self, RecordError>;
    /// Adds the record's properties to `schema`.
    fn describe(schema: &mut Schema);

    /// The JSON record.
    fn to_record(&self) -> Value {
        let mut out = Fields::new();
        self.write(&mut out);
        Value::Object(out)
    }

    /// The value of a JSON record.
    fn from_record(v: &Value) -> Result<Self, RecordError> {
        match v {
            Value::Object(fields) => Self::read(fields),
            other => Err(RecordError::NotAnObject {
                found: kind(other).into(),
            }),
        }
    }

    /// The JSON schema of the record, titled `title`: every property required and no other
    /// allowed, so a record that validates has exactly the fields the schema lists.
    fn schema(title: &str) -> Value {
        let mut s = Schema::default();
        Self::describe(&mut s);
        json!({
            "title": title,
            "type": "object",
            "properties": s.properties,
            "required": s.required,
            "additionalProperties": false,
        })
    }
}

/// How a field of message `M` of type `T` is recorded: the properties it writes, reads back
/// and describes.
pub trait Encoding<M, T> {
    /// Writes field `name` of `msg` (its value `v`) into `out`.
    fn write(name: &'static str, v: &T, msg: &M, out: &mut Fields);
    /// Reads field `name` back.
    fn read(name: &'static str, fields: &Fields) -> Result<T, RecordError>;
    /// Adds the properties of field `name`, described by `doc`, to `schema`.
    fn describe(name: &'static str, doc: &str, schema: &mut Schema);
}

/// A value a record holds as one JSON value.
pub trait Field: Sized {
    /// The JSON schema of the value.
    fn schema() -> Value;
    /// The JSON value.
    fn to_json(&self) -> Value;
    /// The value of `v`, or what is wrong with it.
    fn from_json(v: &Value) -> Result<Self, String>;
}

/// The field as one property of its own name.
#[derive(Debug)]
pub struct Plain;

impl<M, T: Field> Encoding<M, T> for Plain {
    fn write(name: &'static str, v: &T, _: &M, out: &mut Fields) {
        out.insert(name.into(), v.to_json());
    }
    fn read(name: &'static str, fields: &Fields) -> Result<T, RecordError> {
        T::from_json(get(fields, name)?).map_err(|message| invalid(name, message))
    }
    fn describe(name: &'static str, doc: &str, schema: &mut Schema) {
        schema.property(name, T::schema(), doc);
    }
}

/// The field's own record, its properties inline (the [`Header`](super::Header) of every
/// message).
#[derive(Debug)]
pub struct Flatten;

impl<M, T: Record> Encoding<M, T> for Flatten {
    fn write(_: &'static str, v: &T, _: &M, out: &mut Fields) {
        v.write(out);
    }
    fn read(_: &'static str, fields: &Fields) -> Result<T, RecordError> {
        T::read(fields)
    }
    fn describe(_: &'static str, _: &str, schema: &mut Schema) {
        T::describe(schema);
    }
}

/// Not recorded (padding, the per-stage stamps); read back as the type's default.
#[derive(Debug)]
pub struct Skip;

impl<M, T: Default> Encoding<M, T> for Skip {
    fn write(_: &'static str, _: &T, _: &M, _: &mut Fields) {}
    fn read(_: &'static str, _: &Fields) -> Result<T, RecordError> {
        Ok(T::default())
    }
    fn describe(_: &'static str, _: &str, _: &mut Schema) {}
}

/// An `f64` kept exactly: `name` as a number (`null` when not finite, which JSON cannot
/// write) and `name_bits`, its IEEE-754 bits, which it is read back from (a detector's NaN or
/// ∞ survives a recording).
#[derive(Debug)]
pub struct Exact;

impl<M> Encoding<M, f64> for Exact {
    fn write(name: &'static str, v: &f64, _: &M, out: &mut Fields) {
        out.insert(name.into(), v.to_json());
        out.insert(format!("{name}_bits"), v.to_bits().into());
    }
    fn read(name: &'static str, fields: &Fields) -> Result<f64, RecordError> {
        let bits = format!("{name}_bits");
        let v = get(fields, &bits)?;
        u64::from_json(v)
            .map(f64::from_bits)
            .map_err(|message| invalid(&bits, message))
    }
    fn describe(name: &'static str, doc: &str, schema: &mut Schema) {
        schema.property(name, f64::schema(), doc);
        schema.property(
            format!("{name}_bits"),
            u64::schema(),
            &format!("`{name}` as its IEEE-754 bits, exact (NaN and ∞ included)"),
        );
    }
}

/// A [`StageId::index`] as the stage's name (`"detect"`); an index of no stage as its number,
/// in a string.
#[derive(Debug)]
pub struct StageName;

impl<M> Encoding<M, u32> for StageName {
    fn write(name: &'static str, v: &u32, _: &M, out: &mut Fields) {
        let text =
            StageId::from_index(*v as usize).map_or_else(|| v.to_string(), |s| s.to_string());
        out.insert(name.into(), text.into());
    }
    fn read(name: &'static str, fields: &Fields) -> Result<u32, RecordError> {
        let text = String::from_json(get(fields, name)?).map_err(|m| invalid(name, m))?;
        match StageId::from_name(&text) {
            Some(s) => Ok(s.index() as u32),
            None => text
                .parse()
                .map_err(|_| invalid(name, format!("`{text}` is no stage"))),
        }
    }
    fn describe(name: &'static str, doc: &str, schema: &mut Schema) {
        schema.property(name, String::schema(), doc);
    }
}

/// The belief's mean: its first `dim` entries (the rest are unused), read back with zeros
/// after them.
#[derive(Debug)]
pub struct UsedMean;

/// The belief's covariance: its first `dim²` entries (row-major `dim × dim`), read back with
/// zeros after them.
#[derive(Debug)]
pub struct UsedCovariance;

/// The first `used` entries of an array, as a JSON array; read back into the array's start.
fn write_prefix<const N: usize>(name: &'static str, v: &[f64; N], used: usize, out: &mut Fields) {
    let used = used.min(N);
    out.insert(name.into(), v[..used].to_vec().to_json());
}

fn read_prefix<const N: usize>(
    name: &'static str,
    fields: &Fields,
) -> Result<[f64; N], RecordError> {
    let used = Vec::<f64>::from_json(get(fields, name)?).map_err(|m| invalid(name, m))?;
    if used.len() > N {
        return Err(invalid(
            name,
            format!("{} entries, at most {N} expected", used.len()),
        ));
    }
    let mut all = [0.0; N];
    all[..used.len()].copy_from_slice(&used);
    Ok(all)
}

fn used_dim(b: &BeliefHeader) -> usize {
    (b.dim as usize).min(MAX_DIM)
}

impl Encoding<BeliefHeader, [f64; MAX_DIM]> for UsedMean {
    fn write(name: &'static str, v: &[f64; MAX_DIM], b: &BeliefHeader, out: &mut Fields) {
        write_prefix(name, v, used_dim(b), out);
    }
    fn read(name: &'static str, fields: &Fields) -> Result<[f64; MAX_DIM], RecordError> {
        read_prefix(name, fields)
    }
    fn describe(name: &'static str, doc: &str, schema: &mut Schema) {
        schema.property(name, Vec::<f64>::schema(), doc);
    }
}

impl Encoding<BeliefHeader, [f64; MAX_DIM * MAX_DIM]> for UsedCovariance {
    fn write(name: &'static str, v: &[f64; MAX_DIM * MAX_DIM], b: &BeliefHeader, out: &mut Fields) {
        let k = used_dim(b);
        write_prefix(name, v, k * k, out);
    }
    fn read(name: &'static str, fields: &Fields) -> Result<[f64; MAX_DIM * MAX_DIM], RecordError> {
        read_prefix(name, fields)
    }
    fn describe(name: &'static str, doc: &str, schema: &mut Schema) {
        schema.property(name, Vec::<f64>::schema(), doc);
    }
}

fn get<'a>(fields: &'a Fields, name: &str) -> Result<&'a Value, RecordError> {
    fields
        .get(name)
        .ok_or_else(|| RecordError::Missing { field: name.into() })
}

fn invalid(name: &str, message: String) -> RecordError {
    RecordError::Invalid {
        field: name.into(),
        message,
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

macro_rules! integer {
    ($($t:ty),*) => {$(
        impl Field for $t {
            fn schema() -> Value {
                json!({"type": "integer", "minimum": <$t>::MIN, "maximum": <$t>::MAX})
            }
            fn to_json(&self) -> Value {
                (*self).into()
            }
            fn from_json(v: &Value) -> Result<Self, String> {
                let n = match (v.as_u64(), v.as_i64()) {
                    (Some(n), _) => <$t>::try_from(n).ok(),
                    (None, Some(n)) => <$t>::try_from(n).ok(),
                    (None, None) => None,
                };
                n.ok_or_else(|| format!("{v} is no {}", stringify!($t)))
            }
        }
    )*};
}
integer!(u8, u32, u64, i32);

/// A float is a number, or `null` where it is not finite (JSON has no NaN or ∞; `null` reads
/// back as NaN).
impl Field for f64 {
    fn schema() -> Value {
        json!({"type": ["number", "null"]})
    }
    fn to_json(&self) -> Value {
        Value::from(*self)
    }
    fn from_json(v: &Value) -> Result<Self, String> {
        match v {
            Value::Null => Ok(f64::NAN),
            Value::Number(n) => n.as_f64().ok_or_else(|| format!("{v} is no f64")),
            other => Err(format!("{} is no number", kind(other))),
        }
    }
}

/// As an `f64`, which holds every `f32` exactly.
impl Field for f32 {
    fn schema() -> Value {
        f64::schema()
    }
    fn to_json(&self) -> Value {
        f64::from(*self).to_json()
    }
    fn from_json(v: &Value) -> Result<Self, String> {
        f64::from_json(v).map(|x| x as f32)
    }
}

impl Field for String {
    fn schema() -> Value {
        json!({"type": "string"})
    }
    fn to_json(&self) -> Value {
        self.as_str().into()
    }
    fn from_json(v: &Value) -> Result<Self, String> {
        v.as_str()
            .map(str::to_string)
            .ok_or_else(|| format!("{} is no string", kind(v)))
    }
}

/// The entries of a JSON array, each read as a `T` (an error names the entry).
fn entries<T: Field>(v: &Value) -> Result<Vec<T>, String> {
    let a = v
        .as_array()
        .ok_or_else(|| format!("{} is no array", kind(v)))?;
    a.iter()
        .enumerate()
        .map(|(i, x)| T::from_json(x).map_err(|m| format!("entry {i}: {m}")))
        .collect()
}

impl<T: Field> Field for Vec<T> {
    fn schema() -> Value {
        json!({"type": "array", "items": T::schema()})
    }
    fn to_json(&self) -> Value {
        Value::Array(self.iter().map(Field::to_json).collect())
    }
    fn from_json(v: &Value) -> Result<Self, String> {
        entries(v)
    }
}

impl<T: Field, const N: usize> Field for [T; N] {
    fn schema() -> Value {
        json!({"type": "array", "items": T::schema(), "minItems": N, "maxItems": N})
    }
    fn to_json(&self) -> Value {
        Value::Array(self.iter().map(Field::to_json).collect())
    }
    fn from_json(v: &Value) -> Result<Self, String> {
        let all = entries::<T>(v)?;
        let n = all.len();
        all.try_into()
            .map_err(|_| format!("{n} entries, {N} expected"))
    }
}

impl<T: Field> Field for BTreeMap<String, T> {
    fn schema() -> Value {
        json!({"type": "object", "additionalProperties": T::schema()})
    }
    fn to_json(&self) -> Value {
        Value::Object(self.iter().map(|(k, v)| (k.clone(), v.to_json())).collect())
    }
    fn from_json(v: &Value) -> Result<Self, String> {
        let o = v
            .as_object()
            .ok_or_else(|| format!("{} is no object", kind(v)))?;
        o.iter()
            .map(|(k, x)| {
                T::from_json(x)
                    .map(|x| (k.clone(), x))
                    .map_err(|m| format!("`{k}`: {m}"))
            })
            .collect()
    }
}

/// A value of all zeros: what `record_struct!(@default ...)` fills every field with.
pub trait Zero {
    /// Zero.
    fn zero() -> Self;
}

macro_rules! zero {
    ($($t:ty),*) => {$(
        impl Zero for $t {
            fn zero() -> Self {
                <$t>::default()
            }
        }
    )*};
}
zero!(u8, u32, u64, i32, f32, f64);

impl<T: Zero + Copy, const N: usize> Zero for [T; N] {
    fn zero() -> Self {
        [T::zero(); N]
    }
}

impl Zero for super::Header {
    fn zero() -> Self {
        Self::default()
    }
}

/// `Serialize` of a [`Record`]: its JSON record.
#[doc(hidden)]
pub fn serialize<R: Record, S: serde::Serializer>(r: &R, s: S) -> Result<S::Ok, S::Error> {
    let mut out = Fields::new();
    r.write(&mut out);
    serde::Serialize::serialize(&out, s)
}

/// `Deserialize` of a [`Record`]: from its JSON record.
#[doc(hidden)]
pub fn deserialize<'de, R: Record, D: serde::Deserializer<'de>>(d: D) -> Result<R, D::Error> {
    let fields: Fields = serde::Deserialize::deserialize(d)?;
    R::read(&fields).map_err(serde::de::Error::custom)
}

/// Declares a struct from its one field list and implements [`Record`] (and serde's
/// `Serialize` and `Deserialize`, as the record) from the same list. Each field may name its
/// [`Encoding`] after its type (`pub header: Header as Flatten`); the default is [`Plain`].
/// A field's doc comment becomes its description in the schema. A leading `@default` also
/// implements `Default`, every field zero.
#[macro_export]
macro_rules! record_struct {
    (@encoding) => { $crate::msg::record::Plain };
    (@encoding $enc:ty) => { $enc };
    (@default [] $name:ident { $($field:ident)* }) => {};
    // `@default`: every field zero (std has no `Default` for arrays longer than 32, such as a
    // belief's covariance).
    (@default [default] $name:ident { $($field:ident)* }) => {
        impl ::std::default::Default for $name {
            fn default() -> Self {
                $name {
                    $($field: $crate::msg::record::Zero::zero(),)*
                }
            }
        }
    };
    (
        $(@$default:ident)?
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $(
                $(#[doc = $doc:literal])*
                $fvis:vis $field:ident : $ty:ty $(as $enc:ty)?
            ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis struct $name {
            $(
                $(#[doc = $doc])*
                $fvis $field: $ty,
            )*
        }

        $crate::record_struct!(@default [$($default)?] $name { $($field)* });

        impl $crate::msg::record::Record for $name {
            fn write(&self, out: &mut $crate::msg::record::Fields) {
                $(
                    <$crate::record_struct!(@encoding $($enc)?)
                        as $crate::msg::record::Encoding<Self, $ty>>::write(
                        stringify!($field), &self.$field, self, out,
                    );
                )*
            }
            fn read(
                fields: &$crate::msg::record::Fields,
            ) -> ::std::result::Result<Self, $crate::msg::record::RecordError> {
                Ok($name {
                    $(
                        $field: <$crate::record_struct!(@encoding $($enc)?)
                            as $crate::msg::record::Encoding<Self, $ty>>::read(
                            stringify!($field), fields,
                        )?,
                    )*
                })
            }
            fn describe(schema: &mut $crate::msg::record::Schema) {
                $(
                    <$crate::record_struct!(@encoding $($enc)?)
                        as $crate::msg::record::Encoding<Self, $ty>>::describe(
                        stringify!($field), concat!($($doc),*), schema,
                    );
                )*
            }
        }

        impl $crate::msg::record::serde::Serialize for $name {
            fn serialize<S: $crate::msg::record::serde::Serializer>(
                &self,
                s: S,
            ) -> ::std::result::Result<S::Ok, S::Error> {
                $crate::msg::record::serialize(self, s)
            }
        }

        impl<'de> $crate::msg::record::serde::Deserialize<'de> for $name {
            fn deserialize<D: $crate::msg::record::serde::Deserializer<'de>>(
                d: D,
            ) -> ::std::result::Result<Self, D::Error> {
                $crate::msg::record::deserialize(d)
            }
        }
    };
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::super::{
        ArmStateMsg, CommandMsg, DetectionMsg, FrameHeader, Header, HeartbeatMsg, Stamp,
    };
    use super::*;

    /// The properties a record has and those its schema lists (and requires).
    fn keys_and_listed<R: Record>(r: &R) -> (Vec<String>, Vec<String>, Vec<String>) {
        let rec = r.to_record();
        let schema = R::schema("t");
        // Sorted: serde_json keeps a map's order only when a dependency turns on its
        // `preserve_order` feature (the peers' build does).
        let mut keys: Vec<String> = rec.as_object().unwrap().keys().cloned().collect();
        keys.sort();
        let mut listed: Vec<String> = schema["properties"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        listed.sort();
        let mut required: Vec<String> = schema["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap().to_string())
            .collect();
        required.sort();
        (keys, listed, required)
    }

    fn header(stage: StageId) -> Header {
        let mut h = Header::next(None, stage, 4, 3);
        h.capture_ns = 99;
        h
    }

    fn detection() -> DetectionMsg {
        DetectionMsg {
            header: header(StageId::Detect),
            frame_seq: 4,
            pose: [0.1, 0.2, 0.3, -0.1, 0.0, 3.0],
            position: [0.1, -0.2, 1.0 / 3.0],
            row: 5,
            col: 11,
            detected: 1,
            confidence: 0.123_456_789_012_345_67,
            bbox: [1.5, 2.25, 80.1, 90.0],
            infer_ns: 1234,
            ..DetectionMsg::default()
        }
    }

    fn belief() -> BeliefHeader {
        let mut b = BeliefHeader {
            header: header(StageId::Estimate),
            particles: 500,
            dim: 2,
            ess: 321.5,
            row: 3,
            col: 7,
            detected: 1,
            confidence: 0.5,
            best_row: 9,
            best_col: 1,
            best_confidence: 0.875,
            ..BeliefHeader::default()
        };
        b.mean[..2].copy_from_slice(&[0.25, -1.5]);
        b.covariance[..4].copy_from_slice(&[1.0, 0.1, 0.1, 2.0]);
        b
    }

    fn heartbeat() -> HeartbeatMsg {
        HeartbeatMsg {
            header: header(StageId::Capture),
            pid: 4242,
            ready: 1,
            processed: 10,
            sent: 9,
            deadline_misses: 1,
            refused: 2,
            errors: 3,
            last_step: 8,
            max_busy_ns: 5_000_000,
            timed: 7,
            pre_ns: 11,
            infer_ns: 12,
            post_ns: 13,
        }
    }

    /// The message as its record reads back: the stamps are not recorded.
    fn unstamped<M: super::super::Message + Copy>(m: &M) -> M {
        let mut m = *m;
        m.header_mut().stamps = [Stamp::default(); 5];
        m
    }

    fn round_trip<R: Record + serde::Serialize + serde::de::DeserializeOwned>(r: &R) -> R {
        let text = serde_json::to_string(r).unwrap();
        serde_json::from_str(&text).unwrap()
    }

    #[test]
    fn a_detection_record_gives_back_the_message_bit_for_bit() {
        let mut d = detection();
        d.header.stamp_mut(StageId::Detect).sent_ns = 77;
        let back = round_trip(&d);
        assert_eq!(back, unstamped(&d));
        assert_eq!(back.confidence.to_bits(), d.confidence.to_bits());
    }

    #[test]
    fn a_nan_confidence_survives_the_record_as_null_and_its_bits() {
        let d = DetectionMsg {
            confidence: f64::NAN,
            ..detection()
        };
        let rec = d.to_record();
        assert_eq!(rec["confidence"], Value::Null);
        assert_eq!(rec["confidence_bits"], f64::NAN.to_bits());
        assert!(round_trip(&d).confidence.is_nan());
    }

    #[test]
    fn every_message_reads_back_from_its_record() {
        let arm = ArmStateMsg {
            header: header(StageId::Arm),
            pose: [0.4, 0.0, 0.3, 3.1, 0.0, 0.0],
            settled: 1,
            safety: 1,
            last_command_seq: 3,
            ..ArmStateMsg::default()
        };
        assert_eq!(round_trip(&arm), unstamped(&arm));
        let cmd = CommandMsg {
            header: header(StageId::Plan),
            belief_seq: 4,
            pose: [0.1; 6],
            scores: [0.5, -1.0, 2.0, 0.0, 0.25],
            row: 2,
            col: 19,
            action: 3,
            stop: 1,
            ..CommandMsg::default()
        };
        assert_eq!(round_trip(&cmd), unstamped(&cmd));
        assert_eq!(round_trip(&belief()), unstamped(&belief()));
        assert_eq!(round_trip(&heartbeat()), unstamped(&heartbeat()));
        let frame = FrameHeader {
            header: header(StageId::Capture),
            width: 160,
            height: 120,
            stride: 480,
            depth_offset: 57_600,
            depth_scale: 0.001,
            intrinsics: [100.0, 100.0, 79.5, 59.5],
            ..FrameHeader::default()
        };
        assert_eq!(round_trip(&frame), unstamped(&frame));
    }

    #[test]
    fn every_record_has_exactly_the_properties_its_schema_lists_and_requires() {
        fn check<R: Record>(what: &str, r: &R) {
            let (keys, listed, required) = keys_and_listed(r);
            assert_eq!(keys, listed, "{what}");
            assert_eq!(required, listed, "{what}");
        }
        check("detection", &detection());
        check("belief", &belief());
        check("heartbeat", &heartbeat());
        check("arm state", &ArmStateMsg::default());
        check("command", &CommandMsg::default());
        check("frame", &FrameHeader::default());
    }

    #[test]
    fn a_heartbeat_records_every_field_of_the_message() {
        let rec = heartbeat().to_record();
        for (name, want) in [
            ("stage", Value::from("capture")),
            ("pid", 4242.into()),
            ("ready", 1.into()),
            ("deadline_misses", 1.into()),
            ("max_busy_ns", 5_000_000.into()),
            ("timed", 7.into()),
            ("post_ns", 13.into()),
        ] {
            assert_eq!(rec[name], want, "{name}");
        }
    }

    #[test]
    fn a_belief_records_only_the_used_part_of_its_mean_and_covariance() {
        let rec = belief().to_record();
        assert_eq!(rec["mean"], json!([0.25, -1.5]));
        assert_eq!(rec["covariance"], json!([1.0, 0.1, 0.1, 2.0]));
    }

    #[test]
    fn padding_and_stamps_are_not_recorded() {
        let rec = detection().to_record();
        assert!(
            rec.get("_pad").is_none() && rec.get("stamps").is_none(),
            "{rec}"
        );
    }

    #[test]
    fn a_float_that_is_not_finite_is_written_as_null_and_read_back_as_nan() {
        let cmd = CommandMsg {
            scores: [f64::NAN, f64::INFINITY, 1.0, 0.0, 0.0],
            ..CommandMsg::default()
        };
        let rec = cmd.to_record();
        assert_eq!(rec["scores"][0], Value::Null);
        assert_eq!(rec["scores"][1], Value::Null);
        let back = CommandMsg::from_record(&rec).unwrap();
        assert!(back.scores[0].is_nan() && back.scores[1].is_nan());
    }

    #[test]
    fn a_stage_of_no_known_index_is_recorded_as_its_number() {
        let h = Header {
            stage: 9,
            ..Header::default()
        };
        let rec = h.to_record();
        assert_eq!(rec["stage"], "9");
        assert_eq!(Header::from_record(&rec).unwrap().stage, 9);
    }

    #[test]
    fn a_missing_field_is_named() {
        let mut rec = detection().to_record();
        rec.as_object_mut().unwrap().remove("frame_seq");
        let e = DetectionMsg::from_record(&rec).unwrap_err();
        assert_eq!(
            e,
            RecordError::Missing {
                field: "frame_seq".into()
            }
        );
    }

    #[test]
    fn a_value_out_of_its_range_is_refused_naming_the_field() {
        let mut rec = detection().to_record();
        rec["row"] = 300.into();
        let e = DetectionMsg::from_record(&rec).unwrap_err();
        assert!(e.to_string().contains("field `row`: 300 is no u8"), "{e}");
    }

    #[test]
    fn an_array_of_the_wrong_length_is_refused_naming_the_field() {
        let mut rec = detection().to_record();
        rec["pose"] = json!([1.0, 2.0]);
        let e = DetectionMsg::from_record(&rec).unwrap_err();
        assert!(
            e.to_string()
                .contains("field `pose`: 2 entries, 6 expected"),
            "{e}"
        );
    }

    #[test]
    fn a_record_that_is_no_object_is_refused() {
        let e = CommandMsg::from_record(&json!([1, 2])).unwrap_err();
        assert!(e.to_string().contains("found an array"), "{e}");
    }

    #[test]
    fn a_field_doc_becomes_its_description() {
        let s = DetectionMsg::schema("aod.Detection");
        assert_eq!(
            s["properties"]["frame_seq"]["description"],
            "The frame's sequence number."
        );
    }
}
