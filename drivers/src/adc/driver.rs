//! The async quadrant ADC driver: [`QuadrantAdc`] over any [`CanBus`].
//!
//! A thin shell over [`NodeClient`] (requests with timeouts, heartbeat
//! supervision) and the sans-IO [`Reassembler`]. After the link comes back
//! (heartbeats resume, or a boot-up heartbeat), the driver resynchronises the
//! stream and, if the board lost its streaming state, re-sends the last
//! configuration, mode and START, so a reset board resumes by itself. Each
//! reconnect is counted in [`LinkStats::reconnects`].
//!
//! How far the host has read the stream can be watched from another task
//! ([`AdcDriver::watch_reads`], a [`ReadProgress`] per START): a SYNC master
//! that paces a lockstep bench grants samples no faster than they are read.
//!
//! The socket must be opened with FD for the FD stream modes.

use std::collections::VecDeque;

use tokio::sync::watch;

use super::codec::{self, AdcMessage, AdcMode, Configure, SetMode, Start, Status, Stop, state};
use super::stream::{Chunk, DecimatedPairer, Reassembler};
use crate::can::CanBus;
use crate::can::link::{LinkConfig, NodeClient, NodeError, Notice, Presence};
use crate::can::node::{Emergency, NodeId, PRODUCT_ADC, Sync};
use crate::device::{AdcConfig, AdcStatus, Identity, QuadrantAdc, SampleBlock};
use crate::stats::LinkStats;

/// Emergencies kept for [`AdcDriver::take_emergencies`]; older ones are dropped.
pub const EMERGENCY_LOG_LEN: usize = 64;

/// How far the host has read a board's stream since the stream last
/// started, as [`AdcDriver::watch_reads`] publishes it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReadProgress {
    /// Streams started since the driver was created: one more at every
    /// START, the driver's own restarts after a board reset included (a new
    /// stream, whose indices may start over).
    pub starts: u64,
    /// Whether the board streams (started, not stopped).
    pub streaming: bool,
    /// Board index of the first sample read since the last start (`None`
    /// before the first block).
    pub first_index: Option<u64>,
    /// Board index one stride past the last sample read since the last start
    /// (gaps included: a lost sample counts as passed); 0 before the first block.
    pub end_index: u64,
}

impl ReadProgress {
    /// Board indices read (or passed over as gaps) since the last start.
    pub fn indices_read(&self) -> u64 {
        self.first_index
            .map_or(0, |f| self.end_index.saturating_sub(f))
    }
}

/// Driver of one quadrant ADC board.
#[derive(Debug)]
pub struct AdcDriver<B> {
    client: NodeClient<B>,
    reassembler: Reassembler,
    pairer: DecimatedPairer,
    mode: AdcMode,
    config: Option<Configure>,
    streaming: bool,
    emergencies: VecDeque<Emergency>,
    reads: Option<watch::Sender<ReadProgress>>,
}

impl<B: CanBus> AdcDriver<B> {
    /// Drive the board `node` over `bus` (opened with FD for the FD stream).
    pub fn new(bus: B, node: NodeId, link: LinkConfig) -> Result<AdcDriver<B>, NodeError> {
        Ok(AdcDriver {
            client: NodeClient::new(bus, node, link)?,
            reassembler: Reassembler::new(1),
            pairer: DecimatedPairer::new(1),
            mode: AdcMode::FreeRunning,
            config: None,
            streaming: false,
            emergencies: VecDeque::new(),
            reads: None,
        })
    }

    /// Watch how far the host reads the stream: the receiver sees a new
    /// [`ReadProgress`] at every START and STOP and after every block
    /// [`next_block`](QuadrantAdc::next_block) returns.
    pub fn watch_reads(&mut self) -> watch::Receiver<ReadProgress> {
        let streaming = self.streaming;
        self.reads
            .get_or_insert_with(|| {
                watch::Sender::new(ReadProgress {
                    streaming,
                    ..ReadProgress::default()
                })
            })
            .subscribe()
    }

    fn publish(&self, f: impl FnOnce(&mut ReadProgress)) {
        if let Some(tx) = &self.reads {
            tx.send_modify(f);
        }
    }

    fn publish_start(&self) {
        self.publish(|p| {
            *p = ReadProgress {
                starts: p.starts + 1,
                streaming: true,
                ..ReadProgress::default()
            }
        });
    }

    /// The bus the driver talks on (e.g. a [`Recorder`](crate::can::candump::Recorder),
    /// to read the session's log).
    pub fn bus(&self) -> &B {
        self.client.bus()
    }

    /// Link counters.
    pub fn stats(&self) -> LinkStats {
        self.client.link().stats
    }

    /// Whether the board's heartbeats arrive.
    pub fn presence(&self) -> Presence {
        self.client.link().presence()
    }

    /// The streaming mode set last.
    pub fn mode(&self) -> AdcMode {
        self.mode
    }

    /// Emergencies received since the last call, oldest first.
    pub fn take_emergencies(&mut self) -> Vec<Emergency> {
        self.emergencies.drain(..).collect()
    }

    /// Select free-running, sync-triggered or decimated streaming (board stopped).
    pub async fn set_mode(&mut self, mode: AdcMode) -> Result<(), NodeError> {
        if let AdcMode::Decimated { decimation: 0 } = mode {
            return Err(NodeError::OutOfRange(
                "ADC decimation must be in 1..=65535".into(),
            ));
        }
        self.client.call(&SetMode(mode)).await?;
        self.mode = mode;
        let stride = match mode {
            AdcMode::Decimated { decimation } => decimation,
            _ => 1,
        };
        self.reassembler = Reassembler::new(u64::from(stride));
        self.pairer = DecimatedPairer::new(stride);
        Ok(())
    }

    /// Send a SYNC granting `sample_index` (reaches every board on the bus).
    pub async fn send_sync(&mut self, sample_index: u64) -> Result<(), NodeError> {
        self.client.send(&Sync { sample_index }.encode()).await
    }

    async fn handle_notices(&mut self) -> Result<(), NodeError> {
        let mut restore = false;
        while let Some(n) = self.client.take_notice() {
            match n {
                Notice::Lost => {}
                Notice::BootUp => {
                    self.reassembler.reset();
                    self.pairer.reset();
                    restore |= self.streaming;
                }
                Notice::Back { state: s } => {
                    self.reassembler.resync();
                    self.pairer.reset();
                    restore |= self.streaming && s != state::STREAMING;
                }
                Notice::Emergency(e) => {
                    if self.emergencies.len() >= EMERGENCY_LOG_LEN {
                        self.emergencies.pop_front();
                    }
                    self.emergencies.push_back(e);
                }
            }
        }
        if restore {
            if let Some(c) = self.config {
                self.client.call(&c).await?;
            }
            self.client.call(&SetMode(self.mode)).await?;
            self.client.call(&Start).await?;
            self.reassembler.on_start();
            self.publish_start();
        }
        Ok(())
    }

    /// Publish a block about to be returned.
    fn published(&self, b: &SampleBlock) {
        let end = b
            .first_index
            .saturating_add(b.samples.len() as u64 * self.reassembler.stride());
        self.publish(|p| {
            p.first_index.get_or_insert(b.first_index);
            p.end_index = p.end_index.max(end);
        });
    }

    fn reference_index(&self) -> u64 {
        self.reassembler
            .expected()
            .or_else(|| self.client.link().last_heartbeat().map(|h| h.sample_index))
            .unwrap_or(0)
    }
}

impl<B: CanBus> QuadrantAdc for AdcDriver<B> {
    type Error = NodeError;

    async fn identify(&mut self) -> Result<Identity, NodeError> {
        self.client.identify(PRODUCT_ADC, "quadrant-adc").await
    }

    async fn configure(&mut self, config: AdcConfig) -> Result<(), NodeError> {
        let c = Configure::from_config(&config).map_err(NodeError::OutOfRange)?;
        self.client.call(&c).await?;
        self.config = Some(c);
        Ok(())
    }

    async fn start(&mut self) -> Result<(), NodeError> {
        // Notices that arrived while stopped (a boot-up heartbeat seen during
        // set-up) concern a board this start is about to set up anyway.
        self.handle_notices().await?;
        // Stream frames kept from before (while a request waited) belong to the
        // previous run: a new run starts from fresh samples.
        while self.client.take_kept().is_some() {}
        self.client.call(&Start).await?;
        self.streaming = true;
        self.reassembler.on_start();
        self.pairer.reset();
        self.publish_start();
        Ok(())
    }

    async fn stop(&mut self) -> Result<(), NodeError> {
        self.client.call(&Stop).await?;
        self.streaming = false;
        self.publish(|p| p.streaming = false);
        Ok(())
    }

    async fn next_block(&mut self) -> Result<SampleBlock, NodeError> {
        loop {
            self.handle_notices().await?;
            if !self.streaming {
                return Err(NodeError::InvalidInput(format!(
                    "ADC node 0x{:02X}: next_block called while not started",
                    self.client.link().node().get()
                )));
            }
            let Some(frame) = self.client.next_frame().await? else {
                continue; // a notice is waiting
            };
            let reference = self.reference_index();
            let decimated = matches!(self.mode, AdcMode::Decimated { .. });
            let stats = &mut self.client.link_mut().stats;
            match codec::decode(&frame) {
                Ok(AdcMessage::Stream(_, f)) if !decimated => {
                    if let Some(b) = self.reassembler.push(Chunk::from(&f), stats) {
                        self.published(&b);
                        return Ok(b);
                    }
                }
                Ok(AdcMessage::Decimated(_, p)) if decimated => {
                    if let Some((first_index, s)) = self.pairer.push(p, reference, stats) {
                        let chunk = Chunk {
                            seq: None,
                            flags: 0,
                            first_index,
                            samples: &[s],
                        };
                        if let Some(b) = self.reassembler.push(chunk, stats) {
                            self.published(&b);
                            return Ok(b);
                        }
                    }
                }
                // A stream of the other mode: the board and the host disagree.
                Ok(_) => stats.protocol_errors += 1,
                Err(_) => stats.malformed += 1,
            }
        }
    }

    async fn status(&mut self) -> Result<AdcStatus, NodeError> {
        self.client.call(&Status).await
    }
}
