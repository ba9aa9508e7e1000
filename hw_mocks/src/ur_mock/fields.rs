//! The RTDE field names of an e-Series (5.x) controller with their types, as UR's RTDE guide
//! lists them: every output a client may subscribe to and every input it may set. A name not
//! here is `NOT_FOUND` on a real controller, so it is here too.
//!
//! General purpose registers: `input_`/`output_` `int_register_N` and `double_register_N` for
//! N in 0..=47, `bit_register_N` for N in 64..=127 (bits 0..=63 are the two `UINT32` words
//! `..bit_registers0_to_31` and `..bit_registers32_to_63`). The input registers are also
//! readable as outputs (a client sees what it, or another client, wrote); the controller never
//! copies an input register to an output register: only a URScript program does that.

use aod_stages::ur::rtde::RtdeType::{
    self, Bool, Double, Int32, Uint8, Uint32, Uint64, Vector3D, Vector6D, Vector6Int32,
};

/// Outputs other than the general purpose registers.
pub const OUTPUTS: &[(&str, RtdeType)] = &[
    ("timestamp", Double),
    ("target_q", Vector6D),
    ("target_qd", Vector6D),
    ("target_qdd", Vector6D),
    ("target_current", Vector6D),
    ("target_moment", Vector6D),
    ("actual_q", Vector6D),
    ("actual_qd", Vector6D),
    ("actual_current", Vector6D),
    ("actual_current_window", Vector6D),
    ("actual_current_as_torque", Vector6D),
    ("joint_control_output", Vector6D),
    ("actual_TCP_pose", Vector6D),
    ("actual_TCP_speed", Vector6D),
    ("actual_TCP_force", Vector6D),
    ("target_TCP_pose", Vector6D),
    ("target_TCP_speed", Vector6D),
    ("tcp_offset", Vector6D),
    ("actual_TCP_acceleration", Vector6D),
    ("target_TCP_acceleration", Vector6D),
    ("actual_digital_input_bits", Uint64),
    ("actual_configurable_digital_input_bits", Uint64),
    ("joint_temperatures", Vector6D),
    ("actual_execution_time", Double),
    ("target_execution_time", Double),
    ("robot_mode", Int32),
    ("joint_mode", Vector6Int32),
    ("safety_mode", Int32),
    ("safety_status", Int32),
    ("actual_tool_accelerometer", Vector3D),
    ("speed_scaling", Double),
    ("target_speed_fraction", Double),
    ("actual_momentum", Double),
    ("actual_main_voltage", Double),
    ("actual_robot_voltage", Double),
    ("actual_robot_current", Double),
    ("actual_joint_voltage", Vector6D),
    ("actual_digital_output_bits", Uint64),
    ("actual_configurable_digital_output_bits", Uint64),
    ("runtime_state", Uint32),
    ("elbow_position", Vector3D),
    ("elbow_velocity", Vector3D),
    ("robot_status_bits", Uint32),
    ("safety_status_bits", Uint32),
    ("analog_io_types", Uint32),
    ("standard_analog_input0", Double),
    ("standard_analog_input1", Double),
    ("standard_analog_output0", Double),
    ("standard_analog_output1", Double),
    ("io_current", Double),
    ("euromap67_input_bits", Uint32),
    ("euromap67_output_bits", Uint32),
    ("euromap67_24V_voltage", Double),
    ("euromap67_24V_current", Double),
    ("tool_mode", Uint32),
    ("tool_analog_input_types", Uint32),
    ("tool_analog_input0", Double),
    ("tool_analog_input1", Double),
    ("tool_output_voltage", Int32),
    ("tool_output_current", Double),
    ("tool_temperature", Double),
    ("tcp_force_scalar", Double),
    ("output_bit_registers0_to_31", Uint32),
    ("output_bit_registers32_to_63", Uint32),
    ("input_bit_registers0_to_31", Uint32),
    ("input_bit_registers32_to_63", Uint32),
    ("tool_output_mode", Uint8),
    ("tool_digital_output0_mode", Uint8),
    ("tool_digital_output1_mode", Uint8),
    ("actual_robot_energy_consumed", Double),
    ("actual_robot_braking_energy_dissipated", Double),
    ("encoder0_raw", Int32),
    ("encoder1_raw", Int32),
    ("joint_position_deviation_ratio", Double),
    ("collision_detection_ratio", Double),
    ("ft_raw_wrench", Vector6D),
    ("wrench_calc_from_currents", Vector6D),
    ("payload", Double),
    ("payload_cog", Vector3D),
    ("payload_inertia", Vector6D),
    ("script_control_line", Uint32),
    ("time_scale_source", Int32),
    ("target_gravity", Vector3D),
    ("target_base_acceleration", Vector6D),
    ("control_step", Uint64),
    ("target_base_wrench", Vector6D),
];

/// Inputs other than the general purpose registers.
pub const INPUTS: &[(&str, RtdeType)] = &[
    ("speed_slider_mask", Uint32),
    ("speed_slider_fraction", Double),
    ("standard_digital_output_mask", Uint8),
    ("standard_digital_output", Uint8),
    ("configurable_digital_output_mask", Uint8),
    ("configurable_digital_output", Uint8),
    ("tool_digital_output_mask", Uint8),
    ("tool_digital_output", Uint8),
    ("standard_analog_output_mask", Uint8),
    ("standard_analog_output_type", Uint8),
    ("standard_analog_output_0", Double),
    ("standard_analog_output_1", Double),
    ("input_bit_registers0_to_31", Uint32),
    ("input_bit_registers32_to_63", Uint32),
    ("external_force_torque", Vector6D),
];

/// Number of int and double registers on each side.
pub const REGISTERS: usize = 48;
/// The first single-bit register (0..=63 are the two `UINT32` words).
pub const FIRST_BIT_REGISTER: usize = 64;
/// One past the last single-bit register.
pub const END_BIT_REGISTER: usize = 128;

/// A general purpose register, parsed from its name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Register {
    /// `..int_register_N`.
    Int(usize),
    /// `..double_register_N`.
    Double(usize),
    /// `..bit_register_N` (64..=127).
    Bit(usize),
}

impl Register {
    /// The register named `{prefix}..._N` (`prefix` is `input_` or `output_`), if it exists.
    pub fn parse(name: &str, prefix: &str) -> Option<Register> {
        let rest = name.strip_prefix(prefix)?;
        // Digits only: `_+1` or `_01` are not names the controller knows.
        let index = |s: &str| {
            let plain = !s.is_empty()
                && s.bytes().all(|b| b.is_ascii_digit())
                && (s == "0" || !s.starts_with('0'));
            plain.then(|| s.parse::<usize>().ok()).flatten()
        };
        if let Some(n) = rest.strip_prefix("int_register_").and_then(index) {
            return (n < REGISTERS).then_some(Register::Int(n));
        }
        if let Some(n) = rest.strip_prefix("double_register_").and_then(index) {
            return (n < REGISTERS).then_some(Register::Double(n));
        }
        if let Some(n) = rest.strip_prefix("bit_register_").and_then(index) {
            return (FIRST_BIT_REGISTER..END_BIT_REGISTER)
                .contains(&n)
                .then_some(Register::Bit(n));
        }
        None
    }

    /// The register's RTDE type.
    pub fn rtde_type(self) -> RtdeType {
        match self {
            Register::Int(_) => Int32,
            Register::Double(_) => Double,
            Register::Bit(_) => Bool,
        }
    }
}

fn lookup(table: &[(&str, RtdeType)], name: &str) -> Option<RtdeType> {
    table.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// The type of an output variable, `None` where the controller answers `NOT_FOUND`.
pub fn output_type(name: &str) -> Option<RtdeType> {
    lookup(OUTPUTS, name).or_else(|| {
        Register::parse(name, "output_")
            .or_else(|| Register::parse(name, "input_"))
            .map(Register::rtde_type)
    })
}

/// The type of an input variable, `None` where the controller answers `NOT_FOUND`.
pub fn input_type(name: &str) -> Option<RtdeType> {
    lookup(INPUTS, name).or_else(|| Register::parse(name, "input_").map(Register::rtde_type))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn names_and_types() {
        assert_eq!(output_type("actual_TCP_pose"), Some(Vector6D));
        assert_eq!(output_type("joint_mode"), Some(Vector6Int32));
        assert_eq!(output_type("output_int_register_47"), Some(Int32));
        assert_eq!(output_type("output_int_register_48"), None);
        assert_eq!(output_type("input_double_register_3"), Some(Double));
        assert_eq!(output_type("output_bit_register_64"), Some(Bool));
        assert_eq!(output_type("output_bit_register_63"), None);
        assert_eq!(output_type("output_int_register_01"), None);
        assert_eq!(output_type(""), None);
        // Inputs that are not readable as outputs, and outputs that cannot be written.
        assert_eq!(output_type("standard_digital_output"), None);
        assert_eq!(input_type("standard_digital_output"), Some(Uint8));
        assert_eq!(input_type("actual_q"), None);
        assert_eq!(input_type("output_int_register_0"), None);
        assert_eq!(input_type("input_int_register_23"), Some(Int32));
        // No name twice.
        for table in [OUTPUTS, INPUTS] {
            let mut names: Vec<_> = table.iter().map(|(n, _)| *n).collect();
            names.sort_unstable();
            names.dedup();
            assert_eq!(names.len(), table.len());
        }
    }
}
