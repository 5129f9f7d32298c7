//! Raw blocks gathered for the recorder, sans-IO: an ADC board's blocks as the
//! driver completes them (one per CAN frame, 4 samples) in, blocks of up to
//! [`RAW_BLOCK_NS`] of contiguous samples out.
//!
//! Only blocks that follow each other exactly are joined: same flags, stride,
//! period and scale, no gap before the later one, its first index the end of
//! the earlier. Anything else closes the block being gathered and starts a new
//! one (so `gap_before` and the flags keep their meaning per block). Samples
//! are never dropped, reordered or altered; the caller numbers the blocks
//! (`sequence`) as they come out.

use crate::stream::{RawBlock, Source};

/// An ADC board's contiguous samples are gathered into one recorded raw block
/// until it spans this much data time (10 ms: 100 samples at 10 kHz, 25 CAN
/// frames of 4), so the recorder writes one message per 10 ms per board, not
/// one per frame.
pub const RAW_BLOCK_NS: u64 = 10_000_000;

/// The blocks being gathered, one per ADC board (NF, FF, PSD).
#[derive(Debug, Default)]
pub struct RawGatherer {
    pending: [Option<RawBlock>; 3],
}

impl RawGatherer {
    /// Adds `raw` (an NF, FF or PSD block; others come straight back out) and
    /// appends to `out` every block that is complete: the one gathered so far
    /// when `raw` does not follow it, and the new one once it spans
    /// [`RAW_BLOCK_NS`].
    pub fn push(&mut self, raw: RawBlock, out: &mut Vec<RawBlock>) {
        let Some(slot) = self.pending.get_mut(raw.source.index()) else {
            out.push(raw);
            return;
        };
        match slot {
            Some(p)
                if raw.gap_before == 0
                    && p.end_index() == raw.first_index
                    && p.flags == raw.flags
                    && p.index_stride == raw.index_stride
                    && p.period_ns == raw.period_ns
                    && p.volts_per_count == raw.volts_per_count =>
            {
                p.samples.extend_from_slice(&raw.samples);
            }
            _ => {
                out.extend(slot.take());
                let mut raw = raw;
                let full = RAW_BLOCK_NS.div_ceil(raw.period_ns.max(1)) as usize;
                raw.samples.reserve(full.saturating_sub(raw.samples.len()));
                *slot = Some(raw);
            }
        }
        if slot
            .as_ref()
            .is_some_and(|p| p.samples.len() as u64 * p.period_ns >= RAW_BLOCK_NS)
        {
            out.extend(slot.take());
        }
    }

    /// Appends the block being gathered for `source`, if any, to `out`.
    pub fn flush(&mut self, source: Source, out: &mut Vec<RawBlock>) {
        if let Some(slot) = self.pending.get_mut(source.index()) {
            out.extend(slot.take());
        }
    }

    /// Appends every block being gathered to `out`, in source order.
    pub fn flush_all(&mut self, out: &mut Vec<RawBlock>) {
        for slot in &mut self.pending {
            out.extend(slot.take());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(source: Source, first_index: u64, gap_before: u64, flags: u16) -> RawBlock {
        RawBlock {
            source,
            sequence: 0,
            first_index,
            first_time_ns: 1_000_000_000 + first_index * 100_000,
            period_ns: 100_000,
            index_stride: 1,
            gap_before,
            flags,
            volts_per_count: 1e-6,
            samples: (0..4)
                .map(|k| {
                    let i = (first_index + k) as i32;
                    [i, -i, i * 3, i ^ 0x55]
                })
                .collect(),
        }
    }

    /// Every sample of `blocks`, with its index, in order.
    fn indexed(blocks: &[RawBlock]) -> Vec<(Source, u64, [i32; 4])> {
        blocks
            .iter()
            .flat_map(|b| {
                b.samples
                    .iter()
                    .enumerate()
                    .map(move |(k, s)| (b.source, b.first_index + k as u64 * b.index_stride, *s))
            })
            .collect()
    }

    #[test]
    fn contiguous_frames_become_10_ms_blocks_and_nothing_is_lost() {
        let mut g = RawGatherer::default();
        let mut input = Vec::new();
        let mut out = Vec::new();
        // Three boards interleaved, 60 frames each (240 samples: two full
        // blocks and 40 samples left), then a flush.
        for f in 0..60u64 {
            for source in [Source::Nf, Source::Ff, Source::Psd] {
                let b = frame(source, 1000 + 4 * f, 0, 0x0100);
                input.push(b.clone());
                g.push(b, &mut out);
            }
        }
        assert_eq!(out.len(), 6, "two full blocks per board");
        assert!(out.iter().all(|b| b.samples.len() == 100));
        g.flush_all(&mut out);
        assert_eq!(out.len(), 9);
        for source in [Source::Nf, Source::Ff, Source::Psd] {
            let mine: Vec<_> = out.iter().filter(|b| b.source == source).cloned().collect();
            let sent: Vec<_> = input
                .iter()
                .filter(|b| b.source == source)
                .cloned()
                .collect();
            assert_eq!(indexed(&mine), indexed(&sent), "{source}");
            assert_eq!(
                mine.iter()
                    .map(|b| (b.first_index, b.samples.len()))
                    .collect::<Vec<_>>(),
                [(1000, 100), (1100, 100), (1200, 40)]
            );
            for b in &mine {
                // The block's time is its first sample's, as the frame's was.
                assert_eq!(b.first_time_ns, 1_000_000_000 + b.first_index * 100_000);
                assert_eq!((b.gap_before, b.flags), (0, 0x0100));
            }
        }
    }

    #[test]
    fn a_gap_or_other_flags_start_a_new_block_and_keep_their_meaning() {
        let mut g = RawGatherer::default();
        let mut out = Vec::new();
        let s = Source::Nf;
        g.push(frame(s, 0, 0, 0), &mut out);
        g.push(frame(s, 4, 0, 0), &mut out);
        // 8 samples missing before index 16.
        g.push(frame(s, 16, 8, 0), &mut out);
        // Index jumps without a reported gap (a restart): not joined either.
        g.push(frame(s, 40, 0, 0), &mut out);
        // Flags change (the board starts clipping).
        g.push(frame(s, 44, 0, 0x0001), &mut out);
        g.push(frame(s, 48, 0, 0x0001), &mut out);
        g.flush(s, &mut out);
        g.flush(s, &mut out);
        let shape: Vec<_> = out
            .iter()
            .map(|b| (b.first_index, b.samples.len(), b.gap_before, b.flags))
            .collect();
        assert_eq!(
            shape,
            [(0, 8, 0, 0), (16, 4, 8, 0), (40, 4, 0, 0), (44, 8, 0, 1)]
        );
        // The DAC's readbacks are not gathered.
        let mut dac = frame(Source::Dac, 0, 0, 0);
        dac.samples.truncate(1);
        g.push(dac.clone(), &mut out);
        assert_eq!(out.last(), Some(&dac));
        let n = out.len();
        g.flush_all(&mut out);
        assert_eq!(out.len(), n, "nothing left");
    }
}
