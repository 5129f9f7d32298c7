//! CAN transports: one frame type, one async socket trait, two implementations.
//!
//! Drivers are written against [`CanBus`] and run unchanged on
//! - the in-process bus ([`loopback`], selector `loopback:NAME`), which has
//!   SocketCAN's semantics and lets tests take the bus down or bus-off, and
//! - kernel SocketCAN ([`socketcan`], selector `socketcan:IFACE`), classic or FD,
//!   on hardware `can0` and on `vcan0` alike.
//!
//! [`node`] holds the CANopen-style framing shared by our two boards (identifiers,
//! SYNC, heartbeat, emergency, command/response) and [`link`] the request and
//! heartbeat supervision both board drivers are built on.
//!
//! **A full transmit queue is back-pressure, not a bus failure.** A real `can0`
//! queues 10 frames (`txqueuelen`) in front of the controller; under load (10 kHz
//! setpoints) or with no node acknowledging (an unpowered board) the kernel
//! answers a send with `ENOBUFS` at once. Both transports report that as
//! [`CanError::TxQueueFull`]; [`send_with_backpressure`] waits and retries
//! within a [`TxBackpressure`] bound and fails with [`CanError::TxBlocked`]
//! (kind `Busy`) only when the queue stays full. The board drivers send
//! through it and count the waits in
//! [`LinkStats::tx_queue_full`](crate::stats::LinkStats::tx_queue_full).

use std::future::Future;
use std::time::Duration;

use crate::error::{Error, ErrorKind};

pub mod candump;
pub mod filter;
pub mod frame;
pub mod fuzzing;
pub mod link;
pub mod loopback;
pub mod node;
pub mod socketcan;

pub use filter::CanFilter;
pub use frame::{CanFrame, CanId, FrameError};
pub use loopback::{BusState, LoopbackBus, LoopbackSocket};

/// Options for opening a CAN socket, with SocketCAN's defaults.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OpenOptions {
    /// Send and receive CAN FD frames (`CAN_RAW_FD_FRAMES`). Without it, FD frames
    /// on the bus are not delivered and sending one fails.
    pub fd: bool,
    /// Also receive the frames this socket sent (`CAN_RAW_RECV_OWN_MSGS`).
    pub recv_own_msgs: bool,
    /// Receive filters; the default passes everything.
    pub filters: Vec<CanFilter>,
}

impl Default for OpenOptions {
    fn default() -> Self {
        OpenOptions {
            fd: false,
            recv_own_msgs: false,
            filters: vec![CanFilter::accept_all()],
        }
    }
}

impl OpenOptions {
    /// Defaults with CAN FD enabled.
    pub fn fd() -> Self {
        OpenOptions {
            fd: true,
            ..OpenOptions::default()
        }
    }
}

/// What a CAN transport can fail with.
#[derive(Debug, thiserror::Error)]
pub enum CanError {
    /// SocketCAN (or CAN FD) is not available on this machine.
    #[error("{0}")]
    Unsupported(String),
    /// The named interface does not exist.
    #[error(
        "no CAN interface `{interface}`: create it (`ip link add dev {interface} type vcan && ip link set up {interface}`, or `ci/vcan.sh`), or use `loopback:NAME`"
    )]
    NoInterface {
        /// Interface name asked for.
        interface: String,
    },
    /// The bus (interface) is down.
    #[error("CAN bus `{bus}` is down")]
    Down {
        /// Bus or interface name.
        bus: String,
    },
    /// The controller is bus-off.
    #[error("CAN bus `{bus}` is bus-off")]
    BusOff {
        /// Bus or interface name.
        bus: String,
    },
    /// The controller reported a bus error (error frame) short of bus-off.
    #[error("CAN bus `{bus}` reported a bus error: {detail}")]
    BusError {
        /// Bus or interface name.
        bus: String,
        /// What the controller reported.
        detail: String,
    },
    /// An FD frame was sent on a socket opened without FD.
    #[error("CAN FD frame sent on `{bus}`, but the socket was opened without FD")]
    FdNotEnabled {
        /// Bus or interface name.
        bus: String,
    },
    /// A serial or TCP selector was given where a CAN bus is needed.
    #[error("`{selector}` is not a CAN bus (use socketcan:IFACE or loopback:NAME)")]
    NotCan {
        /// The selector given.
        selector: String,
    },
    /// The interface's transmit queue is full (`ENOBUFS`): frames are not
    /// leaving as fast as they are sent. Back-pressure: wait and retry
    /// ([`send_with_backpressure`]).
    #[error(
        "the transmit queue of CAN bus `{bus}` is full (ENOBUFS): frames are not leaving as fast as they are sent"
    )]
    TxQueueFull {
        /// Bus or interface name.
        bus: String,
    },
    /// The transmit queue stayed full for the whole back-pressure bound; the
    /// frame was not sent.
    #[error(
        "CAN bus `{bus}`: the transmit queue stayed full for {waited:?} ({attempts} attempts), frame not sent; frames are not leaving the controller: check that a node acknowledges them (board powered, bus terminated, same bit rates), or lower the frame rate / raise `txqueuelen` if the bus is merely overloaded"
    )]
    TxBlocked {
        /// Bus or interface name.
        bus: String,
        /// How long the sender waited.
        waited: Duration,
        /// Send attempts made.
        attempts: u32,
    },
    /// A frame could not be built.
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// Any other I/O error of the socket.
    #[error("CAN socket on `{bus}`: {source}")]
    Io {
        /// Bus or interface name.
        bus: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

impl Error for CanError {
    fn kind(&self) -> ErrorKind {
        match self {
            CanError::Unsupported(_) => ErrorKind::Unsupported,
            CanError::NoInterface { .. } | CanError::Down { .. } => ErrorKind::Disconnected,
            CanError::BusOff { .. } | CanError::BusError { .. } => ErrorKind::BusOff,
            CanError::FdNotEnabled { .. } | CanError::NotCan { .. } | CanError::Frame(_) => {
                ErrorKind::InvalidInput
            }
            CanError::TxQueueFull { .. } | CanError::TxBlocked { .. } => ErrorKind::Busy,
            CanError::Io { .. } => ErrorKind::Io,
        }
    }
}

/// How long a sender waits for room in a full transmit queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TxBackpressure {
    /// Give up (with [`CanError::TxBlocked`]) once the queue has been full this long.
    pub max_wait: Duration,
    /// Pause after the first `ENOBUFS`; it doubles after each further one.
    pub first_backoff: Duration,
    /// Longest pause between two attempts.
    pub max_backoff: Duration,
}

impl TxBackpressure {
    /// 20 ms in all, pauses from 100 µs doubling up to 2 ms. A full queue of 10
    /// frames drains in 1–2 ms at 1 Mbit/s (PROTOCOL.md §6), so 20 ms is ten
    /// times that: a queue still full then is blocked, not busy.
    pub const DEFAULT: TxBackpressure = TxBackpressure {
        max_wait: Duration::from_millis(20),
        first_backoff: Duration::from_micros(100),
        max_backoff: Duration::from_millis(2),
    };
}

impl Default for TxBackpressure {
    fn default() -> Self {
        TxBackpressure::DEFAULT
    }
}

/// Send `frame`, treating a full transmit queue ([`CanError::TxQueueFull`]) as
/// back-pressure: pause (tokio time, so paused-clock tests see the same) and
/// retry until `policy.max_wait` has passed, then fail with
/// [`CanError::TxBlocked`]. Every full-queue answer adds one to `waits`. Other
/// errors are returned at once.
pub async fn send_with_backpressure<B: CanBus>(
    bus: &mut B,
    frame: &CanFrame,
    policy: &TxBackpressure,
    waits: &mut u64,
) -> Result<(), CanError> {
    let start = tokio::time::Instant::now();
    let mut backoff = policy.first_backoff;
    let mut attempts = 1u32;
    loop {
        match bus.send(frame).await {
            Err(CanError::TxQueueFull { bus: name }) => {
                *waits += 1;
                let waited = start.elapsed();
                if waited >= policy.max_wait {
                    return Err(CanError::TxBlocked {
                        bus: name,
                        waited,
                        attempts,
                    });
                }
                tokio::time::sleep(backoff.min(policy.max_wait - waited)).await;
                backoff = (backoff * 2).min(policy.max_backoff);
                attempts += 1;
            }
            other => return other,
        }
    }
}

/// One open socket on a CAN bus: what every CAN driver is written against.
///
/// `recv` is cancel-safe (a frame is never lost when the future is dropped), so
/// drivers can race it against deadlines.
pub trait CanBus: Send {
    /// Send one frame.
    fn send(&mut self, frame: &CanFrame) -> impl Future<Output = Result<(), CanError>> + Send;
    /// Receive the next frame that passes the filters. Bus state changes (down,
    /// bus-off, bus errors) are reported once each as an error; later calls wait
    /// for frames again.
    fn recv(&mut self) -> impl Future<Output = Result<CanFrame, CanError>> + Send;
    /// Replace the receive filters.
    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError>;
    /// The bus or interface name (for messages).
    fn bus_name(&self) -> &str;
}

/// A frame already waiting on `bus`, taken without waiting: `recv` polled
/// once, with no timer (a zero deadline would still wait for the timer's next
/// tick, up to a millisecond of real time). `None` when nothing is waiting.
pub fn recv_ready<B: CanBus>(bus: &mut B) -> Option<Result<CanFrame, CanError>> {
    let recv = std::pin::pin!(bus.recv());
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    match recv.poll(&mut cx) {
        std::task::Poll::Ready(r) => Some(r),
        std::task::Poll::Pending => None,
    }
}

/// A socket on either transport, as opened from a [`Selector`](crate::selector::Selector).
#[derive(Debug)]
pub enum AnyCanBus {
    /// The in-process bus.
    Loopback(LoopbackSocket),
    /// A kernel SocketCAN socket.
    SocketCan(socketcan::SocketCanBus),
}

impl CanBus for AnyCanBus {
    async fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        match self {
            AnyCanBus::Loopback(s) => s.send(frame).await,
            AnyCanBus::SocketCan(s) => s.send(frame).await,
        }
    }

    async fn recv(&mut self) -> Result<CanFrame, CanError> {
        match self {
            AnyCanBus::Loopback(s) => s.recv().await,
            AnyCanBus::SocketCan(s) => s.recv().await,
        }
    }

    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError> {
        match self {
            AnyCanBus::Loopback(s) => s.set_filters(filters),
            AnyCanBus::SocketCan(s) => s.set_filters(filters),
        }
    }

    fn bus_name(&self) -> &str {
        match self {
            AnyCanBus::Loopback(s) => s.bus_name(),
            AnyCanBus::SocketCan(s) => s.bus_name(),
        }
    }
}
