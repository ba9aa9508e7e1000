//! The bounds-checked big-endian reader that both binary UR codecs decode with: RTDE
//! ([`super::rtde`]) and the primary/secondary state messages ([`super::primary`]). Each codec
//! turns a [`ReadError`] into its own error type (`From`), so `?` works in either.

/// Why a read from a [`Reader`] failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReadError {
    /// The bytes ended before the field did.
    #[error("{what}: need {need} bytes, have {have}")]
    Short {
        /// What was being read (the reader's name).
        what: &'static str,
        /// Bytes the field needs.
        need: usize,
        /// Bytes that were left.
        have: usize,
    },
    /// Bytes were left after the last field.
    #[error("{what}: {left} trailing bytes")]
    Trailing {
        /// What was being read.
        what: &'static str,
        /// Bytes left over.
        left: usize,
    },
}

/// A big-endian reader over a byte slice that never reads past its end.
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    what: &'static str,
}

impl<'a> Reader<'a> {
    /// A reader of `buf`, named `what` in its errors.
    pub(crate) fn new(buf: &'a [u8], what: &'static str) -> Self {
        Reader { buf, what }
    }

    /// The next `n` bytes.
    pub(crate) fn bytes(&mut self, n: usize) -> Result<&'a [u8], ReadError> {
        let (head, rest) = self.buf.split_at_checked(n).ok_or(ReadError::Short {
            what: self.what,
            need: n,
            have: self.buf.len(),
        })?;
        self.buf = rest;
        Ok(head)
    }

    /// The next `N` bytes, as an array.
    pub(crate) fn take<const N: usize>(&mut self) -> Result<[u8; N], ReadError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.bytes(N)?);
        Ok(out)
    }

    /// `N` values, each read by `read`.
    pub(crate) fn array<T: Copy + Default, const N: usize>(
        &mut self,
        mut read: impl FnMut(&mut Self) -> Result<T, ReadError>,
    ) -> Result<[T; N], ReadError> {
        let mut v = [T::default(); N];
        for x in &mut v {
            *x = read(self)?;
        }
        Ok(v)
    }

    /// Everything not read yet, left in the reader.
    pub(crate) fn remaining(&self) -> &'a [u8] {
        self.buf
    }

    /// Everything not read yet; the reader is empty afterwards.
    pub(crate) fn rest(&mut self) -> &'a [u8] {
        std::mem::take(&mut self.buf)
    }

    /// Ok when every byte was read.
    pub(crate) fn finish(&self) -> Result<(), ReadError> {
        if self.buf.is_empty() {
            Ok(())
        } else {
            Err(ReadError::Trailing {
                what: self.what,
                left: self.buf.len(),
            })
        }
    }
}

/// One reader method per number type: `fn u16(&mut self) -> Result<u16, ReadError>` reads
/// the next big-endian `u16`, and so on.
macro_rules! numbers {
    ($($t:ident),*) => {
        impl Reader<'_> {
            $(
                pub(crate) fn $t(&mut self) -> Result<$t, ReadError> {
                    Ok($t::from_be_bytes(self.take()?))
                }
            )*
        }
    };
}

numbers!(u8, i8, u16, u32, i32, u64, f32, f64);

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn fields_are_read_big_endian_in_order() {
        let mut r = Reader::new(&[0, 1, 0xff, 0, 0, 0, 2], "t");
        assert_eq!(r.u16().unwrap(), 1);
        assert_eq!(r.i8().unwrap(), -1);
        assert_eq!(r.i32().unwrap(), 2);
        r.finish().unwrap();
    }

    #[test]
    fn a_short_read_names_the_reader_and_the_sizes() {
        let mut r = Reader::new(&[0, 1, 2], "header");
        let e = r.u32().unwrap_err();
        assert_eq!(e.to_string(), "header: need 4 bytes, have 3");
        // A failed read takes nothing.
        assert_eq!(r.rest(), &[0, 1, 2]);
    }

    #[test]
    fn bytes_left_over_are_trailing() {
        let mut r = Reader::new(&[1, 2, 3], "packet");
        r.u8().unwrap();
        assert_eq!(
            r.finish().unwrap_err().to_string(),
            "packet: 2 trailing bytes"
        );
    }
}
