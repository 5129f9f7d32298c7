//! Prometheus exposition (stub: the real module is being written on its own branch).

use crate::status::Snapshot;

/// The service's metrics.
#[derive(Debug, Default)]
pub struct Metrics {}

impl Metrics {
    /// Every metric family, registered.
    pub fn new() -> Metrics {
        Metrics {}
    }
    /// Bring every metric to the snapshot's values.
    pub fn update(&self, snapshot: &Snapshot) {
        let _ = snapshot;
    }
    /// The text exposition (OpenMetrics text format).
    pub fn encode(&self) -> String {
        String::new()
    }
}

/// The exposition's content type.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";
