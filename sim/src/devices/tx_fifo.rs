//! A board's CAN transmit FIFO: what stands between a board's firmware and the
//! bus when the bus is slower than the board.
//!
//! A real board hands its frames to its CAN controller's transmit FIFO, which
//! the bus drains as fast as it can carry them. When the bus carries fewer
//! frames than the board produces, the FIFO fills and the board drops what does
//! not fit *and says so* (the ADC board: the OVERFLOW flag, EMCY OVERFLOW and the
//! STATUS counter, PROTOCOL.md §2.4, §3.3). The virtual ADC boards send through
//! one of these:
//!
//! - **bounded** (a real-time bench on a real bus, `bpc sim serve --realtime`):
//!   a data frame (a stream frame or a decimated pair) enters only if the FIFO
//!   has room for it; the board asks first ([`TxFifo::room_for`]), so a dropped
//!   frame is never encoded and consumes no sequence number. Control frames
//!   (command responses, heartbeats, EMCY) are never dropped: when the FIFO is
//!   full they wait in the firmware's queue and enter, in order, before any
//!   later data frame, so a response waits behind at most the FIFO's depth of
//!   the board's frames;
//! - **unbounded** (the default, and always in lockstep, where the host grants
//!   time and the bus carries everything): every frame passes straight
//!   through, in the order the board made it.
//!
//! Wire faults ([`Injector`](super::can_link::Injector): duplicates, garbage
//! after a frame) happen on the bus side of the FIFO and do not take its room.

use std::collections::VecDeque;

use bpc_drivers::can::CanFrame;

/// What a transmit FIFO has done since the board was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TxStats {
    /// Frames handed to the bus.
    pub sent: u64,
    /// Data frames the board dropped because the FIFO was full.
    pub dropped_frames: u64,
    /// Most frames queued at once (FIFO and the firmware's control queue).
    pub peak_queued: usize,
}

/// A bounded or unbounded transmit FIFO.
#[derive(Debug, Clone, Default)]
pub struct TxFifo {
    depth: Option<usize>,
    queue: VecDeque<CanFrame>,
    held: VecDeque<CanFrame>,
    stats: TxStats,
}

impl TxFifo {
    /// An unbounded FIFO: everything passes.
    pub fn unbounded() -> TxFifo {
        TxFifo::default()
    }

    /// The depth in frames (`None`: unbounded).
    pub fn depth(&self) -> Option<usize> {
        self.depth
    }

    /// Bound the FIFO to `depth` frames (at least 1), or lift the bound. Frames
    /// already queued stay queued; lifting the bound lets the held control
    /// frames in.
    pub fn set_depth(&mut self, depth: Option<usize>) {
        self.depth = depth.map(|d| d.max(1));
        self.admit_held();
    }

    /// Whether `n` more data frames fit now (nothing held waits ahead of them).
    pub fn room_for(&self, n: usize) -> bool {
        self.held.is_empty() && self.depth.is_none_or(|d| self.queue.len() + n <= d)
    }

    /// Queue a data frame the board made after [`TxFifo::room_for`] said yes
    /// (or a wire-fault copy of one, which rides along).
    pub fn push_data(&mut self, frame: CanFrame) {
        self.queue.push_back(frame);
        self.note_peak();
    }

    /// Count a data frame the board dropped because the FIFO was full.
    pub fn count_dropped(&mut self) {
        self.stats.dropped_frames += 1;
    }

    /// Queue a control frame: into the FIFO if it has room, else behind the
    /// control frames already waiting (never dropped).
    pub fn push_control(&mut self, frame: CanFrame) {
        if self.room_for(1) {
            self.queue.push_back(frame);
        } else {
            self.held.push_back(frame);
        }
        self.note_peak();
    }

    /// The next frame for the bus, if any.
    pub fn pop(&mut self) -> Option<CanFrame> {
        let f = self.queue.pop_front()?;
        self.stats.sent += 1;
        self.admit_held();
        Some(f)
    }

    /// Unbounded: hand every queued frame to `out`, in order. Bounded: nothing
    /// (the bus takes frames with [`TxFifo::pop`] as it can).
    pub fn pass_through(&mut self, out: &mut Vec<CanFrame>) {
        if self.depth.is_none() {
            self.stats.sent += self.queue.len() as u64;
            out.extend(self.queue.drain(..));
        }
    }

    /// Frames waiting (in the FIFO and held).
    pub fn len(&self) -> usize {
        self.queue.len() + self.held.len()
    }

    /// Nothing waiting.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Empty the FIFO (a power cycle), keeping the depth and the counters.
    pub fn clear(&mut self) {
        self.queue.clear();
        self.held.clear();
    }

    /// The counters.
    pub fn stats(&self) -> TxStats {
        self.stats
    }

    fn admit_held(&mut self) {
        while !self.held.is_empty() && self.depth.is_none_or(|d| self.queue.len() < d) {
            if let Some(f) = self.held.pop_front() {
                self.queue.push_back(f);
            }
        }
    }

    fn note_peak(&mut self) {
        self.stats.peak_queued = self.stats.peak_queued.max(self.len());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bpc_drivers::can::CanId;

    fn frame(id: u16) -> CanFrame {
        CanFrame::classic(CanId::Standard(id), &[]).unwrap()
    }

    fn ids(f: &mut TxFifo) -> Vec<u16> {
        std::iter::from_fn(|| f.pop())
            .map(|f| match f.id() {
                CanId::Standard(i) => i,
                CanId::Extended(_) => unreachable!(),
            })
            .collect()
    }

    #[test]
    fn unbounded_passes_everything_in_order() {
        let mut f = TxFifo::unbounded();
        assert!(f.room_for(1_000_000));
        f.push_data(frame(1));
        f.push_control(frame(2));
        f.push_data(frame(3));
        let mut out = Vec::new();
        f.pass_through(&mut out);
        assert_eq!(out.len(), 3);
        assert_eq!(out[1].id(), CanId::Standard(2));
        assert!(f.is_empty());
        assert_eq!(f.stats().sent, 3);
    }

    #[test]
    fn bounded_fills_then_holds_control_frames_ahead_of_later_data() {
        let mut f = TxFifo::unbounded();
        f.set_depth(Some(2));
        assert!(f.room_for(2) && !f.room_for(3));
        f.push_data(frame(1));
        f.push_data(frame(2));
        assert!(!f.room_for(1), "full");
        f.count_dropped();
        // A response when full waits; no data overtakes it.
        f.push_control(frame(0x590));
        f.push_control(frame(0x710));
        assert_eq!(f.len(), 4);
        let mut out = Vec::new();
        f.pass_through(&mut out);
        assert!(out.is_empty(), "a bounded FIFO waits for the bus");
        assert_eq!(f.pop().unwrap().id(), CanId::Standard(1));
        // One slot freed: the first held frame takes it, data still has no room.
        assert!(!f.room_for(1));
        assert_eq!(f.pop().unwrap().id(), CanId::Standard(2));
        assert!(!f.room_for(1), "the second control frame is still held");
        assert_eq!(ids(&mut f), [0x590, 0x710]);
        assert!(f.room_for(2));
        let s = f.stats();
        assert_eq!((s.sent, s.dropped_frames, s.peak_queued), (4, 1, 4));
    }

    #[test]
    fn lifting_the_bound_admits_held_frames() {
        let mut f = TxFifo::unbounded();
        f.set_depth(Some(1));
        f.push_data(frame(1));
        f.push_control(frame(2));
        f.set_depth(None);
        let mut out = Vec::new();
        f.pass_through(&mut out);
        assert_eq!(out.len(), 2);
        // Depth 0 is taken as 1: a FIFO always holds a frame.
        f.set_depth(Some(0));
        assert_eq!(f.depth(), Some(1));
    }
}
