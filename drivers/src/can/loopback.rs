//! The in-process CAN bus: SocketCAN semantics without a kernel.
//!
//! Machines without SocketCAN (CI, this laptop) still run every driver against
//! virtual devices. Buses are found by name (`loopback:bench`), so a selector
//! string is enough to connect a driver and a virtual device in one process.
//!
//! Semantics, as with SocketCAN `CAN_RAW` sockets on one interface:
//! - a frame sent on one socket goes to every *other* open socket on the bus, and
//!   to the sender only if it enabled `recv_own_msgs`;
//! - each socket's filters decide what it receives (see [`CanFilter`]);
//! - FD frames reach only sockets opened with FD; sending one without FD fails;
//! - each socket has a bounded receive queue; frames arriving when it is full are
//!   dropped and counted (as the kernel drops on a full socket buffer).
//!
//! Tests drive faults through [`LoopbackBus::set_state`]: `Down` (interface down:
//! queued frames are discarded, sends fail, each socket's next `recv` reports it
//! once) and `BusOff`; [`LoopbackBus::inject_bus_error`] reports a transient error.
//!
//! The transmit queue of a real interface: [`LoopbackBus::hold_tx`] stops frames
//! from leaving (as when no node acknowledges them, an unpowered board); they
//! wait in the bus's transmit queue of [`TX_QUEUE_LEN`] frames (a real `can0`'s
//! `txqueuelen`), are delivered to no one, and once it is full a send fails at
//! once with [`CanError::TxQueueFull`], as the kernel answers `ENOBUFS`.
//! [`LoopbackBus::release_tx`] lets them go, in order.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, LazyLock, Mutex, MutexGuard, Weak};

use tokio::sync::Notify;

use super::filter::{CanFilter, passes};
use super::{CanBus, CanError, CanFrame, OpenOptions};

/// Frames a socket queues before it drops new ones.
pub const RX_QUEUE_CAPACITY: usize = 4096;

/// Frames the bus's transmit queue holds while frames cannot leave (a real
/// `can0`'s default `txqueuelen`).
pub const TX_QUEUE_LEN: usize = 10;

/// The state of an in-process bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusState {
    /// Frames flow.
    Up,
    /// Interface down: nothing flows, sends fail with [`CanError::Down`].
    Down,
    /// Controller bus-off: nothing flows, sends fail with [`CanError::BusOff`].
    BusOff,
}

#[derive(Debug)]
struct Entry {
    id: u64,
    fd: bool,
    own: bool,
    filters: Vec<CanFilter>,
    queue: VecDeque<CanFrame>,
    pending_error: Option<BusState>,
    bus_error: Option<String>,
    dropped: u64,
    notify: Arc<Notify>,
}

#[derive(Debug)]
struct Inner {
    state: BusState,
    next_id: u64,
    entries: Vec<Entry>,
    /// Frames cannot leave (no acknowledgement): sends queue in `tx_queue`.
    tx_held: bool,
    /// Frames waiting to leave, with their sender.
    tx_queue: VecDeque<(u64, CanFrame)>,
}

impl Inner {
    /// Deliver `frame` from socket `from` to every socket that takes it.
    fn deliver(&mut self, from: u64, frame: &CanFrame) {
        for e in &mut self.entries {
            if (e.id == from && !e.own) || (frame.is_fd() && !e.fd) || !passes(&e.filters, frame) {
                continue;
            }
            if e.queue.len() >= RX_QUEUE_CAPACITY {
                e.dropped += 1;
            } else {
                e.queue.push_back(*frame);
                e.notify.notify_one();
            }
        }
    }
}

#[derive(Debug)]
struct Shared {
    name: String,
    inner: Mutex<Inner>,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock cannot leave Inner inconsistent (every
        // critical section is a few field updates), so poisoning is ignored.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

static BUSES: LazyLock<Mutex<HashMap<String, Weak<Shared>>>> =
    LazyLock::new(|| Mutex::new(HashMap::new()));

/// A handle on a named in-process bus. The bus lives while a handle or a socket
/// on it exists; the same name gives the same bus.
#[derive(Debug, Clone)]
pub struct LoopbackBus {
    shared: Arc<Shared>,
}

impl LoopbackBus {
    /// The bus called `name`, created if no one holds it.
    pub fn named(name: &str) -> LoopbackBus {
        let mut buses = BUSES.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(shared) = buses.get(name).and_then(Weak::upgrade) {
            return LoopbackBus { shared };
        }
        buses.retain(|_, w| w.strong_count() > 0);
        let shared = Arc::new(Shared {
            name: name.to_owned(),
            inner: Mutex::new(Inner {
                state: BusState::Up,
                next_id: 0,
                entries: Vec::new(),
                tx_held: false,
                tx_queue: VecDeque::new(),
            }),
        });
        buses.insert(name.to_owned(), Arc::downgrade(&shared));
        LoopbackBus { shared }
    }

    /// The bus name.
    pub fn name(&self) -> &str {
        &self.shared.name
    }

    /// Open a socket on this bus.
    pub fn open(&self, options: &OpenOptions) -> LoopbackSocket {
        let mut inner = self.shared.lock();
        let id = inner.next_id;
        inner.next_id += 1;
        let notify = Arc::new(Notify::new());
        inner.entries.push(Entry {
            id,
            fd: options.fd,
            own: options.recv_own_msgs,
            filters: options.filters.clone(),
            queue: VecDeque::new(),
            pending_error: None,
            bus_error: None,
            dropped: 0,
            notify: notify.clone(),
        });
        LoopbackSocket {
            shared: self.shared.clone(),
            id,
            fd: options.fd,
            notify,
        }
    }

    /// Present state.
    pub fn state(&self) -> BusState {
        self.shared.lock().state
    }

    /// Change the bus state. Leaving `Up` discards every queued frame and makes
    /// each socket's next `recv` report the new state once.
    pub fn set_state(&self, state: BusState) {
        let mut inner = self.shared.lock();
        if inner.state == state {
            return;
        }
        inner.state = state;
        if state != BusState::Up {
            for e in &mut inner.entries {
                e.queue.clear();
                e.pending_error = Some(state);
                e.notify.notify_one();
            }
        }
    }

    /// Report a transient bus error (an error frame) to every socket once,
    /// without changing the state.
    pub fn inject_bus_error(&self, detail: &str) {
        let mut inner = self.shared.lock();
        for e in &mut inner.entries {
            e.bus_error = Some(detail.to_owned());
            e.notify.notify_one();
        }
    }

    /// Stop frames from leaving: sends wait in the transmit queue (up to
    /// [`TX_QUEUE_LEN`] frames, then [`CanError::TxQueueFull`]) and reach no one.
    pub fn hold_tx(&self) {
        self.shared.lock().tx_held = true;
    }

    /// Let frames leave again: the queued ones are delivered, in order.
    pub fn release_tx(&self) {
        let mut inner = self.shared.lock();
        inner.tx_held = false;
        while let Some((from, frame)) = inner.tx_queue.pop_front() {
            inner.deliver(from, &frame);
        }
    }

    /// Frames waiting in the transmit queue.
    pub fn tx_queued(&self) -> usize {
        self.shared.lock().tx_queue.len()
    }

    /// Number of open sockets.
    pub fn socket_count(&self) -> usize {
        self.shared.lock().entries.len()
    }
}

/// One socket on an in-process bus.
#[derive(Debug)]
pub struct LoopbackSocket {
    shared: Arc<Shared>,
    id: u64,
    fd: bool,
    notify: Arc<Notify>,
}

impl LoopbackSocket {
    /// Open a socket on the bus called `name`.
    pub fn open(name: &str, options: &OpenOptions) -> LoopbackSocket {
        LoopbackBus::named(name).open(options)
    }

    /// A handle on this socket's bus.
    pub fn bus(&self) -> LoopbackBus {
        LoopbackBus {
            shared: self.shared.clone(),
        }
    }

    /// Frames dropped because this socket's queue was full.
    pub fn rx_dropped(&self) -> u64 {
        let inner = self.shared.lock();
        inner
            .entries
            .iter()
            .find(|e| e.id == self.id)
            .map_or(0, |e| e.dropped)
    }

    /// Send a frame now. It never waits: while frames cannot leave
    /// ([`LoopbackBus::hold_tx`]) it is queued, and a full queue is
    /// [`CanError::TxQueueFull`] at once.
    pub fn send_now(&self, frame: &CanFrame) -> Result<(), CanError> {
        let bus = || self.shared.name.clone();
        if frame.is_fd() && !self.fd {
            return Err(CanError::FdNotEnabled { bus: bus() });
        }
        let mut inner = self.shared.lock();
        match inner.state {
            BusState::Up => {}
            BusState::Down => return Err(CanError::Down { bus: bus() }),
            BusState::BusOff => return Err(CanError::BusOff { bus: bus() }),
        }
        if inner.tx_held {
            if inner.tx_queue.len() >= TX_QUEUE_LEN {
                return Err(CanError::TxQueueFull { bus: bus() });
            }
            inner.tx_queue.push_back((self.id, *frame));
            return Ok(());
        }
        inner.deliver(self.id, frame);
        Ok(())
    }

    fn try_take(&self) -> Option<Result<CanFrame, CanError>> {
        let mut inner = self.shared.lock();
        let e = inner.entries.iter_mut().find(|e| e.id == self.id)?;
        let bus = || self.shared.name.clone();
        if let Some(state) = e.pending_error.take() {
            return Some(Err(match state {
                BusState::BusOff => CanError::BusOff { bus: bus() },
                _ => CanError::Down { bus: bus() },
            }));
        }
        if let Some(detail) = e.bus_error.take() {
            return Some(Err(CanError::BusError { bus: bus(), detail }));
        }
        e.queue.pop_front().map(Ok)
    }
}

impl Drop for LoopbackSocket {
    fn drop(&mut self) {
        let mut inner = self.shared.lock();
        inner.entries.retain(|e| e.id != self.id);
    }
}

impl CanBus for LoopbackSocket {
    async fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        self.send_now(frame)
    }

    async fn recv(&mut self) -> Result<CanFrame, CanError> {
        loop {
            if let Some(r) = self.try_take() {
                return r;
            }
            // Notify keeps a permit when notified with no waiter, so a frame
            // queued between try_take and this await still wakes us.
            self.notify.notified().await;
        }
    }

    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError> {
        let mut inner = self.shared.lock();
        if let Some(e) = inner.entries.iter_mut().find(|e| e.id == self.id) {
            e.filters = filters.to_vec();
        }
        Ok(())
    }

    fn bus_name(&self) -> &str {
        &self.shared.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::CanId;
    use crate::error::{Error, ErrorKind};

    fn frame(id: u16) -> CanFrame {
        CanFrame::classic(CanId::Standard(id), &[id as u8]).unwrap()
    }

    fn fd_frame(id: u16) -> CanFrame {
        CanFrame::fd(CanId::Standard(id), &[7; 12], true).unwrap()
    }

    fn try_recv(s: &LoopbackSocket) -> Option<Result<CanFrame, CanError>> {
        s.try_take()
    }

    #[tokio::test]
    async fn broadcast_to_others_not_self_unless_asked() {
        let bus = LoopbackBus::named("lb-broadcast");
        let mut a = bus.open(&OpenOptions::default());
        let b = bus.open(&OpenOptions::default());
        let own = bus.open(&OpenOptions {
            recv_own_msgs: true,
            ..OpenOptions::default()
        });
        a.send(&frame(0x10)).await.unwrap();
        own.send_now(&frame(0x11)).unwrap();
        assert_eq!(try_recv(&b).unwrap().unwrap(), frame(0x10));
        assert_eq!(try_recv(&b).unwrap().unwrap(), frame(0x11));
        assert!(try_recv(&b).is_none());
        // `a` gets the other socket's frame, never its own.
        assert_eq!(a.recv().await.unwrap(), frame(0x11));
        assert!(try_recv(&a).is_none());
        // `own` gets a's frame and its own.
        assert_eq!(try_recv(&own).unwrap().unwrap(), frame(0x10));
        assert_eq!(try_recv(&own).unwrap().unwrap(), frame(0x11));
    }

    #[tokio::test]
    async fn filters_and_fd_delivery() {
        let bus = LoopbackBus::named("lb-filters");
        let tx = bus.open(&OpenOptions::fd());
        let mut classic = bus.open(&OpenOptions::default());
        let fd = bus.open(&OpenOptions {
            filters: vec![CanFilter::standard(0x180, 0x780)],
            ..OpenOptions::fd()
        });
        tx.send_now(&fd_frame(0x190)).unwrap();
        tx.send_now(&frame(0x190)).unwrap();
        tx.send_now(&frame(0x290)).unwrap();
        // The classic socket never sees the FD frame.
        assert_eq!(try_recv(&classic).unwrap().unwrap(), frame(0x190));
        assert_eq!(try_recv(&classic).unwrap().unwrap(), frame(0x290));
        // The FD socket sees both 0x190 frames and not 0x290.
        assert_eq!(try_recv(&fd).unwrap().unwrap(), fd_frame(0x190));
        assert_eq!(try_recv(&fd).unwrap().unwrap(), frame(0x190));
        assert!(try_recv(&fd).is_none());
        // Sending FD without FD fails with InvalidInput.
        let err = classic.send(&fd_frame(0x1)).await.unwrap_err();
        assert_eq!(err.kind(), ErrorKind::InvalidInput);
        // Empty filter list receives nothing.
        classic.set_filters(&[]).unwrap();
        tx.send_now(&frame(0x5)).unwrap();
        assert!(try_recv(&classic).is_none());
    }

    #[tokio::test]
    async fn down_and_bus_off_are_reported_once_and_block_sends() {
        let bus = LoopbackBus::named("lb-down");
        let mut a = bus.open(&OpenOptions::default());
        let mut b = bus.open(&OpenOptions::default());
        a.send(&frame(1)).await.unwrap();
        bus.set_state(BusState::Down);
        // The queued frame is discarded; the state is reported once.
        assert_eq!(b.recv().await.unwrap_err().kind(), ErrorKind::Disconnected);
        assert!(try_recv(&b).is_none());
        assert_eq!(
            a.send(&frame(2)).await.unwrap_err().kind(),
            ErrorKind::Disconnected
        );
        bus.set_state(BusState::BusOff);
        assert_eq!(
            a.send(&frame(2)).await.unwrap_err().kind(),
            ErrorKind::BusOff
        );
        assert!(matches!(
            b.recv().await.unwrap_err(),
            CanError::BusOff { .. }
        ));
        bus.set_state(BusState::Up);
        a.send(&frame(3)).await.unwrap();
        assert_eq!(b.recv().await.unwrap(), frame(3));
        bus.inject_bus_error("stuff error");
        assert!(matches!(
            b.recv().await.unwrap_err(),
            CanError::BusError { .. }
        ));
    }

    #[tokio::test]
    async fn full_queue_drops_and_counts() {
        let bus = LoopbackBus::named("lb-full");
        let a = bus.open(&OpenOptions::default());
        let b = bus.open(&OpenOptions::default());
        for _ in 0..RX_QUEUE_CAPACITY + 3 {
            a.send_now(&frame(1)).unwrap();
        }
        assert_eq!(b.rx_dropped(), 3);
        drop(b);
        assert_eq!(bus.socket_count(), 1);
    }

    #[tokio::test]
    async fn held_frames_wait_in_a_queue_of_ten_then_send_fails_at_once() {
        let bus = LoopbackBus::named("lb-txq");
        let a = bus.open(&OpenOptions::default());
        let b = bus.open(&OpenOptions::default());
        bus.hold_tx();
        for i in 0..TX_QUEUE_LEN as u16 {
            a.send_now(&frame(i)).unwrap();
        }
        assert!(try_recv(&b).is_none(), "held frames reach no one");
        let err = a.send_now(&frame(99)).unwrap_err();
        assert!(matches!(err, CanError::TxQueueFull { .. }), "{err}");
        assert_eq!(err.kind(), ErrorKind::Busy);
        assert_eq!(bus.tx_queued(), TX_QUEUE_LEN);
        bus.release_tx();
        for i in 0..TX_QUEUE_LEN as u16 {
            assert_eq!(try_recv(&b).unwrap().unwrap(), frame(i));
        }
        assert!(try_recv(&b).is_none());
        a.send_now(&frame(100)).unwrap();
        assert_eq!(try_recv(&b).unwrap().unwrap(), frame(100));
    }

    #[tokio::test]
    async fn recv_wakes_on_a_later_frame() {
        let bus = LoopbackBus::named("lb-wake");
        let a = bus.open(&OpenOptions::default());
        let mut b = bus.open(&OpenOptions::default());
        let waiter = tokio::spawn(async move { b.recv().await });
        tokio::task::yield_now().await;
        a.send_now(&frame(9)).unwrap();
        assert_eq!(waiter.await.unwrap().unwrap(), frame(9));
    }
}
