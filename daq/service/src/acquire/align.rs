//! The time-aligned stream, sans-IO: blocks of each board in, rows of samples
//! that share one board sample index out.
//!
//! The boards share one sample clock (PROTOCOL.md: every board counts samples
//! of the same trigger), so sample index `n` of NF, FF and the PSD is one
//! instant. [`TimeBase`] turns an index into a time: the origin is fixed by
//! the first block of any board (`t = t₀ + (n − n₀)·T`), never by arrival
//! times, so jitter in delivery does not move the samples.
//!
//! [`Aligner`] waits for every board that is up before it emits index `n`, so
//! rows come out complete in index order. A board that is down is not waited
//! for; a board that falls more than `max_lag` samples behind the others is
//! not waited for either (its samples in that stretch are `None` in the rows,
//! and arrive late only in its raw blocks). A gap is a run of `None`, never
//! interpolated. The quadrants are waited for longer than the PSD: the servo
//! needs both, and a row without one of them is a period the loop holds.

use std::collections::VecDeque;

use crate::stream::Source;

/// Index → time, from the first block seen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeBase {
    period_ns: u64,
    origin: Option<(u64, u64)>,
}

impl TimeBase {
    /// A time base for `rate_hz` (the period is rounded to whole ns).
    pub fn new(rate_hz: f64) -> TimeBase {
        TimeBase {
            period_ns: (1e9 / rate_hz).round() as u64,
            origin: None,
        }
    }

    /// The sample period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The origin `(index, time_ns)`, once set.
    pub fn origin(&self) -> Option<(u64, u64)> {
        self.origin
    }

    /// Fix the origin at the first call: sample `index` happened at `now_ns`
    /// (the arrival time of the first block, minus nothing: the offset is one
    /// constant for the whole run).
    pub fn anchor(&mut self, index: u64, now_ns: u64) {
        self.origin.get_or_insert((index, now_ns));
    }

    /// Time of sample `index`, ns since the epoch (0 before the anchor).
    pub fn time_ns(&self, index: u64) -> u64 {
        match self.origin {
            None => 0,
            Some((i0, t0)) => {
                let d = index as i128 - i0 as i128;
                (t0 as i128 + d * self.period_ns as i128).max(0) as u64
            }
        }
    }
}

/// One instant of the aligned stream: the samples of the ADC boards at one
/// index (`None` where a board has no sample).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AlignedSample {
    /// Board sample index.
    pub index: u64,
    /// NF, FF, PSD samples in counts.
    pub boards: [Option<[i32; 4]>; 3],
}

impl AlignedSample {
    /// The sample of `source` (NF, FF or PSD).
    pub fn of(&self, source: Source) -> Option<[i32; 4]> {
        self.boards.get(source.index()).copied().flatten()
    }
}

#[derive(Debug, Default)]
struct Lane {
    enabled: bool,
    max_lag: u64,
    up: bool,
    queue: VecDeque<(u64, [i32; 4])>,
    /// One past the last index received.
    end: Option<u64>,
}

/// Aligns the ADC boards' streams by sample index.
#[derive(Debug)]
pub struct Aligner {
    lanes: [Lane; 3],
    next: Option<u64>,
}

impl Aligner {
    /// An aligner over the boards `enabled[NF, FF, PSD]`; board `k` more
    /// than `max_lag[k]` samples behind the newest data is not waited for.
    pub fn new(enabled: [bool; 3], max_lag: [u64; 3]) -> Aligner {
        let mut lanes: [Lane; 3] = Default::default();
        for ((l, e), m) in lanes.iter_mut().zip(enabled).zip(max_lag) {
            l.enabled = e;
            l.max_lag = m.max(1);
        }
        Aligner { lanes, next: None }
    }

    /// Mark a board up or down (a down board is not waited for).
    pub fn set_up(&mut self, source: Source, up: bool) {
        if let Some(l) = self.lanes.get_mut(source.index()) {
            l.up = up;
        }
    }

    /// Index of the next row to be emitted, once known.
    pub fn next_index(&self) -> Option<u64> {
        self.next
    }

    /// Samples of `source` from board index `first_index` on (stride 1).
    /// Samples at or before rows already emitted are dropped (they were `None`
    /// in those rows; the raw blocks still carry them).
    pub fn push(&mut self, source: Source, first_index: u64, samples: &[[i32; 4]]) {
        let Some(lane) = self.lanes.get_mut(source.index()) else {
            return;
        };
        lane.up = true;
        if self.next.is_none() {
            self.next = Some(first_index);
        }
        let next = self.next.unwrap_or(first_index);
        for (k, s) in samples.iter().enumerate() {
            let i = first_index + k as u64;
            if i >= next && lane.end.is_none_or(|e| i >= e) {
                lane.queue.push_back((i, *s));
                lane.end = Some(i + 1);
            }
        }
    }

    /// Emit every row that is complete (or no longer waited for) into `out`.
    pub fn pop_ready(&mut self, out: &mut Vec<AlignedSample>) {
        let Some(mut next) = self.next else { return };
        let newest = self
            .lanes
            .iter()
            .filter_map(|l| l.end)
            .max()
            .unwrap_or(next);
        loop {
            if next >= newest {
                break;
            }
            // Every live lane must have reached `next` (or be too far behind).
            let waiting = self.lanes.iter().any(|l| {
                l.enabled && l.up && l.end.is_none_or(|e| e <= next) && newest - next <= l.max_lag
            });
            if waiting {
                break;
            }
            let mut row = AlignedSample {
                index: next,
                boards: [None; 3],
            };
            for (slot, lane) in row.boards.iter_mut().zip(self.lanes.iter_mut()) {
                while lane.queue.front().is_some_and(|&(i, _)| i < next) {
                    lane.queue.pop_front();
                }
                if lane.queue.front().is_some_and(|&(i, _)| i == next) {
                    *slot = lane.queue.pop_front().map(|(_, s)| s);
                }
            }
            out.push(row);
            next += 1;
        }
        self.next = Some(next);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: i32) -> [i32; 4] {
        [v; 4]
    }

    fn drain(a: &mut Aligner) -> Vec<AlignedSample> {
        let mut out = Vec::new();
        a.pop_ready(&mut out);
        out
    }

    #[test]
    fn rows_wait_for_every_live_board_and_come_out_in_index_order() {
        let mut a = Aligner::new([true, true, false], [100; 3]);
        a.push(Source::Nf, 10, &[s(1), s(2), s(3), s(4)]);
        a.push(Source::Ff, 10, &[s(5), s(6)]);
        let rows = drain(&mut a);
        assert_eq!(rows.iter().map(|r| r.index).collect::<Vec<_>>(), [10, 11]);
        assert_eq!(rows[1].boards, [Some(s(2)), Some(s(6)), None]);
        a.push(Source::Ff, 12, &[s(7), s(8)]);
        let rows = drain(&mut a);
        assert_eq!(rows.iter().map(|r| r.index).collect::<Vec<_>>(), [12, 13]);
        assert_eq!(rows[1].boards[..2], [Some(s(4)), Some(s(8))]);
    }

    #[test]
    fn a_gap_is_a_run_of_none_never_filled() {
        let mut a = Aligner::new([true, true, false], [100; 3]);
        a.push(Source::Nf, 0, &[s(1), s(2), s(3), s(4), s(5), s(6)]);
        a.push(Source::Ff, 0, &[s(1)]);
        // FF skips indices 1..4 (a gap the driver reported).
        a.push(Source::Ff, 4, &[s(9), s(9)]);
        let rows = drain(&mut a);
        assert_eq!(rows.len(), 6);
        let ff: Vec<_> = rows.iter().map(|r| r.boards[1]).collect();
        assert_eq!(ff, [Some(s(1)), None, None, None, Some(s(9)), Some(s(9))]);
    }

    #[test]
    fn a_down_board_is_not_waited_for_and_a_stalled_one_only_up_to_max_lag() {
        let mut a = Aligner::new([true, true, true], [8; 3]);
        a.push(Source::Nf, 0, &[s(1); 4]);
        a.push(Source::Ff, 0, &[s(1); 4]);
        // The PSD never sent anything but is enabled and not known down: its
        // lane has no data, so rows wait ... up to max_lag.
        a.set_up(Source::Psd, true);
        assert!(drain(&mut a).is_empty());
        a.push(Source::Nf, 4, &[s(2); 12]);
        a.push(Source::Ff, 4, &[s(2); 12]);
        // newest = 16 > 0 + 8: the first rows go out without the PSD.
        let rows = drain(&mut a);
        assert_eq!(rows.first().map(|r| r.index), Some(0));
        assert_eq!(rows.len(), 8, "until the lag is within max_lag again");
        assert!(rows.iter().all(|r| r.boards[2].is_none()));
        a.set_up(Source::Psd, false);
        let rows = drain(&mut a);
        assert_eq!(rows.last().map(|r| r.index), Some(15));
    }

    #[test]
    fn late_samples_of_emitted_rows_are_dropped_not_reordered() {
        let mut a = Aligner::new([true, true, false], [2; 3]);
        a.set_up(Source::Ff, true); // streaming, but its first frame is late
        a.push(Source::Nf, 0, &[s(1); 10]);
        let rows = drain(&mut a);
        assert_eq!(rows.len(), 8); // FF waited for up to the lag
        a.push(Source::Ff, 0, &[s(3); 10]);
        let rows = drain(&mut a);
        assert_eq!(rows.iter().map(|r| r.index).collect::<Vec<_>>(), [8, 9]);
        assert!(rows.iter().all(|r| r.boards[1] == Some(s(3))));
    }

    #[test]
    fn the_time_base_counts_samples_from_the_first_block() {
        let mut t = TimeBase::new(10_000.0);
        assert_eq!(t.period_ns(), 100_000);
        t.anchor(500, 1_000_000_000);
        t.anchor(900, 5); // only the first anchor counts
        assert_eq!(t.time_ns(500), 1_000_000_000);
        assert_eq!(t.time_ns(510), 1_001_000_000);
        assert_eq!(t.time_ns(499), 999_900_000);
    }
}
