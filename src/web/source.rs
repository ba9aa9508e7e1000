//! Where the web view's records come from: the loop's shared memory ([`WebOutput`], an
//! observer output like the recorder's file and the bridge's session: the loop never waits
//! for it) or Zenoh ([`zenoh_sample`]: what `aod bridge` publishes from a cell far away).

use super::{Hub, Picture};
use crate::record::{Item, Output};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The widest picture the page is sent: a 1280-wide frame is halved.
pub const PICTURE_WIDTH: u32 = 640;
/// The shortest time between two pictures compressed for the page (5 a second).
pub const PICTURE_INTERVAL: Duration = Duration::from_millis(200);

/// What the local source did besides the hub's figures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PictureStats {
    /// Frames compressed into pictures.
    pub compressed: u64,
    /// Frames left out by the picture rate.
    pub skipped: u64,
    /// Frames that could not be compressed (their header and size disagree).
    pub failed: u64,
}

/// The observer output of the web view: the records into the hub, the frames into pictures
/// at a bounded rate (downscaled JPEG), on the observer's output thread.
#[derive(Debug)]
pub struct WebOutput {
    hub: Arc<Hub>,
    cell: String,
    last: Option<Instant>,
    /// What became of the frames.
    pub stats: PictureStats,
}

impl WebOutput {
    /// Feeds `hub` as cell `cell`.
    pub fn new(hub: Arc<Hub>, cell: &str) -> Self {
        WebOutput {
            hub,
            cell: cell.to_string(),
            last: None,
            stats: PictureStats::default(),
        }
    }
}

impl Output for WebOutput {
    type Error = std::convert::Infallible;
    fn put(&mut self, item: Item) -> Result<(), Self::Error> {
        match item {
            Item::Json(topic, _, bytes) => {
                let service = topic.trim_start_matches("/aod/");
                self.hub.record(&self.cell, service, &bytes);
            }
            Item::Frame(f) => {
                let now = Instant::now();
                if self
                    .last
                    .is_some_and(|t| now.duration_since(t) < PICTURE_INTERVAL)
                {
                    self.stats.skipped += 1;
                    return Ok(());
                }
                self.last = Some(now);
                let h = &f.header;
                let picture = match f.shrunk {
                    Some((w, hgt)) => super::jpeg(&f.payload, w, hgt),
                    None => super::thumbnail(h, &f.payload, PICTURE_WIDTH),
                };
                match picture {
                    Ok(jpeg) => {
                        self.stats.compressed += 1;
                        self.hub.picture(
                            &self.cell,
                            Picture {
                                bytes: Arc::new(jpeg),
                                content_type: "image/jpeg",
                                seq: h.header.seq,
                                step: h.header.step,
                                width: h.width,
                                height: h.height,
                            },
                        );
                    }
                    Err(e) => {
                        self.stats.failed += 1;
                        tracing::debug!("web: frame {}: {e}", h.header.seq);
                    }
                }
            }
            // The records carry the same poses and boxes.
            Item::Transform(..) | Item::Annotation(..) => {}
        }
        Ok(())
    }
}

/// Takes one Zenoh publication of `aod bridge` (key `aod/<cell>/<service>`): a record into
/// the hub, a frame (its attachment the frame's header record and format) as the cell's
/// picture as it came. Returns whether the key was a cell's.
pub fn zenoh_sample(hub: &Hub, key: &str, payload: &[u8], attachment: Option<&[u8]>) -> bool {
    let Some((cell, service)) = crate::bridge::service_of(key) else {
        return false;
    };
    if service != "frame" {
        hub.record(cell, service, payload);
        return true;
    }
    let info: Option<serde_json::Value> = attachment.and_then(|a| serde_json::from_slice(a).ok());
    let field = |name: &str| {
        info.as_ref()
            .and_then(|v| v.get(name))
            .and_then(serde_json::Value::as_u64)
    };
    let content_type = match info
        .as_ref()
        .and_then(|v| v.get("format"))
        .and_then(|f| f.as_str())
    {
        Some("png") => "image/png",
        _ => "image/jpeg",
    };
    let (Some(seq), Some(step), Some(width), Some(height)) =
        (field("seq"), field("step"), field("width"), field("height"))
    else {
        // A frame without its header cannot be placed: counted as malformed.
        hub.malformed();
        return true;
    };
    hub.picture(
        cell,
        Picture {
            bytes: Arc::new(payload.to_vec()),
            content_type,
            seq,
            step,
            width: u32::try_from(width).unwrap_or(0),
            height: u32::try_from(height).unwrap_or(0),
        },
    );
    true
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use aod_pipeline::msg::FrameHeader;

    #[test]
    fn a_bridged_frame_becomes_the_cells_picture_with_its_header() {
        let hub = Hub::new();
        let mut h = FrameHeader {
            width: 1280,
            height: 720,
            ..Default::default()
        };
        h.header.seq = 9;
        h.header.step = 8;
        let info = crate::bridge::FrameInfo {
            header: &h,
            format: "jpeg",
        };
        let attachment = serde_json::to_vec(&info).unwrap();
        assert!(zenoh_sample(
            &hub,
            "aod/far/frame",
            b"\xff\xd8jpeg",
            Some(&attachment)
        ));
        let p = hub.latest_picture(Some("far")).unwrap();
        assert_eq!(
            (p.seq, p.step, p.width, p.content_type),
            (9, 8, 1280, "image/jpeg")
        );
    }

    #[test]
    fn a_bridged_frame_without_its_header_is_counted_and_left_out() {
        let hub = Hub::new();
        zenoh_sample(&hub, "aod/far/frame", b"\xff\xd8", None);
        assert!(hub.latest_picture(Some("far")).is_none());
        assert_eq!(hub.heard().pictures, 0);
    }

    #[test]
    fn a_key_of_no_cell_is_not_taken() {
        let hub = Hub::new();
        assert!(!zenoh_sample(&hub, "elsewhere/x", b"{}", None));
        assert!(hub.state_of(None).cells.is_empty());
    }

    #[test]
    fn frames_closer_than_the_picture_interval_are_skipped() {
        let hub = Arc::new(Hub::new());
        let mut out = WebOutput::new(hub.clone(), "local");
        let frame = || {
            let (header, payload) = crate::record::blank_frame(64, 48);
            Item::Frame(Box::new(crate::record::Frame {
                ns: 0,
                header,
                payload,
                shrunk: None,
            }))
        };
        out.put(frame()).unwrap();
        out.put(frame()).unwrap();
        assert_eq!((out.stats.compressed, out.stats.skipped), (1, 1));
        assert!(hub.latest_picture(None).is_some());
    }
}
