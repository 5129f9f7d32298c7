//! `bpc-daqd`: the long-running DAQ service of the BPC bench.
//!
//! It acquires every channel of the bench through the drivers (`bpc-drivers`),
//! records them to MCAP for analysts, exports aggregates to Prometheus for
//! operators, and answers a small HTTP API. Without a configuration it runs the
//! embedded virtual bench (`bpc-sim`) in real time, in-process.
//!
//! Parts and what each may touch (ARCHITECTURE.md, "bpc-daqd"):
//! - [`config`]: the TOML configuration (file:line:col errors). No I/O beyond reading the file.
//! - [`acquire`]: device tasks over the drivers, the sans-IO time aligner, the
//!   servo when enabled. The only part that talks to devices.
//! - [`monitor`]: aggregates (beam position, BLRMS, requirement margin) from
//!   the aligned stream, with `bpc-daq`'s numerics. No I/O.
//! - [`recorder`]: MCAP files on a writer thread. The only part that knows MCAP.
//! - [`metrics`]: the Prometheus exposition of a [`status::Snapshot`]. The only
//!   part that knows Prometheus.
//! - [`http`]: the axum routes. The only part that knows HTTP.
//! - [`service`]: wires the parts together, owns shutdown.
//! - [`stream`], [`status`]: the plain data the parts exchange.

pub mod acquire;
pub mod config;
pub mod http;
pub mod metrics;
pub mod monitor;
pub mod recorder;
pub mod service;
pub mod servo_setup;
pub mod status;
pub mod stream;
