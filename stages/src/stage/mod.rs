//! The pure logic of the five pipeline stages, one plain struct per stage with a step
//! function, and no IPC: the `aod-pipeline` stage host feeds them messages, in a process of
//! their own or in-process in a test.
//!
//! | stage | input | logic | output |
//! |---|---|---|---|
//! | [`arm::ArmStage`] | a command | validate, drive an [`crate::robot::ArmDriver`] | the settled pose |
//! | [`capture::CaptureStage`] | the settled pose | fill a frame (a [`capture::FrameSource`]) | a frame |
//! | [`detect::DetectStage`] | a frame | a [`detect::Detector`] (`oracle`, YOLO) | a detection |
//! | [`estimate::EstimateStage`] | a detection | an [`crate::filter::Estimator`] | the belief |
//! | [`plan::PlanStage`] | the belief | a [`crate::planner::Planner`] | the next viewpoint |

pub mod arm;
pub mod capture;
pub mod detect;
pub mod estimate;
pub mod plan;

/// The sequence number of a loop message: one message per service and step, so `step + 1`.
/// Derived from the step (not counted), a stage that restarts mid-run continues the sequence,
/// and a replayed message (history after a restart) has the number of the original, which
/// the receiver recognises as handled already ([`Sequence`]).
pub fn seq_of(step: u64) -> u64 {
    step.saturating_add(1)
}

/// The last sequence number a stage handled: what makes every input count once. Every stage
/// keeps one; a replayed input (the history a restarted peer publishes again) is not new.
///
/// ```
/// use aod_stages::stage::Sequence;
/// let mut s = Sequence::default();
/// assert_eq!(s.advance(1), Some(0));
/// assert_eq!(s.advance(1), None, "a replay");
/// assert_eq!(s.advance(4), Some(2), "2 and 3 never arrived");
/// assert_eq!(s.last(), 4);
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Sequence {
    last: u64,
}

impl Sequence {
    /// A sequence that has handled everything up to `last` already (a resumed stage).
    pub fn resumed(last: u64) -> Self {
        Sequence { last }
    }

    /// Whether `seq` is newer than the last handled number.
    pub fn is_new(&self, seq: u64) -> bool {
        seq > self.last
    }

    /// Marks `seq` handled: the count of numbers skipped since the last one, or `None` when
    /// `seq` is not new (nothing changes then).
    pub fn advance(&mut self, seq: u64) -> Option<u64> {
        if !self.is_new(seq) {
            return None;
        }
        let skipped = seq - self.last - 1;
        self.last = seq;
        Some(skipped)
    }

    /// The last handled number (0: none).
    pub fn last(&self) -> u64 {
        self.last
    }
}

/// Why the loop ends: carried by the plan stage's last command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The loop goes on.
    Continue,
    /// The measured confidence reached the threshold.
    Reached,
    /// The step limit came first.
    StepLimit,
}

impl StopReason {
    /// A stable code for the wire (0 continue, 1 reached, 2 step limit).
    pub fn code(self) -> u8 {
        match self {
            StopReason::Continue => 0,
            StopReason::Reached => 1,
            StopReason::StepLimit => 2,
        }
    }

    /// The reason with the given [`StopReason::code`], `None` for an unknown code.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(StopReason::Continue),
            1 => Some(StopReason::Reached),
            2 => Some(StopReason::StepLimit),
            _ => None,
        }
    }
}
