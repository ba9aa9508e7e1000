//! Every seed of a run, derived in one place: the mix, the stages' seeds of `aod run`, the
//! config seed of a study's run, and the numerical study's per-run seeds.
//!
//! A seed is never drawn from the clock or the environment: a run is reproduced by its config
//! seed alone (the pipeline's `seed = …`, a study's `--seed`).
//!
//! ```
//! use aod_stages::seed::{LoopSeeds, mission_seed};
//! let s = LoopSeeds::derive(7);
//! assert_eq!(s.filter, 7);
//! assert_ne!(s.detector, s.planner);
//! assert!(mission_seed(7, 0) < 1 << 32);
//! ```

/// SplitMix64 finaliser: a good 64-bit mix for deriving seeds.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// FNV-1a of a string: a stable hash (method names into seeds).
pub fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The index of the capture stage in `aod run`'s stage order: what the rendered world's
/// trial seed is derived with.
pub const CAPTURE_STAGE: usize = 1;
/// The index of the detect stage in `aod run`'s stage order (arm, capture, detect, estimate,
/// plan): what its seed is derived with.
pub const DETECT_STAGE: usize = 2;
/// The index of the plan stage in the same order.
pub const PLAN_STAGE: usize = 4;

/// The seed of stage number `stage_index` of a loop whose config seed is `seed`.
pub fn stage_seed(seed: u64, stage_index: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(stage_index as u64)
}

/// The seeds of one loop, derived from its config seed: what `aod run` and the study's runs
/// on the same loop hand their stages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopSeeds {
    /// The particle filter's: the config seed itself.
    pub filter: u64,
    /// The oracle detector's (the oracle draws its noise from it and the step).
    pub detector: u64,
    /// The planner's.
    pub planner: u64,
    /// The rendered world's trial (where its objects lie, its light, the camera's noise,
    /// the hand-eye and arrival errors: `aod_hw_mocks::render::SyntheticCamera::trial`).
    pub world: u64,
}

impl LoopSeeds {
    /// The seeds of a loop whose config says `seed = seed`.
    pub fn derive(seed: u64) -> Self {
        LoopSeeds {
            filter: seed,
            detector: stage_seed(seed, DETECT_STAGE),
            planner: stage_seed(seed, PLAN_STAGE),
            world: stage_seed(seed, CAPTURE_STAGE),
        }
    }
}

/// The config seed of run `run` of a study seeded with `seed`: the same for every method
/// (every method meets the same prior particles and detector noise: a paired comparison),
/// and below 2³² so that it can be written as `seed = …` in a pipeline config to replay the
/// run with `aod run`.
pub fn mission_seed(seed: u64, run: u64) -> u64 {
    mix64(seed ^ mix64(run)) >> 32
}

/// The oracle detector's draw at one step: its seed mixed with the step.
pub fn oracle_draw(seed: u64, step: u64) -> u64 {
    mix64(seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_follow_the_config_seed() {
        let a = LoopSeeds::derive(1);
        assert_eq!(a.filter, 1);
        assert_ne!(a.detector, a.planner);
        assert_eq!(a.planner, stage_seed(1, PLAN_STAGE));
        assert_ne!(mission_seed(1, 0), mission_seed(1, 1));
        assert_ne!(mission_seed(1, 0), mission_seed(2, 0));
        assert!(mission_seed(u64::MAX, 7) < 1 << 32);
    }

    #[test]
    fn the_oracle_draw_changes_with_the_step() {
        assert_ne!(oracle_draw(3, 0), oracle_draw(3, 1));
        assert_eq!(oracle_draw(3, 5), oracle_draw(3, 5));
    }
}
