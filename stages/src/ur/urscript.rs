//! URScript generated from numbers only, a strict parser for the one form this client sends
//! (`movel`/`movej` with `p[...]`, `a=`, `v=`, optional `t=` and `r=`), and a parser of the pose
//! moves a controller reads with URScript's defaults and positional arguments, which the mock
//! controller uses to accept or reject what arrives on its script ports.
//!
//! Numbers are formatted here with a fixed number of decimals, never by interpolating text
//! from outside: a line can only contain a function name from [`MoveKind`], digits, signs, the
//! decimal point and the fixed punctuation.

use super::MoveKind;
use crate::pose::TcpPose;
use crate::robot::ArmError;

/// Decimals written for every number (1 µm, 1 µrad).
pub const DECIMALS: usize = 6;
/// The longest script line the parser accepts.
pub const MAX_LINE_LEN: usize = 4096;

/// One move: a pose target, acceleration and speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveCommand {
    /// `movel` or `movej`.
    pub kind: MoveKind,
    /// The TCP target.
    pub pose: TcpPose,
    /// Acceleration (`a=`).
    pub acceleration: f64,
    /// Speed (`v=`).
    pub speed: f64,
}

/// Formats a finite number with [`DECIMALS`] decimals (`-0` written as `0`).
pub fn fmt_num(v: f64) -> Result<String, ArmError> {
    if !v.is_finite() {
        return Err(ArmError::Refused(format!("non-finite number {v}")));
    }
    if v.abs() >= 1e9 {
        return Err(ArmError::Refused(format!("number {v} is out of range")));
    }
    let s = format!("{v:.DECIMALS$}");
    if s.trim_start_matches('-')
        .bytes()
        .all(|b| b == b'0' || b == b'.')
    {
        return Ok(format!("{:.DECIMALS$}", 0.0));
    }
    Ok(s)
}

/// A number as the controller will read it: rounded to [`DECIMALS`] decimals.
pub fn rounded(v: f64) -> Result<f64, ArmError> {
    fmt_num(v)?
        .parse()
        .map_err(|_| ArmError::Refused(format!("cannot format {v}")))
}

impl MoveCommand {
    /// The command with every number rounded as it will be sent.
    pub fn rounded(&self) -> Result<MoveCommand, ArmError> {
        let mut pose = [0.0; 6];
        for (out, v) in pose.iter_mut().zip(self.pose.0) {
            *out = rounded(v)?;
        }
        Ok(MoveCommand {
            kind: self.kind,
            pose: TcpPose(pose),
            acceleration: rounded(self.acceleration)?,
            speed: rounded(self.speed)?,
        })
    }

    /// The script line, `movel(p[x,y,z,rx,ry,rz], a=A, v=V)\n`.
    pub fn to_script(&self) -> Result<String, ArmError> {
        let mut nums = Vec::with_capacity(6);
        for v in self.pose.0 {
            nums.push(fmt_num(v)?);
        }
        Ok(format!(
            "{}(p[{}], a={}, v={})\n",
            self.kind.function(),
            nums.join(", "),
            fmt_num(self.acceleration)?,
            fmt_num(self.speed)?
        ))
    }
}

/// Why a script line was not understood.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScriptError {
    /// The line is longer than [`MAX_LINE_LEN`].
    #[error("script line of {0} bytes is too long")]
    TooLong(usize),
    /// The line is not a move this parser knows.
    #[error("cannot parse script {0:?}: {1}")]
    Syntax(String, String),
}

fn syntax(line: &str, why: &str) -> ScriptError {
    let shown: String = line.chars().take(120).collect();
    ScriptError::Syntax(shown, why.to_string())
}

fn number(s: &str, line: &str) -> Result<f64, ScriptError> {
    let s = s.trim();
    let ok = !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_digit() || matches!(b, b'-' | b'+' | b'.' | b'e' | b'E'));
    let v: f64 = if ok {
        s.parse().map_err(|_| syntax(line, "bad number"))?
    } else {
        return Err(syntax(line, "bad number"));
    };
    if v.is_finite() {
        Ok(v)
    } else {
        Err(syntax(line, "non-finite number"))
    }
}

/// Parses `movel(p[...], a=.., v=..)` or `movej(p[...], ...)` (with optional `t=`, `r=`, which
/// must be 0); anything else is an error. This is the one form [`MoveCommand::to_script`] writes.
pub fn parse_move(line: &str) -> Result<MoveCommand, ScriptError> {
    parse(line, false)
}

/// URScript's defaults for a move's acceleration and speed: `movel(pose, a=1.2, v=0.25, ...)`,
/// `movej(q, a=1.4, v=1.05, ...)`.
pub fn default_acceleration_speed(kind: MoveKind) -> (f64, f64) {
    match kind {
        MoveKind::Movel => (1.2, 0.25),
        MoveKind::Movej => (1.4, 1.05),
    }
}

/// Parses a pose move as a controller reads it: `movel(p[...])` with any of `a`, `v`, `t`, `r`
/// given by position or by name and the rest at URScript's defaults
/// ([`default_acceleration_speed`]); `t` and `r` must be 0 (a timed or blended move is not one
/// this parser can execute). What the mock controller accepts on its script ports.
pub fn parse_script_move(line: &str) -> Result<MoveCommand, ScriptError> {
    parse(line, true)
}

fn parse(line: &str, script_defaults: bool) -> Result<MoveCommand, ScriptError> {
    if line.len() > MAX_LINE_LEN {
        return Err(ScriptError::TooLong(line.len()));
    }
    let s = line.trim();
    let (kind, rest) = if let Some(r) = s.strip_prefix("movel") {
        (MoveKind::Movel, r)
    } else if let Some(r) = s.strip_prefix("movej") {
        (MoveKind::Movej, r)
    } else {
        return Err(syntax(line, "not movel/movej"));
    };
    let inner = rest
        .trim_start()
        .strip_prefix('(')
        .and_then(|r| r.trim_end().strip_suffix(')'))
        .ok_or_else(|| syntax(line, "missing parentheses"))?;
    let inner = inner
        .trim_start()
        .strip_prefix("p[")
        .ok_or_else(|| syntax(line, "target is not a pose p[...]"))?;
    let (pose_text, args) = inner
        .split_once(']')
        .ok_or_else(|| syntax(line, "unterminated pose"))?;
    let nums = pose_text
        .split(',')
        .map(|t| number(t, line))
        .collect::<Result<Vec<_>, _>>()?;
    let pose: [f64; 6] = nums
        .try_into()
        .map_err(|_| syntax(line, "a pose has six numbers"))?;
    // a, v, t, r in URScript's positional order.
    let mut values: [Option<f64>; 4] = [None; 4];
    let args = args.trim();
    if !args.is_empty() {
        let args = args
            .strip_prefix(',')
            .ok_or_else(|| syntax(line, "expected ',' after the pose"))?;
        let mut named = false;
        for (position, arg) in args.split(',').enumerate() {
            let (slot, value) = match arg.split_once('=') {
                Some((key, value)) => {
                    named = true;
                    let slot = ["a", "v", "t", "r"]
                        .iter()
                        .position(|k| *k == key.trim())
                        .ok_or_else(|| syntax(line, "unknown argument"))?;
                    (slot, value)
                }
                // Positional arguments only before named ones, and only where URScript has them.
                None if script_defaults && !named && position < 4 => (position, arg),
                None => return Err(syntax(line, "arguments are key=value")),
            };
            if values[slot].is_some() {
                return Err(syntax(line, "repeated argument"));
            }
            values[slot] = Some(number(value, line)?);
        }
    }
    if values[2..].iter().flatten().any(|v| *v != 0.0) {
        return Err(syntax(line, "t and r must be 0"));
    }
    let (default_a, default_v) = default_acceleration_speed(kind);
    let (acceleration, speed) = match (values[0], values[1]) {
        (Some(a), Some(v)) => (a, v),
        (a, v) if script_defaults => (a.unwrap_or(default_a), v.unwrap_or(default_v)),
        _ => return Err(syntax(line, "a= and v= are required")),
    };
    if acceleration <= 0.0 || speed <= 0.0 {
        return Err(syntax(line, "a and v must be positive"));
    }
    Ok(MoveCommand {
        kind,
        pose: TcpPose(pose),
        acceleration,
        speed,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn movel() -> MoveCommand {
        MoveCommand {
            kind: MoveKind::Movel,
            pose: TcpPose([0.8, -0.0, 0.1, -1.2092, 1e-9, 3.0]),
            acceleration: 0.5,
            speed: 0.25,
        }
    }

    #[test]
    fn script_text_is_exact() {
        assert_eq!(
            movel().to_script().unwrap(),
            "movel(p[0.800000, 0.000000, 0.100000, -1.209200, 0.000000, 3.000000], a=0.500000, v=0.250000)\n"
        );
    }

    #[test]
    fn a_script_line_parses_back_to_its_rounded_command() {
        let back = parse_move(&movel().to_script().unwrap()).unwrap();
        assert_eq!(back, movel().rounded().unwrap());
    }

    #[test]
    fn a_joint_move_is_a_movej_to_a_pose() {
        let j = MoveCommand {
            kind: MoveKind::Movej,
            ..movel()
        };
        assert!(j.to_script().unwrap().starts_with("movej(p["));
    }

    #[test]
    fn non_finite_numbers_are_refused() {
        let cmd = MoveCommand {
            pose: TcpPose([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]),
            ..movel()
        };
        assert!(cmd.to_script().is_err());
        assert!(fmt_num(f64::INFINITY).is_err());
    }

    #[test]
    fn numbers_too_large_for_the_script_are_refused() {
        assert!(fmt_num(1e12).is_err());
    }

    #[test]
    fn parser_rejects_what_it_cannot_read() {
        for bad in [
            "",
            "popup(\"hi\")",
            "movel(p[1,2,3,4,5], a=1, v=1)",
            "movel(p[1,2,3,4,5,6,7], a=1, v=1)",
            "movel(p[1,2,3,4,5,6], a=1)",
            "movel(p[1,2,3,4,5,6], a=1, v=1, a=2)",
            "movel(p[1,2,3,4,5,6], a=1, v=1, t=2)",
            "movel([1,2,3,4,5,6], a=1, v=1)",
            "movel(p[1,2,3,4,5,nan], a=1, v=1)",
            "movel(p[1,2,3,4,5,inf], a=1, v=1)",
            "movel(p[1,2,3,4,5,6], a=-1, v=1)",
            "movel(p[1,2,3,4,5,6], a=1, v=1",
            "movel(p[1,2,3,4,5,6], a=1, v=1) movel(p[1,2,3,4,5,6], a=1, v=1)",
            "movel(p[1,2,3,4,5,6], a=1, v=get_speed())",
        ] {
            assert!(parse_move(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_parser_reads_spacing_and_zero_time_and_blend_as_the_controller_does() {
        let ok = parse_move("  movej(p[0.1, 0.2,0.3,0,0,0],a=1.4, v=1.05, t=0, r=0)\n").unwrap();
        assert_eq!(ok.kind, MoveKind::Movej);
        assert_eq!(ok.speed, 1.05);
    }

    #[test]
    fn an_overlong_line_is_refused_before_it_is_read() {
        assert!(matches!(
            parse_move(&"x".repeat(5000)),
            Err(ScriptError::TooLong(_))
        ));
    }

    #[test]
    fn script_moves_take_urscript_defaults_and_positions() {
        let m = parse_script_move("movel(p[0.5,0,0.4,0,3.1,0])").unwrap();
        assert_eq!((m.acceleration, m.speed), (1.2, 0.25));
        let m = parse_script_move("movej(p[0.5,0,0.4,0,3.1,0], v=0.5)").unwrap();
        assert_eq!((m.acceleration, m.speed), (1.4, 0.5));
        let m = parse_script_move("movel(p[0.5,0,0.4,0,3.1,0], 0.3, 0.1, 0, 0)").unwrap();
        assert_eq!((m.acceleration, m.speed), (0.3, 0.1));
        let m = parse_script_move("movel(p[0.5,0,0.4,0,3.1,0], 0.3, v=0.1)").unwrap();
        assert_eq!((m.acceleration, m.speed), (0.3, 0.1));
        for bad in [
            "movel(p[0.5,0,0.4,0,3.1,0], a=1, 0.1)",
            "movel(p[0.5,0,0.4,0,3.1,0], 1, 1, 2)",
            "movel(p[0.5,0,0.4,0,3.1,0], 1, 1, 0, 0, 0)",
            "movel(p[0.5,0,0.4,0,3.1,0], v=1, v=2)",
            "movel(p[0.5,0,0.4,0,3.1,0], x=1)",
            "movel([0,0,0,0,0,0])",
        ] {
            assert!(parse_script_move(bad).is_err(), "{bad:?}");
        }
        // The strict form stays strict.
        assert!(parse_move("movel(p[0.5,0,0.4,0,3.1,0])").is_err());
    }

    proptest! {
        #[test]
        fn parser_never_panics(s in ".{0,200}") {
            let _ = parse_move(&s);
            let _ = parse_script_move(&s);
        }

        #[test]
        fn parser_never_panics_on_near_misses(
            nums in proptest::collection::vec("[-+0-9.eE]{0,8}", 0..9),
            tail in "[ ,=avtr0-9.)]{0,20}",
        ) {
            let s = format!("movel(p[{}]{tail}", nums.join(","));
            let _ = parse_move(&s);
        }

        #[test]
        fn formatted_commands_parse_back(
            pose in proptest::array::uniform6(-10.0f64..10.0), a in 0.001f64..5.0, v in 0.001f64..5.0,
        ) {
            let cmd = MoveCommand { kind: MoveKind::Movel, pose: TcpPose(pose), acceleration: a, speed: v };
            let line = cmd.to_script().unwrap();
            prop_assert_eq!(parse_move(&line).unwrap(), cmd.rounded().unwrap());
        }
    }
}
