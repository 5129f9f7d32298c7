//! Prints the metrics exposition of a fully known, hand-made snapshot (the
//! metrics tests' fixture), for `promtool check metrics` and for
//! `ci/prometheus_check.sh`'s static target (`BPC_METRICS_FILE`):
//!
//! ```text
//! cargo run -p bpc-daqd --example metrics_exposition > /tmp/metrics.prom
//! cargo run -p bpc-daqd --example metrics_exposition -- --openmetrics
//! ```

#[path = "../tests/metrics_fixture/mod.rs"]
mod metrics_fixture;

use bpc_daqd::metrics::Metrics;

fn main() {
    let openmetrics = std::env::args().any(|a| a == "--openmetrics");
    let metrics = Metrics::new();
    metrics.update(&metrics_fixture::full_snapshot());
    if openmetrics {
        print!("{}", metrics.encode_openmetrics());
    } else {
        print!("{}", metrics.encode());
    }
}
