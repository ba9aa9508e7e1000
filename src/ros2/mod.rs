//! The loop as ROS 2 topics: `aod ros2` (one more observer process of a run, like the recorder
//! and the bridge) publishes what it observes over DDS (RTPS, `rustdds`), as ROS 2 nodes on
//! rmw_fastrtps or rmw_cyclonedds see topics: the DDS topic `rt/<ns>/...`, the type
//! `pkg::msg::dds_::Name_`, plain CDR payloads written by AOD's own codec
//! ([`aod_stages::ros2`]).
//!
//! | topic (namespace `/aod`) | type | QoS | from |
//! |---|---|---|---|
//! | `/aod/camera/color/image_raw` | `sensor_msgs/msg/Image` `rgb8` | sensor data (best effort, keep last 5) | every `images_every`-th frame |
//! | `/aod/camera/depth/image_raw` | `sensor_msgs/msg/Image` `16UC1` (mm) | sensor data | the same frames |
//! | `/aod/camera/color/camera_info` | `sensor_msgs/msg/CameraInfo` | sensor data | with each image |
//! | `/aod/commanded_pose` | `geometry_msgs/msg/PoseStamped` (base frame) | reliable, keep last 10 | every command |
//! | `/tf` | `tf2_msgs/msg/TFMessage`: base → tool0 → camera optical frame | reliable, keep last 100 | every arm state |
//! | `/aod/detections` | `vision_msgs/msg/Detection2DArray` | reliable, keep last 10 | every detection (empty on a miss) |
//! | `/aod/belief` | `visualization_msgs/msg/MarkerArray` (base frame) | reliable, keep last 10 | every belief: the predicted confidence at the 201 viewpoints (sphere list, viridis), the camera's trajectory (line strip), the estimated best viewpoint (arrow towards the object) |
//! | `/diagnostics` | `diagnostic_msgs/msg/DiagnosticArray` | reliable, keep last 10 | every stage heartbeat, every hop latency record |
//!
//! What each observed message becomes is decided in one place, [`topics::Mapping`]; the
//! recorder's ROS 2 profile ([`bag::Ros2Writer`], `aod run --record F --record-profile ros2`)
//! writes the same messages into an MCAP file that `ros2 bag play` plays.
//!
//! It only publishes: no subscriber, so nothing from the network reaches a stage; its queue
//! is bounded (the observer's), a write that fails is counted, and a slow network costs
//! dropped messages, never a stalled loop.
//!
//! ```
//! use aod::ros2::{dds_topic, dds_type};
//! assert_eq!(dds_topic("/aod", "camera/color/image_raw"), "rt/aod/camera/color/image_raw");
//! assert_eq!(dds_type("sensor_msgs/msg/Image"), "sensor_msgs::msg::dds_::Image_");
//! ```

pub mod bag;
pub mod topics;

use crate::record::{Item, Output};
use aod_drivers::ros2::{AsIs, Cdr, reliable, sensor_data};
pub use aod_drivers::ros2::{dds_topic, dds_type};
use aod_pipeline::config::Ros2Config;
use rustdds::no_key::DataWriter;
use rustdds::{DomainParticipant, QosPolicies, StatusEvented, TopicKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use topics::{Mapping, Qos, Topic};

/// Why the publisher failed.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// The DDS participant, a topic or a writer could not be made.
    #[error("DDS: {0}")]
    Dds(String),
}

/// What `aod ros2` published (its `--json` figures; `aod run` adds them to its summary).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Ros2Stats {
    /// Messages published, by ROS 2 topic.
    pub published: BTreeMap<String, u64>,
    /// Writes DDS refused (counted, never retried).
    pub write_errors: u64,
    /// Records that did not decode (counted, skipped).
    pub malformed: u64,
    /// Small messages dropped by the observer's queue.
    pub dropped: u64,
    /// Frames dropped by the observer's queue.
    pub frames_dropped: u64,
    /// Frames lost in shared memory before the observer read them.
    pub frames_missed: u64,
    /// Frames not published (`images_every`).
    pub frames_skipped: u64,
}

impl Ros2Stats {
    /// One line for a person.
    pub fn render(&self) -> String {
        let each: Vec<String> = self
            .published
            .iter()
            .map(|(t, n)| format!("{t} {n}"))
            .collect();
        format!(
            "published {}; {} write errors, {} malformed, {} + {} frames dropped, {} frames missed",
            each.join(", "),
            self.write_errors,
            self.malformed,
            self.dropped,
            self.frames_dropped,
            self.frames_missed
        )
    }
}

/// The DDS writer of one topic.
struct Writer {
    topic: String,
    writer: DataWriter<Cdr, AsIs>,
}

/// The publisher of one loop (the [`Output`] of `aod ros2`).
pub struct Ros2Output {
    /// One writer per topic, in [`Topic::ALL`]'s order.
    writers: BTreeMap<Topic, Writer>,
    mapping: Mapping,
    stats: Ros2Stats,
    /// Last: dropped after its writers (fields drop in order), which it must outlive.
    _participant: DomainParticipant,
}

impl Ros2Output {
    /// A participant on `domain` with the writers of `config`'s topics; `hand_eye` is the
    /// camera in the TCP frame (`[arm.hand_eye]`), `hemisphere` the viewpoints' (the
    /// scenario's, in the base frame).
    pub fn new(
        domain: u16,
        config: &Ros2Config,
        hand_eye: nalgebra::Isometry3<f64>,
        hemisphere: aod_stages::domain::Hemisphere,
    ) -> Result<Self, Ros2Error> {
        let dds = |e: &dyn std::fmt::Display| Ros2Error::Dds(e.to_string());
        let participant = rustdds::DomainParticipantBuilder::new(domain)
            .build()
            .map_err(|e| dds(&e))?;
        let publisher = participant
            .create_publisher(&reliable(10))
            .map_err(|e| dds(&e))?;
        let ns = config.namespace.as_str();
        let mut writers = BTreeMap::new();
        for t in Topic::ALL {
            let qos: QosPolicies = match t.qos() {
                Qos::SensorData => sensor_data(),
                Qos::Reliable(depth) => reliable(depth),
            };
            let topic = participant
                .create_topic(
                    dds_topic(ns, t.name()),
                    dds_type(t.ros_type()),
                    &qos,
                    TopicKind::NoKey,
                )
                .map_err(|e| dds(&e))?;
            let writer = publisher
                .create_datawriter_no_key::<Cdr, AsIs>(&topic, Some(qos))
                .map_err(|e| dds(&e))?;
            writers.insert(
                t,
                Writer {
                    topic: t.path(ns),
                    writer,
                },
            );
        }
        Ok(Ros2Output {
            writers,
            mapping: Mapping::new(
                &config.base_frame,
                hand_eye,
                hemisphere,
                topics::epoch_offset_now(),
            ),
            stats: Ros2Stats::default(),
            _participant: participant,
        })
    }

    /// Whether the colour images' writer has matched a reader within `limit` (a subscriber
    /// that was already there when `aod ros2` started).
    pub fn wait_for_subscriber(&self, limit: std::time::Duration) -> bool {
        let Some(color) = self.writers.get(&Topic::Color) else {
            return false;
        };
        let start = std::time::Instant::now();
        let mut matched = false;
        while start.elapsed() < limit && !matched {
            while let Some(s) = color.writer.try_recv_status() {
                if let rustdds::DataWriterStatus::PublicationMatched { current, .. } = s {
                    matched |= current.count() > 0;
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        matched
    }

    /// The figures so far.
    pub fn finish(self) -> Ros2Stats {
        let mut stats = self.stats;
        stats.malformed = self.mapping.malformed();
        stats
    }
}

impl Output for Ros2Output {
    type Error = Ros2Error;

    fn put(&mut self, item: Item) -> Result<(), Ros2Error> {
        let (writers, stats) = (&self.writers, &mut self.stats);
        self.mapping.map(&item, &mut |topic, _, payload| {
            let Some(w) = writers.get(&topic) else {
                return;
            };
            match w.writer.write(Cdr::new(payload), None) {
                Ok(()) => *stats.published.entry(w.topic.clone()).or_insert(0) += 1,
                Err(e) => {
                    stats.write_errors += 1;
                    tracing::debug!("ros2: writing {}: {e}", w.topic);
                }
            }
        });
        Ok(())
    }
}
