//! Reassembling GCS replies from the byte stream.
//!
//! A GCS reply is one or more lines. Every line but the last ends in a space
//! followed by LF (`"1=1.5 \n2=3.0\n"`); the last ends in LF alone. The framer
//! accepts bytes in any chunking, tolerates CR before LF and line noise, and
//! yields whole replies as [`GcsEvent::Reply`], each line without its
//! continuation space. Replies are cp1252 text: the symbols PI prints (`µ` in
//! `PUN?` and `HLP?`, `°`, ...) are decoded ([`CodePage::Cp1252Symbols`]);
//! other bytes outside printable ASCII are garbage.
//!
//! Invariants:
//! - [`GcsFramer::next_event`] never panics, whatever the input (proptest and the
//!   `gcs_reply` fuzz target check this).
//! - Memory is bounded: [`MAX_LINE`] bytes per line, [`MAX_LINES`] lines per
//!   reply; beyond that the input is dropped and reported.
//! - A reply with a corrupt line in it is dropped whole (reported as
//!   [`FrameError::CorruptReply`]) but the replies before and after it are
//!   delivered intact: the continuation marker of the corrupt line is still
//!   honoured so the framer stays in step.
//! - Empty lines carry no GCS meaning and are skipped.

use crate::serial::line::{CodePage, LineEvent, LineSplitter};

/// Longest line accepted, in bytes (GCS replies are far shorter; `HLP?` lines
/// stay under 100).
pub const MAX_LINE: usize = 1024;

/// Most lines accepted in one reply (a `SAI? ALL` or `HPA?` listing stays far below).
pub const MAX_LINES: usize = 4096;

/// Input the framer had to throw away, for the link counters and logs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameError {
    /// Non-printable bytes were dropped (leading noise, or a whole line).
    Garbage {
        /// Bytes dropped.
        dropped: usize,
    },
    /// A line longer than [`MAX_LINE`] was dropped (it poisons its reply like
    /// a garbage line does).
    Overlong {
        /// Bytes dropped.
        dropped: usize,
    },
    /// A reply contained a rejected line and was dropped whole.
    CorruptReply {
        /// Good lines that were dropped with it.
        lines_dropped: usize,
    },
    /// A reply had more than [`MAX_LINES`] lines; the lines so far were dropped.
    TooManyLines,
}

/// What the framer produced next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GcsEvent {
    /// One complete reply, its lines without the continuation space.
    Reply(Vec<String>),
    /// Input that was dropped; the stream stays usable.
    Discarded(FrameError),
}

/// Incremental reply framer.
#[derive(Debug, Clone)]
pub struct GcsFramer {
    lines: LineSplitter,
    current: Vec<String>,
    corrupt: bool,
}

impl Default for GcsFramer {
    fn default() -> Self {
        Self::new()
    }
}

impl GcsFramer {
    /// An empty framer.
    pub fn new() -> Self {
        Self {
            lines: LineSplitter::with_code_page(MAX_LINE, CodePage::Cp1252Symbols),
            current: Vec::new(),
            corrupt: false,
        }
    }

    /// Append received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.lines.push(bytes);
    }

    /// Drop all partial input (after a timeout or a reconnect).
    pub fn clear(&mut self) {
        self.lines.clear();
        self.current.clear();
        self.corrupt = false;
    }

    /// Whether a reply is partly received.
    pub fn in_reply(&self) -> bool {
        !self.current.is_empty() || self.corrupt || self.lines.buffered() > 0
    }

    /// The next reply or discard notice, `None` when more bytes are needed.
    pub fn next_event(&mut self) -> Option<GcsEvent> {
        loop {
            match self.lines.next_event()? {
                LineEvent::Line(line) => {
                    if line.is_empty() {
                        continue;
                    }
                    let more = line.ends_with(' ');
                    let text = if more {
                        line[..line.len() - 1].to_owned()
                    } else {
                        line
                    };
                    if self.current.len() >= MAX_LINES {
                        self.current.clear();
                        self.corrupt = more;
                        return Some(GcsEvent::Discarded(FrameError::TooManyLines));
                    }
                    self.current.push(text);
                    if more {
                        continue;
                    }
                    let reply = std::mem::take(&mut self.current);
                    if std::mem::take(&mut self.corrupt) {
                        return Some(GcsEvent::Discarded(FrameError::CorruptReply {
                            lines_dropped: reply.len(),
                        }));
                    }
                    return Some(GcsEvent::Reply(reply));
                }
                LineEvent::Garbage {
                    dropped,
                    line_rejected: false,
                    ..
                } => {
                    return Some(GcsEvent::Discarded(FrameError::Garbage { dropped }));
                }
                LineEvent::Garbage {
                    dropped,
                    line_rejected: true,
                    ends_with_space,
                } => {
                    return Some(
                        self.reject_line(ends_with_space, FrameError::Garbage { dropped }),
                    );
                }
                LineEvent::Overlong {
                    dropped,
                    ends_with_space,
                } => {
                    return Some(
                        self.reject_line(ends_with_space, FrameError::Overlong { dropped }),
                    );
                }
            }
        }
    }

    /// A whole line was dropped: keep the reply boundaries right.
    fn reject_line(&mut self, ends_with_space: bool, error: FrameError) -> GcsEvent {
        if ends_with_space {
            // Part of a reply that goes on: poison the rest of it.
            self.corrupt = true;
            return GcsEvent::Discarded(error);
        }
        if self.current.is_empty() && !self.corrupt {
            // A lone bad line between replies.
            return GcsEvent::Discarded(error);
        }
        // The bad line ended a reply in progress.
        let lines_dropped = std::mem::take(&mut self.current).len();
        self.corrupt = false;
        GcsEvent::Discarded(FrameError::CorruptReply { lines_dropped })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn drain(f: &mut GcsFramer) -> Vec<GcsEvent> {
        std::iter::from_fn(|| f.next_event()).collect()
    }

    fn reply(lines: &[&str]) -> GcsEvent {
        GcsEvent::Reply(lines.iter().map(|s| s.to_string()).collect())
    }

    #[test]
    fn multi_line_sai_reply_from_the_manual() {
        let mut f = GcsFramer::new();
        f.push(b"1 \n2 \n3\n");
        assert_eq!(drain(&mut f), vec![reply(&["1", "2", "3"])]);
    }

    #[test]
    fn idn_reply_split_across_reads_with_crlf() {
        let mut f = GcsFramer::new();
        f.push(b"(c)2015 Physik Instrumente (PI) GmbH & Co. KG, E-727, 01");
        assert_eq!(drain(&mut f), vec![]);
        assert!(f.in_reply());
        f.push(b"15012345, 13.21.00.09\r");
        assert_eq!(drain(&mut f), vec![]);
        f.push(b"\n0\n");
        assert_eq!(
            drain(&mut f),
            vec![
                reply(&[
                    "(c)2015 Physik Instrumente (PI) GmbH & Co. KG, E-727, 0115012345, 13.21.00.09"
                ]),
                reply(&["0"]),
            ]
        );
        assert!(!f.in_reply());
    }

    #[test]
    fn garbage_between_replies_keeps_both_replies() {
        let mut f = GcsFramer::new();
        f.push(b"1=1.5 \n2=2.5\n\x01\x02\xfe\n\xff\xff7\n");
        assert_eq!(
            drain(&mut f),
            vec![
                reply(&["1=1.5", "2=2.5"]),
                GcsEvent::Discarded(FrameError::Garbage { dropped: 3 }),
                GcsEvent::Discarded(FrameError::Garbage { dropped: 2 }),
                reply(&["7"]),
            ]
        );
    }

    #[test]
    fn corrupt_line_drops_its_reply_only() {
        let mut f = GcsFramer::new();
        // Corrupt middle line still carries the continuation space.
        f.push(b"1=1 \n2=\x002 \n3=3\n0\n");
        assert_eq!(
            drain(&mut f),
            vec![
                GcsEvent::Discarded(FrameError::Garbage { dropped: 5 }),
                GcsEvent::Discarded(FrameError::CorruptReply { lines_dropped: 2 }),
                reply(&["0"]),
            ]
        );
        // Corrupt last line ends the reply.
        f.push(b"1=1 \n2=\x002\n0\n");
        assert_eq!(
            drain(&mut f),
            vec![
                GcsEvent::Discarded(FrameError::CorruptReply { lines_dropped: 1 }),
                reply(&["0"]),
            ]
        );
    }

    #[test]
    fn overlong_line_inside_a_reply_drops_that_reply_only() {
        let mut f = GcsFramer::new();
        let mut wire = b"1=1 \n".to_vec();
        wire.extend(std::iter::repeat_n(b'9', MAX_LINE + 10));
        wire.extend_from_slice(b" \n3=3\n0\n");
        f.push(&wire);
        assert_eq!(
            drain(&mut f),
            vec![
                GcsEvent::Discarded(FrameError::Overlong {
                    dropped: MAX_LINE + 11
                }),
                GcsEvent::Discarded(FrameError::CorruptReply { lines_dropped: 2 }),
                reply(&["0"]),
            ]
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn never_panics_on_arbitrary_bytes(chunks in proptest::collection::vec(
            proptest::collection::vec(any::<u8>(), 0..64), 0..16)) {
            let mut f = GcsFramer::new();
            for c in &chunks {
                f.push(c);
                while let Some(ev) = f.next_event() {
                    if let GcsEvent::Reply(lines) = ev {
                        prop_assert!(!lines.is_empty());
                        prop_assert!(lines.iter().all(|l| l.len() <= MAX_LINE));
                    }
                }
            }
        }

        #[test]
        fn any_chunking_yields_the_same_replies(
            replies in proptest::collection::vec(
                proptest::collection::vec("[!-~][ -~]{0,20}[!-~]", 1..5), 1..6),
            cut in proptest::collection::vec(1usize..16, 1..40),
        ) {
            let mut wire = Vec::new();
            for r in &replies {
                for (i, line) in r.iter().enumerate() {
                    wire.extend_from_slice(line.as_bytes());
                    if i + 1 < r.len() { wire.push(b' '); }
                    wire.push(b'\n');
                }
            }
            let mut f = GcsFramer::new();
            let mut got = Vec::new();
            let mut rest = &wire[..];
            let mut cuts = cut.iter().cycle();
            while !rest.is_empty() {
                let n = (*cuts.next().unwrap()).min(rest.len());
                f.push(&rest[..n]);
                rest = &rest[n..];
                while let Some(ev) = f.next_event() { got.push(ev); }
            }
            let want: Vec<GcsEvent> = replies.into_iter().map(GcsEvent::Reply).collect();
            prop_assert_eq!(got, want);
        }
    }
}
