//! Stream reassembly: decoded ADC frames in, gap-checked [`SampleBlock`]s out.
//!
//! The board sample index is authoritative: a frame that starts later than
//! expected is a gap (counted, reported in `gap_before`, and both sides kept); a
//! frame entirely at or before the expected index is a duplicate (dropped and
//! counted); a partial overlap keeps only the new samples. The 8-bit sequence
//! counter is cross-checked on contiguous frames (a mismatch is a protocol
//! error). Decimated halves are paired by [`DecimatedPairer`] first. Sans-IO.

use super::codec::{DecimatedPart, Part, StreamFrame};
use crate::device::SampleBlock;
use crate::stats::LinkStats;

/// One run of consecutive stream samples, before gap checking.
#[derive(Debug, Clone, Copy)]
pub struct Chunk<'a> {
    /// Frame sequence counter, if the stream has one.
    pub seq: Option<u8>,
    /// Status flags.
    pub flags: u16,
    /// Board sample index of the first sample.
    pub first_index: u64,
    /// The samples.
    pub samples: &'a [[i32; 4]],
}

impl<'a> From<&'a StreamFrame> for Chunk<'a> {
    fn from(f: &'a StreamFrame) -> Chunk<'a> {
        Chunk {
            seq: Some(f.seq),
            flags: f.flags,
            first_index: f.first_index,
            samples: f.samples(),
        }
    }
}

/// Gap and duplicate checking for one board's stream.
#[derive(Debug, Clone)]
pub struct Reassembler {
    expected: Option<u64>,
    last_seq: Option<u8>,
    stride: u64,
    resync: bool,
}

impl Default for Reassembler {
    fn default() -> Self {
        Reassembler::new(1)
    }
}

impl Reassembler {
    /// A reassembler whose consecutive samples are `stride` board indices apart
    /// (1 for the FD stream, D for the decimated stream).
    pub fn new(stride: u64) -> Reassembler {
        Reassembler {
            expected: None,
            last_seq: None,
            stride: stride.max(1),
            resync: false,
        }
    }

    /// Board index of the next sample expected, once a frame was seen.
    pub fn expected(&self) -> Option<u64> {
        self.expected
    }

    /// Sample spacing in board indices.
    pub fn stride(&self) -> u64 {
        self.stride
    }

    /// Forget everything (the board was reset, or the mode changed).
    pub fn reset(&mut self) {
        *self = Reassembler::new(self.stride);
    }

    /// After a reconnect: if the next frame goes backwards, take it as a board
    /// restart instead of a duplicate.
    pub fn resync(&mut self) {
        self.resync = true;
    }

    /// START resets the board's sequence counter (not its sample index).
    pub fn on_start(&mut self) {
        self.last_seq = None;
    }

    /// Check one chunk; `None` if it carried nothing new.
    pub fn push(&mut self, chunk: Chunk<'_>, stats: &mut LinkStats) -> Option<SampleBlock> {
        let n = chunk.samples.len() as u64;
        if n == 0 {
            return None;
        }
        let first = chunk.first_index;
        let end = first.saturating_add(n.saturating_mul(self.stride));
        let mut skip = 0u64;
        let mut gap = 0u64;
        let mut continuous = false;
        match self.expected {
            None => {}
            Some(exp) if first < exp && self.resync => {}
            Some(exp) if end <= exp => {
                stats.duplicates += 1;
                return None;
            }
            Some(exp) if first < exp => {
                skip = (exp - first).div_ceil(self.stride);
                stats.duplicates += 1;
            }
            Some(exp) if first > exp => {
                gap = (first - exp).div_ceil(self.stride);
                stats.gaps += 1;
                stats.missing_samples += gap;
            }
            Some(_) => continuous = true,
        }
        if continuous
            && let (Some(seq), Some(last)) = (chunk.seq, self.last_seq)
            && seq != last.wrapping_add(1)
        {
            stats.protocol_errors += 1;
        }
        self.resync = false;
        self.last_seq = chunk.seq;
        self.expected = Some(end);
        let skip = skip as usize; // ≤ n ≤ 4
        Some(SampleBlock {
            first_index: first + skip as u64 * self.stride,
            samples: chunk.samples[skip..].to_vec(),
            flags: chunk.flags,
            gap_before: gap,
        })
    }
}

/// Pairs decimated parts A and B into samples and extends the 16-bit `dseq`.
#[derive(Debug, Clone)]
pub struct DecimatedPairer {
    decimation: u16,
    pending: Option<DecimatedPart>,
}

impl DecimatedPairer {
    /// A pairer for decimation factor `decimation` (≥ 1).
    pub fn new(decimation: u16) -> DecimatedPairer {
        DecimatedPairer {
            decimation: decimation.max(1),
            pending: None,
        }
    }

    /// Drop a half-received sample.
    pub fn reset(&mut self) {
        self.pending = None;
    }

    /// Feed one part. `reference` is the board index the next sample should
    /// have (from the reassembler, else the heartbeat); returns the board index
    /// of the window start and the four channels once both halves are in.
    pub fn push(
        &mut self,
        part: DecimatedPart,
        reference: u64,
        stats: &mut LinkStats,
    ) -> Option<(u64, [i32; 4])> {
        match part.part {
            Part::A => {
                if self.pending.replace(part).is_some() {
                    stats.protocol_errors += 1; // the previous A never got its B
                }
                None
            }
            Part::B => match self.pending.take() {
                Some(a) if a.dseq == part.dseq => {
                    let d = u64::from(self.decimation);
                    let dindex = extend_u16(part.dseq, reference / d);
                    let [c0, c1] = a.channels;
                    let [c2, c3] = part.channels;
                    Some((dindex * d, [c0, c1, c2, c3]))
                }
                Some(_) => {
                    stats.protocol_errors += 2; // neither half has a partner
                    None
                }
                None => {
                    stats.protocol_errors += 1;
                    None
                }
            },
        }
    }
}

/// The 64-bit value ≡ `low` (mod 65 536) nearest to `reference`.
pub fn extend_u16(low: u16, reference: u64) -> u64 {
    let c = (reference & !0xFFFF) | u64::from(low);
    let mut best = c;
    for cand in [c.checked_sub(0x1_0000), c.checked_add(0x1_0000)]
        .into_iter()
        .flatten()
    {
        if cand.abs_diff(reference) < best.abs_diff(reference) {
            best = cand;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn chunk(seq: u8, first: u64, samples: &[[i32; 4]]) -> Chunk<'_> {
        Chunk {
            seq: Some(seq),
            flags: 0,
            first_index: first,
            samples,
        }
    }

    /// A chunk of the decimated mode, which has no frame sequence number.
    fn unsequenced(first: u64, samples: &[[i32; 4]]) -> Chunk<'_> {
        Chunk {
            seq: None,
            flags: 0,
            first_index: first,
            samples,
        }
    }

    const S4: [[i32; 4]; 4] = [[1; 4], [2; 4], [3; 4], [4; 4]];

    #[test]
    fn contiguous_frames_pass_untouched() {
        let mut r = Reassembler::default();
        let mut st = LinkStats::default();
        let a = r.push(chunk(0, 100, &S4), &mut st).unwrap();
        let b = r.push(chunk(1, 104, &S4), &mut st).unwrap();
        assert_eq!((a.first_index, a.gap_before, a.samples.len()), (100, 0, 4));
        assert_eq!((b.first_index, b.gap_before), (104, 0));
        assert_eq!(st, LinkStats::default());
        assert_eq!(r.expected(), Some(108));
    }

    #[test]
    fn gap_is_counted_and_both_sides_kept() {
        let mut r = Reassembler::default();
        let mut st = LinkStats::default();
        r.push(chunk(0, 0, &S4), &mut st).unwrap();
        // Frames 1 and 2 (8 samples) lost.
        let b = r.push(chunk(3, 12, &S4), &mut st).unwrap();
        assert_eq!(b.gap_before, 8);
        assert_eq!(b.samples, S4.to_vec());
        assert_eq!((st.gaps, st.missing_samples, st.protocol_errors), (1, 8, 0));
    }

    #[test]
    fn duplicates_and_overlaps() {
        let mut r = Reassembler::default();
        let mut st = LinkStats::default();
        r.push(chunk(0, 0, &S4), &mut st).unwrap();
        assert!(r.push(chunk(0, 0, &S4), &mut st).is_none());
        assert_eq!(st.duplicates, 1);
        // Overlap of two samples: only the two new ones come out.
        let b = r.push(chunk(1, 2, &S4), &mut st).unwrap();
        assert_eq!((b.first_index, b.samples.len(), b.gap_before), (4, 2, 0));
        assert_eq!(b.samples, vec![[3; 4], [4; 4]]);
        assert_eq!(st.duplicates, 2);
    }

    #[test]
    fn sequence_mismatch_on_contiguous_index_is_a_protocol_error() {
        let mut r = Reassembler::default();
        let mut st = LinkStats::default();
        r.push(chunk(7, 0, &S4[..1]), &mut st).unwrap();
        r.push(chunk(9, 1, &S4[..1]), &mut st).unwrap();
        assert_eq!(st.protocol_errors, 1);
        // START resets the counter: seq 0 after it is fine.
        r.on_start();
        r.push(chunk(0, 2, &S4[..1]), &mut st).unwrap();
        r.push(chunk(1, 3, &S4[..1]), &mut st).unwrap();
        assert_eq!(st.protocol_errors, 1);
    }

    #[test]
    fn restart_after_reconnect_is_accepted_once() {
        let mut r = Reassembler::default();
        let mut st = LinkStats::default();
        r.push(chunk(0, 1000, &S4), &mut st).unwrap();
        r.resync();
        let b = r.push(chunk(0, 0, &S4), &mut st).unwrap();
        assert_eq!((b.first_index, b.gap_before), (0, 0));
        // Going backwards again is a duplicate, not another restart.
        assert!(r.push(chunk(0, 0, &S4), &mut st).is_none());
        assert_eq!(st.duplicates, 1);
    }

    #[test]
    fn decimated_pairs_and_gaps_in_output_samples() {
        let mut p = DecimatedPairer::new(10);
        let mut r = Reassembler::new(10);
        let mut st = LinkStats::default();
        let a = |dseq, c| DecimatedPart {
            part: Part::A,
            dseq,
            channels: [c, c],
        };
        let b = |dseq, c| DecimatedPart {
            part: Part::B,
            dseq,
            channels: [c, -c],
        };
        assert_eq!(p.push(a(123, 1), 1230, &mut st), None);
        let (idx, s) = p.push(b(123, 2), 1230, &mut st).unwrap();
        assert_eq!((idx, s), (1230, [1, 1, 2, -2]));
        let blk = r.push(unsequenced(idx, &[s]), &mut st).unwrap();
        assert_eq!(blk.gap_before, 0);
        // 124's B is lost, 125 is complete: one unpaired part, one sample gap.
        p.push(a(124, 3), r.expected().unwrap(), &mut st);
        p.push(a(125, 4), r.expected().unwrap(), &mut st);
        let (idx, s) = p.push(b(125, 5), r.expected().unwrap(), &mut st).unwrap();
        assert_eq!(idx, 1250);
        let blk = r.push(unsequenced(idx, &[s]), &mut st).unwrap();
        assert_eq!(blk.gap_before, 1);
        assert_eq!((st.protocol_errors, st.gaps, st.missing_samples), (1, 1, 1));
        // B without A, and a mismatched pair.
        assert_eq!(p.push(b(126, 0), 1260, &mut st), None);
        p.push(a(127, 0), 1270, &mut st);
        assert_eq!(p.push(b(128, 0), 1280, &mut st), None);
        assert_eq!(st.protocol_errors, 4);
    }

    #[test]
    fn dseq_extension_handles_wrap() {
        assert_eq!(extend_u16(5, 0x1_FFFE), 0x2_0005);
        assert_eq!(extend_u16(0xFFFE, 0x2_0001), 0x1_FFFE);
        assert_eq!(extend_u16(7, 0), 7);
        assert_eq!(extend_u16(0xFFFF, 0), 0xFFFF);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        /// Whatever subset of a contiguous stream arrives, in order and with
        /// repeats, the output holds every arriving sample once, in order, and
        /// gaps add up to exactly what is missing in between.
        #[test]
        fn every_sample_once_and_gaps_add_up(
            keep in proptest::collection::vec((any::<bool>(), 0u8..3), 1..60),
        ) {
            let mut r = Reassembler::default();
            let mut st = LinkStats::default();
            let mut out: Vec<(u64, u64)> = Vec::new(); // (index, gap_before of its block)
            let mut delivered = std::collections::BTreeSet::new();
            for (k, &(arrives, repeats)) in keep.iter().enumerate() {
                if !arrives { continue; }
                let first = 4 * k as u64;
                let samples: Vec<[i32; 4]> = (0..4).map(|i| [(first + i) as i32; 4]).collect();
                for _ in 0..=repeats {
                    if let Some(b) = r.push(chunk(k as u8, first, &samples), &mut st) {
                        for (i, s) in b.samples.iter().enumerate() {
                            prop_assert_eq!(i64::from(s[0]), (b.first_index + i as u64) as i64);
                            out.push((b.first_index + i as u64, if i == 0 { b.gap_before } else { 0 }));
                        }
                    }
                }
                delivered.insert(k);
            }
            let idx: Vec<u64> = out.iter().map(|o| o.0).collect();
            let expect: Vec<u64> = delivered.iter().flat_map(|&k| (0..4).map(move |i| 4 * k as u64 + i)).collect();
            prop_assert_eq!(&idx, &expect);
            let (Some(&first_k), Some(&last_k)) = (delivered.first(), delivered.last()) else {
                prop_assert!(out.is_empty());
                return Ok(());
            };
            let (first_k, last_k) = (first_k as u64, last_k as u64);
            let missing = 4 * (last_k - first_k + 1) - idx.len() as u64;
            prop_assert_eq!(st.missing_samples, missing);
            prop_assert_eq!(out.iter().map(|o| o.1).sum::<u64>(), missing);
            prop_assert_eq!(st.protocol_errors, 0);
        }
    }
}
