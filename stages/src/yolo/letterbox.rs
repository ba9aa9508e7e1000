//! Letterboxing exactly as ultralytics does it (`LetterBox(auto=False)` / YOLOv5
//! `letterbox(auto=False)`): scale by `r = min(H/h, W/w)`, resize to `round(w·r) × round(h·r)`
//! bilinearly (pixel centres at half-integers, as `cv2.INTER_LINEAR`), pad with grey 114 split
//! evenly (`round(d/2 − 0.1)` before, `round(d/2 + 0.1)` after), and map boxes back by
//! removing the pad and dividing by the gain (`scale_boxes`).
//!
//! The reference is the generic per-pixel float bilinear behind [`Letterbox::apply_rgb8`].
//! What the detector runs, [`Letterbox::apply_chw`] into the network's planar 0..1 tensor,
//! gives its values bit for bit (tested, by proptest over random geometries) with three
//! kernels: a copy at gain 1 (640×480 into 640×640); for an exact 2× downscale (the
//! deployment case, 1280×720 into 640×640) the integer 2×2 mean `(a+b+c+d+2)>>2`, which is
//! what the float bilinear gives there and what OpenCV's `INTER_LINEAR` does for it (its
//! `INTER_AREA` fast path); and otherwise a separable bilinear with the reference's float
//! operations in its order, each source row interpolated once. The padding is the same in
//! every frame of one geometry, so a caller that keeps its tensor fills it once
//! ([`Letterbox::apply_chw`] or [`Letterbox::fill_pad_chw`]) and then writes only the picture
//! ([`Letterbox::apply_chw_picture`]). `cargo bench -p aod-stages --bench letterbox` times
//! them against the old scalar `apply_chw`.
//!
//! ```
//! use aod_stages::yolo::Letterbox;
//!
//! let l = Letterbox::new(1280, 720, 640, 640);
//! assert_eq!((l.new_w, l.new_h, l.pad_top), (640, 360, 140));
//! let frame = vec![0u8; 1280 * 720 * 3];
//! let mut tensor = vec![0f32; 3 * 640 * 640];
//! // The first frame: padding and picture. The next ones of this size: the picture only.
//! l.apply_chw(&frame, 1280 * 3, false, &mut tensor);
//! l.apply_chw_picture(&frame, 1280 * 3, false, &mut tensor);
//! assert!(tensor[0] > 0.44 && tensor[140 * 640] == 0.0);
//! ```

/// The geometry of one letterbox: from a `src_w × src_h` frame to a `dst_w × dst_h` input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Source width, pixels.
    pub src_w: u32,
    /// Source height, pixels.
    pub src_h: u32,
    /// Network input width.
    pub dst_w: u32,
    /// Network input height.
    pub dst_h: u32,
    /// The gain `r = min(dst_h/src_h, dst_w/src_w)`.
    pub gain: f64,
    /// Width of the resized image inside the input.
    pub new_w: u32,
    /// Height of the resized image inside the input.
    pub new_h: u32,
    /// Left padding, pixels.
    pub pad_left: u32,
    /// Top padding, pixels.
    pub pad_top: u32,
}

/// The grey ultralytics pads with.
pub const PAD_VALUE: u8 = 114;

/// Python's `round` (half to even), which ultralytics' padding arithmetic uses.
fn py_round(x: f64) -> f64 {
    let r = x.round();
    if (x - x.trunc()).abs() == 0.5 {
        2.0 * (x / 2.0).round()
    } else {
        r
    }
}

impl Letterbox {
    /// The letterbox from a frame size to an input size (all sizes positive).
    pub fn new(src_w: u32, src_h: u32, dst_w: u32, dst_h: u32) -> Self {
        let (sw, sh, dw, dh) = (
            f64::from(src_w.max(1)),
            f64::from(src_h.max(1)),
            f64::from(dst_w.max(1)),
            f64::from(dst_h.max(1)),
        );
        let gain = (dh / sh).min(dw / sw);
        let new_w = (py_round(sw * gain) as u32).clamp(1, dst_w.max(1));
        let new_h = (py_round(sh * gain) as u32).clamp(1, dst_h.max(1));
        let pw = (dw - f64::from(new_w)) / 2.0;
        let ph = (dh - f64::from(new_h)) / 2.0;
        Letterbox {
            src_w,
            src_h,
            dst_w,
            dst_h,
            gain,
            new_w,
            new_h,
            pad_left: py_round(pw - 0.1).max(0.0) as u32,
            pad_top: py_round(ph - 0.1).max(0.0) as u32,
        }
    }

    /// Maps a box `[x0, y0, x1, y1]` in input pixels back to frame pixels, clipped to the
    /// frame (ultralytics `scale_boxes`: the pad is recomputed from the gain).
    pub fn to_frame(&self, b: [f32; 4]) -> [f32; 4] {
        let g = self.gain;
        let pad_x = py_round((f64::from(self.dst_w) - f64::from(self.src_w) * g) / 2.0 - 0.1);
        let pad_y = py_round((f64::from(self.dst_h) - f64::from(self.src_h) * g) / 2.0 - 0.1);
        let (w, h) = (f64::from(self.src_w), f64::from(self.src_h));
        let fx = |x: f32| ((f64::from(x) - pad_x) / g).clamp(0.0, w) as f32;
        let fy = |y: f32| ((f64::from(y) - pad_y) / g).clamp(0.0, h) as f32;
        [fx(b[0]), fy(b[1]), fx(b[2]), fy(b[3])]
    }

    /// Maps a box in frame pixels into input pixels (the inverse of [`Letterbox::to_frame`]
    /// inside the picture; used for training labels).
    pub fn to_input(&self, b: [f32; 4]) -> [f32; 4] {
        let g = self.gain;
        let pad_x = py_round((f64::from(self.dst_w) - f64::from(self.src_w) * g) / 2.0 - 0.1);
        let pad_y = py_round((f64::from(self.dst_h) - f64::from(self.src_h) * g) / 2.0 - 0.1);
        let fx = |x: f32| (f64::from(x) * g + pad_x) as f32;
        let fy = |y: f32| (f64::from(y) * g + pad_y) as f32;
        [fx(b[0]), fy(b[1]), fx(b[2]), fy(b[3])]
    }

    /// Letterboxes an interleaved 8-bit RGB (or BGR with `bgr = true`) frame with row stride
    /// `stride` bytes into an interleaved RGB8 input image (`dst_w·dst_h·3` bytes).
    /// `src` must hold `stride·(src_h−1) + 3·src_w` bytes (checked by the caller).
    pub fn apply_rgb8(&self, src: &[u8], stride: usize, bgr: bool, dst: &mut [u8]) {
        self.apply(src, stride, bgr, |i, c, v| dst[i * 3 + c] = v);
    }

    /// Letterboxes into a planar CHW float tensor scaled to 0..1 (`3·dst_w·dst_h` values),
    /// what the network takes: straight from the frame (the loaned sample in the detect
    /// stage) into the tensor, no intermediate image. The same values as the generic path
    /// ([`Letterbox::apply_rgb8`] scaled by 1/255, bit for bit): the padding is filled in
    /// runs, then [`Letterbox::apply_chw_picture`] writes the picture. Correct for any buffer,
    /// a fresh one included.
    pub fn apply_chw(&self, src: &[u8], stride: usize, bgr: bool, dst: &mut [f32]) {
        let plane = self.dst_w as usize * self.dst_h as usize;
        let Some(dst) = dst.get_mut(..3 * plane) else {
            return;
        };
        self.fill_pad_chw(dst);
        self.apply_chw_picture(src, stride, bgr, dst);
    }

    /// The red, green and blue planes of a CHW tensor (`3·dst_w·dst_h` values; `None` when
    /// shorter) that a frame in `bgr` order or not is written into: for BGR the first plane
    /// takes the frame's third channel.
    pub fn rgb_planes<'a>(&self, dst: &'a mut [f32], bgr: bool) -> Option<[&'a mut [f32]; 3]> {
        let plane = self.dst_w as usize * self.dst_h as usize;
        let dst = dst.get_mut(..3 * plane)?;
        let (p0, rest) = dst.split_at_mut(plane);
        let (p1, p2) = rest.split_at_mut(plane);
        let mut planes = [p0, p1, p2];
        if bgr {
            planes.swap(0, 2);
        }
        Some(planes)
    }

    /// Fills the padding of a CHW tensor (`3·dst_w·dst_h` values; a shorter one is left
    /// alone) with grey 114 scaled to 0..1, leaving the picture area as it is.
    pub fn fill_pad_chw(&self, dst: &mut [f32]) {
        let (dw, dh) = (self.dst_w as usize, self.dst_h as usize);
        let (nw, nh) = (self.new_w as usize, self.new_h as usize);
        let (pl, pt) = (self.pad_left as usize, self.pad_top as usize);
        let plane = dw * dh;
        let pad = scale(PAD_VALUE);
        let Some(dst) = dst.get_mut(..3 * plane) else {
            return;
        };
        for p in dst.chunks_exact_mut(plane.max(1)) {
            p[..(pt * dw).min(plane)].fill(pad);
            p[((pt + nh) * dw).min(plane)..].fill(pad);
            for line in p.chunks_exact_mut(dw.max(1)).take(pt + nh).skip(pt) {
                line[..pl.min(dw)].fill(pad);
                line[(pl + nw).min(dw)..].fill(pad);
            }
        }
    }

    /// Writes only the picture part of the CHW tensor of [`Letterbox::apply_chw`], the
    /// padding untouched: for a tensor whose padding the caller has already filled for this
    /// geometry (by [`Letterbox::apply_chw`] or [`Letterbox::fill_pad_chw`]), since the
    /// padding is the same in every frame. Three kernels, each giving the generic path's
    /// values bit for bit: a copy for gain 1, the 2×2 box `(a+b+c+d+2)>>2` for an exact 2×
    /// downscale (the deployment case, 1280×720 into 640×640), and a separable bilinear for
    /// the rest (the generic path's float operations in its order, rows cached).
    pub fn apply_chw_picture(&self, src: &[u8], stride: usize, bgr: bool, dst: &mut [f32]) {
        let Some(planes) = self.rgb_planes(dst, bgr) else {
            return;
        };
        if self.new_w == 0 || self.new_h == 0 || self.src_w == 0 || self.src_h == 0 {
            return;
        }
        let (sw, sh) = (self.src_w as usize, self.src_h as usize);
        let (nw, nh) = (self.new_w as usize, self.new_h as usize);
        // Below 2^22 the float taps of the generic path are exact: x + 0.5, times 1 or 2,
        // minus 0.5, so gain 1 samples pixel x and gain 1/2 averages pixels 2x and 2x + 1.
        let exact = nw < 1 << 22 && nh < 1 << 22;
        let mut out = Rows::new(self, planes);
        if exact && sw == nw && sh == nh {
            copy_rows(&mut out, src, stride, sw);
        } else if exact && sw == 2 * nw && sh == 2 * nh {
            halve_rows(&mut out, src, stride, sw);
        } else {
            self.bilinear_rows(&mut out, src, stride);
        }
    }

    /// The general case: per output row, each of the two source rows it reads is
    /// interpolated horizontally into three planar f32 rows (kept while the next output row
    /// reads the same source row), then blended vertically, rounded and scaled in one loop
    /// per plane that the compiler vectorises. The float operations are the generic path's,
    /// in its order, so the values are its values.
    fn bilinear_rows(&self, out: &mut Rows<'_>, src: &[u8], stride: usize) {
        let sw = self.src_w as usize;
        let width = out.width;
        let cols = self.column_taps(width);
        // Two cached horizontal passes: (source row, three planar rows).
        let mut cache: [(usize, [Vec<f32>; 3]); 2] = [
            (usize::MAX, std::array::from_fn(|_| vec![0f32; width])),
            (usize::MAX, std::array::from_fn(|_| vec![0f32; width])),
        ];
        for y in 0..out.height {
            let (y0, y1, wy) = self.row_taps(y);
            for want in [y0, y1] {
                if cache.iter().any(|(r, _)| *r == want) {
                    continue;
                }
                // Evict the slot that is neither y0 nor y1.
                let slot = usize::from(cache[0].0 == y0 || cache[0].0 == y1);
                let Some(row) = src.get(want * stride..want * stride + sw * 3) else {
                    return;
                };
                let (r, [h0, h1, h2]) = &mut cache[slot];
                *r = want;
                for (((&(c0, c1, wx), h0), h1), h2) in cols
                    .iter()
                    .zip(h0.iter_mut())
                    .zip(h1.iter_mut())
                    .zip(h2.iter_mut())
                {
                    let (a, b) = (&row[c0..c0 + 3], &row[c1..c1 + 3]);
                    let lerp = |c: usize| {
                        let (a, b) = (f32::from(a[c]), f32::from(b[c]));
                        a + (b - a) * wx
                    };
                    *h0 = lerp(0);
                    *h1 = lerp(1);
                    *h2 = lerp(2);
                }
            }
            let top = if cache[0].0 == y0 { 0 } else { 1 };
            let bot = if cache[0].0 == y1 { 0 } else { 1 };
            let (top, bot) = (&cache[top].1, &cache[bot].1);
            for (c, p) in out.line(y).into_iter().enumerate() {
                for ((o, &t), &b) in p.iter_mut().zip(&top[c]).zip(&bot[c]) {
                    let v = t + (b - t) * wy;
                    *o = floor_u8((v + 0.5).clamp(0.0, 255.0)) * (1.0 / 255.0);
                }
            }
        }
    }

    /// The source taps of the picture's columns `0..n`: the byte offsets in a source row of
    /// the two RGB8 pixels each blends, and the weight of the second.
    pub fn column_taps(&self, n: usize) -> Vec<(usize, usize, f32)> {
        let scale = self.src_w as f32 / self.new_w as f32;
        (0..n)
            .map(|x| {
                let (x0, x1, w) = tap(x, scale, self.src_w as usize);
                (x0 * 3, x1 * 3, w)
            })
            .collect()
    }

    /// The source taps of the picture's row `y`: the two source rows it blends and the weight
    /// of the second.
    pub fn row_taps(&self, y: usize) -> (usize, usize, f32) {
        tap(
            y,
            self.src_h as f32 / self.new_h as f32,
            self.src_h as usize,
        )
    }

    fn apply(&self, src: &[u8], stride: usize, bgr: bool, mut put: impl FnMut(usize, usize, u8)) {
        let (dw, dh) = (self.dst_w as usize, self.dst_h as usize);
        let (nw, nh) = (self.new_w as usize, self.new_h as usize);
        let (pl, pt) = (self.pad_left as usize, self.pad_top as usize);
        let cols = self.column_taps(nw);
        let order: [usize; 3] = if bgr { [2, 1, 0] } else { [0, 1, 2] };
        for y in 0..dh {
            let inside_y = y >= pt && y < pt + nh;
            let (r0, r1, wy) = if inside_y {
                let (y0, y1, wy) = self.row_taps(y - pt);
                (y0 * stride, y1 * stride, wy)
            } else {
                (0, 0, 0.0)
            };
            for x in 0..dw {
                let i = y * dw + x;
                if !inside_y || x < pl || x >= pl + nw {
                    for c in 0..3 {
                        put(i, c, PAD_VALUE);
                    }
                    continue;
                }
                let (c0, c1, wx) = cols[x - pl];
                for (c, &o) in order.iter().enumerate() {
                    let a = f32::from(src[r0 + c0 + o]);
                    let b = f32::from(src[r0 + c1 + o]);
                    let d = f32::from(src[r1 + c0 + o]);
                    let e = f32::from(src[r1 + c1 + o]);
                    let top = a + (b - a) * wx;
                    let bot = d + (e - d) * wx;
                    let v = top + (bot - top) * wy;
                    put(i, c, (v + 0.5).clamp(0.0, 255.0) as u8);
                }
            }
        }
    }
}

/// The bilinear taps of output sample `i` along an axis of `n` source samples, `scale` source
/// samples per output sample, as cv2 takes them (half-pixel centres, clamped at the edges):
/// the two source indices and the weight of the second.
#[inline(always)]
fn tap(i: usize, scale: f32, n: usize) -> (usize, usize, f32) {
    let f = ((i as f32 + 0.5) * scale - 0.5).max(0.0);
    let i0 = (f.floor() as usize).min(n - 1);
    let i1 = (i0 + 1).min(n - 1);
    (i0, i1, f - i0 as f32)
}

/// The u8 → 0..1 conversion the network input uses (bit for bit the same everywhere).
#[inline(always)]
fn scale(v: u8) -> f32 {
    f32::from(v) * (1.0 / 255.0)
}

/// `q as u8` as an f32 for `0 ≤ q ≤ 255` (the reference's rounding after its clamp), in
/// operations that vectorise on any x86-64: `as` to an integer saturates, which the compiler
/// turns into scalar code, and `floor` is a libm call without SSE4.1. Adding 2^23 rounds `q`
/// to the nearest integer (its ulp there is 1), which is one too many when it rounded up.
#[inline(always)]
fn floor_u8(q: f32) -> f32 {
    const ROUND: f32 = 8_388_608.0;
    let r = (q + ROUND) - ROUND;
    if r > q { r - 1.0 } else { r }
}

/// The picture rows of the three output planes (in RGB order, whatever the source order).
struct Rows<'a> {
    /// The R, G and B planes, `dst_w·dst_h` values each.
    planes: [&'a mut [f32]; 3],
    /// Output row width, `dst_w`.
    stride: usize,
    /// First picture column (the left padding).
    left: usize,
    /// First picture row (the top padding).
    top: usize,
    /// Picture width, clipped to the input.
    width: usize,
    /// Picture height, clipped to the input.
    height: usize,
}

impl<'a> Rows<'a> {
    fn new(l: &Letterbox, planes: [&'a mut [f32]; 3]) -> Self {
        let (dw, dh) = (l.dst_w as usize, l.dst_h as usize);
        let (left, top) = (l.pad_left as usize, l.pad_top as usize);
        Rows {
            planes,
            stride: dw,
            left,
            top,
            width: (l.new_w as usize).min(dw.saturating_sub(left)),
            height: (l.new_h as usize).min(dh.saturating_sub(top)),
        }
    }

    /// Picture row `y` (0 = the first picture row) of the three planes.
    fn line(&mut self, y: usize) -> [&mut [f32]; 3] {
        let start = (self.top + y) * self.stride + self.left;
        let range = start..start + self.width;
        let [r, g, b] = &mut self.planes;
        [&mut r[range.clone()], &mut g[range.clone()], &mut b[range]]
    }
}

/// Gain 1: each picture row is its source row, split into planes and scaled.
fn copy_rows(out: &mut Rows<'_>, src: &[u8], stride: usize, sw: usize) {
    for y in 0..out.height {
        let Some(row) = src.get(y * stride..y * stride + sw * 3) else {
            return;
        };
        let [r, g, b] = out.line(y);
        for (((px, r), g), b) in row.chunks_exact(3).zip(r).zip(g).zip(b) {
            *r = scale(px[0]);
            *g = scale(px[1]);
            *b = scale(px[2]);
        }
    }
}

/// An exact 2× downscale: each output pixel is the rounded mean `(a+b+c+d+2)>>2` of its 2×2
/// block, which is what the generic path's float bilinear gives there (weights ½, every
/// sum exact) and what OpenCV's `INTER_LINEAR` does for it (its `INTER_AREA` fast path).
/// The two source rows are summed into one u16 row first (a loop that vectorises), then
/// pairs of pixels are added, rounded, split into planes and scaled.
fn halve_rows(out: &mut Rows<'_>, src: &[u8], stride: usize, sw: usize) {
    let mut sums = vec![0u16; sw * 3];
    for y in 0..out.height {
        let (r0, r1) = (2 * y * stride, (2 * y + 1) * stride);
        let (Some(row0), Some(row1)) = (src.get(r0..r0 + sw * 3), src.get(r1..r1 + sw * 3)) else {
            return;
        };
        for ((s, &a), &b) in sums.iter_mut().zip(row0).zip(row1) {
            *s = u16::from(a) + u16::from(b);
        }
        let [r, g, b] = out.line(y);
        for (((s, r), g), b) in sums.chunks_exact(6).zip(r).zip(g).zip(b) {
            // A mean is at most 255: the same float as `scale` of it as a u8.
            let mean = |c: usize| f32::from((s[c] + s[c + 3] + 2) >> 2) * (1.0 / 255.0);
            *r = mean(0);
            *g = mean(1);
            *b = mean(2);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_frame_is_scaled_to_fit_and_padded_on_its_short_side() {
        let l = Letterbox::new(640, 480, 640, 640);
        assert_eq!((l.new_w, l.new_h, l.pad_left, l.pad_top), (640, 480, 0, 80));
        let l = Letterbox::new(640, 480, 256, 256);
        assert_eq!((l.new_w, l.new_h, l.pad_left, l.pad_top), (256, 192, 0, 32));
        let l = Letterbox::new(1280, 720, 640, 640);
        assert_eq!(
            (l.new_w, l.new_h, l.pad_left, l.pad_top),
            (640, 360, 0, 140)
        );
    }

    #[test]
    fn an_odd_padding_goes_after_the_frame_as_ultralytics_does() {
        // 2·r pad split 0 before / 1 after.
        let l = Letterbox::new(100, 99, 64, 64);
        assert_eq!((l.new_w, l.new_h), (64, 63));
        assert_eq!(l.pad_top, 0);
    }

    /// A white square (300..380, 100..180) on a black VGA frame, letterboxed into 256x256.
    fn square() -> (Letterbox, Vec<u8>) {
        let (w, h) = (640usize, 480usize);
        let mut src = vec![0u8; w * h * 3];
        for y in 100..180 {
            for x in 300..380 {
                src[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&[255, 255, 255]);
            }
        }
        let l = Letterbox::new(640, 480, 256, 256);
        let mut dst = vec![0u8; 256 * 256 * 3];
        l.apply_rgb8(&src, w * 3, false, &mut dst);
        (l, dst)
    }

    #[test]
    fn the_padding_is_grey_114_up_to_the_frame() {
        let (_, dst) = square();
        assert_eq!(&dst[..3], &[114, 114, 114]);
        assert_eq!(dst[(31 * 256) * 3], 114, "the last padding row");
        assert_eq!(dst[(32 * 256) * 3], 0, "the first frame row");
    }

    #[test]
    fn pixels_land_where_the_geometry_says() {
        // The square's box in the input maps back onto the square in the frame.
        let (l, dst) = square();
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for y in 0..256 {
            for x in 0..256 {
                if dst[(y * 256 + x) * 3] > 128 && dst[(y * 256 + x) * 3] != 114 {
                    x0 = x0.min(x);
                    y0 = y0.min(y);
                    x1 = x1.max(x + 1);
                    y1 = y1.max(y + 1);
                }
            }
        }
        let back = l.to_frame([x0 as f32, y0 as f32, x1 as f32, y1 as f32]);
        for (a, b) in back.iter().zip([300.0, 100.0, 380.0, 180.0]) {
            assert!((a - b).abs() <= 2.5, "{back:?}");
        }
    }

    /// A 16x16 frame of one BGR-or-RGB colour (10, 20, 30).
    fn flat() -> (Letterbox, Vec<u8>) {
        (
            Letterbox::new(16, 16, 16, 16),
            [10u8, 20, 30].repeat(16 * 16),
        )
    }

    #[test]
    fn bgr_is_swapped() {
        let (l, src) = flat();
        let mut dst = vec![0u8; 16 * 16 * 3];
        l.apply_rgb8(&src, 48, true, &mut dst);
        assert_eq!(&dst[..3], &[30, 20, 10]);
    }

    #[test]
    fn the_chw_tensor_holds_each_channel_as_a_plane_scaled_to_1() {
        let (l, src) = flat();
        let mut t = vec![0f32; 3 * 256];
        l.apply_chw(&src, 48, false, &mut t);
        assert!((t[0] - 10.0 / 255.0).abs() < 1e-6, "{}", t[0]);
        assert!((t[512] - 30.0 / 255.0).abs() < 1e-6, "{}", t[512]);
    }

    /// The tensor of the generic path: [`Letterbox::apply`] into CHW, scaled by 1/255.
    fn generic_chw(l: &Letterbox, src: &[u8], stride: usize, bgr: bool) -> Vec<f32> {
        let plane = l.dst_w as usize * l.dst_h as usize;
        let mut out = vec![0f32; 3 * plane];
        l.apply(src, stride, bgr, |i, c, v| {
            out[c * plane + i] = f32::from(v) * (1.0 / 255.0)
        });
        out
    }

    /// A frame of `stride·h` bytes of fixed pseudo-random noise.
    fn noise(stride: usize, h: u32, seed: u64) -> Vec<u8> {
        (0..stride * h as usize)
            .map(|i| ((i as u64).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 7) as u8)
            .collect()
    }

    /// The letterbox and a noise frame of the deployment case, 1280x720 into 640x640.
    fn hd() -> (Letterbox, Vec<u8>) {
        (Letterbox::new(1280, 720, 640, 640), noise(1280 * 3, 720, 7))
    }

    #[test]
    fn an_exact_2x_downscale_is_the_rounded_mean_of_each_2x2_block() {
        // OpenCV's INTER_LINEAR takes its INTER_AREA fast path for an exact 2x downscale of
        // an 8-bit image: (a+b+c+d+2)>>2. The generic float bilinear gives the same.
        let (l, src) = hd();
        let mut dst = vec![0u8; 640 * 640 * 3];
        l.apply_rgb8(&src, 1280 * 3, false, &mut dst);
        for y in 0..360 {
            for x in 0..640 {
                for c in 0..3 {
                    let at = |yy: usize, xx: usize| u16::from(src[yy * 1280 * 3 + xx * 3 + c]);
                    let s = at(2 * y, 2 * x)
                        + at(2 * y, 2 * x + 1)
                        + at(2 * y + 1, 2 * x)
                        + at(2 * y + 1, 2 * x + 1);
                    let got = dst[((y + 140) * 640 + x) * 3 + c];
                    assert_eq!(u16::from(got), (s + 2) >> 2, "({x}, {y}) channel {c}");
                }
            }
        }
    }

    #[test]
    fn the_deployment_tensor_is_the_generic_letterbox_bit_for_bit() {
        let (l, src) = hd();
        let mut fast = vec![-1f32; 3 * 640 * 640];
        l.apply_chw(&src, 1280 * 3, true, &mut fast);
        let want = generic_chw(&l, &src, 1280 * 3, true);
        assert!(
            fast.iter()
                .zip(&want)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
    }

    #[test]
    fn at_gain_1_the_picture_is_the_frame_scaled_to_1() {
        let l = Letterbox::new(640, 480, 640, 640);
        let src = noise(640 * 3, 480, 3);
        let mut t = vec![-1f32; 3 * 640 * 640];
        l.apply_chw(&src, 640 * 3, false, &mut t);
        for (i, px) in src.chunks_exact(3).enumerate() {
            for (c, &v) in px.iter().enumerate() {
                let got = t[c * 640 * 640 + 80 * 640 + i];
                assert_eq!(got.to_bits(), (f32::from(v) * (1.0 / 255.0)).to_bits());
            }
        }
    }

    #[test]
    fn the_picture_path_leaves_the_padding_as_it_is() {
        let (l, src) = hd();
        let mut t = vec![-1f32; 3 * 640 * 640];
        l.apply_chw_picture(&src, 1280 * 3, false, &mut t);
        let picture = |i: usize| (140 * 640..500 * 640).contains(&(i % (640 * 640)));
        assert!(t.iter().enumerate().all(|(i, v)| picture(i) || *v == -1.0));
    }

    #[test]
    fn the_picture_path_over_a_padded_tensor_is_the_whole_letterbox() {
        let (l, src) = hd();
        let mut full = vec![-1f32; 3 * 640 * 640];
        l.apply_chw(&src, 1280 * 3, false, &mut full);
        let mut t = vec![-1f32; 3 * 640 * 640];
        l.fill_pad_chw(&mut t);
        l.apply_chw_picture(&src, 1280 * 3, false, &mut t);
        assert!(t.iter().zip(&full).all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    #[test]
    fn floor_u8_is_the_u8_cast_from_0_to_255() {
        // Every 7th float of 0..=255, ties and their neighbours among them.
        let end = 255f32.to_bits();
        for bits in (0..=end).step_by(7).chain([end]) {
            let q = f32::from_bits(bits);
            assert_eq!(floor_u8(q).to_bits(), f32::from(q as u8).to_bits(), "{q}");
        }
    }

    /// Whether the CHW tensor of `l` on noise is the generic path's, bit for bit.
    fn chw_is_generic(l: &Letterbox, extra: usize, bgr: bool, seed: u64) -> bool {
        let stride = l.src_w as usize * 3 + extra;
        let src = noise(stride, l.src_h, seed);
        let mut fast = vec![-1f32; 3 * (l.dst_w * l.dst_h) as usize];
        l.apply_chw(&src, stride, bgr, &mut fast);
        let want = generic_chw(l, &src, stride, bgr);
        fast.iter()
            .zip(&want)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    }

    proptest! {
        #[test]
        fn an_exact_halving_is_the_generic_letterbox_bit_for_bit(
            w in 1u32..48, h in 1u32..48, pad in 0u32..8, tall in proptest::bool::ANY,
            extra in 0usize..5, bgr in proptest::bool::ANY, seed in 0u64..1000,
        ) {
            // Padding one axis of a (w, h) input keeps the gain at exactly 1/2.
            let (dw, dh) = if tall { (w, h + pad) } else { (w + pad, h) };
            let l = Letterbox::new(2 * w, 2 * h, dw, dh);
            prop_assert_eq!((l.new_w, l.new_h), (w, h));
            prop_assert!(chw_is_generic(&l, extra, bgr, seed));
        }

        #[test]
        fn gain_1_is_the_generic_letterbox_bit_for_bit(
            w in 1u32..64, h in 1u32..64, pad in 0u32..8, tall in proptest::bool::ANY,
            extra in 0usize..5, bgr in proptest::bool::ANY, seed in 0u64..1000,
        ) {
            let (dw, dh) = if tall { (w, h + pad) } else { (w + pad, h) };
            let l = Letterbox::new(w, h, dw, dh);
            prop_assert_eq!((l.new_w, l.new_h), (w, h));
            prop_assert!(chw_is_generic(&l, extra, bgr, seed));
        }

        #[test]
        fn the_planar_tensor_is_the_generic_letterbox_bit_for_bit(
            sw in 1u32..96, sh in 1u32..96, dw in 1u32..64, dh in 1u32..64,
            extra in 0usize..5, bgr in proptest::bool::ANY, seed in 0u64..1000,
        ) {
            prop_assert!(chw_is_generic(&Letterbox::new(sw, sh, dw, dh), extra, bgr, seed));
        }

        #[test]
        fn boxes_round_trip(sw in 16u32..2000, sh in 16u32..2000, s in 32u32..1280,
                            fx0 in 0.0f32..1.0, fy0 in 0.0f32..1.0, fw in 0.0f32..1.0, fh in 0.0f32..1.0) {
            let l = Letterbox::new(sw, sh, s, s);
            prop_assert!(l.new_w <= s && l.new_h <= s);
            prop_assert!(l.pad_left + l.new_w <= s && l.pad_top + l.new_h <= s);
            prop_assert!(l.new_w == s || l.new_h == s);
            let x0 = fx0 * sw as f32;
            let y0 = fy0 * sh as f32;
            let b = [x0, y0, (x0 + fw * (sw as f32 - x0)), (y0 + fh * (sh as f32 - y0))];
            let back = l.to_frame(l.to_input(b));
            for (a, c) in back.iter().zip(b) {
                prop_assert!((a - c).abs() < 1e-2 * (1.0 + c.abs()), "{b:?} -> {back:?}");
            }
        }
    }
}
