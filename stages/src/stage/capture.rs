//! The capture stage: when the arm has settled at a new step, fill one RGB-D frame, tagged
//! with the pose it was taken from.
//!
//! A frame is one byte buffer: RGB8 rows (`stride = 3·width` bytes each), then Z16 depth
//! (`2·width` bytes a row, little-endian, `depth_scale` metres per unit). The stage writes
//! straight into the buffer it is given, which in the pipeline is the loaned shared-memory
//! sample, so a frame is never copied.

use crate::pose::TcpPose;
use crate::stage::{Sequence, seq_of};
use serde::{Deserialize, Serialize};

/// The pixel format code of an RGB8 image followed by a Z16 depth image in one buffer.
pub const PIXEL_FORMAT_RGB8_Z16: u32 = 1;

/// Pinhole intrinsics in pixels (OpenCV convention: pixel centres at integer coordinates, no
/// distortion). The one intrinsics type of the project: capture backends, the renderer and
/// the frame header all use it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

impl Intrinsics {
    /// Square pixels for a horizontal field of view, the principal point at the image's
    /// centre, `((w − 1)/2, (h − 1)/2)` (the centre between the middle pixel centres).
    pub fn from_hfov(width: u32, height: u32, hfov_deg: f64) -> Self {
        let f = f64::from(width) / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
        Intrinsics {
            fx: f,
            fy: f,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
        }
    }

    /// Projects a camera-frame point `(x, y, z)` to pixel coordinates; `None` behind the
    /// camera.
    pub fn project(&self, x: f64, y: f64, z: f64) -> Option<(f64, f64)> {
        (z > 0.0).then(|| (self.fx * x / z + self.cx, self.fy * y / z + self.cy))
    }
}

/// Size and optics of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameGeometry {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Metres per depth unit.
    pub depth_scale: f64,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
}

impl FrameGeometry {
    /// A geometry with square pixels and the given horizontal field of view; `None` unless
    /// the sizes are positive (at most 8192) and the field of view is in (0°, 180°).
    pub fn new(width: u32, height: u32, hfov_deg: f64) -> Option<Self> {
        let ok = (1..=8192).contains(&width)
            && (1..=8192).contains(&height)
            && hfov_deg > 0.0
            && hfov_deg < 180.0;
        ok.then(|| FrameGeometry {
            width,
            height,
            depth_scale: 0.001,
            intrinsics: Intrinsics::from_hfov(width, height, hfov_deg),
        })
    }

    /// Whether `rgb` and `depth` are exactly this geometry's two images (what every
    /// [`FrameSource::fill`] checks before writing).
    pub fn check_buffers(&self, rgb: &[u8], depth: &[u8]) -> Result<(), CaptureError> {
        if rgb.len() != self.rgb_len() || depth.len() != self.depth_len() {
            return Err(CaptureError::BufferSize {
                got: rgb.len() + depth.len(),
                need: self.len(),
            });
        }
        Ok(())
    }

    /// Bytes per RGB row.
    pub fn rgb_stride(&self) -> usize {
        self.width as usize * 3
    }

    /// Bytes of the RGB image.
    pub fn rgb_len(&self) -> usize {
        self.rgb_stride() * self.height as usize
    }

    /// Bytes of the depth image.
    pub fn depth_len(&self) -> usize {
        self.width as usize * self.height as usize * 2
    }

    /// Bytes of the whole frame (RGB then depth).
    pub fn len(&self) -> usize {
        self.rgb_len() + self.depth_len()
    }

    /// Never true: a geometry has at least one pixel.
    pub fn is_empty(&self) -> bool {
        false
    }
}

/// Why a frame could not be captured.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CaptureError {
    /// The buffer does not have the frame's size.
    #[error("frame buffer has {got} bytes, the frame needs {need}")]
    BufferSize {
        /// Bytes given.
        got: usize,
        /// Bytes needed.
        need: usize,
    },
    /// The camera (or renderer) failed.
    #[error("camera: {0}")]
    Source(String),
}

/// Something that produces RGB-D images: the synthetic pattern, the renderer, a camera.
pub trait FrameSource: Send {
    /// The frames' geometry.
    fn geometry(&self) -> FrameGeometry;
    /// Writes the image seen from the TCP pose `pose` at step `step` into `frame`, whose
    /// buffers fit the geometry (checked by [`FrameSource::fill`]).
    fn draw(&mut self, pose: &TcpPose, step: u64, frame: FrameBuf<'_>) -> Result<(), CaptureError>;

    /// Checks `rgb` ([`FrameGeometry::rgb_len`] bytes) and `depth`
    /// ([`FrameGeometry::depth_len`] bytes) against the geometry, then draws into them.
    fn fill(
        &mut self,
        pose: &TcpPose,
        step: u64,
        rgb: &mut [u8],
        depth: &mut [u8],
    ) -> Result<(), CaptureError> {
        self.geometry().check_buffers(rgb, depth)?;
        self.draw(pose, step, FrameBuf { rgb, depth })
    }
}

/// The two images of a frame, as a [`FrameSource`] writes them: RGB8 rows, then Z16 depth
/// (little-endian), both of the source's geometry.
#[derive(Debug)]
pub struct FrameBuf<'a> {
    /// RGB8, [`FrameGeometry::rgb_len`] bytes.
    pub rgb: &'a mut [u8],
    /// Z16, [`FrameGeometry::depth_len`] bytes.
    pub depth: &'a mut [u8],
}

impl FrameBuf<'_> {
    /// Writes a frame decoded elsewhere: tight RGB8 rows and the depth counts (as Z16, little
    /// endian); an error when the sizes are not the buffers'.
    pub fn put(self, rgb: &[u8], depth: &[u16]) -> Result<(), CaptureError> {
        if self.rgb.len() != rgb.len() || self.depth.len() != depth.len() * 2 {
            return Err(CaptureError::BufferSize {
                got: self.rgb.len() + self.depth.len(),
                need: rgb.len() + depth.len() * 2,
            });
        }
        self.rgb.copy_from_slice(rgb);
        for (dst, v) in self.depth.chunks_exact_mut(2).zip(depth) {
            dst.copy_from_slice(&v.to_le_bytes());
        }
        Ok(())
    }
}

/// A cheap synthetic image: horizontal grey bands whose levels shift with the step, and a
/// constant-distance depth plane (the camera's distance from the base origin).
///
/// It is written with memset-like fills (one per band, one for the depth plane), which
/// run at the memory's store bandwidth: the pattern stands in for the camera's readout, and
/// a latency benchmark should spend its time in the pipeline, not in the mock.
#[derive(Debug, Clone)]
pub struct SyntheticPattern {
    geometry: FrameGeometry,
}

/// Grey bands in a synthetic frame.
const SYNTHETIC_BANDS: usize = 16;

impl SyntheticPattern {
    /// A pattern source of the given geometry.
    pub fn new(geometry: FrameGeometry) -> Self {
        SyntheticPattern { geometry }
    }
}

impl FrameSource for SyntheticPattern {
    fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    fn draw(&mut self, pose: &TcpPose, step: u64, frame: FrameBuf<'_>) -> Result<(), CaptureError> {
        let g = self.geometry;
        let FrameBuf { rgb, depth } = frame;
        let band_rows = (g.height as usize).div_ceil(SYNTHETIC_BANDS).max(1);
        for (b, band) in rgb.chunks_mut(band_rows * g.rgb_stride()).enumerate() {
            // Levels 1..=255: never a black band, so no frame reads as black (a miss).
            let level = 1 + ((16 * b as u64 + 7 * step) % 255) as u8;
            stream_fill(band, [level; 16]);
        }
        let [x, y, z, ..] = pose.0;
        let metres = (x * x + y * y + z * z).sqrt();
        let units = if metres.is_finite() && g.depth_scale > 0.0 {
            (metres / g.depth_scale).clamp(0.0, f64::from(u16::MAX)) as u16
        } else {
            0
        };
        let mut pattern = [0u8; 16];
        for px in pattern.chunks_exact_mut(2) {
            px.copy_from_slice(&units.to_le_bytes());
        }
        // Whole pixels: the pattern's phase is taken from the plane's first byte.
        stream_fill(depth, pattern);
        Ok(())
    }
}

/// Fills `dst` with `pattern` repeated (phase taken from `dst`'s start), bypassing the CPU
/// caches where the target has streaming stores: a camera's DMA does not evict the
/// consumers' working set either, and a mock that did would add cache misses to every hop
/// after it.
fn stream_fill(dst: &mut [u8], pattern: [u8; 16]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__m128i, _mm_loadu_si128, _mm_sfence, _mm_stream_si128};
        let head = dst.as_ptr().align_offset(16).min(dst.len());
        let (start, rest) = dst.split_at_mut(head);
        for (i, b) in start.iter_mut().enumerate() {
            *b = pattern[i % 16];
        }
        let mut rotated = [0u8; 16];
        for (i, b) in rotated.iter_mut().enumerate() {
            *b = pattern[(i + head) % 16];
        }
        let (blocks, tail) = rest.as_chunks_mut::<16>();
        debug_assert!(blocks.is_empty() || blocks.as_ptr().align_offset(16) == 0);
        #[allow(unsafe_code)]
        // SAFETY (the frame's write into the shared-memory loan): SSE2 is part of the x86_64
        // baseline. `rotated` is a 16-byte array, read unaligned. Each `block` is a 16-byte
        // chunk of `dst` (exclusively borrowed), 16-byte aligned because `rest` starts at
        // `dst`'s first 16-byte boundary; the fence orders the streaming stores before
        // anything the caller does next (the send).
        unsafe {
            let v = _mm_loadu_si128(rotated.as_ptr().cast::<__m128i>());
            for block in blocks.iter_mut() {
                _mm_stream_si128(block.as_mut_ptr().cast::<__m128i>(), v);
            }
            _mm_sfence();
        }
        for (i, b) in tail.iter_mut().enumerate() {
            *b = rotated[i % 16];
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let (blocks, tail) = dst.as_chunks_mut::<16>();
        blocks.fill(pattern);
        for (i, b) in tail.iter_mut().enumerate() {
            *b = pattern[i % 16];
        }
    }
}

/// What the capture stage wrote: the metadata of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CapturedFrame {
    /// The step the frame belongs to.
    pub step: u64,
    /// The TCP pose it was taken from.
    pub pose: TcpPose,
    /// Its geometry.
    pub geometry: FrameGeometry,
}

/// The capture stage.
pub struct CaptureStage {
    source: Box<dyn FrameSource>,
    seq: Sequence,
    frames: u64,
}

impl CaptureStage {
    /// A capture stage over a frame source.
    pub fn new(source: Box<dyn FrameSource>) -> Self {
        CaptureStage {
            source,
            seq: Sequence::default(),
            frames: 0,
        }
    }

    /// The frames' geometry (the size of the buffer [`CaptureStage::capture`] needs).
    pub fn geometry(&self) -> FrameGeometry {
        self.source.geometry()
    }

    /// Whether an arm state at `step` calls for a frame: the arm has settled and no frame
    /// has been taken at this step yet.
    pub fn wants(&self, step: u64, settled: bool) -> bool {
        settled && self.seq.is_new(seq_of(step))
    }

    /// Fills `buf` (RGB then depth) with the frame seen from `pose` at `step`.
    pub fn capture(
        &mut self,
        step: u64,
        pose: &TcpPose,
        buf: &mut [u8],
    ) -> Result<CapturedFrame, CaptureError> {
        let geometry = self.source.geometry();
        if buf.len() != geometry.len() {
            return Err(CaptureError::BufferSize {
                got: buf.len(),
                need: geometry.len(),
            });
        }
        let (rgb, depth) = buf.split_at_mut(geometry.rgb_len());
        self.source.fill(pose, step, rgb, depth)?;
        self.seq.advance(seq_of(step));
        self.frames += 1;
        Ok(CapturedFrame {
            step,
            pose: *pose,
            geometry,
        })
    }

    /// Frames captured so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn geometry() -> FrameGeometry {
        FrameGeometry::new(64, 48, 60.0).unwrap()
    }

    fn stage() -> CaptureStage {
        CaptureStage::new(Box::new(SyntheticPattern::new(geometry())))
    }

    const POSE: TcpPose = TcpPose([0.0, 0.0, 3.0, 0.0, 0.0, 0.0]);

    #[test]
    fn a_step_is_captured_only_once_the_arm_settled() {
        let stage = stage();
        assert!(!stage.wants(0, false));
        assert!(stage.wants(0, true));
    }

    #[test]
    fn each_step_is_captured_once() {
        let mut stage = stage();
        let mut buf = vec![0u8; geometry().len()];
        assert_eq!(stage.capture(0, &POSE, &mut buf).unwrap().step, 0);
        assert!(!stage.wants(0, true), "step 0 again");
        assert!(stage.wants(1, true), "the next step");
        assert_eq!(stage.frames(), 1);
    }

    #[test]
    fn the_synthetic_depth_plane_is_at_the_camera_height_in_millimetres() {
        let g = geometry();
        let mut buf = vec![0u8; g.len()];
        stage().capture(0, &POSE, &mut buf).unwrap();
        assert!(
            buf[g.rgb_len()..]
                .chunks_exact(2)
                .all(|px| u16::from_le_bytes([px[0], px[1]]) == 3000),
            "the whole depth plane is at 3 m"
        );
    }

    #[test]
    fn the_synthetic_pattern_changes_with_the_step() {
        let mut stage = stage();
        let mut buf = vec![0u8; geometry().len()];
        stage.capture(0, &POSE, &mut buf).unwrap();
        let before = buf.clone();
        stage.capture(1, &POSE, &mut buf).unwrap();
        assert_ne!(before, buf);
    }

    #[test]
    fn a_buffer_of_the_wrong_size_is_refused_and_not_counted() {
        let mut stage = stage();
        let mut short = vec![0u8; 10];
        assert!(matches!(
            stage.capture(0, &POSE, &mut short),
            Err(CaptureError::BufferSize { .. })
        ));
        assert_eq!(stage.frames(), 0);
    }

    /// A 3x3 synthetic frame at 1.5 m, step 3: (rgb, depth).
    fn small_frame() -> (FrameGeometry, Vec<u8>, Vec<u8>) {
        let g = FrameGeometry::new(3, 3, 60.0).unwrap();
        let mut src = SyntheticPattern::new(g);
        let mut rgb = vec![0u8; g.rgb_len()];
        let mut depth = vec![0u8; g.depth_len()];
        let pose = TcpPose([0.0, 1.5, 0.0, 0.0, 0.0, 0.0]);
        src.fill(&pose, 3, &mut rgb, &mut depth).unwrap();
        (g, rgb, depth)
    }

    #[test]
    fn synthetic_depth_plane_covers_sizes_not_a_multiple_of_four_pixels() {
        let (_, _, depth) = small_frame();
        assert!(
            depth
                .chunks_exact(2)
                .all(|px| u16::from_le_bytes([px[0], px[1]]) == 1500)
        );
    }

    #[test]
    fn synthetic_bands_cover_sizes_not_a_multiple_of_four_pixels() {
        let (g, rgb, _) = small_frame();
        // Three rows, one band each: levels 1 + (16·band + 7·step) mod 255.
        for (b, row) in rgb.chunks_exact(g.rgb_stride()).enumerate() {
            assert!(
                row.iter().all(|&v| usize::from(v) == 22 + 16 * b),
                "row {b}"
            );
        }
    }

    #[test]
    fn no_step_makes_a_synthetic_band_black() {
        // A black frame reads as a missed detection.
        let tall = FrameGeometry::new(8, 32, 60.0).unwrap();
        let mut src = SyntheticPattern::new(tall);
        let mut rgb = vec![0u8; tall.rgb_len()];
        let mut depth = vec![0u8; tall.depth_len()];
        let pose = TcpPose([0.0, 1.5, 0.0, 0.0, 0.0, 0.0]);
        for step in 0..600 {
            src.fill(&pose, step, &mut rgb, &mut depth).unwrap();
            assert!(rgb.iter().all(|&v| v != 0), "step {step}");
        }
    }

    #[test]
    fn stream_fill_repeats_the_pattern_at_any_alignment_and_length() {
        let pattern: [u8; 16] = std::array::from_fn(|i| i as u8 + 1);
        let mut buf = [0u8; 200];
        for start in 0..17 {
            for len in [0, 1, 15, 16, 17, 40, 150] {
                buf.fill(0);
                stream_fill(&mut buf[start..start + len], pattern);
                for (i, &b) in buf.iter().enumerate() {
                    let want = if (start..start + len).contains(&i) {
                        pattern[(i - start) % 16]
                    } else {
                        0
                    };
                    assert_eq!(b, want, "start {start} len {len} at {i}");
                }
            }
        }
    }

    #[test]
    fn a_frame_is_five_bytes_a_pixel() {
        let g = FrameGeometry::new(1280, 720, 69.0).unwrap();
        assert_eq!(g.len(), 1280 * 720 * 5);
    }

    #[test]
    fn an_empty_frame_is_no_geometry() {
        assert!(FrameGeometry::new(0, 720, 69.0).is_none());
    }

    #[test]
    fn a_field_of_view_of_180_degrees_is_no_geometry() {
        assert!(FrameGeometry::new(10, 10, 180.0).is_none());
    }
}
