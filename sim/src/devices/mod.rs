//! Virtual devices: the device side of every bench protocol, as sans-IO state
//! machines driven by the plant.
//!
//! A virtual device speaks exactly the wire protocol of its real counterpart,
//! reusing the codecs of `bpc-drivers` from the device side (`decode` a request,
//! `encode_response` a reply), and enforces the limits a real device would. It
//! never touches a socket, a port or the clock: the virtual bench
//! ([`crate::virtual_bench`]) owns the plant, the devices and the transports, and
//! calls each device in a fixed order per plant sample:
//!
//! 1. what arrived from the host is handed to the device with the present
//!    virtual time, which returns its replies: a CAN board takes
//!    `receive(&mut self, frame: &CanFrame, now: Duration) -> Vec<CanFrame>`, a
//!    serial device `receive(&mut self, bytes: &[u8], now: Duration, ...) ->
//!    Vec<u8>` (the trailing arguments are the plant parts the device commands
//!    directly, e.g. the stage);
//! 2. `before_sample`: a device that drives piezos returns the voltages it holds
//!    over the coming period (a closed-loop controller runs its servo here from
//!    the tilts measured at the end of the previous period);
//! 3. the plant steps;
//! 4. `after_sample`: the device sees the new plant state (an ADC board converts
//!    volts to counts and may emit stream frames).
//!
//! Time-driven behaviour (heartbeats, watchdogs) uses the virtual time passed in
//! (`poll(now) -> Vec<CanFrame>`, `next_deadline() -> Option<Duration>`) or counts
//! plant samples at the configured rate, so lockstep runs are deterministic.
//!
//! - [`adc`]: the NF, FF and PSD quadrant ADC boards; [`dac`]: the piezo DAC
//!   board; [`can_link`]: what both share on the device side of the bus
//!   (heartbeat schedule, fault injection on the frames a board sends)
//!   (PROTOCOL.md); [`tx_fifo`]: a board's CAN transmit FIFO, bounded when
//!   the bench runs in real time on a bus slower than its streams.
//! - [`gcs`]: a PI E-727-style piezo controller for one tip/tilt mirror (servo,
//!   targets, limits, `ERR?` latch, fault injection).
//! - [`shot`]: an Optosigma / Sigma Koki SHOT stage controller (a SHOT-702 by
//!   default; any model's axes, pulse range and `W` moves) commanding the
//!   plant's [`Stage`](crate::plant::stage::Stage). Its serial line (what a
//!   host at the wrong baud rate gets) is modelled where the bytes are, in
//!   [`crate::virtual_bench::uart`].

pub mod adc;
pub mod can_link;
pub mod dac;
pub mod gcs;
pub mod shot;
pub mod tx_fifo;

/// Line noise a device can emit before a reply: control and high bytes that a
/// host's line splitter strips as leading garbage (no LF, so the reply line that
/// follows stays whole).
pub const DEFAULT_GARBAGE: &[u8] = &[0x00, 0xFF, 0x1B, 0x7F, 0x80, 0x13];
