//! Splitting a byte stream into bounded, printable ASCII lines.
//!
//! Both ASCII protocols on the serial side (PI GCS and SHOT) are line based: LF
//! ends a line, CR may precede it (SHOT always sends CR LF, GCS over some
//! adapters does). This splitter is the one place that turns arbitrary bytes
//! into lines and decides what is garbage, so both protocol framers agree on it.
//!
//! Invariants:
//! - It never panics and never holds more than `max_line` bytes of an unfinished
//!   line: a longer line is skipped up to its LF and then reported as
//!   [`LineEvent::Overlong`] (with its length and continuation space, so
//!   multi-line framers stay in step).
//! - CR bytes are ignored wherever they appear.
//! - Non-printable bytes *before* the first printable byte of a line (line noise
//!   after a power-up or a reconnect) are stripped and reported as
//!   [`LineEvent::Garbage`] with `line_rejected: false`; the rest of the line is
//!   kept. A non-printable byte *inside* the text rejects the whole line
//!   (`line_rejected: true`), because deleting a corrupted byte from the middle
//!   of a number would produce a plausible wrong value.
//! - Lines before and after a bad line are delivered untouched.
//! - Text is ASCII, except that a splitter made with
//!   [`LineSplitter::with_code_page`] also accepts the few bytes of its
//!   [`CodePage`] (PI controllers print `µ` and `°` in cp1252) and decodes
//!   them to their characters; every other byte at or above 0x80 stays garbage.

/// Bytes above ASCII a protocol prints as text, and the characters they stand for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CodePage {
    /// Printable ASCII only (0x20..=0x7E and tab).
    #[default]
    Ascii,
    /// ASCII plus the cp1252 (Windows-1252) symbols PI controllers print in
    /// units and help texts: `©` 0xA9, `®` 0xAE, `°` 0xB0, `±` 0xB1, `²` 0xB2,
    /// `³` 0xB3, `µ` 0xB5, `·` 0xB7. Other bytes of cp1252's upper half are not
    /// accepted: on a serial line they are far more often noise (0xFF, 0xFE)
    /// than text.
    Cp1252Symbols,
}

/// The cp1252 symbols [`CodePage::Cp1252Symbols`] accepts.
const CP1252_SYMBOLS: [(u8, char); 8] = [
    (0xA9, '©'),
    (0xAE, '®'),
    (0xB0, '°'),
    (0xB1, '±'),
    (0xB2, '²'),
    (0xB3, '³'),
    (0xB5, 'µ'),
    (0xB7, '·'),
];

impl CodePage {
    /// The character a byte stands for, or `None` when it is not text.
    pub fn decode_byte(self, b: u8) -> Option<char> {
        if (0x20..=0x7e).contains(&b) || b == b'\t' {
            return Some(char::from(b));
        }
        match self {
            CodePage::Ascii => None,
            CodePage::Cp1252Symbols => CP1252_SYMBOLS
                .iter()
                .find(|(byte, _)| *byte == b)
                .map(|(_, c)| *c),
        }
    }

    /// Encode text for the wire: characters the code page has become their
    /// byte, anything else becomes `?` (as a Windows code page conversion does).
    pub fn encode(self, text: &str) -> Vec<u8> {
        text.chars()
            .map(|c| {
                if c.is_ascii() {
                    return c as u8;
                }
                match self {
                    CodePage::Ascii => b'?',
                    CodePage::Cp1252Symbols => CP1252_SYMBOLS
                        .iter()
                        .find(|(_, ch)| *ch == c)
                        .map_or(b'?', |(b, _)| *b),
                }
            })
            .collect()
    }
}

/// What the splitter found next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LineEvent {
    /// One complete line of printable text (ASCII 0x20..=0x7E and tab, plus
    /// the splitter's [`CodePage`] symbols), without its LF and without CRs;
    /// trailing spaces are kept (GCS uses them).
    Line(String),
    /// Non-printable bytes were found and dropped.
    Garbage {
        /// Number of bytes dropped.
        dropped: usize,
        /// Whether the whole line was dropped (garbage inside the text) or only
        /// leading noise (in which case a [`LineEvent::Line`] follows).
        line_rejected: bool,
        /// Whether the rejected line's last byte before LF was a space (GCS:
        /// the reply it belonged to continues).
        ends_with_space: bool,
    },
    /// A line longer than the limit was dropped (reported at its LF).
    Overlong {
        /// Bytes dropped (more than the limit).
        dropped: usize,
        /// Whether its last byte before LF was a space (GCS: more lines follow).
        ends_with_space: bool,
    },
}

/// Incremental line splitter; feed it bytes with [`push`](Self::push), take
/// events with [`next_event`](Self::next_event).
#[derive(Debug, Clone)]
pub struct LineSplitter {
    buf: Vec<u8>,
    max_line: usize,
    /// Inside an overlong line: bytes dropped so far and whether the last
    /// non-CR one was a space; dropping goes on until the next LF.
    skipping: Option<(usize, bool)>,
    /// A cleaned line waiting behind the Garbage event that announced its noise.
    pending: Option<String>,
    code_page: CodePage,
}

impl LineSplitter {
    /// A splitter that rejects lines longer than `max_line` bytes (at least 1).
    pub fn new(max_line: usize) -> Self {
        Self::with_code_page(max_line, CodePage::Ascii)
    }

    /// A splitter that also accepts the text bytes of `code_page`.
    pub fn with_code_page(max_line: usize, code_page: CodePage) -> Self {
        Self {
            buf: Vec::new(),
            max_line: max_line.max(1),
            skipping: None,
            pending: None,
            code_page,
        }
    }

    /// Append received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes held that do not yet form a complete line.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// Drop everything buffered (after a reconnect or a timeout).
    pub fn clear(&mut self) {
        self.buf.clear();
        self.skipping = None;
        self.pending = None;
    }

    /// The next event, or `None` when more bytes are needed.
    pub fn next_event(&mut self) -> Option<LineEvent> {
        if let Some(line) = self.pending.take() {
            return Some(LineEvent::Line(line));
        }
        let lf = self.buf.iter().position(|&b| b == b'\n');
        if let Some((dropped, space)) = self.skipping.take() {
            let upto = lf.unwrap_or(self.buf.len());
            let space = last_is_space(&self.buf[..upto]).unwrap_or(space);
            let dropped = dropped + upto;
            match lf {
                Some(i) => {
                    self.buf.drain(..=i);
                    return Some(LineEvent::Overlong {
                        dropped,
                        ends_with_space: space,
                    });
                }
                None => {
                    self.buf.clear();
                    self.skipping = Some((dropped, space));
                    return None;
                }
            }
        }
        let Some(i) = lf else {
            if self.buf.len() > self.max_line {
                let space = last_is_space(&self.buf).unwrap_or(false);
                self.skipping = Some((self.buf.len(), space));
                self.buf.clear();
            }
            return None;
        };
        let raw: Vec<u8> = self.buf.drain(..=i).take(i).collect();
        if raw.len() > self.max_line {
            return Some(LineEvent::Overlong {
                dropped: raw.len(),
                ends_with_space: last_is_space(&raw).unwrap_or(false),
            });
        }
        Some(Self::clean(raw, self.code_page, &mut self.pending))
    }

    fn clean(raw: Vec<u8>, code_page: CodePage, pending: &mut Option<String>) -> LineEvent {
        let printable = |b: u8| code_page.decode_byte(b).is_some();
        let bytes: Vec<u8> = raw.into_iter().filter(|&b| b != b'\r').collect();
        let start = bytes
            .iter()
            .position(|&b| printable(b))
            .unwrap_or(bytes.len());
        let text = &bytes[start..];
        if text.iter().any(|&b| !printable(b)) {
            return LineEvent::Garbage {
                dropped: bytes.len(),
                line_rejected: true,
                ends_with_space: bytes.last() == Some(&b' '),
            };
        }
        let line: String = text
            .iter()
            .filter_map(|&b| code_page.decode_byte(b))
            .collect();
        if start > 0 {
            if !line.is_empty() {
                *pending = Some(line);
            }
            return LineEvent::Garbage {
                dropped: start,
                line_rejected: false,
                ends_with_space: false,
            };
        }
        LineEvent::Line(line)
    }
}

/// Whether the last non-CR byte is a space; `None` when there is none.
fn last_is_space(bytes: &[u8]) -> Option<bool> {
    bytes
        .iter()
        .rev()
        .find(|&&b| b != b'\r')
        .map(|&b| b == b' ')
}

#[cfg(test)]
mod tests {
    use super::*;

    fn events(s: &mut LineSplitter) -> Vec<LineEvent> {
        std::iter::from_fn(|| s.next_event()).collect()
    }

    #[test]
    fn splits_lf_and_crlf_lines_across_partial_pushes() {
        let mut s = LineSplitter::new(64);
        s.push(b"OK\r");
        assert_eq!(events(&mut s), vec![]);
        s.push(b"\n1=2 \nNG");
        assert_eq!(
            events(&mut s),
            vec![LineEvent::Line("OK".into()), LineEvent::Line("1=2 ".into())]
        );
        assert_eq!(s.buffered(), 2);
        s.push(b"\r\n");
        assert_eq!(events(&mut s), vec![LineEvent::Line("NG".into())]);
    }

    #[test]
    fn leading_noise_is_stripped_inner_garbage_rejects_line() {
        let mut s = LineSplitter::new(64);
        s.push(b"\x00\xffOK\r\n1=1\xff2.5\nR\r\n");
        assert_eq!(
            events(&mut s),
            vec![
                LineEvent::Garbage {
                    dropped: 2,
                    line_rejected: false,
                    ends_with_space: false
                },
                LineEvent::Line("OK".into()),
                LineEvent::Garbage {
                    dropped: 7,
                    line_rejected: true,
                    ends_with_space: false
                },
                LineEvent::Line("R".into()),
            ]
        );
    }

    #[test]
    fn cp1252_symbols_are_text_only_where_asked_for() {
        let mut s = LineSplitter::with_code_page(64, CodePage::Cp1252Symbols);
        s.push(b"1=\xb5rad\n\xb0C\n1=1\xff2\n");
        assert_eq!(
            events(&mut s),
            vec![
                LineEvent::Line("1=µrad".into()),
                LineEvent::Line("°C".into()),
                LineEvent::Garbage {
                    dropped: 5,
                    line_rejected: true,
                    ends_with_space: false
                },
            ]
        );
        let mut ascii = LineSplitter::new(64);
        ascii.push(b"1=\xb5rad\n");
        assert!(matches!(
            events(&mut ascii)[..],
            [LineEvent::Garbage {
                line_rejected: true,
                ..
            }]
        ));
        assert_eq!(
            CodePage::Cp1252Symbols.encode("1=µrad ±€"),
            b"1=\xb5rad \xb1?"
        );
    }

    #[test]
    fn overlong_line_is_skipped_up_to_its_lf() {
        let mut s = LineSplitter::new(4);
        s.push(b"0123456");
        assert_eq!(events(&mut s), vec![]);
        assert_eq!(s.buffered(), 0, "an overlong line is not kept");
        s.push(b"78 ");
        assert_eq!(events(&mut s), vec![]);
        s.push(b"\r\nOK\n");
        assert_eq!(
            events(&mut s),
            vec![
                LineEvent::Overlong {
                    dropped: 11,
                    ends_with_space: true
                },
                LineEvent::Line("OK".into())
            ]
        );
        s.push(b"abcdef\nR\n");
        assert_eq!(
            events(&mut s),
            vec![
                LineEvent::Overlong {
                    dropped: 6,
                    ends_with_space: false
                },
                LineEvent::Line("R".into())
            ]
        );
    }
}
