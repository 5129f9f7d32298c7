//! A device's serial port on a pseudo-terminal: the line settings the host
//! opened its end with, and what a host at the wrong ones gets.
//!
//! A pseudo-terminal carries bytes whatever the baud rate, but the kernel
//! keeps the settings the host's end was opened with, and they read back
//! through the master end (`TCGETS2` on a pty master answers for its slave).
//! [`DeviceUart`] wraps the master a virtual device is served on and, on every
//! read, compares the host's settings with the device's ([`LineSettings`]):
//!
//! - **baud rate differs**: a real UART then sees framing errors, never a
//!   byte as sent (not even the CR LF that ends a command), and the host
//!   receives the device's answers garbled the same way. So every byte in
//!   either direction is delivered as `0x00` (what Linux hands a reader for a
//!   framing error): the device never sees a command and the host never a
//!   reply. Counted in [`UartMonitor::garbled_bytes`].
//! - **flow control differs** (the host does not do RTS/CTS with a device that
//!   does): bytes pass. With one short command in flight at a time a real
//!   controller's receive buffer never fills, so it never holds CTS off, and
//!   a host without flow control still raises RTS on open: the line works.
//!   A pseudo-terminal has no RTS/CTS lines to model more. Counted in
//!   [`UartMonitor::flow_mismatches`].
//!
//! [`UartMonitor::last_seen`] is what the host's end was last set to, so a
//! test can check what a driver opened the port with.

use std::io;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};

use bpc_drivers::serial::LineSettings;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio_serial::SerialStream;

#[derive(Debug, Default)]
struct State {
    last_seen: Option<LineSettings>,
    garbled_bytes: u64,
    flow_mismatches: u64,
}

/// What a [`DeviceUart`] saw of the host's line.
#[derive(Debug, Clone, Default)]
pub struct UartMonitor(Arc<Mutex<State>>);

impl UartMonitor {
    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The host's line settings at the last byte from it (or written to it).
    pub fn last_seen(&self) -> Option<LineSettings> {
        self.lock().last_seen
    }

    /// Bytes garbled (either direction) because the baud rates differed.
    pub fn garbled_bytes(&self) -> u64 {
        self.lock().garbled_bytes
    }

    /// Reads while the host's flow control differed from the device's.
    pub fn flow_mismatches(&self) -> u64 {
        self.lock().flow_mismatches
    }
}

/// A device's end of a pseudo-terminal (the master), at the device's line
/// settings (see the module docs).
pub struct DeviceUart {
    inner: SerialStream,
    device: LineSettings,
    monitor: UartMonitor,
}

impl DeviceUart {
    /// Serve a device at `device` settings on the pseudo-terminal master `master`.
    pub fn new(master: SerialStream, device: LineSettings) -> (DeviceUart, UartMonitor) {
        let monitor = UartMonitor::default();
        (
            DeviceUart {
                inner: master,
                device,
                monitor: monitor.clone(),
            },
            monitor,
        )
    }

    /// Whether the baud rates agree now (and note what the host is at).
    fn same_baud(&self, reading: bool) -> bool {
        // A pty whose settings cannot be read is taken as matching.
        let Ok(host) = LineSettings::of_port(&self.inner) else {
            return true;
        };
        let mut s = self.monitor.lock();
        s.last_seen = Some(host);
        if reading && host.flow_control != self.device.flow_control {
            s.flow_mismatches += 1;
        }
        host.baud == self.device.baud
    }

    fn garble(&self, n: usize) {
        self.monitor.lock().garbled_bytes += n as u64;
    }
}

impl AsyncRead for DeviceUart {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let before = buf.filled().len();
        let r = Pin::new(&mut this.inner).poll_read(cx, buf);
        let n = buf.filled().len() - before;
        if let Poll::Ready(Ok(())) = r
            && n > 0
            && !this.same_baud(true)
        {
            buf.filled_mut()[before..].fill(0);
            this.garble(n);
        }
        r
    }
}

impl AsyncWrite for DeviceUart {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        data: &[u8],
    ) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        if this.same_baud(false) {
            return Pin::new(&mut this.inner).poll_write(cx, data);
        }
        let zeros = vec![0u8; data.len()];
        let r = Pin::new(&mut this.inner).poll_write(cx, &zeros);
        if let Poll::Ready(Ok(n)) = r {
            this.garble(n);
        }
        r
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_shutdown(cx)
    }
}
