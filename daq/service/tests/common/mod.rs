//! A service against the embedded virtual bench on tokio's paused clock: the
//! bench and the service share one runtime and one injected clock, so a test
//! advances virtual time and every sample is a function of the seed.

#![allow(dead_code)]

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use bpc_daqd::acquire::Clock;
use bpc_daqd::config::Config;
use bpc_daqd::service::{BenchPlacement, Options, Running, start};

/// A clock that follows tokio's (paused) clock from a fixed epoch time.
pub fn paused_clock() -> Clock {
    let start = tokio::time::Instant::now();
    let epoch_ns: u64 = 1_800_000_000_000_000_000;
    Arc::new(move || epoch_ns + start.elapsed().as_nanos() as u64)
}

/// The built-in virtual configuration, with the given edits applied to its text.
pub fn virtual_config(edit: impl FnOnce(String) -> String) -> Config {
    let text = edit(bpc_daqd::config::VIRTUAL_TOML.to_string());
    Config::parse(&text, "test.toml", None).unwrap()
}

/// Start the service on its own in-process bus, recording into `dir`, no HTTP.
pub async fn start_virtual(config: Config, bus: &str, dir: &Path) -> Running {
    start(
        config,
        Options {
            record_dir: Some(dir.to_path_buf()),
            virtual_bus: bus.to_string(),
            bench_placement: BenchPlacement::Task,
            http: false,
            ..Options::default()
        },
        paused_clock(),
    )
    .await
    .unwrap()
}

/// Let `d` of virtual time pass (the paused clock advances as the tasks idle).
pub async fn run_for(d: Duration) {
    tokio::time::sleep(d).await;
}

/// A fresh temporary directory under the target dir.
pub fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("bpc-daqd-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}
