//! Kernel SocketCAN transport (classic and CAN FD) through the `socketcan` crate.
//!
//! The same code runs on a hardware `can0` and on `vcan0`. On a kernel without
//! CAN support, or off Linux, opening fails with [`CanError::Unsupported`]
//! (kind `Unsupported`) explaining how to get vcan; it never panics.

use super::{CanBus, CanError, CanFilter, CanFrame, OpenOptions};

/// How to get a CAN interface on a machine that has none.
pub const VCAN_HINT: &str = "load the modules and create a virtual bus (`modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0`, or run `ci/vcan.sh`), or use the in-process bus `loopback:NAME`";

#[cfg(target_os = "linux")]
mod imp {
    use std::io::IoSliceMut;
    use std::os::fd::AsRawFd;

    use nix::sys::socket::{MsgFlags, MultiHeaders, recvmmsg};
    use socketcan::{
        CanAddr, CanAnyFrame, CanDataFrame, CanErrorFrame, CanFdFrame, EmbeddedFrame, ExtendedId,
        Id, Socket, SocketOptions, StandardId,
    };
    use tokio::io::Interest;
    use tokio::io::unix::AsyncFd;

    use super::*;
    use crate::can::CanId;

    const EAFNOSUPPORT: i32 = 97;
    const EPROTONOSUPPORT: i32 = 93;
    const ENODEV: i32 = 19;
    const ENETDOWN: i32 = 100;
    const ENOBUFS: i32 = 105;
    const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
    const SOL_SOCKET: i32 = 1;
    const SO_RCVBUF: i32 = 8;
    const SO_RCVBUFFORCE: i32 = 33;

    /// Frames one `recvmmsg` call takes at most (an FD socket's batch).
    const RX_BATCH: usize = 64;
    /// Bytes of a `struct canfd_frame` (`CANFD_MTU`); a classic frame is `CAN_MTU`.
    const CANFD_MTU: usize = 72;
    const CAN_MTU: usize = 16;
    const CAN_EFF_FLAG: u32 = 0x8000_0000;
    const CAN_RTR_FLAG: u32 = 0x4000_0000;
    const CAN_ERR_FLAG: u32 = 0x2000_0000;
    const CAN_EFF_MASK: u32 = 0x1FFF_FFFF;
    const CAN_SFF_MASK: u32 = 0x0000_07FF;
    const CANFD_BRS: u8 = 0x01;

    #[derive(Debug)]
    enum Sock {
        Classic(socketcan::tokio::CanSocket),
        Fd(Box<FdSock>),
    }

    /// A frame as read: data, a remote frame (skipped), or an error frame.
    enum Rx {
        Data(CanFrame),
        Remote,
        Error(CanErrorFrame),
    }

    /// An FD socket read in batches: one `recvmmsg` takes every frame waiting (up to
    /// [`RX_BATCH`]) into `rx`, and `recv` hands them out one by one, so a reader that has
    /// fallen behind (a burst, a loaded host) pays one system call per batch instead of one
    /// per frame. A frame is in `rx` from the moment the kernel gave it (the call and the
    /// store are one synchronous step), so `recv` stays cancel-safe.
    struct FdSock {
        io: AsyncFd<socketcan::CanFdSocket>,
        rx: [[u8; CANFD_MTU]; RX_BATCH],
        lens: [usize; RX_BATCH],
        next: usize,
        count: usize,
    }

    impl std::fmt::Debug for FdSock {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.debug_struct("FdSock")
                .field("fd", &self.io.as_raw_fd())
                .field("buffered", &(self.count - self.next))
                .finish()
        }
    }

    impl std::ops::Deref for FdSock {
        type Target = socketcan::CanFdSocket;
        fn deref(&self) -> &socketcan::CanFdSocket {
            self.io.get_ref()
        }
    }

    impl FdSock {
        fn open(interface: &str) -> std::io::Result<FdSock> {
            let sock = socketcan::CanFdSocket::open(interface)?;
            sock.set_nonblocking(true)?;
            // `AsyncFd::new` is deprecated for types whose descriptor could change or close
            // under it (tokio#8587); a `socketcan::CanFdSocket` owns its descriptor for its
            // whole life, and socketcan's own tokio sockets are made the same way. The
            // replacement (`register`) is `unsafe`, which this workspace forbids.
            #[allow(deprecated)]
            let io = AsyncFd::new(sock)?;
            Ok(FdSock {
                io,
                rx: [[0; CANFD_MTU]; RX_BATCH],
                lens: [0; RX_BATCH],
                next: 0,
                count: 0,
            })
        }

        async fn write_frame<F>(&self, frame: &F) -> std::io::Result<()>
        where
            F: Into<CanAnyFrame> + socketcan::frame::AsPtr,
        {
            self.io
                .async_io(Interest::WRITABLE, |s| s.write_frame(frame))
                .await
        }

        /// The next frame: a buffered one, else a new batch (waiting for one if none is there).
        async fn read_frame(&mut self) -> std::io::Result<Rx> {
            if self.next == self.count {
                let FdSock {
                    io,
                    rx,
                    lens,
                    next,
                    count,
                } = self;
                *count = io
                    .async_io(Interest::READABLE, |s| {
                        receive_batch(s.as_raw_fd(), rx, lens)
                    })
                    .await?;
                *next = 0;
            }
            let k = self.next;
            self.next += 1;
            parse_frame(&self.rx[k][..self.lens[k]])
        }
    }

    /// One `recvmmsg` (non-blocking) into `rx`: the frames' sizes into `lens`, their number
    /// returned (≥ 1), or `WouldBlock` when none is waiting.
    fn receive_batch(
        fd: std::os::fd::RawFd,
        rx: &mut [[u8; CANFD_MTU]; RX_BATCH],
        lens: &mut [usize; RX_BATCH],
    ) -> std::io::Result<usize> {
        let mut headers = MultiHeaders::<()>::preallocate(RX_BATCH, None);
        let mut slices = rx.each_mut().map(|b| [IoSliceMut::new(b)]);
        let got = recvmmsg(
            fd,
            &mut headers,
            slices.iter_mut(),
            MsgFlags::MSG_DONTWAIT,
            None,
        )
        .map_err(std::io::Error::from)?;
        let mut n = 0;
        for (len, msg) in lens.iter_mut().zip(got) {
            *len = msg.bytes;
            n += 1;
        }
        if n == 0 {
            return Err(std::io::ErrorKind::WouldBlock.into());
        }
        Ok(n)
    }

    /// A `struct can_frame` / `struct canfd_frame` as the kernel wrote it (native byte order).
    fn parse_frame(b: &[u8]) -> std::io::Result<Rx> {
        if b.len() != CAN_MTU && b.len() != CANFD_MTU {
            return Err(std::io::ErrorKind::InvalidData.into());
        }
        let word = u32::from_ne_bytes([b[0], b[1], b[2], b[3]]);
        let len = usize::from(b[4]);
        let max = if b.len() == CAN_MTU { 8 } else { 64 };
        if len > max {
            return Err(std::io::ErrorKind::InvalidData.into());
        }
        let data = &b[8..8 + len];
        if word & CAN_ERR_FLAG != 0 {
            let e = CanErrorFrame::new_error(word, &b[8..16])
                .map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidData))?;
            return Ok(Rx::Error(e));
        }
        if word & CAN_RTR_FLAG != 0 {
            return Ok(Rx::Remote);
        }
        let id = if word & CAN_EFF_FLAG != 0 {
            CanId::Extended(word & CAN_EFF_MASK)
        } else {
            CanId::Standard((word & CAN_SFF_MASK) as u16)
        };
        let frame = if b.len() == CAN_MTU {
            CanFrame::classic(id, data)
        } else {
            CanFrame::fd(id, data, b[5] & CANFD_BRS != 0)
        };
        frame
            .map(Rx::Data)
            .map_err(|_| std::io::ErrorKind::InvalidData.into())
    }

    /// An open SocketCAN socket.
    #[derive(Debug)]
    pub struct SocketCanBus {
        interface: String,
        sock: Sock,
    }

    fn unsupported(interface: &str, e: &std::io::Error) -> CanError {
        CanError::Unsupported(format!(
            "cannot open SocketCAN interface `{interface}`: this kernel has no CAN support ({e}); {VCAN_HINT}"
        ))
    }

    /// Map an error from opening `interface`: ENODEV is ambiguous (no such
    /// interface, or no CAN at all), so probe for the CAN protocol family.
    fn open_error(interface: &str, e: std::io::Error) -> CanError {
        match e.raw_os_error() {
            Some(EAFNOSUPPORT | EPROTONOSUPPORT) => unsupported(interface, &e),
            Some(ENODEV) => match socketcan::CanSocket::open_addr(&CanAddr::new(0)) {
                Ok(_) => CanError::NoInterface {
                    interface: interface.to_owned(),
                },
                Err(probe) => unsupported(interface, &probe),
            },
            _ => CanError::Io {
                bus: interface.to_owned(),
                source: e,
            },
        }
    }

    fn io_error(interface: &str, e: std::io::Error) -> CanError {
        if e.raw_os_error() == Some(ENETDOWN) {
            CanError::Down {
                bus: interface.to_owned(),
            }
        } else if e.raw_os_error() == Some(ENOBUFS) {
            // The interface's queue (txqueuelen, or the controller's) is full:
            // back-pressure, see `send_with_backpressure`.
            CanError::TxQueueFull {
                bus: interface.to_owned(),
            }
        } else {
            CanError::Io {
                bus: interface.to_owned(),
                source: e,
            }
        }
    }

    fn to_sc_filters(filters: &[CanFilter]) -> Vec<socketcan::CanFilter> {
        filters
            .iter()
            .map(|f| {
                if f.inverted {
                    socketcan::CanFilter::new_inverted(f.id, f.mask)
                } else {
                    socketcan::CanFilter::new(f.id, f.mask)
                }
            })
            .collect()
    }

    fn sc_id(id: CanId) -> Id {
        match id {
            // Both constructors succeed: CanId values are range-checked on creation.
            CanId::Standard(v) => {
                StandardId::new(v).map_or(Id::Standard(StandardId::ZERO), Id::Standard)
            }
            CanId::Extended(v) => {
                ExtendedId::new(v).map_or(Id::Extended(ExtendedId::ZERO), Id::Extended)
            }
        }
    }

    fn our_id(id: Id) -> CanId {
        match id {
            Id::Standard(s) => CanId::Standard(s.as_raw()),
            Id::Extended(e) => CanId::Extended(e.as_raw()),
        }
    }

    impl SocketCanBus {
        /// Open `interface` (`can0`, `vcan0`, ...).
        pub fn open(interface: &str, options: &OpenOptions) -> Result<SocketCanBus, CanError> {
            let sock = if options.fd {
                Sock::Fd(Box::new(
                    FdSock::open(interface).map_err(|e| open_error(interface, e))?,
                ))
            } else {
                Sock::Classic(
                    socketcan::tokio::CanSocket::open(interface)
                        .map_err(|e| open_error(interface, e))?,
                )
            };
            let mut bus = SocketCanBus {
                interface: interface.to_owned(),
                sock,
            };
            let io = |e| io_error(interface, e);
            match &bus.sock {
                Sock::Classic(s) => {
                    s.set_recv_own_msgs(options.recv_own_msgs).map_err(io)?;
                    s.set_error_filter_accept_all().map_err(io)?;
                }
                Sock::Fd(s) => {
                    s.set_recv_own_msgs(options.recv_own_msgs).map_err(io)?;
                    s.set_error_filter_accept_all().map_err(io)?;
                }
            }
            bus.set_filters(&options.filters)?;
            Ok(bus)
        }

        /// Send one frame. A full transmit queue (`ENOBUFS`) is
        /// [`CanError::TxQueueFull`], returned at once as the kernel does.
        pub async fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
            let id = sc_id(frame.id());
            let bus = || self.interface.clone();
            match &self.sock {
                Sock::Classic(s) => {
                    if frame.is_fd() {
                        return Err(CanError::FdNotEnabled { bus: bus() });
                    }
                    let f = CanDataFrame::new(id, frame.data()).ok_or_else(|| {
                        CanError::Unsupported("frame rejected by socketcan".into())
                    })?;
                    s.write_frame(socketcan::CanFrame::Data(f))
                        .await
                        .map_err(|e| io_error(&self.interface, e))
                }
                Sock::Fd(s) => {
                    let r = if frame.is_fd() {
                        let mut f = CanFdFrame::new(id, frame.data()).ok_or_else(|| {
                            CanError::Unsupported("FD frame rejected by socketcan".into())
                        })?;
                        f.set_brs(frame.is_brs());
                        s.write_frame(&f).await
                    } else {
                        let f = CanDataFrame::new(id, frame.data()).ok_or_else(|| {
                            CanError::Unsupported("frame rejected by socketcan".into())
                        })?;
                        s.write_frame(&f).await
                    };
                    r.map_err(|e| io_error(&self.interface, e))
                }
            }
        }

        /// Receive the next data frame; error frames become errors, remote
        /// frames are skipped.
        pub async fn recv(&mut self) -> Result<CanFrame, CanError> {
            loop {
                let rx = match &mut self.sock {
                    Sock::Classic(s) => {
                        match s
                            .read_frame()
                            .await
                            .map_err(|e| io_error(&self.interface, e))?
                        {
                            socketcan::CanFrame::Data(f) => {
                                Rx::Data(CanFrame::classic(our_id(f.id()), f.data())?)
                            }
                            socketcan::CanFrame::Remote(_) => Rx::Remote,
                            socketcan::CanFrame::Error(e) => Rx::Error(e),
                        }
                    }
                    Sock::Fd(s) => s
                        .read_frame()
                        .await
                        .map_err(|e| io_error(&self.interface, e))?,
                };
                match rx {
                    Rx::Data(f) => return Ok(f),
                    Rx::Remote => continue,
                    Rx::Error(e) => {
                        let bus = self.interface.clone();
                        return Err(if e.error_bits() & CAN_ERR_BUSOFF != 0 {
                            CanError::BusOff { bus }
                        } else {
                            CanError::BusError {
                                bus,
                                detail: e.into_error().to_string(),
                            }
                        });
                    }
                }
            }
        }

        /// Ask for a socket receive buffer of `bytes` (the kernel doubles it for its
        /// bookkeeping): `SO_RCVBUFFORCE` where the process may (`CAP_NET_ADMIN`), else
        /// `SO_RCVBUF`, which the kernel caps at `net.core.rmem_max`. Frames that arrive
        /// while the buffer is full are dropped by the kernel, so a reader that may lag (a
        /// loaded host, a burst) wants more than the default.
        pub fn set_recv_buffer(&self, bytes: usize) -> Result<(), CanError> {
            let v = i32::try_from(bytes).unwrap_or(i32::MAX / 2);
            let r = match &self.sock {
                Sock::Classic(s) => s
                    .set_socket_option_int(SOL_SOCKET, SO_RCVBUFFORCE, v)
                    .or_else(|_| s.set_socket_option_int(SOL_SOCKET, SO_RCVBUF, v)),
                Sock::Fd(s) => s
                    .set_socket_option_int(SOL_SOCKET, SO_RCVBUFFORCE, v)
                    .or_else(|_| s.set_socket_option_int(SOL_SOCKET, SO_RCVBUF, v)),
            };
            r.map_err(|e| io_error(&self.interface, e))
        }

        /// Replace the receive filters.
        pub fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError> {
            let sc = to_sc_filters(filters);
            let r = match &self.sock {
                Sock::Classic(s) if sc.is_empty() => s.set_filter_drop_all(),
                Sock::Classic(s) => s.set_filters(&sc),
                Sock::Fd(s) if sc.is_empty() => s.set_filter_drop_all(),
                Sock::Fd(s) => s.set_filters(&sc),
            };
            r.map_err(|e| io_error(&self.interface, e))
        }

        /// The interface name.
        pub fn interface(&self) -> &str {
            &self.interface
        }
    }

    /// The batch path's frame parser, on the kernel's layouts (the vcan suite runs it on
    /// real sockets).
    #[cfg(test)]
    mod tests {
        use super::*;

        fn raw(mtu: usize, word: u32, flags: u8, data: &[u8]) -> Vec<u8> {
            let mut b = vec![0u8; mtu];
            b[0..4].copy_from_slice(&word.to_ne_bytes());
            b[4] = data.len() as u8;
            b[5] = flags;
            b[8..8 + data.len()].copy_from_slice(data);
            b
        }

        fn data(rx: std::io::Result<Rx>) -> CanFrame {
            match rx {
                Ok(Rx::Data(f)) => f,
                _ => panic!("not a data frame"),
            }
        }

        #[test]
        fn parses_what_the_kernel_writes() {
            let f = data(parse_frame(&raw(CAN_MTU, 0x123, 0, &[1, 2, 3])));
            assert_eq!(
                f,
                CanFrame::classic(CanId::Standard(0x123), &[1, 2, 3]).unwrap()
            );
            let f = data(parse_frame(&raw(
                CAN_MTU,
                0x1ABC_DEF0 | CAN_EFF_FLAG,
                0,
                &[9],
            )));
            assert_eq!(f.id(), CanId::Extended(0x1ABC_DEF0));
            let payload: Vec<u8> = (0..48).collect();
            let f = data(parse_frame(&raw(CANFD_MTU, 0x190, CANFD_BRS, &payload)));
            assert_eq!(
                f,
                CanFrame::fd(CanId::Standard(0x190), &payload, true).unwrap()
            );
            let f = data(parse_frame(&raw(CANFD_MTU, 0x190, 0, &payload[..12])));
            assert!(f.is_fd() && !f.is_brs());
            assert!(matches!(
                parse_frame(&raw(CAN_MTU, 0x7FF | CAN_RTR_FLAG, 0, &[])),
                Ok(Rx::Remote)
            ));
            match parse_frame(&raw(CAN_MTU, CAN_ERR_FLAG | 0x40, 0, &[0; 8])) {
                Ok(Rx::Error(e)) => assert_eq!(e.error_bits(), 0x40),
                _ => panic!("not an error frame"),
            }
        }

        #[test]
        fn refuses_what_is_no_frame() {
            assert!(parse_frame(&[0u8; 20]).is_err());
            let mut b = raw(CAN_MTU, 0x10, 0, &[]);
            b[4] = 9;
            assert!(parse_frame(&b).is_err());
            // 13 bytes is no CAN FD length.
            assert!(parse_frame(&raw(CANFD_MTU, 0x10, 0, &[0; 13])).is_err());
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod imp {
    use super::*;

    /// SocketCAN exists only on Linux; this type cannot be constructed elsewhere.
    #[derive(Debug)]
    pub struct SocketCanBus {
        interface: String,
    }

    impl SocketCanBus {
        /// Always fails off Linux.
        pub fn open(interface: &str, _options: &OpenOptions) -> Result<SocketCanBus, CanError> {
            Err(CanError::Unsupported(format!(
                "cannot open SocketCAN interface `{interface}`: SocketCAN exists only on Linux; {VCAN_HINT}"
            )))
        }
        /// Unreachable off Linux.
        pub async fn send(&mut self, _frame: &CanFrame) -> Result<(), CanError> {
            Err(CanError::Unsupported(
                "SocketCAN exists only on Linux".into(),
            ))
        }
        /// Unreachable off Linux.
        pub async fn recv(&mut self) -> Result<CanFrame, CanError> {
            Err(CanError::Unsupported(
                "SocketCAN exists only on Linux".into(),
            ))
        }
        /// Unreachable off Linux.
        pub fn set_recv_buffer(&self, _bytes: usize) -> Result<(), CanError> {
            Ok(())
        }
        /// Unreachable off Linux.
        pub fn set_filters(&mut self, _filters: &[CanFilter]) -> Result<(), CanError> {
            Ok(())
        }
        /// The interface name.
        pub fn interface(&self) -> &str {
            &self.interface
        }
    }
}

pub use imp::SocketCanBus;

impl CanBus for SocketCanBus {
    async fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        SocketCanBus::send(self, frame).await
    }
    async fn recv(&mut self) -> Result<CanFrame, CanError> {
        SocketCanBus::recv(self).await
    }
    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError> {
        SocketCanBus::set_filters(self, filters)
    }
    fn bus_name(&self) -> &str {
        self.interface()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::{Error, ErrorKind};

    /// Opening an interface that does not exist must fail cleanly. On a kernel
    /// without CAN (like CI's) the kind is `Unsupported` and the message says how
    /// to get vcan; on a kernel with CAN it is a missing interface.
    #[tokio::test]
    async fn missing_interface_or_missing_can_is_a_typed_error() {
        for fd in [false, true] {
            let opts = OpenOptions {
                fd,
                ..OpenOptions::default()
            };
            let err = SocketCanBus::open("bpcnone0", &opts).unwrap_err();
            let msg = err.to_string();
            assert!(msg.contains("vcan"), "message lacks the vcan hint: {msg}");
            let kernel_has_can = std::path::Path::new("/proc/net/can").exists();
            if kernel_has_can {
                assert_eq!(err.kind(), ErrorKind::Disconnected, "{msg}");
            } else {
                assert_eq!(err.kind(), ErrorKind::Unsupported, "{msg}");
                assert!(msg.contains("no CAN support") || msg.contains("only on Linux"));
            }
        }
    }
}
