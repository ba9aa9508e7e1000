//! A file that writes its own pages back as it goes, so that a long recording never leaves
//! gigabytes of dirty page cache for the kernel's flusher threads.
//!
//! Why: a recorder writes frames at a camera's rate (1280×720 RGB-D at 30/s is about 140 MB/s
//! before compression). Left to the page cache, that data is written back later by the
//! kernel's `writeback` workers, which may run on any CPU, including the ones the loop's
//! stages are pinned to; on a kernel without full preemption a worker in the middle of a
//! large flush holds that CPU until it reaches a preemption point, and the stage's wake-up
//! waits (measured in BENCHMARKS.md). Writing back from the recorder's own thread keeps that
//! work on the recorder's CPU, and dropping the written pages keeps the cache from filling
//! (no reclaim either).

use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};

/// Bytes written between two write-backs: large enough that the disk sees big requests,
/// small enough that the data waiting in the page cache stays a few frames' worth.
pub const FLUSH_EVERY: u64 = 16 << 20;

/// A [`File`] written mostly front to back: every [`FLUSH_EVERY`] bytes it waits for its
/// data to reach the disk (`fdatasync`, from the caller's thread) and then tells the kernel
/// the written pages are not needed again (`POSIX_FADV_DONTNEED`).
#[derive(Debug)]
pub struct FlushBehind {
    file: File,
    every: u64,
    /// Bytes written since the last write-back.
    pending: u64,
}

impl FlushBehind {
    /// Wraps `file`, writing back every `every` bytes (at least one byte).
    pub fn new(file: File, every: u64) -> Self {
        FlushBehind {
            file,
            every: every.max(1),
            pending: 0,
        }
    }

    /// Writes back what is pending and drops it from the page cache.
    fn write_back(&mut self) -> io::Result<()> {
        self.file.sync_data()?;
        // Advice only: a file system that keeps no page cache for the file (tmpfs keeps it
        // as the file itself) may ignore or refuse it, and the data is on disk either way.
        let _ = nix::fcntl::posix_fadvise(
            &self.file,
            0,
            0,
            nix::fcntl::PosixFadviseAdvice::POSIX_FADV_DONTNEED,
        );
        self.pending = 0;
        Ok(())
    }
}

impl Write for FlushBehind {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.file.write(buf)?;
        self.pending += n as u64;
        if self.pending >= self.every {
            self.write_back()?;
        }
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file.flush()
    }
}

impl Seek for FlushBehind {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.file.seek(pos)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::io::Cursor;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]
        /// Whatever the write sizes, seeks back and write-back interval, the file holds
        /// exactly what an in-memory cursor given the same calls holds.
        #[test]
        fn the_file_holds_what_was_written(
            ops in proptest::collection::vec((1usize..5000, any::<u8>(), any::<bool>()), 1..40),
            every in 1u64..20_000,
        ) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("f");
            let mut f = FlushBehind::new(File::create(&path).unwrap(), every);
            let mut c = Cursor::new(Vec::new());
            for (len, byte, back) in ops {
                let data = vec![byte; len];
                if back {
                    // The MCAP writer seeks back to patch lengths; do the same.
                    let at = c.position() / 2;
                    f.seek(SeekFrom::Start(at)).unwrap();
                    c.seek(SeekFrom::Start(at)).unwrap();
                }
                f.write_all(&data).unwrap();
                c.write_all(&data).unwrap();
                f.seek(SeekFrom::End(0)).unwrap();
                c.seek(SeekFrom::End(0)).unwrap();
            }
            f.flush().unwrap();
            drop(f);
            prop_assert_eq!(std::fs::read(&path).unwrap(), c.into_inner());
        }
    }

    #[test]
    fn a_write_back_empties_what_is_pending() {
        let dir = tempfile::tempdir().unwrap();
        let mut f = FlushBehind::new(File::create(dir.path().join("f")).unwrap(), 10);
        f.write_all(&[1; 9]).unwrap();
        assert_eq!(f.pending, 9);
        f.write_all(&[2; 3]).unwrap();
        assert_eq!(f.pending, 0);
    }
}
