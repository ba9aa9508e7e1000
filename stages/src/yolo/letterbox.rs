//! Letterboxing exactly as ultralytics does it (`LetterBox(auto=False)` / YOLOv5
//! `letterbox(auto=False)`): scale by `r = min(H/h, W/w)`, resize to `round(w·r) × round(h·r)`
//! bilinearly (pixel centres at half-integers, as `cv2.INTER_LINEAR`), pad with grey 114 split
//! evenly (`round(d/2 − 0.1)` before, `round(d/2 + 0.1)` after), and map boxes back by
//! removing the pad and dividing by the gain (`scale_boxes`).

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
    /// ([`Letterbox::apply_rgb8`] scaled by 1/255), written plane by plane: the padding is
    /// filled in runs and each picture row is interpolated once into the three planes.
    pub fn apply_chw(&self, src: &[u8], stride: usize, bgr: bool, dst: &mut [f32]) {
        let (dw, dh) = (self.dst_w as usize, self.dst_h as usize);
        let (nw, nh) = (self.new_w as usize, self.new_h as usize);
        let (pl, pt) = (self.pad_left as usize, self.pad_top as usize);
        let (sw, sh) = (self.src_w as usize, self.src_h as usize);
        let plane = dw * dh;
        let scale = |v: u8| f32::from(v) * (1.0 / 255.0);
        let pad = scale(PAD_VALUE);
        let Some(dst) = dst.get_mut(..3 * plane) else {
            return;
        };
        let (p0, rest) = dst.split_at_mut(plane);
        let (p1, p2) = rest.split_at_mut(plane);
        let mut planes = [p0, p1, p2];
        if bgr {
            planes.swap(0, 2);
        }
        let [r, g, b] = planes;
        let sx = sw as f32 / nw as f32;
        let sy = sh as f32 / nh as f32;
        let cols: Vec<(usize, usize, f32)> = (0..nw)
            .map(|x| {
                let fx = ((x as f32 + 0.5) * sx - 0.5).max(0.0);
                let x0 = (fx.floor() as usize).min(sw - 1);
                let x1 = (x0 + 1).min(sw - 1);
                (x0 * 3, x1 * 3, fx - x0 as f32)
            })
            .collect();
        for p in [&mut *r, &mut *g, &mut *b] {
            p[..pt * dw].fill(pad);
            p[((pt + nh) * dw).min(plane)..].fill(pad);
        }
        for y in pt..(pt + nh).min(dh) {
            let fy = (((y - pt) as f32 + 0.5) * sy - 0.5).max(0.0);
            let y0 = (fy.floor() as usize).min(sh - 1);
            let y1 = (y0 + 1).min(sh - 1);
            let wy = fy - y0 as f32;
            let (Some(row0), Some(row1)) = (
                src.get(y0 * stride..y0 * stride + sw * 3),
                src.get(y1 * stride..y1 * stride + sw * 3),
            ) else {
                return;
            };
            let line = y * dw..(y + 1) * dw;
            let (r, g, b) = (&mut r[line.clone()], &mut g[line.clone()], &mut b[line]);
            for p in [&mut *r, &mut *g, &mut *b] {
                p[..pl].fill(pad);
                p[(pl + nw).min(dw)..].fill(pad);
            }
            let picture = pl..(pl + nw).min(dw);
            let (r, g, b) = (
                &mut r[picture.clone()],
                &mut g[picture.clone()],
                &mut b[picture],
            );
            for (x, &(c0, c1, wx)) in cols.iter().enumerate().take(r.len()) {
                let (a, bb, d, e) = (
                    &row0[c0..c0 + 3],
                    &row0[c1..c1 + 3],
                    &row1[c0..c0 + 3],
                    &row1[c1..c1 + 3],
                );
                let mut v = [0u8; 3];
                for c in 0..3 {
                    let (a, bb, d, e) = (
                        f32::from(a[c]),
                        f32::from(bb[c]),
                        f32::from(d[c]),
                        f32::from(e[c]),
                    );
                    let top = a + (bb - a) * wx;
                    let bot = d + (e - d) * wx;
                    let t = top + (bot - top) * wy;
                    v[c] = (t + 0.5).clamp(0.0, 255.0) as u8;
                }
                r[x] = scale(v[0]);
                g[x] = scale(v[1]);
                b[x] = scale(v[2]);
            }
        }
    }

    fn apply(&self, src: &[u8], stride: usize, bgr: bool, mut put: impl FnMut(usize, usize, u8)) {
        let (dw, dh) = (self.dst_w as usize, self.dst_h as usize);
        let (nw, nh) = (self.new_w as usize, self.new_h as usize);
        let (pl, pt) = (self.pad_left as usize, self.pad_top as usize);
        let (sw, sh) = (self.src_w as usize, self.src_h as usize);
        let sx = sw as f32 / nw as f32;
        let sy = sh as f32 / nh as f32;
        // Per-column source taps (cv2: half-pixel centres, clamped at the edges).
        let cols: Vec<(usize, usize, f32)> = (0..nw)
            .map(|x| {
                let fx = ((x as f32 + 0.5) * sx - 0.5).max(0.0);
                let x0 = (fx.floor() as usize).min(sw - 1);
                let x1 = (x0 + 1).min(sw - 1);
                (x0 * 3, x1 * 3, fx - x0 as f32)
            })
            .collect();
        let order: [usize; 3] = if bgr { [2, 1, 0] } else { [0, 1, 2] };
        for y in 0..dh {
            let inside_y = y >= pt && y < pt + nh;
            let (r0, r1, wy) = if inside_y {
                let fy = (((y - pt) as f32 + 0.5) * sy - 0.5).max(0.0);
                let y0 = (fy.floor() as usize).min(sh - 1);
                let y1 = (y0 + 1).min(sh - 1);
                (y0 * stride, y1 * stride, fy - y0 as f32)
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

    proptest! {
        #[test]
        fn the_planar_tensor_is_the_generic_letterbox_bit_for_bit(
            sw in 1u32..96, sh in 1u32..96, dw in 1u32..64, dh in 1u32..64,
            extra in 0usize..5, bgr in proptest::bool::ANY, seed in 0u64..1000,
        ) {
            let l = Letterbox::new(sw, sh, dw, dh);
            let stride = sw as usize * 3 + extra;
            let src: Vec<u8> = (0..stride * sh as usize)
                .map(|i| ((i as u64).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 7) as u8)
                .collect();
            let mut fast = vec![-1f32; 3 * (dw * dh) as usize];
            l.apply_chw(&src, stride, bgr, &mut fast);
            let want = generic_chw(&l, &src, stride, bgr);
            prop_assert!(fast.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()));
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
