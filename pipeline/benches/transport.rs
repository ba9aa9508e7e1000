//! The frame hop in isolation: `cargo bench -p aod-pipeline --bench transport`.
//!
//! One thread publishes a 1280×720 RGB8 + Z16 frame (4.6 MB; the producer writes only the
//! header, as a camera backend writing in place would leave the pixels to the camera), a
//! second thread receives it and answers with a detection; criterion times the round trip.
//! Both ends sleep in their waiter between messages (no busy polling), so the figure includes
//! two wake-ups, as in the pipeline. Transports: iceoryx2 zero-copy, iceoryx2 with a memcpy
//! into the sample, and the Unix-socket copying transport.

// A benchmark harness: a setup that fails aborts the run with its message.
#![allow(clippy::expect_used, clippy::panic)]

use aod_pipeline::config::IpcConfig;
use aod_pipeline::ipc::{self, Ipc};
use aod_pipeline::memcpy::Memcpy;
use aod_pipeline::msg::{DetectionMsg, FrameHeader, Header, StageId};
use aod_pipeline::port::{
    Receiver, Sender, Service, SliceReceiver, SliceSample, SliceSender, Transport, Waiter, Wake,
};
use aod_pipeline::uds::{self, Uds};
use criterion::{BenchmarkId, Criterion, Throughput};
use std::time::{Duration, Instant};

const W: usize = 1280;
const H: usize = 720;
const LEN: usize = W * H * 5;

fn domain(tag: &str) -> IpcConfig {
    IpcConfig {
        root: std::env::temp_dir().join(format!("aod-bench-transport-{}", std::process::id())),
        prefix: format!("bt{}{tag}_", std::process::id()),
        ..IpcConfig::default()
    }
}

/// Answers every frame with a detection until a frame of width 0 arrives.
fn echo<T: Transport>(mut t: T) -> Result<(), String> {
    let e = |e: aod_pipeline::port::PortError| e.to_string();
    let mut w = t.waiter().map_err(e)?;
    let mut frames = t
        .slice_receiver::<FrameHeader, u8>(Service::Frame, &mut w)
        .map_err(e)?;
    let mut tx = t.sender::<DetectionMsg>(Service::Detection).map_err(e)?;
    loop {
        if w.wait(Duration::from_millis(10)).map_err(e)? == Wake::Stop {
            return Ok(());
        }
        tx.refresh();
        while let Some(f) = frames.try_recv().map_err(e)? {
            let h = *f.header();
            if h.width == 0 {
                return Ok(());
            }
            let d = DetectionMsg {
                header: h.header,
                frame_seq: h.header.seq,
                ..DetectionMsg::default()
            };
            tx.send(&d).map_err(e)?;
        }
    }
}

struct Pinger<T: Transport> {
    _t: T,
    w: T::Waiter,
    tx: T::SliceTx<FrameHeader, u8>,
    rx: T::Rx<DetectionMsg>,
    seq: u64,
}

impl<T: Transport> Pinger<T> {
    fn new(mut t: T) -> Self {
        let mut w = t.waiter().expect("waiter");
        let rx = t
            .receiver::<DetectionMsg>(Service::Detection, &mut w)
            .expect("receiver");
        let tx = t
            .slice_sender::<FrameHeader, u8>(Service::Frame, LEN)
            .expect("sender");
        Pinger {
            _t: t,
            w,
            tx,
            rx,
            seq: 0,
        }
    }

    fn send(&mut self, width: u32) {
        self.seq += 1;
        let seq = self.seq;
        let r: Result<(), ()> = self
            .tx
            .send_with(LEN, |h, _buf| {
                h.header = Header::next(None, StageId::Capture, seq, seq);
                h.width = width;
                Ok(())
            })
            .expect("send");
        r.expect("fill");
    }

    /// Waits for the answer to the last frame; false on timeout.
    fn answer(&mut self, limit: Duration) -> bool {
        let start = Instant::now();
        while start.elapsed() < limit {
            let _ = self.w.wait(Duration::from_millis(5)).expect("wait");
            while let Some(d) = self.rx.try_recv().expect("recv") {
                if d.frame_seq == self.seq {
                    return true;
                }
            }
        }
        false
    }

    /// Until the echo answers (its ports may come up after ours).
    fn connect(&mut self) {
        for _ in 0..500 {
            self.tx.refresh();
            self.send(1);
            if self.answer(Duration::from_millis(20)) {
                return;
            }
        }
        panic!("the echo thread never answered");
    }
}

fn run<T: Transport, F: Fn() -> T + Send + Clone + 'static>(
    c: &mut Criterion,
    name: &str,
    make: F,
) {
    let m = make.clone();
    let echo = std::thread::spawn(move || echo(m()));
    let mut p = Pinger::new(make());
    p.connect();
    let mut g = c.benchmark_group("frame_round_trip");
    g.throughput(Throughput::Bytes(LEN as u64));
    g.bench_function(BenchmarkId::new(name, "1280x720"), |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                p.send(W as u32);
                assert!(p.answer(Duration::from_secs(5)), "no answer");
            }
            start.elapsed()
        })
    });
    g.finish();
    p.send(0);
    match echo.join() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => panic!("echo: {e}"),
        Err(_) => panic!("echo panicked"),
    }
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    let zc = domain("z");
    let z = zc.clone();
    run(&mut c, "zero-copy", move || {
        Ipc::new(&z, "bench-transport").expect("ipc")
    });
    let mc = domain("m");
    let m = mc.clone();
    run(&mut c, "iceoryx2-memcpy", move || {
        Memcpy(Ipc::new(&m, "bench-transport").expect("ipc"))
    });
    let uc = domain("u");
    let u = uc.clone();
    run(&mut c, "uds-copy", move || Uds::new(&u).expect("uds"));
    for d in [&zc, &mc, &uc] {
        let _ = ipc::cleanup::remove_domain_leftovers(d);
        let _ = uds::remove_leftovers(d);
    }
    let _ = std::fs::remove_dir_all(&zc.root);
    c.final_summary();
}
