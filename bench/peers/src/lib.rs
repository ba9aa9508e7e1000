//! The frame hop of `aod bench` on the transports a robotics team would pick instead of
//! AOD's: dora-rs (a two-node dataflow run by dora's own daemon, the frame as a raw byte
//! output in dora's shared memory) and Zenoh with its shared-memory provider (two peers on
//! loopback). Reached from the `aod` CLI only behind its `peers` cargo feature: AOD itself
//! never depends on dora or Zenoh's shared memory.
//!
//! Each case is AOD's: a producer process writes the synthetic 640×480 or 1280×720 RGB8 +
//! Z16 frame with AOD's [`FrameHeader`](aod_pipeline::msg::FrameHeader) in front (stamps in
//! `CLOCK_MONOTONIC`) straight into the transport's buffer, at a fixed rate or flat out; a
//! consumer in another process receives it, reads the header and stamps its receipt; the hop
//! is `recv − sent`, recorded into the monitor's HDR
//! [`Histograms`](aod_pipeline::monitor::Histograms) as AOD's `capture_to_detect`. Flat out,
//! as in AOD's closed loop, one frame is in flight: the producer sends the next frame once
//! the consumer has acknowledged the last (a few bytes back over the same peer transport),
//! so a hop never includes queueing behind earlier frames. The node processes are this
//! crate's binary (`aod-bench-peers node SPEC`), pinned and prioritised as AOD's capture and
//! detect stages are (every thread the peer's runtime starts inherits it).
//!
//! Two halves: the launcher and the wire format ([`run_case`], [`wire`]), which `aod`
//! links; and the peers' own code, behind this crate's `transports` feature, in the binary
//! only — so building `aod --features peers` compiles neither dora nor Zenoh.
//!
//! ```
//! use aod_bench_peers::Peer;
//! assert_eq!(Peer::parse("zenoh-shm"), Some(Peer::ZenohShm));
//! assert_eq!(Peer::Dora.label(), "dora");
//! ```

#[cfg(feature = "transports")]
mod dora;
mod launch;
pub mod wire;
#[cfg(feature = "transports")]
mod zenoh_shm;

pub use launch::{PeerCase, PeerOutcome, dora_cli, node_binary, run_case};

/// A peer transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Peer {
    /// dora-rs 1.1: a source and a sink node in one dataflow under `dora run`.
    Dora,
    /// Zenoh 1.10 peers on loopback, the frame in a buffer of a shared-memory provider.
    ZenohShm,
}

impl Peer {
    /// Every peer, in report order.
    pub const ALL: [Peer; 2] = [Peer::Dora, Peer::ZenohShm];

    /// The name in `--transports` and in the report.
    pub fn label(self) -> &'static str {
        match self {
            Peer::Dora => "dora",
            Peer::ZenohShm => "zenoh-shm",
        }
    }

    /// The peer a `--transports` entry names, if any.
    pub fn parse(s: &str) -> Option<Peer> {
        match s {
            "dora" | "dora-rs" => Some(Peer::Dora),
            "zenoh-shm" | "zenoh" => Some(Peer::ZenohShm),
            _ => None,
        }
    }
}

/// The node a peer process plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The Zenoh producer.
    ZenohPub,
    /// The Zenoh consumer.
    ZenohSub,
    /// The dora source node.
    DoraSource,
    /// The dora sink node.
    DoraSink,
}

impl Role {
    const ALL: [Role; 4] = [
        Role::ZenohPub,
        Role::ZenohSub,
        Role::DoraSource,
        Role::DoraSink,
    ];

    /// The role's name in a [`wire::NodeSpec`].
    pub fn name(self) -> &'static str {
        match self {
            Role::ZenohPub => "zenoh-pub",
            Role::ZenohSub => "zenoh-sub",
            Role::DoraSource => "dora-source",
            Role::DoraSink => "dora-sink",
        }
    }

    /// The role of a name.
    pub fn from_name(s: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == s)
    }

    /// The AOD stage whose place the node takes, for its priority: the producer is the
    /// capture stage (priority +1 over the arm's), the consumer the detect stage (+2).
    #[cfg(feature = "transports")]
    fn priority_offset(self) -> u8 {
        match self {
            Role::ZenohPub | Role::DoraSource => 1,
            Role::ZenohSub | Role::DoraSink => 2,
        }
    }
}

/// What went wrong in a peer case or node.
#[derive(Debug, thiserror::Error)]
pub enum PeerError {
    /// A node spec that does not parse.
    #[error("peer node spec: {0}")]
    Spec(String),
    /// A frame that is not what was sent.
    #[error("frame: {0}")]
    Frame(String),
    /// A file could not be read or written.
    #[error("{0}: {1}")]
    Io(String, #[source] std::io::Error),
    /// A consumer's results file that does not parse.
    #[error("{0}: not a peer results file")]
    Results(String),
    /// Zenoh refused or failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// dora refused or failed.
    #[error("dora: {0}")]
    Dora(String),
    /// The dora CLI is not installed (scripts/setup-peers.sh installs it).
    #[error("the dora CLI was not found at {0} (run scripts/setup-peers.sh, or set AOD_DORA)")]
    NoDoraCli(String),
    /// The node binary is not built.
    #[error(
        "the peer node binary {0} is missing (cargo build -p aod-bench-peers --features \
         transports, or set AOD_BENCH_PEERS)"
    )]
    NoNodeBinary(String),
    /// A node process could not be started.
    #[error(transparent)]
    Spawn(#[from] aod_pipeline::child::ChildError),
    /// The other node went quiet, or a process did not end in time.
    #[error("{0}")]
    Stalled(String),
}

/// The entry point of a node process (`aod-bench-peers node SPEC`): applies the pinning
/// and priority asked (before the peer's runtime starts its threads, which inherit them),
/// then plays its role to the end.
#[cfg(feature = "transports")]
pub fn node_main(spec: &str) -> Result<(), PeerError> {
    let spec = wire::NodeSpec::parse(spec)?;
    if !spec.cpus.is_empty()
        && let Err(e) = aod_pipeline::rt::pin(&spec.cpus)
    {
        tracing::warn!("{}: {e}; running unpinned", spec.role.name());
    }
    if spec.rt_priority > 0 {
        let p = spec
            .rt_priority
            .saturating_add(spec.role.priority_offset())
            .min(99);
        if let Err(e) = aod_pipeline::rt::set_priority(p) {
            tracing::warn!("{}: {e}; running at normal priority", spec.role.name());
        }
    }
    match spec.role {
        Role::ZenohPub => zenoh_shm::producer(&spec),
        Role::ZenohSub => zenoh_shm::consumer(&spec),
        Role::DoraSource => dora::source(&spec),
        Role::DoraSink => dora::sink(&spec),
    }
}

/// Removes the shared-memory segments of Zenoh providers (dora's included) whose processes
/// are gone.
#[cfg(feature = "transports")]
pub fn cleanup() {
    zenoh::shm::cleanup_orphaned_shm_segments();
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn every_peer_parses_from_its_label() {
        for p in Peer::ALL {
            assert_eq!(Peer::parse(p.label()), Some(p));
        }
    }

    #[test]
    fn an_aod_transport_is_no_peer() {
        assert_eq!(Peer::parse("zero-copy"), None);
    }

    #[test]
    fn every_role_parses_from_its_name() {
        for r in Role::ALL {
            assert_eq!(Role::from_name(r.name()), Some(r));
        }
    }
}
