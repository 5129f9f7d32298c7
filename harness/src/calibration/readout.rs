//! Reading the boards for a calibration: normalised quadrant signals, PSD
//! positions, and a feeder that keeps the piezo setpoints flowing (the DAC's
//! watchdog needs them) while samples are collected.

use bpc_drivers::can::CanBus;
use bpc_drivers::dac::driver::DacDriver;
use bpc_drivers::device::{QuadrantAdc, SampleBlock};

use super::CalibrationError;

/// Normalised `(horizontal, vertical, sum)` of one quadrant sample, channels in
/// the paper's segment order (ch0 = 1 (+x,+y), ch1 = 2 (+x,−y), ch2 = 3 (−x,−y),
/// ch3 = 4 (−x,+y)); `None` when the sum is not positive (no light).
pub fn quadrant(sample: &[i32; 4]) -> Option<(f64, f64, f64)> {
    let [s1, s2, s3, s4] = sample.map(f64::from);
    let sum = s1 + s2 + s3 + s4;
    (sum > 0.0).then(|| {
        (
            ((s1 + s2) - (s3 + s4)) / sum,
            ((s1 + s4) - (s2 + s3)) / sum,
            sum,
        )
    })
}

/// Normalised PSD `(x, y)`: `(X2 − X1)/(X1 + X2)` and `(Y2 − Y1)/(Y1 + Y2)`
/// (channels X1, X2, Y1, Y2, PROTOCOL.md §4); `None` without a beam.
pub fn psd(sample: &[i32; 4]) -> Option<(f64, f64)> {
    let [x1, x2, y1, y2] = sample.map(f64::from);
    (x1 + x2 > 0.0 && y1 + y2 > 0.0).then(|| ((x2 - x1) / (x1 + x2), (y2 - y1) / (y1 + y2)))
}

/// Where the samples come from.
pub struct Boards<'a, A, B> {
    /// Boards read in turn; the first paces the setpoints.
    pub adcs: Vec<(&'static str, &'a mut A)>,
    /// The DAC that holds the piezo voltages.
    pub dac: &'a mut DacDriver<B>,
}

impl<A: QuadrantAdc, B: CanBus> Boards<'_, A, B> {
    /// Collect `samples` samples from every board while writing the voltages
    /// `volts(index)` after each block of the first board. `sink(board, block)`
    /// sees every block. Setpoint indices follow the first board's sample index
    /// (and always increase). Boards a sequence does not read should be
    /// stopped: a streaming board nobody reads fills its queue with samples
    /// that are stale by the time they are read.
    pub async fn run(
        &mut self,
        step: &'static str,
        samples: u64,
        mut volts: impl FnMut(u64) -> [f64; 4],
        mut sink: impl FnMut(usize, &SampleBlock),
    ) -> Result<(), CalibrationError> {
        let mut seen = vec![0u64; self.adcs.len()];
        while seen.iter().any(|&n| n < samples) {
            for (i, (name, adc)) in self.adcs.iter_mut().enumerate() {
                if seen[i] >= samples {
                    continue;
                }
                let block = adc
                    .next_block()
                    .await
                    .map_err(|e| CalibrationError::device(step, name, e))?;
                seen[i] += block.samples.len() as u64;
                sink(i, &block);
                if i == 0 {
                    let index = block.first_index + block.samples.len() as u64;
                    let index = self
                        .dac
                        .last_setpoint_index()
                        .map_or(index, |last| index.max(last + 1));
                    self.dac
                        .write_setpoints(volts(index), index)
                        .await
                        .map_err(|e| CalibrationError::device(step, "piezo DAC", e))?;
                }
            }
        }
        Ok(())
    }

    /// Hold `volts`, discard `settle` samples, then average the normalised PSD
    /// coordinate (y when `vertical`, else x) of the first board over
    /// `average` samples. `None` when fewer than half of them had a beam.
    pub async fn mean_psd(
        &mut self,
        step: &'static str,
        volts: [f64; 4],
        vertical: bool,
        settle: u64,
        average: u64,
    ) -> Result<Option<f64>, CalibrationError> {
        self.run(step, settle, |_| volts, |_, _| {}).await?;
        let (mut sum, mut n) = (0.0, 0u64);
        self.run(
            step,
            average,
            |_| volts,
            |board, block| {
                if board == 0 {
                    for s in &block.samples {
                        if let Some((x, y)) = psd(s) {
                            sum += if vertical { y } else { x };
                            n += 1;
                        }
                    }
                }
            },
        )
        .await?;
        Ok((n * 2 >= average).then(|| sum / n as f64))
    }
}

/// A sync-triggered board (one sample per frame, started) read one SYNC at a
/// time: each [`QuadrantAdc::next_block`] grants the next sample (SYNC `next`)
/// and returns it. A sequence written for free-running boards ([`Boards::run`]
/// writes the setpoints after every block of its first board) then drives a
/// lockstep bench with one setpoint per sample: a swept sine up to the
/// piezos' resonances, which a free-running stream's blocks cannot update
/// fast enough for.
pub struct SyncPaced<'a, B: CanBus> {
    /// The board.
    pub board: &'a mut bpc_drivers::adc::driver::AdcDriver<B>,
    /// SYNC index of the next sample.
    pub next: u64,
}

impl<B: CanBus> QuadrantAdc for SyncPaced<'_, B> {
    type Error = bpc_drivers::can::link::NodeError;

    async fn identify(&mut self) -> Result<bpc_drivers::device::Identity, Self::Error> {
        self.board.identify().await
    }

    async fn configure(
        &mut self,
        config: bpc_drivers::device::AdcConfig,
    ) -> Result<(), Self::Error> {
        self.board.configure(config).await
    }

    async fn start(&mut self) -> Result<(), Self::Error> {
        self.board.start().await
    }

    async fn stop(&mut self) -> Result<(), Self::Error> {
        self.board.stop().await
    }

    async fn next_block(&mut self) -> Result<SampleBlock, Self::Error> {
        let n = self.next;
        self.board.send_sync(n).await?;
        self.next += 1;
        loop {
            let block = self.board.next_block().await?;
            // A sample of an earlier SYNC (from before this sequence) is stale.
            if block.first_index >= n {
                return Ok(block);
            }
        }
    }

    async fn status(&mut self) -> Result<bpc_drivers::device::AdcStatus, Self::Error> {
        self.board.status().await
    }
}
