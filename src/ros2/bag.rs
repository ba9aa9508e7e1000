//! The recorder's ROS 2 profile (`[record] profile = "ros2"`, `--record-profile ros2`): the run
//! as a ROS 2 bag, one MCAP file that follows the MCAP ROS 2 profile exactly — the header's
//! profile `ros2`, each channel a topic of the publisher ([`super::topics::Topic`]) with
//! `cdr` message encoding, its schema named `pkg/msg/Name` with `ros2msg` encoding and the
//! type's `.msg` text with every dependency ([`aod_stages::ros2::msgdef`]), and the QoS the
//! publisher offers in the channel's `offered_qos_profiles`, as rosbag2 writes them. The
//! payloads are the publisher's own ([`super::topics::Mapping`]); log times are the system
//! time of each message's own stamp (a frame's capture, a message's send), the clock its
//! `header.stamp` is on.
//!
//! The file is enough on its own: rosbag2 (`ros2 bag play FILE.mcap`, `ros2 bag info`) reads
//! a storage file without a `metadata.yaml` by asking the storage plugin, whose MCAP plugin
//! takes the topics, types, QoS and counts from the file's summary (its statistics, channels
//! and schemas), and `rosbags` 0.11 opens a bare `.mcap` too; so no `metadata.yaml` is written
//! beside it (a directory of several recordings would need one each).

use super::topics::{Mapping, Qos, Topic};
use crate::record::{Item, Output, RecordStats};
use aod_drivers::mcap::{ChannelId, McapError, McapSink};
use aod_stages::ros2::msgdef;
use std::collections::BTreeMap;
use std::path::Path;

/// A QoS profile as rosbag2 keeps it in `offered_qos_profiles`: a YAML list of one profile
/// in rosbag2's integer form (rmw's enums: history 1 keep last, reliability 1 reliable and
/// 2 best effort, durability 2 volatile, liveliness 1 automatic; zero durations: the
/// defaults), which the Humble, Jazzy and later players and `rosbags` all read.
pub fn offered_qos_yaml(q: Qos) -> String {
    let (reliability, depth) = match q {
        Qos::SensorData => (2, 5),
        Qos::Reliable(depth) => (1, depth),
    };
    let zero = "\n    sec: 0\n    nsec: 0";
    format!(
        "- history: 1\n  depth: {depth}\n  reliability: {reliability}\n  durability: 2\n  \
         deadline:{zero}\n  lifespan:{zero}\n  liveliness: 1\n  liveliness_lease_duration:{zero}\n  \
         avoid_ros_namespace_conventions: false\n"
    )
}

/// The ROS 2 recording of a run (an [`Output`] of the recorder).
pub struct Ros2Writer {
    sink: McapSink,
    channels: BTreeMap<Topic, (ChannelId, String)>,
    mapping: Mapping,
    stats: RecordStats,
}

impl std::fmt::Debug for Ros2Writer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ros2Writer")
            .field("sink", &self.sink)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Ros2Writer {
    /// Creates `path` with a channel for every topic under the namespace `ns` and `metadata`
    /// in its `aod` record; `mapping` turns what is observed into the messages.
    pub fn new(
        path: &Path,
        metadata: &[(&str, &str)],
        ns: &str,
        mapping: Mapping,
    ) -> Result<Self, McapError> {
        let mut sink = McapSink::create_with_profile(path, "ros2", metadata)?;
        let mut channels = BTreeMap::new();
        for t in Topic::ALL {
            let topic = t.path(ns);
            let schema = msgdef::schema(t.ros_type()).ok_or_else(|| McapError::Encode {
                path: path.to_path_buf(),
                topic: topic.clone(),
                message: format!("no .msg definition of {}", t.ros_type()),
            })?;
            let qos = BTreeMap::from([(
                "offered_qos_profiles".to_string(),
                offered_qos_yaml(t.qos()),
            )]);
            let id = sink.cdr_channel(&topic, t.ros_type(), &schema, &qos)?;
            channels.insert(t, (id, topic));
        }
        Ok(Ros2Writer {
            sink,
            channels,
            mapping,
            stats: RecordStats::default(),
        })
    }

    /// Writes the summary and index and closes the file; what was written (records that did
    /// not decode are not in it: the publisher counts them as `malformed`, and a recording
    /// has no such figure, so they are logged).
    pub fn finish(self) -> Result<RecordStats, McapError> {
        if self.mapping.malformed() > 0 {
            tracing::warn!(
                "{}: {} records did not decode and were left out",
                self.sink.path().display(),
                self.mapping.malformed()
            );
        }
        self.sink.finish()?;
        Ok(self.stats)
    }
}

impl Output for Ros2Writer {
    type Error = McapError;

    fn put(&mut self, item: Item) -> Result<(), McapError> {
        let (sink, channels, stats) = (&mut self.sink, &self.channels, &mut self.stats);
        let mut result = Ok(());
        self.mapping.map(&item, &mut |topic, ns, payload| {
            let Some((id, name)) = channels.get(&topic) else {
                return;
            };
            if result.is_ok() {
                result = sink.write(*id, ns, &payload);
                if result.is_ok() {
                    *stats.messages.entry(name.clone()).or_insert(0) += 1;
                    if topic == Topic::Color {
                        stats.frames_recorded += 1;
                    }
                }
            }
        });
        result
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use aod_pipeline::msg::{BeliefHeader, StageId};

    fn writer(path: &Path) -> Ros2Writer {
        let h = aod_stages::domain::Hemisphere::new(3.0, nalgebra::Vector3::zeros()).unwrap();
        let mapping = Mapping::new("base", nalgebra::Isometry3::identity(), h, 1_000);
        Ros2Writer::new(path, &[("config", "seed = 1")], "/aod", mapping).unwrap()
    }

    #[test]
    fn every_topic_is_a_cdr_channel_with_its_ros2msg_schema_and_qos() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let mut w = writer(&path);
        let (header, payload) = crate::record::blank_frame(4, 2);
        w.put(Item::Frame(Box::new(crate::record::Frame {
            ns: 5,
            header,
            payload,
            shrunk: None,
        })))
        .unwrap();
        let mut b = BeliefHeader {
            dim: 6,
            ..Default::default()
        };
        b.header.stamp_mut(StageId::Estimate).sent_ns = 9;
        w.put(Item::Json(
            "/aod/belief",
            9,
            serde_json::to_vec(&b).unwrap(),
        ))
        .unwrap();
        let stats = w.finish().unwrap();
        assert_eq!(stats.frames_recorded, 1);
        assert_eq!(stats.messages.get("/aod/belief"), Some(&1));
        assert_eq!(
            stats.messages.get("/aod/camera/color/camera_info"),
            Some(&1)
        );
        let r = aod_drivers::mcap::McapReader::open(&path).unwrap();
        assert_eq!(r.profile().unwrap(), "ros2");
        let channels = r.channels().unwrap();
        assert_eq!(channels.len(), Topic::ALL.len());
        for (topic, c) in &channels {
            assert_eq!(
                (c.message_encoding.as_str(), c.schema_encoding.as_str()),
                ("cdr", "ros2msg"),
                "{topic}"
            );
            assert!(c.metadata["offered_qos_profiles"].starts_with("- history: 1\n"));
        }
        let colour = &channels["/aod/camera/color/image_raw"];
        assert_eq!(colour.schema, "sensor_msgs/msg/Image");
        assert!(colour.schema_data.starts_with(b"std_msgs/Header header\n"));
        assert_eq!(
            r.messages("/aod/camera/color/image_raw").unwrap()[0].log_time,
            1_005,
            "log time: the capture's system time"
        );
        assert_eq!(
            channels["/aod/belief"].schema,
            "visualization_msgs/msg/MarkerArray"
        );
    }

    #[test]
    fn the_camera_s_topics_offer_best_effort_and_the_rest_reliable() {
        assert!(offered_qos_yaml(Topic::Color.qos()).contains("  reliability: 2\n"));
        assert!(offered_qos_yaml(Topic::Belief.qos()).contains("  reliability: 1\n  "));
        assert!(offered_qos_yaml(Topic::Tf.qos()).contains("  depth: 100\n"));
    }
}
