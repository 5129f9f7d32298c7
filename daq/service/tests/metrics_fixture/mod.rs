//! A hand-made, fully known [`Snapshot`] (every value `Some`, four devices,
//! loop locked, recording), shared by the metrics tests and the
//! `metrics_exposition` example (which serves it to a real Prometheus in
//! `ci/prometheus_check.sh`).

use bpc_daqd::status::{
    BeamStatus, DeviceStatus, LoopStatus, PiezoStatus, RecorderStatus, Snapshot,
};
use bpc_daqd::stream::{LoopState, Source};

/// A device with distinct, recognisable counter values (`base` + field number).
pub fn device(source: Source, base: u64) -> DeviceStatus {
    DeviceStatus {
        up: true,
        state: "streaming".into(),
        frames_rx_total: base + 1,
        samples_total: base + 2,
        gaps_total: base + 3,
        missing_samples_total: base + 4,
        duplicates_total: base + 5,
        malformed_total: base + 6,
        overflow_samples_total: base + 7,
        emergencies_total: base + 8,
        bus_errors_total: base + 9,
        timeouts_total: base + 10,
        reconnects_total: base + 11,
        ..DeviceStatus::new(source, format!("vbench:{}", source.name()))
    }
}

/// Every field of the snapshot known.
pub fn full_snapshot() -> Snapshot {
    Snapshot {
        time_ns: 1_700_000_000_500_000_000,
        uptime_s: 12.5,
        beam: BeamStatus {
            position: [Some(1.25e-6), Some(-2.5e-6), Some(3.0e-6), Some(-4.0e-6)],
            qpd_sum_v: [Some(2.5), Some(1.75)],
            blrms: [
                [Some(1.0e-7), Some(2.0e-7), Some(3.0e-7), Some(4.0e-7)],
                [Some(1.5e-7), Some(2.5e-7), Some(3.5e-7), Some(4.5e-7)],
                [Some(1.0e-8), Some(2.0e-8), Some(3.0e-8), Some(4.0e-8)],
                [Some(1.5e-8), Some(2.5e-8), Some(3.5e-8), Some(4.5e-8)],
            ],
            requirement_ratio: [Some(0.5), Some(0.75), Some(1.5), Some(0.25)],
            requirement_worst_hz: [Some(12.0), Some(50.0), Some(3.5), Some(200.0)],
        },
        loop_status: LoopStatus {
            enabled: true,
            state: LoopState::Locked,
            trips_total: 2,
        },
        piezo: PiezoStatus {
            command_v: [Some(10.0), Some(-5.0), Some(2.5), Some(0.0)],
            rail_fraction: [Some(0.625), Some(0.4375), Some(0.53125), Some(0.5)],
            clamped_samples_total: [0, 3, 0, 1],
        },
        devices: vec![
            device(Source::Nf, 1000),
            device(Source::Ff, 2000),
            device(Source::Psd, 3000),
            device(Source::Dac, 4000),
        ],
        recorder: RecorderStatus {
            recording: true,
            file: Some("/var/lib/bpc/run-0001.mcap".into()),
            files_total: 1,
            bytes_written_total: 123_456,
            messages_total: 789,
            queue_depth: 4,
            queue_lag_s: 0.125,
            dropped_total: 0,
            write_errors_total: 0,
            last_error: None,
        },
    }
}
