//! The controller's I/O and general purpose registers as RTDE input data packages set them and
//! RTDE outputs report them. A digital output changes only where the package's mask says so,
//! as on the controller; input registers keep their last value and are never copied to output
//! registers (only a URScript program does that, and the mock runs none), so the output
//! registers stay 0.

use super::fields::{FIRST_BIT_REGISTER, REGISTERS, Register};
use aod_stages::ur::rtde::Value;

/// The I/O state.
#[derive(Debug, Clone, PartialEq)]
pub struct IoState {
    /// Standard digital outputs 0..=7.
    pub standard_outputs: u8,
    /// Configurable digital outputs 0..=7.
    pub configurable_outputs: u8,
    /// Tool digital outputs 0..=1.
    pub tool_outputs: u8,
    /// The speed slider, 0..=1.
    pub speed_slider: f64,
    /// Analog output domains, bit per output: 0 current, 1 voltage.
    pub analog_output_domains: u8,
    /// Analog outputs as ratios 0..=1 of their domain.
    pub analog_outputs: [f64; 2],
    /// Input bit registers 0..=63.
    pub input_bits_low: u64,
    /// Input bit registers 64..=127 (bit n − 64).
    pub input_bits_high: u64,
    /// Input int registers.
    pub input_int: [i32; REGISTERS],
    /// Input double registers.
    pub input_double: [f64; REGISTERS],
    /// External force/torque input.
    pub external_force_torque: [f64; 6],
}

impl Default for IoState {
    fn default() -> Self {
        IoState {
            standard_outputs: 0,
            configurable_outputs: 0,
            tool_outputs: 0,
            speed_slider: 1.0,
            analog_output_domains: 0,
            analog_outputs: [0.0; 2],
            input_bits_low: 0,
            input_bits_high: 0,
            input_int: [0; REGISTERS],
            input_double: [0.0; REGISTERS],
            external_force_torque: [0.0; 6],
        }
    }
}

fn u8_of(v: &Value) -> u8 {
    v.as_i64().and_then(|x| u8::try_from(x).ok()).unwrap_or(0)
}

impl IoState {
    /// Applies one input data package: names in recipe order with their decoded values.
    pub fn apply(&mut self, fields: &[(&str, Value)]) {
        let get = |name: &str| fields.iter().find(|(n, _)| *n == name).map(|(_, v)| v);
        let masked = |current: u8, mask: &str, value: &str| match (get(mask), get(value)) {
            (Some(m), Some(v)) => {
                let m = u8_of(m);
                (current & !m) | (u8_of(v) & m)
            }
            // Without its mask in the same recipe, a value changes nothing.
            _ => current,
        };
        self.standard_outputs = masked(
            self.standard_outputs,
            "standard_digital_output_mask",
            "standard_digital_output",
        );
        self.configurable_outputs = masked(
            self.configurable_outputs,
            "configurable_digital_output_mask",
            "configurable_digital_output",
        );
        self.tool_outputs = masked(
            self.tool_outputs,
            "tool_digital_output_mask",
            "tool_digital_output",
        ) & 0b11;
        if let (Some(mask), Some(f)) = (get("speed_slider_mask"), get("speed_slider_fraction"))
            && mask.as_i64().is_some_and(|m| m & 1 == 1)
            && let Some(f) = f.as_f64().filter(|f| f.is_finite())
        {
            self.speed_slider = f.clamp(0.0, 1.0);
        }
        if let Some(mask) = get("standard_analog_output_mask").map(u8_of) {
            if let Some(t) = get("standard_analog_output_type").map(u8_of) {
                self.analog_output_domains =
                    (self.analog_output_domains & !mask) | (t & mask & 0b11);
            }
            for (i, name) in ["standard_analog_output_0", "standard_analog_output_1"]
                .iter()
                .enumerate()
            {
                if mask & (1 << i) != 0
                    && let Some(v) = get(name).and_then(Value::as_f64).filter(|v| v.is_finite())
                {
                    self.analog_outputs[i] = v.clamp(0.0, 1.0);
                }
            }
        }
        for (name, value) in fields {
            match (*name, value) {
                ("input_bit_registers0_to_31", Value::Uint32(w)) => {
                    self.input_bits_low = (self.input_bits_low & !0xffff_ffff) | u64::from(*w);
                }
                ("input_bit_registers32_to_63", Value::Uint32(w)) => {
                    self.input_bits_low =
                        (self.input_bits_low & 0xffff_ffff) | (u64::from(*w) << 32);
                }
                ("external_force_torque", Value::Vector6D(v)) => self.external_force_torque = *v,
                _ => match (Register::parse(name, "input_"), value) {
                    (Some(Register::Int(n)), Value::Int32(x)) => self.input_int[n] = *x,
                    (Some(Register::Double(n)), Value::Double(x)) => self.input_double[n] = *x,
                    (Some(Register::Bit(n)), Value::Bool(b)) => {
                        let bit = 1u64 << (n - FIRST_BIT_REGISTER);
                        if *b {
                            self.input_bits_high |= bit;
                        } else {
                            self.input_bits_high &= !bit;
                        }
                    }
                    _ => {}
                },
            }
        }
    }

    /// `actual_digital_output_bits`: standard outputs in bits 0..=7, configurable in 8..=15,
    /// tool in 16..=17.
    pub fn digital_output_bits(&self) -> u64 {
        u64::from(self.standard_outputs)
            | (u64::from(self.configurable_outputs) << 8)
            | (u64::from(self.tool_outputs) << 16)
    }

    /// Analog output `i` in its unit: volts (0..=10 V) or amperes (4..=20 mA).
    pub fn analog_output(&self, i: usize) -> f64 {
        let ratio = self.analog_outputs.get(i).copied().unwrap_or(0.0);
        if self.analog_output_domains & (1 << i) != 0 {
            10.0 * ratio
        } else {
            0.004 + 0.016 * ratio
        }
    }

    /// `analog_io_types`: bits 0..=1 the analog inputs' domains (current here), 2..=3 the
    /// outputs'.
    pub fn analog_io_types(&self) -> u32 {
        u32::from(self.analog_output_domains & 0b11) << 2
    }

    /// An input register's value as an output variable (`input_..._register_N`).
    pub fn input_register(&self, r: Register) -> Value {
        match r {
            Register::Int(n) => Value::Int32(self.input_int[n]),
            Register::Double(n) => Value::Double(self.input_double[n]),
            Register::Bit(n) => {
                Value::Bool(self.input_bits_high & (1u64 << (n - FIRST_BIT_REGISTER)) != 0)
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn masks_select_the_outputs_that_change() {
        let mut io = IoState::default();
        io.apply(&[
            ("input_int_register_23", Value::Int32(7)),
            ("standard_digital_output_mask", Value::Uint8(0b101)),
            ("standard_digital_output", Value::Uint8(0b111)),
        ]);
        assert_eq!(io.standard_outputs, 0b101);
        assert_eq!(io.input_int[23], 7);
        io.apply(&[
            ("standard_digital_output_mask", Value::Uint8(0b001)),
            ("standard_digital_output", Value::Uint8(0)),
        ]);
        assert_eq!(io.digital_output_bits(), 0b100);
        // No mask: nothing changes.
        io.apply(&[("standard_digital_output", Value::Uint8(0xff))]);
        assert_eq!(io.standard_outputs, 0b100);
        io.apply(&[
            ("tool_digital_output_mask", Value::Uint8(0xff)),
            ("tool_digital_output", Value::Uint8(0xff)),
            ("input_bit_register_65", Value::Bool(true)),
            ("input_double_register_20", Value::Double(2.5)),
        ]);
        assert_eq!(io.digital_output_bits(), 0b100 | (0b11 << 16));
        assert_eq!(io.input_register(Register::Bit(65)), Value::Bool(true));
        assert_eq!(io.input_register(Register::Double(20)), Value::Double(2.5));
        io.apply(&[
            ("standard_analog_output_mask", Value::Uint8(0b10)),
            ("standard_analog_output_type", Value::Uint8(0b10)),
            ("standard_analog_output_0", Value::Double(0.5)),
            ("standard_analog_output_1", Value::Double(0.5)),
        ]);
        assert_eq!(io.analog_output(1), 5.0);
        assert_eq!(io.analog_output(0), 0.004);
        assert_eq!(io.analog_io_types(), 0b1000);
    }
}
