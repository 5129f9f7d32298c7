//! Link counters every driver keeps, as one plain struct the DAQ exports.
//!
//! Counters only ever increase (they are Prometheus counters downstream); a
//! driver hands out a copy with its `stats()` method.

/// Traffic and error counters of one driver's link to its device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    /// Frames (or lines/replies) received from the device.
    pub frames_rx: u64,
    /// Frames (or lines/commands) sent to the device.
    pub frames_tx: u64,
    /// Payload bytes received.
    pub bytes_rx: u64,
    /// Payload bytes sent.
    pub bytes_tx: u64,
    /// Discontinuities in a sample stream (each counted once).
    pub gaps: u64,
    /// Samples missing in those gaps, in total.
    pub missing_samples: u64,
    /// Duplicate or stale stream frames dropped.
    pub duplicates: u64,
    /// Frames or replies that did not decode (wrong length, bad field, checksum).
    pub malformed: u64,
    /// Well-formed input that violates the protocol's rules (unexpected reply,
    /// sequence counter mismatch, unpaired decimated part).
    pub protocol_errors: u64,
    /// Errors the device reported (error responses, `NG`, GCS error codes).
    pub device_errors: u64,
    /// Emergency / error reports received from the device.
    pub emergencies: u64,
    /// Bus-level errors: error frames, bus-off, interface down, queue overruns.
    pub bus_errors: u64,
    /// Times a send found the transmit queue full (`ENOBUFS`) and waited
    /// (back-pressure; a send that stays blocked also counts in `bus_errors`).
    pub tx_queue_full: u64,
    /// Frames dropped because the host did not read them in time.
    pub rx_dropped: u64,
    /// Requests that got no answer within their deadline.
    pub timeouts: u64,
    /// Times the link was declared lost.
    pub disconnects: u64,
    /// Times the link came back after being lost.
    pub reconnects: u64,
}
