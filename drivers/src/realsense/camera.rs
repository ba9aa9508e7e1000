//! The live camera (cargo feature `realsense`): colour RGB8 and depth Z16 at the same size and
//! rate, depth aligned to colour, the colour stream's intrinsics and the depth unit in the
//! frame geometry. With no camera attached, [`RealSenseCamera::open`] returns
//! [`RealSenseError::NoDevice`].

use super::{RealSenseConfig, RealSenseError};
use aod_stages::pose::TcpPose;
use aod_stages::stage::capture::{CaptureError, FrameBuf, FrameGeometry, FrameSource, Intrinsics};
use realsense_rust::config::Config;
use realsense_rust::context::Context;
use realsense_rust::frame::{ColorFrame, DepthFrame, PixelKind};
use realsense_rust::kind::{Rs2Format, Rs2StreamKind};
use realsense_rust::pipeline::{ActivePipeline, InactivePipeline};
use realsense_rust::processing_blocks::align::Align;
use std::collections::HashSet;
use std::ffi::CString;
use std::time::Duration;

/// What the camera thread opens: the table plus the frame size of `[capture]`.
#[derive(Debug, Clone)]
struct StreamSpec {
    width: u32,
    height: u32,
    fps: usize,
    serial: Option<String>,
    timeout_ms: u64,
}

/// The librealsense objects; they are not `Send`, so they live on the camera's own thread.
struct Device {
    _context: Context,
    pipeline: ActivePipeline,
    align: Align,
    geometry: FrameGeometry,
    timeout: Duration,
}

/// A request to the camera thread: fill these buffers (handed back with the result).
type Request = (Vec<u8>, Vec<u8>);
/// The camera thread's answer: the filled buffers, the depth scale, or an error.
type Reply = Result<(Vec<u8>, Vec<u8>, f64), RealSenseError>;

/// An open RealSense camera. librealsense's objects stay on a thread of their own (they are
/// not `Send`); frames come back through a channel, one copy per frame.
pub struct RealSenseCamera {
    requests: std::sync::mpsc::Sender<Request>,
    replies: std::sync::mpsc::Receiver<Reply>,
    geometry: FrameGeometry,
    buffers: Option<Request>,
}

impl std::fmt::Debug for RealSenseCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RealSenseCamera")
            .field("geometry", &self.geometry)
            .finish()
    }
}

impl RealSenseCamera {
    /// Opens the camera (see [`RealSenseConfig`]) on its own thread; an error when no camera
    /// is attached or it cannot stream the configured size and rate.
    pub fn open(width: u32, height: u32, table: &RealSenseConfig) -> Result<Self, RealSenseError> {
        let config = &StreamSpec {
            width,
            height,
            fps: table.fps,
            serial: table.serial.clone(),
            timeout_ms: table.timeout_ms,
        };
        let (req_tx, req_rx) = std::sync::mpsc::channel::<Request>();
        let (rep_tx, rep_rx) = std::sync::mpsc::channel::<Reply>();
        let (open_tx, open_rx) =
            std::sync::mpsc::channel::<Result<FrameGeometry, RealSenseError>>();
        let config = config.clone();
        std::thread::Builder::new()
            .name("realsense".into())
            .spawn(move || {
                let mut device = match Device::open(&config) {
                    Ok(d) => {
                        let _ = open_tx.send(Ok(d.geometry));
                        d
                    }
                    Err(e) => {
                        let _ = open_tx.send(Err(e));
                        return;
                    }
                };
                while let Ok((mut rgb, mut depth)) = req_rx.recv() {
                    let r = device
                        .grab(&mut rgb, &mut depth)
                        .map(|()| (rgb, depth, device.geometry.depth_scale));
                    if rep_tx.send(r).is_err() {
                        break;
                    }
                }
            })
            .map_err(dev)?;
        let geometry = open_rx
            .recv()
            .map_err(|_| RealSenseError::Device("the camera thread stopped".into()))??;
        Ok(RealSenseCamera {
            requests: req_tx,
            replies: rep_rx,
            buffers: Some((vec![0; geometry.rgb_len()], vec![0; geometry.depth_len()])),
            geometry,
        })
    }
}

fn dev(e: impl std::fmt::Display) -> RealSenseError {
    RealSenseError::Device(e.to_string())
}

impl Device {
    /// Opens the camera, starts colour and depth at the configured size and rate, and reads
    /// the colour intrinsics.
    fn open(config: &StreamSpec) -> Result<Self, RealSenseError> {
        if !(1..=4096).contains(&config.width) || !(1..=4096).contains(&config.height) {
            return Err(RealSenseError::Config {
                field: "width/height",
                message: format!("{}x{} is outside 1..=4096", config.width, config.height),
            });
        }
        if !(1..=300).contains(&config.fps) {
            return Err(RealSenseError::Config {
                field: "fps",
                message: format!("{} is outside 1..=300", config.fps),
            });
        }
        let context = Context::new().map_err(dev)?;
        if context.query_devices(HashSet::new()).is_empty() {
            return Err(RealSenseError::NoDevice(config.serial.clone()));
        }
        let pipeline = InactivePipeline::try_from(&context).map_err(dev)?;
        let mut cfg = Config::new();
        if let Some(serial) = &config.serial {
            let c = CString::new(serial.as_str()).map_err(|_| RealSenseError::Config {
                field: "serial",
                message: "contains a NUL byte".into(),
            })?;
            cfg.enable_device_from_serial(&c).map_err(dev)?;
        }
        let (w, h) = (config.width as usize, config.height as usize);
        cfg.enable_stream(
            Rs2StreamKind::Color,
            None,
            w,
            h,
            Rs2Format::Rgb8,
            config.fps,
        )
        .map_err(dev)?
        .enable_stream(Rs2StreamKind::Depth, None, w, h, Rs2Format::Z16, config.fps)
        .map_err(dev)?;
        if !pipeline.can_resolve(&cfg) {
            return Err(match &config.serial {
                Some(s) => RealSenseError::NoDevice(Some(s.clone())),
                None => RealSenseError::Device(format!(
                    "no attached camera offers colour RGB8 and depth Z16 at {w}x{h} and {} fps",
                    config.fps
                )),
            });
        }
        let pipeline = pipeline.start(Some(cfg)).map_err(dev)?;
        let colour = pipeline
            .profile()
            .streams()
            .iter()
            .find(|s| s.kind() == Rs2StreamKind::Color)
            .ok_or_else(|| RealSenseError::Device("the pipeline has no colour stream".into()))?;
        let k = colour.intrinsics().map_err(dev)?;
        let geometry = FrameGeometry {
            width: config.width,
            height: config.height,
            // Z16 units: librealsense's default depth unit; refined from the first frame.
            depth_scale: 0.001,
            intrinsics: Intrinsics {
                fx: f64::from(k.fx()),
                fy: f64::from(k.fy()),
                cx: f64::from(k.ppx()),
                cy: f64::from(k.ppy()),
            },
        };
        let align = Align::new(Rs2StreamKind::Color, 1).map_err(dev)?;
        tracing::info!(?geometry, "RealSense camera started");
        Ok(Device {
            _context: context,
            pipeline,
            align,
            geometry,
            timeout: Duration::from_millis(config.timeout_ms),
        })
    }

    fn grab(&mut self, rgb: &mut [u8], depth: &mut [u8]) -> Result<(), RealSenseError> {
        let frames = self.pipeline.wait(Some(self.timeout)).map_err(dev)?;
        self.align.queue(frames).map_err(dev)?;
        let aligned = self.align.wait(self.timeout).map_err(dev)?;
        let colour = aligned
            .frames_of_type::<ColorFrame>()
            .into_iter()
            .next()
            .ok_or_else(|| RealSenseError::Device("no colour frame".into()))?;
        let dframe = aligned
            .frames_of_type::<DepthFrame>()
            .into_iter()
            .next()
            .ok_or_else(|| RealSenseError::Device("no depth frame".into()))?;
        let (w, h) = (self.geometry.width as usize, self.geometry.height as usize);
        if colour.width() != w
            || colour.height() != h
            || dframe.width() != w
            || dframe.height() != h
        {
            return Err(RealSenseError::Device(format!(
                "frame sizes colour {}x{} / depth {}x{}, expected {w}x{h}",
                colour.width(),
                colour.height(),
                dframe.width(),
                dframe.height()
            )));
        }
        if let Ok(units) = dframe.depth_units() {
            self.geometry.depth_scale = f64::from(units);
        }
        for (px, out) in colour.iter().zip(rgb.chunks_exact_mut(3)) {
            match px {
                PixelKind::Rgb8 { r, g, b } | PixelKind::Bgr8 { r, g, b } => {
                    out.copy_from_slice(&[*r, *g, *b]);
                }
                other => {
                    return Err(RealSenseError::Device(format!(
                        "colour pixel format {other:?}, expected RGB8"
                    )));
                }
            }
        }
        for (px, out) in dframe.iter().zip(depth.chunks_exact_mut(2)) {
            match px {
                PixelKind::Z16 { depth } => out.copy_from_slice(&depth.to_le_bytes()),
                other => {
                    return Err(RealSenseError::Device(format!(
                        "depth pixel format {other:?}, expected Z16"
                    )));
                }
            }
        }
        Ok(())
    }
}

impl FrameSource for RealSenseCamera {
    fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    fn draw(
        &mut self,
        _pose: &TcpPose,
        _step: u64,
        frame: FrameBuf<'_>,
    ) -> Result<(), CaptureError> {
        let g = self.geometry;
        let FrameBuf { rgb, depth } = frame;
        let lost = || CaptureError::Source("RealSense: the camera thread stopped".into());
        let bufs = self.buffers.take().ok_or_else(lost)?;
        self.requests.send(bufs).map_err(|_| lost())?;
        match self.replies.recv().map_err(|_| lost())? {
            Ok((r, d, scale)) => {
                rgb.copy_from_slice(&r);
                depth.copy_from_slice(&d);
                self.geometry.depth_scale = scale;
                self.buffers = Some((r, d));
                Ok(())
            }
            Err(e) => {
                self.buffers = Some((vec![0; g.rgb_len()], vec![0; g.depth_len()]));
                Err(CaptureError::Source(e.to_string()))
            }
        }
    }
}
