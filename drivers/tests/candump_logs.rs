//! Real `candump` logs: `fixtures/candump/real-bus.log`, written to can-utils'
//! format with what a hardware bus logs and vcan cannot make (error frames,
//! raw DLCs, ESI, nanosecond time stamps) and one line that is not a log line.
//! Everything parses and is kept, each line formats back to its own text, the
//! odd line is reported and does not reject the log, and a replay skips what
//! cannot be sent and says so.

use std::time::Duration;

use bpc_drivers::can::candump::{
    FD_FLAG_ESI, LogFrame, ReplayNote, StampPrecision, format_line, parse_log, replay,
};
use bpc_drivers::can::{CanBus, CanId, LoopbackBus, OpenOptions};

const LOG: &str = include_str!("../../fixtures/candump/real-bus.log");

#[test]
fn every_kind_of_line_parses_and_formats_back() {
    let log = parse_log(LOG);
    assert_eq!(log.lines.len(), 10);
    assert_eq!(log.line_numbers, vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 11]);
    let text: Vec<&str> = LOG.lines().collect();
    for (line, n) in log.lines.iter().zip(&log.line_numbers) {
        assert_eq!(format_line(line), text[n - 1], "line {n}");
    }
    let f = |i: usize| &log.lines[i].frame;
    assert_eq!(
        *f(1),
        LogFrame::Error {
            class: 0x4,
            data: vec![0, 0x04, 0, 0, 0, 0, 0, 0]
        }
    );
    assert!(matches!(f(2), LogFrame::Error { class: 0x88, data } if data[2] == 0x04));
    assert!(matches!(f(3), LogFrame::Error { class: 0x40, .. }));
    assert!(matches!(f(4), LogFrame::Data { len8_dlc: Some(9), frame, .. } if frame.len() == 8));
    assert_eq!(
        *f(5),
        LogFrame::Remote {
            id: CanId::Standard(0x123),
            dlc: 8,
            len8_dlc: Some(15)
        }
    );
    let LogFrame::Data {
        frame, fd_flags, ..
    } = f(6)
    else {
        panic!("line 7 is FD data: {:?}", f(6))
    };
    assert!(frame.is_fd() && frame.is_brs() && fd_flags & FD_FLAG_ESI != 0);
    assert_eq!(frame.len(), 24);
    assert_eq!(log.lines[6].precision, StampPrecision::Nanos);
    assert_eq!(
        log.lines[6].timestamp,
        Duration::new(1_734_480_000, 700_123)
    );
    assert!(
        matches!(f(7), LogFrame::Data { fd_flags: 5, frame, .. } if frame.id() == CanId::Extended(0x1F33_4455))
    );
    assert!(matches!(
        f(9),
        LogFrame::Remote {
            dlc: 3,
            id: CanId::Extended(0x1234_5678),
            ..
        }
    ));
}

#[test]
fn the_odd_line_is_reported_with_where_and_why() {
    let log = parse_log(LOG);
    assert_eq!(log.rejected.len(), 1);
    let r = &log.rejected[0];
    assert_eq!(r.line, 10);
    assert_eq!(
        r.to_string(),
        "line 10, column 1: expected `(` before the time stamp (in \"candump: interface can0 went down\")"
    );
}

#[tokio::test]
async fn replay_sends_the_data_and_says_what_it_skipped() {
    let log = parse_log(LOG);
    let bus = LoopbackBus::named("candump-fixture-replay");
    let mut tx = bus.open(&OpenOptions::fd());
    let mut rx = bus.open(&OpenOptions::fd());
    let report = replay(&mut tx, &log.lines).await.unwrap();
    // 4 data frames; 3 error and 3 remote frames skipped.
    assert_eq!((report.sent, report.skipped()), (4, 6));
    let skipped_errors = report
        .notes
        .iter()
        .filter(|(_, n)| *n == ReplayNote::SkippedError)
        .count();
    assert_eq!(skipped_errors, 3);
    assert!(
        report
            .notes
            .contains(&(4, ReplayNote::RawDlcNotReproduced(9)))
    );
    assert!(report.notes.contains(&(6, ReplayNote::EsiNotReproduced)));
    for want in log.lines.iter().filter_map(|l| l.frame.as_data()) {
        assert_eq!(&rx.recv().await.unwrap(), want);
    }
}
