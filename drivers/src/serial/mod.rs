//! Byte-stream transports for the ASCII drivers: serial ports and TCP.
//!
//! The GCS piezo controller is reached over RS-232/USB-serial or TCP (port 50000
//! on E-727 family controllers); the SHOT stage controller over RS-232. Both
//! drivers only need "a byte stream I can read and write" plus "a way to open a
//! new one after the old one died", so this module offers exactly that:
//!
//! - [`open_serial_with`] (line settings: baud rate and flow control, 8N1),
//!   [`open_serial`] (a baud rate, no flow control) and [`open_tcp`] open a
//!   [`BoxedStream`] from parsed parameters (the selector module parses
//!   `serial:/dev/ttyUSB0@115200` and `tcp:127.0.0.1:50000` into them); a
//!   device driver that knows its device's line settings picks them (the SHOT
//!   driver per controller model, [`crate::shot::ShotModel`]);
//! - the [`Connector`] trait is "something that can (re)open a stream";
//!   [`SerialConnector`] and [`TcpConnector`] implement it, and so does any
//!   `FnMut() -> impl Future<Output = Result<BoxedStream, TransportError>>`
//!   closure (tests hand the driver one end of a `tokio::io::duplex` or a
//!   pseudo-terminal that way);
//! - [`link`] is the reconnecting request link both drivers sit on, [`line`](mod@line)
//!   splits the bytes into lines, [`crate::stats`] holds the link counters (shared with the CAN drivers).
//!
//! The serial port goes through `tokio-serial` built without libudev (no port
//! enumeration; the path is always given explicitly).

pub mod line;
pub mod link;

use std::future::Future;
use std::io;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite};

use crate::error::{Error, ErrorKind};

/// A bidirectional byte stream a driver can own.
pub trait ByteStream: AsyncRead + AsyncWrite + Unpin + Send + Sync {}

impl<T: AsyncRead + AsyncWrite + Unpin + Send + Sync> ByteStream for T {}

/// An owned, type-erased byte stream.
pub type BoxedStream = Box<dyn ByteStream>;

/// Failure to open a transport.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The serial port could not be opened or configured.
    #[error(
        "cannot open serial port {path} at {baud} Bd: {source} (check the path, permissions and that no other program holds the port)"
    )]
    Serial {
        /// Device path as given.
        path: String,
        /// Baud rate as given.
        baud: u32,
        /// What `serialport` reported.
        #[source]
        source: tokio_serial::Error,
    },
    /// The TCP connection could not be made.
    #[error("cannot connect to {host}:{port}: {source} (is the controller on and reachable?)")]
    Tcp {
        /// Host as given.
        host: String,
        /// Port as given.
        port: u16,
        /// The socket error.
        #[source]
        source: io::Error,
    },
    /// The connection attempt did not finish in time.
    #[error("connecting to {target} timed out after {after:?}")]
    ConnectTimeout {
        /// What we tried to reach.
        target: String,
        /// How long we waited.
        after: Duration,
    },
    /// A parameter was invalid before anything was opened.
    #[error("invalid transport parameter: {0}")]
    InvalidInput(String),
    /// A test or virtual connector has no more streams to hand out.
    #[error("no stream available: {0}")]
    Unavailable(String),
}

/// The shared kind of an I/O error on an open stream.
pub fn io_error_kind(e: &io::Error) -> ErrorKind {
    use io::ErrorKind as K;
    match e.kind() {
        K::NotFound
        | K::ConnectionRefused
        | K::ConnectionReset
        | K::ConnectionAborted
        | K::NotConnected
        | K::BrokenPipe
        | K::UnexpectedEof
        | K::AddrNotAvailable => ErrorKind::Disconnected,
        K::TimedOut | K::WouldBlock => ErrorKind::Timeout,
        K::InvalidInput | K::InvalidData => ErrorKind::InvalidInput,
        K::Unsupported => ErrorKind::Unsupported,
        _ => ErrorKind::Io,
    }
}

impl Error for TransportError {
    fn kind(&self) -> ErrorKind {
        match self {
            TransportError::Serial { source, .. } => match source.kind {
                tokio_serial::ErrorKind::NoDevice => ErrorKind::Disconnected,
                tokio_serial::ErrorKind::InvalidInput => ErrorKind::InvalidInput,
                tokio_serial::ErrorKind::Io(k) => io_error_kind(&io::Error::from(k)),
                _ => ErrorKind::Io,
            },
            TransportError::Tcp { source, .. } => io_error_kind(source),
            TransportError::ConnectTimeout { .. } => ErrorKind::Timeout,
            TransportError::InvalidInput(_) => ErrorKind::InvalidInput,
            TransportError::Unavailable(_) => ErrorKind::Disconnected,
        }
    }
}

/// Flow control of a serial line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlowControl {
    /// None.
    None,
    /// Hardware handshake on the RTS and CTS lines (`CRTSCTS`).
    RtsCts,
    /// Software handshake (XON/XOFF).
    XonXoff,
}

/// The settings a serial line is opened with: a baud rate and a flow control,
/// always 8 data bits, no parity, 1 stop bit (8N1, what every device here uses).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LineSettings {
    /// Bits per second.
    pub baud: u32,
    /// Flow control.
    pub flow_control: FlowControl,
}

impl LineSettings {
    /// `baud`, 8N1, no flow control.
    pub const fn plain(baud: u32) -> LineSettings {
        LineSettings {
            baud,
            flow_control: FlowControl::None,
        }
    }

    /// `baud`, 8N1, RTS/CTS hardware flow control.
    pub const fn rts_cts(baud: u32) -> LineSettings {
        LineSettings {
            baud,
            flow_control: FlowControl::RtsCts,
        }
    }

    /// What an open port (or, through a pseudo-terminal's master, its slave
    /// end) is set to now, as the kernel holds it (`TCGETS2`).
    pub fn of_port(
        port: &dyn tokio_serial::SerialPort,
    ) -> Result<LineSettings, tokio_serial::Error> {
        Ok(LineSettings {
            baud: port.baud_rate()?,
            flow_control: match port.flow_control()? {
                tokio_serial::FlowControl::None => FlowControl::None,
                tokio_serial::FlowControl::Hardware => FlowControl::RtsCts,
                tokio_serial::FlowControl::Software => FlowControl::XonXoff,
            },
        })
    }
}

impl std::fmt::Display for LineSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let flow = match self.flow_control {
            FlowControl::None => "no flow control",
            FlowControl::RtsCts => "RTS/CTS",
            FlowControl::XonXoff => "XON/XOFF",
        };
        write!(f, "{} Bd 8N1 {flow}", self.baud)
    }
}

/// Open a serial port at `baud`, 8 data bits, no parity, 1 stop bit, no flow
/// control ([`open_serial_with`] with [`LineSettings::plain`]).
pub fn open_serial(path: &str, baud: u32) -> Result<BoxedStream, TransportError> {
    open_serial_with(path, &LineSettings::plain(baud))
}

/// Open a serial port with `settings` (8N1, the given baud rate and flow control).
pub fn open_serial_with(
    path: &str,
    settings: &LineSettings,
) -> Result<BoxedStream, TransportError> {
    let baud = settings.baud;
    if path.is_empty() || baud == 0 {
        return Err(TransportError::InvalidInput(format!(
            "serial port needs a path and a non-zero baud rate, got {path:?} at {baud}"
        )));
    }
    let builder = tokio_serial::new(path, baud)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(tokio_serial::Parity::None)
        .stop_bits(tokio_serial::StopBits::One)
        .flow_control(match settings.flow_control {
            FlowControl::None => tokio_serial::FlowControl::None,
            FlowControl::RtsCts => tokio_serial::FlowControl::Hardware,
            FlowControl::XonXoff => tokio_serial::FlowControl::Software,
        });
    let port =
        tokio_serial::SerialStream::open(&builder).map_err(|source| TransportError::Serial {
            path: path.to_owned(),
            baud,
            source,
        })?;
    Ok(Box::new(port))
}

/// Connect to `host:port` over TCP (GCS controllers listen on port 50000), with
/// Nagle's algorithm off because every message is a short request.
pub async fn open_tcp(host: &str, port: u16) -> Result<BoxedStream, TransportError> {
    let stream = tokio::net::TcpStream::connect((host, port))
        .await
        .map_err(|source| TransportError::Tcp {
            host: host.to_owned(),
            port,
            source,
        })?;
    // Latency matters more than throughput; failing to set it is harmless.
    let _ = stream.set_nodelay(true);
    Ok(Box::new(stream))
}

/// Something that can open (and, after a disconnect, re-open) a byte stream.
pub trait Connector: Send {
    /// Open a fresh stream.
    fn connect(&mut self) -> impl Future<Output = Result<BoxedStream, TransportError>> + Send;
}

impl<F, Fut> Connector for F
where
    F: FnMut() -> Fut + Send,
    Fut: Future<Output = Result<BoxedStream, TransportError>> + Send,
{
    fn connect(&mut self) -> impl Future<Output = Result<BoxedStream, TransportError>> + Send {
        self()
    }
}

/// Opens a serial port by path, with its line settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialConnector {
    /// Device path, e.g. `/dev/ttyUSB0`.
    pub path: String,
    /// What the port is opened with (baud rate, flow control; 8N1).
    pub settings: LineSettings,
}

impl SerialConnector {
    /// A connector for `path` with `settings`.
    pub fn new(path: impl Into<String>, settings: LineSettings) -> SerialConnector {
        SerialConnector {
            path: path.into(),
            settings,
        }
    }
}

impl Connector for SerialConnector {
    fn connect(&mut self) -> impl Future<Output = Result<BoxedStream, TransportError>> + Send {
        let result = open_serial_with(&self.path, &self.settings);
        async move { result }
    }
}

/// Hands out one stream that already exists — an in-process link such as a
/// `tokio::io::duplex` end wired to a virtual device. A reconnect after that
/// stream failed is refused with `Unavailable` (there is nothing to reopen).
pub struct OnceConnector {
    stream: Option<BoxedStream>,
}

impl OnceConnector {
    /// A connector for `stream`.
    pub fn new(stream: BoxedStream) -> Self {
        OnceConnector {
            stream: Some(stream),
        }
    }
}

impl Connector for OnceConnector {
    fn connect(&mut self) -> impl Future<Output = Result<BoxedStream, TransportError>> + Send {
        let next = self.stream.take();
        async move {
            next.ok_or_else(|| {
                TransportError::Unavailable(
                    "the in-process stream was already used and cannot be reopened".into(),
                )
            })
        }
    }
}

/// Connects to a TCP endpoint, with a bound on how long the attempt may take.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TcpConnector {
    /// Host name or address.
    pub host: String,
    /// TCP port (50000 for GCS controllers).
    pub port: u16,
    /// Give up connecting after this long.
    pub connect_timeout: Duration,
}

impl TcpConnector {
    /// The PI GCS default TCP port.
    pub const GCS_PORT: u16 = 50000;
}

impl Connector for TcpConnector {
    fn connect(&mut self) -> impl Future<Output = Result<BoxedStream, TransportError>> + Send {
        let host = self.host.clone();
        let port = self.port;
        let after = self.connect_timeout;
        async move {
            match tokio::time::timeout(after, open_tcp(&host, port)).await {
                Ok(result) => result,
                Err(_) => Err(TransportError::ConnectTimeout {
                    target: format!("{host}:{port}"),
                    after,
                }),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    #[test]
    fn missing_serial_port_is_a_clear_error_not_a_panic() {
        let err = open_serial("/dev/bpc-no-such-port", 115200).err().unwrap();
        let msg = err.to_string();
        assert!(msg.contains("/dev/bpc-no-such-port"), "{msg}");
        assert!(msg.contains("115200"), "{msg}");
        assert_ne!(err.kind(), ErrorKind::Timeout);
        let err = open_serial("", 9600).err().unwrap();
        assert_eq!(err.kind(), ErrorKind::InvalidInput);
    }

    #[tokio::test]
    async fn tcp_connector_reaches_a_local_listener_and_reports_refusal() {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = listener.local_addr().unwrap().port();
        let mut connector = TcpConnector {
            host: "127.0.0.1".into(),
            port,
            connect_timeout: Duration::from_secs(5),
        };
        let mut client = connector.connect().await.unwrap();
        let (mut server, _) = listener.accept().await.unwrap();
        client.write_all(b"ERR?\n").await.unwrap();
        let mut buf = [0u8; 5];
        server.read_exact(&mut buf).await.unwrap();
        assert_eq!(&buf, b"ERR?\n");
        drop(listener);
        drop(server);
        // Nothing listens any more: the error says where and maps to Disconnected.
        let err = connector.connect().await.err().unwrap();
        assert!(err.to_string().contains(&format!("127.0.0.1:{port}")));
        assert_eq!(err.kind(), ErrorKind::Disconnected);
    }

    /// The settings a port is opened with are the kernel's for that line:
    /// read back through the pseudo-terminal's master end, as a device
    /// emulator on the master sees the host's settings.
    #[cfg(target_os = "linux")]
    #[tokio::test]
    async fn line_settings_reach_the_kernel_and_read_back_from_the_master() {
        use tokio_serial::SerialPort;
        let (master, slave) = tokio_serial::SerialStream::pair().unwrap();
        let path = slave.name().unwrap();
        for want in [
            LineSettings::rts_cts(38_400),
            LineSettings::plain(9_600),
            LineSettings::rts_cts(115_200),
        ] {
            let _port = open_serial_with(&path, &want).unwrap();
            assert_eq!(LineSettings::of_port(&master).unwrap(), want);
        }
        assert_eq!(
            LineSettings::rts_cts(38_400).to_string(),
            "38400 Bd 8N1 RTS/CTS"
        );
    }

    #[cfg(unix)]
    #[tokio::test]
    async fn pseudo_terminal_pair_carries_bytes() {
        let (mut a, mut b) = tokio_serial::SerialStream::pair().unwrap();
        a.write_all(b"Q:\r\n").await.unwrap();
        let mut buf = [0u8; 4];
        b.read_exact(&mut buf).await.unwrap();
        assert_eq!(&buf, b"Q:\r\n");
    }
}
