//! The RTDE sample the UR client subscribes to: its recipe and a decoder built from the types
//! the controller returned (pure; the client is `aod_drivers::ur::UrDriver`).

use super::rtde::{RtdeType, Value, decode_data, parse_recipe_types};
use crate::robot::ArmError;

/// The RTDE outputs the driver subscribes to, in recipe order.
pub const OUTPUT_VARIABLES: [&str; 7] = [
    "timestamp",
    "actual_TCP_pose",
    "actual_q",
    "actual_TCP_speed",
    "robot_mode",
    "safety_status",
    "runtime_state",
];

/// One decoded RTDE sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RtdeSample {
    /// Controller time, seconds.
    pub timestamp: f64,
    /// `actual_TCP_pose`.
    pub pose: [f64; 6],
    /// `actual_q`, radians.
    pub q: [f64; 6],
    /// `actual_TCP_speed` (linear m/s, angular rad/s).
    pub speed: [f64; 6],
    /// `robot_mode` code.
    pub robot_mode: i64,
    /// `safety_status` code.
    pub safety_status: i64,
    /// `runtime_state` code.
    pub runtime_state: i64,
}

/// Decodes data packages of the driver's recipe, with the types the controller returned.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleDecoder {
    /// The recipe id the controller assigned.
    pub recipe_id: u8,
    /// The types, in [`OUTPUT_VARIABLES`] order.
    pub types: Vec<RtdeType>,
}

impl SampleDecoder {
    /// A decoder from the controller's recipe reply; refuses unknown variables or types the
    /// driver cannot read a number from.
    pub fn new(recipe_id: u8, types: &[String]) -> Result<Self, ArmError> {
        if recipe_id == 0 {
            return Err(ArmError::Protocol(
                "controller refused the output recipe (id 0)".into(),
            ));
        }
        let names: Vec<String> = OUTPUT_VARIABLES.iter().map(|s| s.to_string()).collect();
        let types = parse_recipe_types(&names, types)
            .map_err(|e| ArmError::Protocol(format!("RTDE output recipe: {e}")))?;
        let vector = |i: usize| types[i] == RtdeType::Vector6D;
        let scalar = |i: usize| {
            matches!(
                types[i],
                RtdeType::Int32 | RtdeType::Uint32 | RtdeType::Uint8 | RtdeType::Uint64
            )
        };
        if types[0] != RtdeType::Double || !(1..4).all(vector) || !(4..7).all(scalar) {
            return Err(ArmError::Protocol(format!(
                "RTDE recipe types {:?} do not fit {OUTPUT_VARIABLES:?}",
                types.iter().map(|t| t.name()).collect::<Vec<_>>()
            )));
        }
        Ok(SampleDecoder { recipe_id, types })
    }

    /// Decodes one data package payload (after the recipe id byte).
    pub fn decode(&self, payload: &[u8]) -> Result<RtdeSample, ArmError> {
        let v = decode_data(payload, &self.types)
            .map_err(|e| ArmError::Protocol(format!("RTDE data: {e}")))?;
        let vec6 = |x: &Value| x.as_vector6().unwrap_or([f64::NAN; 6]);
        let int = |x: &Value| x.as_i64().unwrap_or(-1);
        Ok(RtdeSample {
            timestamp: v[0].as_f64().unwrap_or(f64::NAN),
            pose: vec6(&v[1]),
            q: vec6(&v[2]),
            speed: vec6(&v[3]),
            robot_mode: int(&v[4]),
            safety_status: int(&v[5]),
            runtime_state: int(&v[6]),
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::ur::rtde::encode_data;
    use proptest::prelude::*;

    fn types() -> Vec<String> {
        [
            "DOUBLE", "VECTOR6D", "VECTOR6D", "VECTOR6D", "INT32", "INT32", "UINT32",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    }

    /// A sample of the recipe [`types`]: timestamp 2.5, robot mode 7, safety status 3.
    fn payload() -> Vec<u8> {
        encode_data(&[
            Value::Double(2.5),
            Value::Vector6D([1.0; 6]),
            Value::Vector6D([2.0; 6]),
            Value::Vector6D([0.0; 6]),
            Value::Int32(7),
            Value::Int32(3),
            Value::Uint32(2),
        ])
    }

    #[test]
    fn the_decoder_reads_each_field_by_the_controller_types() {
        let s = SampleDecoder::new(1, &types())
            .unwrap()
            .decode(&payload())
            .unwrap();
        assert_eq!((s.timestamp, s.robot_mode, s.safety_status), (2.5, 7, 3));
    }

    #[test]
    fn a_short_sample_is_an_error() {
        let d = SampleDecoder::new(1, &types()).unwrap();
        assert!(d.decode(&payload()[1..]).is_err());
    }

    #[test]
    fn a_field_the_controller_does_not_know_is_refused_by_name() {
        let mut t = types();
        t[5] = "NOT_FOUND".into();
        let e = SampleDecoder::new(1, &t).unwrap_err().to_string();
        assert!(e.contains("safety_status"), "{e}");
    }

    #[test]
    fn a_field_of_another_type_is_refused() {
        let mut t = types();
        t[1] = "DOUBLE".into();
        assert!(SampleDecoder::new(1, &t).is_err());
    }

    #[test]
    fn recipe_0_is_refused() {
        assert!(SampleDecoder::new(0, &types()).is_err());
    }

    proptest! {
        #[test]
        fn sample_decoder_never_panics(payload in proptest::collection::vec(any::<u8>(), 0..400)) {
            let d = SampleDecoder::new(1, &types()).unwrap();
            let _ = d.decode(&payload);
        }
    }
}
