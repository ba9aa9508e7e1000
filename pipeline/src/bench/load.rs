//! Load beside the loop (`aod bench --load SPEC`): what runs on the machine while a loaded
//! case is measured. A [`Load`] starts [`Running`] worker threads and they stop when the
//! case ends (the bench calls [`Running::stop`]; dropping it stops them too).
//!
//! The pipeline brings the two generators that need nothing but memory and arithmetic:
//! [`CpuLoad`] (`cpu:N`, N busy threads, as stress-ng's cpu stressor) and [`MemoryLoad`]
//! (`memory:N`, N threads streaming through a buffer larger than the last-level cache).
//! Anything else (the CLI's `detector:MODEL`, the real YOLO detector running flat out)
//! implements [`Load`] where it is built and is handed in.
//!
//! Every worker thread leaves the real-time scheduler first (threads inherit their
//! creator's policy, and the bench's listener may be SCHED_FIFO) and runs at normal
//! priority, pinned to the CPUs it is given (the stages' CPUs): a load competes with the
//! stages as other software on a cell PC would, and never starves the machine.
//!
//! ```
//! use aod_pipeline::bench::{CpuLoad, Load};
//! let load = CpuLoad { threads: 1 };
//! assert_eq!(load.label(), "cpu:1");
//! let running = load.start(&[]).unwrap();
//! std::thread::sleep(std::time::Duration::from_millis(20));
//! assert!(running.stop().work > 0);
//! ```

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

/// A load a case can run beside the loop.
pub trait Load: Send + Sync + std::fmt::Debug {
    /// How the report names it (`cpu:2`, `memory:1`, `detector:lego_brick.onnx`).
    fn label(&self) -> String;
    /// Starts the load on `cpus` (empty: wherever the scheduler puts it).
    fn start(&self, cpus: &[usize]) -> Result<Running, String>;
}

/// One worker's body: runs until `stop` is set, adding each unit of work done to `work`.
pub type Worker = Arc<dyn Fn(usize, &AtomicBool, &AtomicU64) -> Result<(), String> + Send + Sync>;

/// A started load: its worker threads, until [`Running::stop`] (or drop).
#[derive(Debug)]
pub struct Running {
    label: String,
    stop: Arc<AtomicBool>,
    work: Arc<AtomicU64>,
    threads: Vec<JoinHandle<Result<(), String>>>,
}

/// What a load did by the time it stopped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stopped {
    /// Units of work done (loop iterations, bytes streamed / 64, inferences).
    pub work: u64,
    /// The workers that failed, with why.
    pub errors: Vec<String>,
}

impl Running {
    /// Starts `threads` workers running `worker` (its first argument is the worker's
    /// index), each at normal priority and on `cpus` first.
    pub fn spawn(
        label: &str,
        threads: usize,
        cpus: &[usize],
        worker: Worker,
    ) -> Result<Running, String> {
        let stop = Arc::new(AtomicBool::new(false));
        let work = Arc::new(AtomicU64::new(0));
        let mut running = Running {
            label: label.to_string(),
            stop: stop.clone(),
            work: work.clone(),
            threads: Vec::new(),
        };
        for i in 0..threads {
            let (stop, work, worker, cpus) =
                (stop.clone(), work.clone(), worker.clone(), cpus.to_vec());
            let t = std::thread::Builder::new()
                .name(format!("load-{label}-{i}"))
                .spawn(move || {
                    // Never a real-time busy loop: leave SCHED_FIFO before any work.
                    crate::rt::leave_realtime()?;
                    crate::rt::pin(&cpus)?;
                    worker(i, &stop, &work)
                })
                .map_err(|e| format!("load {label}: starting a thread: {e}"))?;
            running.threads.push(t);
        }
        Ok(running)
    }

    /// The load's label.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// Work done so far.
    pub fn work(&self) -> u64 {
        self.work.load(Ordering::Relaxed)
    }

    /// Whether every worker has ended (a failed one ends early).
    pub fn finished(&self) -> bool {
        self.threads.iter().all(JoinHandle::is_finished)
    }

    /// Stops every worker and waits for it.
    pub fn stop(mut self) -> Stopped {
        self.halt()
    }

    fn halt(&mut self) -> Stopped {
        self.stop.store(true, Ordering::Relaxed);
        let mut errors = Vec::new();
        for t in self.threads.drain(..) {
            match t.join() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => errors.push(format!("load {}: {e}", self.label)),
                Err(_) => errors.push(format!("load {}: a worker panicked", self.label)),
            }
        }
        Stopped {
            work: self.work(),
            errors,
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.halt();
    }
}

/// `cpu:N`: N threads of integer and floating-point arithmetic, flat out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CpuLoad {
    /// Busy threads.
    pub threads: usize,
}

impl Load for CpuLoad {
    fn label(&self) -> String {
        format!("cpu:{}", self.threads)
    }

    fn start(&self, cpus: &[usize]) -> Result<Running, String> {
        Running::spawn(
            &self.label(),
            self.threads,
            cpus,
            Arc::new(|i, stop, work| {
                let mut x = 0x9E37_79B9_7F4A_7C15u64 ^ i as u64;
                let mut y = 1.000_001f64;
                while !stop.load(Ordering::Relaxed) {
                    for _ in 0..10_000 {
                        x = x.rotate_left(7).wrapping_mul(0x2545_F491_4F6C_DD1D);
                        y = (y * 1.000_000_1).sqrt() + 0.5;
                    }
                    std::hint::black_box((x, y));
                    work.fetch_add(1, Ordering::Relaxed);
                }
                Ok(())
            }),
        )
    }
}

/// `memory:N`: N threads streaming (read-modify-write) through their share of a buffer
/// twice the last-level cache (at least 64 MiB, at most 1 GiB in all).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryLoad {
    /// Streaming threads.
    pub threads: usize,
}

impl MemoryLoad {
    /// Bytes the threads stream through together.
    pub fn total_bytes() -> usize {
        let llc = last_level_cache_bytes().unwrap_or(32 << 20);
        (2 * llc).clamp(64 << 20, 1 << 30)
    }
}

/// The largest cache `sysfs` reports for CPU 0, bytes.
pub fn last_level_cache_bytes() -> Option<usize> {
    let dir = std::fs::read_dir("/sys/devices/system/cpu/cpu0/cache").ok()?;
    dir.flatten()
        .filter_map(|e| std::fs::read_to_string(e.path().join("size")).ok())
        .filter_map(|s| parse_cache_size(s.trim()))
        .max()
}

/// `32K`, `2048K`, `260M` as bytes.
fn parse_cache_size(s: &str) -> Option<usize> {
    let (n, unit) = match s.char_indices().find(|(_, c)| !c.is_ascii_digit()) {
        Some((i, _)) => s.split_at(i),
        None => (s, ""),
    };
    let n: usize = n.parse().ok()?;
    let mul = match unit {
        "" => 1,
        "K" => 1 << 10,
        "M" => 1 << 20,
        "G" => 1 << 30,
        _ => return None,
    };
    n.checked_mul(mul)
}

impl Load for MemoryLoad {
    fn label(&self) -> String {
        format!("memory:{}", self.threads)
    }

    fn start(&self, cpus: &[usize]) -> Result<Running, String> {
        let per_thread = MemoryLoad::total_bytes() / self.threads.max(1) / 8;
        Running::spawn(
            &self.label(),
            self.threads,
            cpus,
            Arc::new(move |_, stop, work| {
                let mut buf = vec![1u64; per_thread];
                while !stop.load(Ordering::Relaxed) {
                    // 1 MiB at a time between looks at the stop flag.
                    for chunk in buf.chunks_mut(1 << 17) {
                        for v in chunk.iter_mut() {
                            *v = v.wrapping_mul(3).wrapping_add(1);
                        }
                        work.fetch_add(1, Ordering::Relaxed);
                        if stop.load(Ordering::Relaxed) {
                            break;
                        }
                    }
                    std::hint::black_box(&buf);
                }
                Ok(())
            }),
        )
    }
}

/// Parses the pipeline's own load specs, `cpu:N` and `memory:N` (N in 1..=64); `None` for a
/// spec of another kind (the caller may know it, e.g. `detector:MODEL`).
pub fn parse_builtin(spec: &str) -> Option<Result<Arc<dyn Load>, String>> {
    let (kind, n) = spec.split_once(':')?;
    let threads = || -> Result<usize, String> {
        match n.trim().parse::<usize>() {
            Ok(n) if (1..=64).contains(&n) => Ok(n),
            _ => Err(format!(
                "load {spec:?}: expected {kind}:N with N threads in 1..=64"
            )),
        }
    };
    match kind.trim() {
        "cpu" => Some(threads().map(|threads| Arc::new(CpuLoad { threads }) as Arc<dyn Load>)),
        "memory" => {
            Some(threads().map(|threads| Arc::new(MemoryLoad { threads }) as Arc<dyn Load>))
        }
        _ => None,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn threads_named(prefix: &str) -> usize {
        std::fs::read_dir("/proc/self/task")
            .unwrap()
            .flatten()
            .filter(|t| {
                std::fs::read_to_string(t.path().join("comm"))
                    .is_ok_and(|c| c.trim().starts_with(prefix))
            })
            .count()
    }

    #[test]
    fn a_cpu_load_works_until_stopped_and_then_its_threads_are_gone() {
        let running = CpuLoad { threads: 2 }.start(&[]).unwrap();
        std::thread::sleep(Duration::from_millis(30));
        assert_eq!(threads_named("load-cpu:2"), 2);
        let stopped = running.stop();
        assert!(stopped.work > 0 && stopped.errors.is_empty(), "{stopped:?}");
        assert_eq!(threads_named("load-cpu:2"), 0);
    }

    #[test]
    fn dropping_a_running_load_stops_it() {
        let running = CpuLoad { threads: 1 }.start(&[]).unwrap();
        let label = format!("load-{}", running.label());
        drop(running);
        assert_eq!(threads_named(&label), 0);
    }

    #[test]
    fn a_memory_load_streams_until_stopped() {
        let running = MemoryLoad { threads: 1 }.start(&[]).unwrap();
        let t0 = std::time::Instant::now();
        while running.work() == 0 && t0.elapsed() < Duration::from_secs(20) {
            std::thread::sleep(Duration::from_millis(5));
        }
        let stopped = running.stop();
        assert!(stopped.work > 0, "{stopped:?}");
    }

    #[test]
    fn a_load_worker_runs_under_the_normal_scheduler() {
        use thread_priority::{NormalThreadSchedulePolicy, ThreadSchedulePolicy};
        let running = Running::spawn(
            "policy",
            1,
            &[],
            Arc::new(|_, _, work| {
                let p = thread_priority::unix::thread_schedule_policy()
                    .map_err(|e| format!("{e:?}"))?;
                if p == ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other) {
                    work.fetch_add(1, Ordering::Relaxed);
                }
                Ok(())
            }),
        )
        .unwrap();
        while !running.finished() {
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(running.stop().work, 1);
    }

    #[test]
    fn a_failing_worker_is_reported_when_the_load_stops() {
        let running =
            Running::spawn("bad", 1, &[], Arc::new(|_, _, _| Err("no model".into()))).unwrap();
        while !running.finished() {
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(running.stop().errors, ["load bad: no model"]);
    }

    #[test]
    fn builtin_specs_parse_and_others_are_left_to_the_caller() {
        assert_eq!(parse_builtin("cpu:2").unwrap().unwrap().label(), "cpu:2");
        assert_eq!(
            parse_builtin("memory:1").unwrap().unwrap().label(),
            "memory:1"
        );
        assert!(
            parse_builtin("cpu:0")
                .unwrap()
                .unwrap_err()
                .contains("1..=64")
        );
        assert!(parse_builtin("detector:m.onnx").is_none());
        assert!(parse_builtin("cpu").is_none());
    }

    #[test]
    fn cache_sizes_read_as_sysfs_writes_them() {
        assert_eq!(parse_cache_size("32K"), Some(32 << 10));
        assert_eq!(parse_cache_size("260M"), Some(260 << 20));
        assert_eq!(parse_cache_size("12Q"), None);
    }

    #[test]
    fn the_memory_load_outgrows_the_last_level_cache() {
        let llc = last_level_cache_bytes().unwrap_or(0);
        assert!(MemoryLoad::total_bytes() > llc.min(512 << 20));
    }
}
