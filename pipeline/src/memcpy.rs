//! [`Memcpy`]: a transport whose slice senders fill a buffer of their own and then copy it
//! into the inner transport's sample. Over iceoryx2 it is `[ipc] transport =
//! "iceoryx2-memcpy"`: what zero-copy shared memory costs when the producer does not write in
//! place (the comparison of `aod bench`).
//!
//! ```
//! use aod_pipeline::inproc::Bus;
//! use aod_pipeline::memcpy::Memcpy;
//! use aod_pipeline::msg::FrameHeader;
//! use aod_pipeline::port::{Service, SliceReceiver, SliceSample, SliceSender, Transport};
//! let mut t = Memcpy(Bus::new());
//! let mut waiter = t.waiter().unwrap();
//! let mut rx = t.slice_receiver::<FrameHeader, u8>(Service::Frame, &mut waiter).unwrap();
//! let mut tx = t.slice_sender::<FrameHeader, u8>(Service::Frame, 4).unwrap();
//! let sent = tx.send_with(2, |_, b| {
//!     b.copy_from_slice(&[7, 8]);
//!     Ok::<(), ()>(())
//! });
//! assert!(matches!(sent, Ok(Ok(()))));
//! assert_eq!(rx.try_recv().unwrap().unwrap().payload(), &[7, 8]);
//! ```

use crate::port::{Element, Payload, PortError, Service, SliceSender, Transport};

/// A transport whose slice senders fill a buffer of their own and then copy it into the
/// inner transport's sample; everything else is the inner transport's.
pub struct Memcpy<T>(pub T);

/// The slice sender of [`Memcpy`]: the fill goes into `scratch`, then one copy into the
/// inner sender's sample.
pub struct MemcpySliceTx<S, E> {
    inner: S,
    scratch: Vec<E>,
}

impl<H: Payload, E: Element, S: SliceSender<H, E>> SliceSender<H, E> for MemcpySliceTx<S, E> {
    fn send_with<X, F: FnOnce(&mut H, &mut [E]) -> Result<(), X>>(
        &mut self,
        len: usize,
        fill: F,
    ) -> Result<Result<(), X>, PortError> {
        self.scratch.resize(len, E::default());
        let mut header = H::default();
        if let Err(e) = fill(&mut header, &mut self.scratch) {
            return Ok(Err(e));
        }
        let scratch = &self.scratch;
        let sent = self.inner.send_with(len, |h, buf| {
            *h = header;
            buf.copy_from_slice(scratch);
            Ok::<(), std::convert::Infallible>(())
        })?;
        Ok(sent.map_err(|never| match never {}))
    }

    fn refresh(&mut self) {
        self.inner.refresh();
    }
}

impl<X: Transport> Transport for Memcpy<X> {
    type Waiter = X::Waiter;
    type Tx<M: Payload> = X::Tx<M>;
    type Rx<M: Payload> = X::Rx<M>;
    type SliceTx<H: Payload, T: Element> = MemcpySliceTx<X::SliceTx<H, T>, T>;
    type SliceRx<H: Payload, T: Element> = X::SliceRx<H, T>;

    fn waiter(&mut self) -> Result<Self::Waiter, PortError> {
        self.0.waiter()
    }
    fn sender<M: Payload>(&mut self, service: Service) -> Result<Self::Tx<M>, PortError> {
        self.0.sender(service)
    }
    fn receiver<M: Payload>(
        &mut self,
        service: Service,
        waiter: &mut Self::Waiter,
    ) -> Result<Self::Rx<M>, PortError> {
        self.0.receiver(service, waiter)
    }
    fn slice_sender<H: Payload, T: Element>(
        &mut self,
        service: Service,
        max_len: usize,
    ) -> Result<Self::SliceTx<H, T>, PortError> {
        Ok(MemcpySliceTx {
            inner: self.0.slice_sender(service, max_len)?,
            scratch: Vec::new(),
        })
    }
    fn slice_receiver<H: Payload, T: Element>(
        &mut self,
        service: Service,
        waiter: &mut Self::Waiter,
    ) -> Result<Self::SliceRx<H, T>, PortError> {
        self.0.slice_receiver(service, waiter)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::inproc::Bus;
    use crate::msg::FrameHeader;
    use crate::port::{SliceReceiver, SliceSample};

    type Ports = (
        <Memcpy<Bus> as Transport>::SliceTx<FrameHeader, u8>,
        <Memcpy<Bus> as Transport>::SliceRx<FrameHeader, u8>,
    );

    fn frame_ports() -> Ports {
        let mut t = Memcpy(Bus::new());
        let mut w = t.waiter().unwrap();
        let rx = t
            .slice_receiver::<FrameHeader, u8>(Service::Frame, &mut w)
            .unwrap();
        let tx = t
            .slice_sender::<FrameHeader, u8>(Service::Frame, 8)
            .unwrap();
        (tx, rx)
    }

    #[test]
    fn the_receiver_gets_the_header_and_payload_that_were_filled() {
        let (mut tx, mut rx) = frame_ports();
        let sent: Result<(), ()> = tx
            .send_with(3, |h, b| {
                h.width = 9;
                b.copy_from_slice(&[1, 2, 3]);
                Ok(())
            })
            .unwrap();
        sent.unwrap();
        let s = rx.try_recv().unwrap().unwrap();
        assert_eq!((s.header().width, s.payload()), (9, &[1u8, 2, 3][..]));
    }

    #[test]
    fn a_fill_that_fails_returns_its_error_and_sends_nothing() {
        let (mut tx, mut rx) = frame_ports();
        assert_eq!(tx.send_with(3, |_, _| Err(5)).unwrap(), Err(5));
        assert!(rx.try_recv().unwrap().is_none());
    }

    #[test]
    fn a_shorter_message_after_a_longer_one_carries_only_its_own_payload() {
        let (mut tx, mut rx) = frame_ports();
        let fill = |v: &'static [u8]| {
            move |_: &mut FrameHeader, b: &mut [u8]| -> Result<(), ()> {
                b.copy_from_slice(v);
                Ok(())
            }
        };
        tx.send_with(4, fill(&[1, 2, 3, 4])).unwrap().unwrap();
        tx.send_with(2, fill(&[5, 6])).unwrap().unwrap();
        assert_eq!(rx.try_recv().unwrap().unwrap().payload(), &[1, 2, 3, 4]);
        assert_eq!(rx.try_recv().unwrap().unwrap().payload(), &[5, 6]);
    }
}
