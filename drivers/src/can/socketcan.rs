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
    use socketcan::{
        CanAddr, CanAnyFrame, CanDataFrame, CanFdFrame, EmbeddedFrame, ExtendedId, Id, Socket,
        SocketOptions, StandardId,
    };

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

    #[derive(Debug)]
    enum Sock {
        Classic(socketcan::tokio::CanSocket),
        Fd(socketcan::tokio::CanFdSocket),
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
                Sock::Fd(
                    socketcan::tokio::CanFdSocket::open(interface)
                        .map_err(|e| open_error(interface, e))?,
                )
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
                let any: CanAnyFrame = match &self.sock {
                    Sock::Classic(s) => s
                        .read_frame()
                        .await
                        .map_err(|e| io_error(&self.interface, e))?
                        .into(),
                    Sock::Fd(s) => s
                        .read_frame()
                        .await
                        .map_err(|e| io_error(&self.interface, e))?,
                };
                match any {
                    CanAnyFrame::Normal(f) => {
                        return Ok(CanFrame::classic(our_id(f.id()), f.data())?);
                    }
                    CanAnyFrame::Fd(f) => {
                        return Ok(CanFrame::fd(our_id(f.id()), f.data(), f.is_brs())?);
                    }
                    CanAnyFrame::Remote(_) => continue,
                    CanAnyFrame::Error(e) => {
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
