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
