//! OMG CDR (XCDR1) as ROS 2 serialises messages: a 4-byte encapsulation header (`00 01`: little
//! endian, `00 00`: big endian, then two option bytes), then the fields in order, each primitive
//! aligned to its size counted from the end of the header, strings as a `u32` length that
//! counts the terminating NUL, sequences as a `u32` count then the elements.
//!
//! ```
//! use aod_stages::ros2::cdr::{Reader, Writer};
//! let mut w = Writer::new();
//! w.u8(7);
//! w.u32(1280);
//! w.string("rgb8");
//! let bytes = w.finish();
//! let mut r = Reader::new(&bytes).unwrap();
//! assert_eq!((r.u8("a").unwrap(), r.u32("b").unwrap()), (7, 1280));
//! assert_eq!(r.string("encoding").unwrap(), "rgb8");
//! ```

/// Why a CDR payload does not decode; names the field that did not fit.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Fewer than 4 bytes: no encapsulation header.
    #[error("{0} bytes: too short for the CDR encapsulation header")]
    NoHeader(usize),
    /// An encapsulation other than plain CDR (XCDR2, parameter lists).
    #[error("encapsulation {0:#06x} is not plain CDR (0x0000 big endian or 0x0001 little endian)")]
    Encapsulation(u16),
    /// The payload ends inside a field.
    #[error("truncated: `{field}` needs {need} bytes at offset {at}, {left} left")]
    Truncated {
        /// The field.
        field: String,
        /// Bytes it needs.
        need: usize,
        /// Where it starts (after the header).
        at: usize,
        /// Bytes left.
        left: usize,
    },
    /// A string without its NUL or not UTF-8.
    #[error("`{0}`: not a NUL-terminated UTF-8 string")]
    BadString(String),
}

/// Reads the fields of one CDR payload in order.
#[derive(Debug)]
pub struct Reader<'a> {
    body: &'a [u8],
    at: usize,
    little: bool,
}

impl<'a> Reader<'a> {
    /// A reader over a whole payload, its encapsulation header checked.
    pub fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        let (head, body) = payload
            .split_at_checked(4)
            .ok_or(CdrError::NoHeader(payload.len()))?;
        let little = match u16::from_be_bytes([head[0], head[1]]) {
            0x0001 => true,
            0x0000 => false,
            e => return Err(CdrError::Encapsulation(e)),
        };
        Ok(Reader {
            body,
            at: 0,
            little,
        })
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.body.len() - self.at
    }

    fn take(&mut self, field: &str, n: usize, align: usize) -> Result<&'a [u8], CdrError> {
        let start = self.at.div_ceil(align) * align;
        let end = start.checked_add(n).filter(|&e| e <= self.body.len());
        match end {
            Some(end) => {
                self.at = end;
                Ok(&self.body[start..end])
            }
            None => Err(CdrError::Truncated {
                field: field.to_string(),
                need: n,
                at: start,
                left: self.body.len().saturating_sub(start),
            }),
        }
    }

    fn array<const N: usize>(&mut self, field: &str) -> Result<[u8; N], CdrError> {
        let b = self.take(field, N, N)?;
        let mut a = [0; N];
        a.copy_from_slice(b);
        if self.little != cfg!(target_endian = "little") {
            a.reverse();
        }
        Ok(a)
    }

    /// A `uint8` (also `bool`, `char`, `byte`).
    pub fn u8(&mut self, field: &str) -> Result<u8, CdrError> {
        Ok(self.take(field, 1, 1)?[0])
    }

    /// A `uint32`.
    pub fn u32(&mut self, field: &str) -> Result<u32, CdrError> {
        Ok(u32::from_ne_bytes(self.array(field)?))
    }

    /// An `int32`.
    pub fn i32(&mut self, field: &str) -> Result<i32, CdrError> {
        Ok(i32::from_ne_bytes(self.array(field)?))
    }

    /// A `float32`.
    pub fn f32(&mut self, field: &str) -> Result<f32, CdrError> {
        Ok(f32::from_ne_bytes(self.array(field)?))
    }

    /// A `float64`.
    pub fn f64(&mut self, field: &str) -> Result<f64, CdrError> {
        Ok(f64::from_ne_bytes(self.array(field)?))
    }

    /// A `string`.
    pub fn string(&mut self, field: &str) -> Result<String, CdrError> {
        let n = self.u32(field)? as usize;
        let b = self.take(field, n, 1)?;
        match b.split_last() {
            Some((0, s)) => std::str::from_utf8(s)
                .map(str::to_string)
                .map_err(|_| CdrError::BadString(field.to_string())),
            // A zero length is what some writers put for an empty string.
            None => Ok(String::new()),
            Some(_) => Err(CdrError::BadString(field.to_string())),
        }
    }

    /// A `sequence<uint8>` (`uint8[]`), borrowed.
    pub fn bytes(&mut self, field: &str) -> Result<&'a [u8], CdrError> {
        let n = self.u32(field)? as usize;
        self.take(field, n, 1)
    }

    /// A `sequence<float64>`.
    pub fn f64_seq(&mut self, field: &str) -> Result<Vec<f64>, CdrError> {
        let n = self.u32(field)? as usize;
        if n.saturating_mul(8) > self.remaining() {
            return Err(CdrError::Truncated {
                field: field.to_string(),
                need: n.saturating_mul(8),
                at: self.at,
                left: self.remaining(),
            });
        }
        (0..n).map(|_| self.f64(field)).collect()
    }

    /// A `float64[N]`.
    pub fn f64_array<const N: usize>(&mut self, field: &str) -> Result<[f64; N], CdrError> {
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64(field)?;
        }
        Ok(a)
    }
}

/// Writes the fields of one CDR payload (little endian) in order.
#[derive(Debug, Default)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    /// A payload with its encapsulation header (plain CDR, little endian).
    pub fn new() -> Self {
        Self::with_capacity(0)
    }

    /// [`Writer::new`] with room for `bytes` of fields (an image's pixels: no reallocation).
    pub fn with_capacity(bytes: usize) -> Self {
        let mut buf = Vec::with_capacity(bytes + 4);
        buf.extend([0, 1, 0, 0]);
        Writer { buf }
    }

    fn align(&mut self, n: usize) {
        let at = self.buf.len() - 4;
        let pad = at.div_ceil(n) * n - at;
        self.buf.extend(std::iter::repeat_n(0, pad));
    }

    /// A `uint8`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    /// A `float32`.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend(v.to_le_bytes());
    }

    /// A `string`.
    pub fn string(&mut self, s: &str) {
        self.u32(u32::try_from(s.len() + 1).unwrap_or(u32::MAX));
        self.buf.extend(s.as_bytes());
        self.buf.push(0);
    }

    /// A `sequence<uint8>`.
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(u32::try_from(b.len()).unwrap_or(u32::MAX));
        self.buf.extend(b);
    }

    /// A `sequence<float64>`.
    pub fn f64_seq(&mut self, v: &[f64]) {
        self.u32(u32::try_from(v.len()).unwrap_or(u32::MAX));
        for x in v {
            self.f64(*x);
        }
    }

    /// A `float64[N]`.
    pub fn f64_array(&mut self, v: &[f64]) {
        for x in v {
            self.f64(*x);
        }
    }

    /// The payload.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_float64_after_a_byte_is_aligned_to_eight_from_the_end_of_the_header() {
        let mut w = Writer::new();
        w.u8(1);
        w.f64(2.5);
        let b = w.finish();
        assert_eq!(b.len(), 4 + 8 + 8);
        assert_eq!(&b[4..5], &[1]);
        assert_eq!(&b[5..12], &[0; 7]);
    }

    #[test]
    fn big_endian_payloads_are_read() {
        let b = [0, 0, 0, 0, 0, 0, 5, 0];
        assert_eq!(Reader::new(&b).unwrap().u32("x").unwrap(), 1280);
    }

    #[test]
    fn a_truncated_field_is_named() {
        let b = [0, 1, 0, 0, 10, 0, 0, 0, b'a'];
        let e = Reader::new(&b).unwrap().string("encoding").unwrap_err();
        assert!(e.to_string().contains("`encoding`"), "{e}");
    }

    #[test]
    fn xcdr2_is_refused() {
        let e = Reader::new(&[0, 7, 0, 0]).unwrap_err();
        assert_eq!(e, CdrError::Encapsulation(7));
    }

    #[test]
    fn a_huge_sequence_count_is_refused_without_allocating() {
        let b = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff];
        assert!(Reader::new(&b).unwrap().f64_seq("d").is_err());
        assert!(Reader::new(&b).unwrap().bytes("data").is_err());
    }

    proptest! {
        #[test]
        fn what_is_written_reads_back(a in any::<u8>(), b in any::<u32>(), s in "[a-z0-9; ]{0,20}",
                                      d in proptest::collection::vec(any::<u8>(), 0..64),
                                      f in proptest::collection::vec(-1e9f64..1e9, 0..9)) {
            let mut w = Writer::new();
            w.u8(a);
            w.u32(b);
            w.string(&s);
            w.bytes(&d);
            w.f64_seq(&f);
            let bytes = w.finish();
            let mut r = Reader::new(&bytes).unwrap();
            prop_assert_eq!(r.u8("a").unwrap(), a);
            prop_assert_eq!(r.u32("b").unwrap(), b);
            prop_assert_eq!(r.string("s").unwrap(), s);
            prop_assert_eq!(r.bytes("d").unwrap(), &d[..]);
            prop_assert_eq!(r.f64_seq("f").unwrap(), f);
        }

        #[test]
        fn any_bytes_decode_or_fail_without_panicking(b in proptest::collection::vec(any::<u8>(), 0..64)) {
            if let Ok(mut r) = Reader::new(&b) {
                let _ = r.string("s");
                let _ = r.bytes("d");
                let _ = r.f64_seq("f");
            }
        }
    }
}
