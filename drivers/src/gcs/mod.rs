//! PI GCS 2.0 (E-727 family) piezo controller: codec and driver.
//!
//! The calibration steps drive the tip/tilt mirror through a PI controller that
//! speaks GCS ASCII over RS-232/USB or TCP port 50000. The protocol core is
//! sans-IO and split by purpose:
//!
//! - [`framer`]: bytes → whole replies (multi-line replies, CR, garbage);
//! - [`command`]: one struct per command with `encode` / `parse_response`
//!   (and the device-side `decode` / `encode_response` the simulator uses);
//! - [`error`]: PI's error codes and the driver's error type;
//! - [`driver`]: the thin tokio shell implementing
//!   [`TipTilt`](crate::device::TipTilt), with the `ERR?`-after-command
//!   discipline, per-request timeouts, reconnects and counters.
//!
//! # Example
//!
//! ```no_run
//! use std::time::Duration;
//! use bpc_drivers::device::{Axis, TipTilt};
//! use bpc_drivers::gcs::{GcsConfig, GcsDriver, GcsError};
//! use bpc_drivers::serial::TcpConnector;
//!
//! async fn centre_x() -> Result<f64, GcsError> {
//!     let connector = TcpConnector {
//!         host: "127.0.0.1".into(),
//!         port: TcpConnector::GCS_PORT,
//!         connect_timeout: Duration::from_secs(3),
//!     };
//!     let mut piezo = GcsDriver::new(connector, GcsConfig::e727_tip_tilt())?;
//!     piezo.set_servo(Axis::X, true).await?; // SVO 1 1, then ERR?
//!     piezo.move_to(Axis::X, 0.0).await?; // MOV 1 0, then ERR?
//!     piezo.position(Axis::X).await // POS? 1, in radians
//! }
//! ```
//!
//! # Fuzzing
//!
//! The reply framer and the reply parsers have a cargo-fuzz target in
//! `drivers/fuzz` (a crate outside the workspace):
//!
//! ```text
//! cargo install cargo-fuzz
//! cd drivers/fuzz
//! RUSTC_BOOTSTRAP=1 cargo fuzz run gcs_reply -- -max_total_time=30
//! ```

pub mod command;
pub mod driver;
pub mod error;
pub mod framer;

pub use command::{AxisId, Command, Query};
pub use driver::{ControllerSetup, GcsConfig, GcsDriver};
pub use error::{GcsError, GcsErrorCode};
pub use framer::{FrameError, GcsEvent, GcsFramer};

/// Feed arbitrary bytes through the framer and every reply parser; returns the
/// number of replies framed. This is what the fuzz target and the "never
/// panics" property test call.
pub fn exercise_reply_parsers(bytes: &[u8]) -> usize {
    let mut framer = GcsFramer::new();
    let axis = AxisId::new("1").expect("literal axis id is valid");
    let mut replies = 0;
    // Split the input in two pushes to exercise partial reads as well.
    let (a, b) = bytes.split_at(bytes.len() / 2);
    for part in [a, b] {
        framer.push(part);
        while let Some(event) = framer.next_event() {
            if let GcsEvent::Reply(lines) = event {
                replies += 1;
                let _ = command::PosQuery::one(axis.clone()).parse_response(&lines);
                let _ = command::PosQuery { axes: vec![] }.parse_response(&lines);
                let _ = command::OntQuery::one(axis.clone()).parse_response(&lines);
                let _ = command::Idn.parse_response(&lines);
                let _ = command::Sai::default().parse_response(&lines);
                let _ = command::ErrQuery.parse_response(&lines);
            }
        }
    }
    replies
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn reply_parsers_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            let n = super::exercise_reply_parsers(&bytes);
            prop_assert!(n <= bytes.len());
        }
    }
}
