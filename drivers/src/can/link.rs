//! Request/response and heartbeat supervision for one board on a CAN bus.
//!
//! [`NodeLink`] is the sans-IO core: it is fed frames, bus errors and `now`, and
//! answers with what they mean (a matched response, a frame for the board codec,
//! an expired deadline) and the next deadline. [`NodeClient`] is the thin tokio
//! shell both board drivers use: it owns the socket, sends requests, waits with
//! deadlines and buffers the board's other frames meanwhile.
//!
//! Rules (PROTOCOL.md §2.2–2.3): one request outstanding per node; a response
//! must match command and token, others are counted and dropped; no heartbeat
//! for `heartbeat_timeout` → the node is lost (reported again every timeout
//! while it stays lost); the next heartbeat → it is back (a reconnect).

use std::collections::VecDeque;
use std::time::Duration;

use tokio::time::Instant;

use super::node::{
    Command, DecodeError, DeviceErrorCode, Emergency, Function, Heartbeat, IdentifySerial,
    IdentifyVersion, NodeId, Request, Response, STATE_BOOT_UP, bad_payload, cmd, split_id,
};
use super::{CanBus, CanError, CanFilter, CanFrame, TxBackpressure, send_with_backpressure};
use crate::error::{Error, ErrorKind};
use crate::stats::LinkStats;

/// Timing of a node link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkConfig {
    /// Deadline of each request.
    pub request_timeout: Duration,
    /// Heartbeat supervision timeout (PROTOCOL.md: default 3.5 periods).
    pub heartbeat_timeout: Duration,
    /// Board frames kept while a request waits; older ones are dropped beyond it.
    pub backlog_capacity: usize,
    /// How long a send waits for room in a full transmit queue.
    pub tx_backpressure: TxBackpressure,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            request_timeout: Duration::from_millis(50),
            heartbeat_timeout: Duration::from_millis(350),
            backlog_capacity: 4096,
            tx_backpressure: TxBackpressure::DEFAULT,
        }
    }
}

/// Whether the board is there, judged by its heartbeats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Presence {
    /// No heartbeat yet since the link was created.
    Waiting,
    /// Heartbeats arrive.
    Up,
    /// Heartbeats stopped (or the bus went down).
    Lost,
}

/// Something the driver above should know about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Notice {
    /// The link was declared lost.
    Lost,
    /// A heartbeat arrived after the link was lost.
    Back {
        /// The board state in that heartbeat.
        state: u8,
    },
    /// A boot-up heartbeat: the board was reset.
    BootUp,
    /// An emergency report.
    Emergency(Emergency),
}

/// What an incoming frame meant.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Incoming {
    /// The response to the pending request.
    Response(Response),
    /// Another frame of this node (stream, readback, ...), for the board codec.
    Node(CanFrame),
    /// Handled here (heartbeat, emergency, stale response) or not for us.
    Consumed,
}

/// A deadline that passed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Expired {
    /// The pending request got no response.
    Request {
        /// Its command code.
        command: u8,
    },
    /// No heartbeat within the supervision timeout.
    Heartbeat,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    command: u8,
    token: u8,
    deadline: Instant,
}

/// Sans-IO state of the link to one node.
#[derive(Debug)]
pub struct NodeLink {
    node: NodeId,
    config: LinkConfig,
    next_token: u8,
    pending: Option<Pending>,
    presence: Presence,
    supervision_deadline: Instant,
    last_heartbeat: Option<Heartbeat>,
    notices: VecDeque<Notice>,
    /// Counters.
    pub stats: LinkStats,
}

impl NodeLink {
    /// A link created at `now`; the first heartbeat is due within the timeout.
    pub fn new(node: NodeId, config: LinkConfig, now: Instant) -> NodeLink {
        NodeLink {
            node,
            config,
            next_token: 0,
            pending: None,
            presence: Presence::Waiting,
            supervision_deadline: now + config.heartbeat_timeout,
            last_heartbeat: None,
            notices: VecDeque::new(),
            stats: LinkStats::default(),
        }
    }

    /// The node.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The configuration.
    pub fn config(&self) -> &LinkConfig {
        &self.config
    }

    /// Heartbeat-judged presence.
    pub fn presence(&self) -> Presence {
        self.presence
    }

    /// The last heartbeat received.
    pub fn last_heartbeat(&self) -> Option<Heartbeat> {
        self.last_heartbeat
    }

    /// Start a request: the frame to send (count it with [`count_tx`](Self::count_tx)
    /// once it is sent). Replaces any pending request.
    pub fn begin(&mut self, command: u8, args: [u8; 6], now: Instant) -> CanFrame {
        let token = self.next_token;
        self.next_token = self.next_token.wrapping_add(1);
        self.pending = Some(Pending {
            command,
            token,
            deadline: now + self.config.request_timeout,
        });
        Request {
            command,
            token,
            args,
        }
        .encode(self.node)
    }

    /// Forget the pending request.
    pub fn cancel(&mut self) {
        self.pending = None;
    }

    /// Count a frame sent to the node outside requests (setpoints, SYNC).
    pub fn count_tx(&mut self, frame: &CanFrame) {
        self.stats.frames_tx += 1;
        self.stats.bytes_tx += frame.len() as u64;
    }

    /// The earliest deadline to wake up for.
    pub fn deadline(&self) -> Instant {
        match self.pending {
            Some(p) => p.deadline.min(self.supervision_deadline),
            None => self.supervision_deadline,
        }
    }

    /// Check deadlines at `now`; at most one expiry per call, request first.
    pub fn poll(&mut self, now: Instant) -> Option<Expired> {
        if let Some(p) = self.pending
            && now >= p.deadline
        {
            self.pending = None;
            self.stats.timeouts += 1;
            return Some(Expired::Request { command: p.command });
        }
        if now >= self.supervision_deadline {
            self.supervision_deadline = now + self.config.heartbeat_timeout;
            self.mark_lost();
            return Some(Expired::Heartbeat);
        }
        None
    }

    fn mark_lost(&mut self) {
        if self.presence != Presence::Lost {
            self.presence = Presence::Lost;
            self.stats.disconnects += 1;
            self.notices.push_back(Notice::Lost);
        }
    }

    /// A transport error at `now`: counted; down and bus-off lose the link.
    pub fn on_bus_error(&mut self, error: &CanError, now: Instant) {
        self.stats.bus_errors += 1;
        if matches!(error, CanError::Down { .. } | CanError::BusOff { .. }) {
            self.pending = None;
            self.supervision_deadline = now + self.config.heartbeat_timeout;
            self.mark_lost();
        }
    }

    /// Feed one received frame.
    pub fn on_frame(&mut self, frame: &CanFrame, now: Instant) -> Incoming {
        let Some((function, Some(node))) = split_id(frame.id()) else {
            return Incoming::Consumed;
        };
        if node != self.node {
            return Incoming::Consumed;
        }
        self.stats.frames_rx += 1;
        self.stats.bytes_rx += frame.len() as u64;
        match function {
            Function::Heartbeat => match Heartbeat::decode(frame) {
                Ok(hb) => {
                    self.on_heartbeat(hb, now);
                    Incoming::Consumed
                }
                Err(_) => self.malformed(),
            },
            Function::Emergency => match Emergency::decode(frame) {
                Ok(e) => {
                    self.stats.emergencies += 1;
                    self.notices.push_back(Notice::Emergency(e));
                    Incoming::Consumed
                }
                Err(_) => self.malformed(),
            },
            Function::Response => match Response::decode(frame) {
                Ok(r) => match self.pending {
                    Some(p) if p.command == r.command && p.token == r.token => {
                        self.pending = None;
                        if r.outcome.is_err() {
                            self.stats.device_errors += 1;
                        }
                        Incoming::Response(r)
                    }
                    _ => {
                        self.stats.protocol_errors += 1;
                        Incoming::Consumed
                    }
                },
                Err(_) => self.malformed(),
            },
            // Host-to-board frames of another host: not ours to interpret.
            Function::Request | Function::Setpoint | Function::Sync => Incoming::Consumed,
            Function::Stream | Function::DecimatedA | Function::DecimatedB => {
                Incoming::Node(*frame)
            }
        }
    }

    fn malformed(&mut self) -> Incoming {
        self.stats.malformed += 1;
        Incoming::Consumed
    }

    fn on_heartbeat(&mut self, hb: Heartbeat, now: Instant) {
        self.supervision_deadline = now + self.config.heartbeat_timeout;
        if self.presence == Presence::Lost {
            self.stats.reconnects += 1;
            self.notices.push_back(Notice::Back { state: hb.state });
        }
        if hb.state == STATE_BOOT_UP {
            self.notices.push_back(Notice::BootUp);
        }
        self.presence = Presence::Up;
        self.last_heartbeat = Some(hb);
    }

    /// Whether a notice is waiting.
    pub fn has_notice(&self) -> bool {
        !self.notices.is_empty()
    }

    /// The next notice, oldest first.
    pub fn take_notice(&mut self) -> Option<Notice> {
        self.notices.pop_front()
    }
}

/// Errors of the CAN board drivers.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// No response in time.
    #[error("node 0x{node:02X}: no response to command 0x{command:02X} within {timeout:?}")]
    Timeout {
        /// Node id.
        node: u8,
        /// Command code.
        command: u8,
        /// The request timeout.
        timeout: Duration,
    },
    /// The board is not there (no heartbeats, or the bus is down).
    #[error("node 0x{node:02X} is disconnected: {detail}")]
    Disconnected {
        /// Node id.
        node: u8,
        /// Why.
        detail: String,
    },
    /// The board answered with an error code.
    #[error("node 0x{node:02X} rejected command 0x{command:02X}: {code:?}")]
    Device {
        /// Node id.
        node: u8,
        /// Command code.
        command: u8,
        /// The board's error code.
        code: DeviceErrorCode,
    },
    /// The board sent something that violates PROTOCOL.md.
    #[error("node 0x{node:02X}: {source}")]
    Protocol {
        /// Node id.
        node: u8,
        /// What was wrong.
        #[source]
        source: DecodeError,
    },
    /// The transport failed.
    #[error(transparent)]
    Bus(#[from] CanError),
    /// A value outside the configured or protocol limits; nothing was sent.
    #[error("{0}")]
    OutOfRange(String),
    /// An invalid argument or configuration; nothing was sent.
    #[error("{0}")]
    InvalidInput(String),
}

impl Error for NodeError {
    fn kind(&self) -> ErrorKind {
        match self {
            NodeError::Timeout { .. } => ErrorKind::Timeout,
            NodeError::Disconnected { .. } => ErrorKind::Disconnected,
            NodeError::Device { code, .. } => code.kind(),
            NodeError::Protocol { .. } => ErrorKind::Protocol,
            NodeError::Bus(e) => e.kind(),
            NodeError::OutOfRange(_) => ErrorKind::OutOfRange,
            NodeError::InvalidInput(_) => ErrorKind::InvalidInput,
        }
    }
}

/// The async shell: one board on one socket.
#[derive(Debug)]
pub struct NodeClient<B> {
    bus: B,
    link: NodeLink,
    backlog: VecDeque<CanFrame>,
}

impl<B: CanBus> NodeClient<B> {
    /// Take over `bus` for `node`; its filters are set to the node's frames.
    pub fn new(mut bus: B, node: NodeId, config: LinkConfig) -> Result<NodeClient<B>, NodeError> {
        // Every function code of this node: the low 7 bits are the node id.
        bus.set_filters(&[CanFilter::standard(u16::from(node.get()), 0x07F)])?;
        Ok(NodeClient {
            bus,
            link: NodeLink::new(node, config, Instant::now()),
            backlog: VecDeque::new(),
        })
    }

    /// IDENTIFY pages 0 and 1 (PROTOCOL.md §2.2) of a board that must report
    /// `product`; `model` names the board family in the returned identity.
    pub async fn identify(
        &mut self,
        product: u8,
        model: &str,
    ) -> Result<crate::device::Identity, NodeError> {
        let v = self.call(&IdentifyVersion).await?;
        if v.product != product {
            return Err(NodeError::Protocol {
                node: self.link.node().get(),
                source: bad_payload(cmd::IDENTIFY, "product", u64::from(v.product)),
            });
        }
        let serial = self.call(&IdentifySerial).await?;
        let (ma, mi, pa) = v.firmware;
        Ok(crate::device::Identity {
            vendor: "bpc".into(),
            model: format!("{model} rev {}", v.hw_rev),
            serial: serial.to_string(),
            firmware: format!("{ma}.{mi}.{pa}"),
        })
    }

    /// The bus this client talks on (e.g. a recording wrapper, to read its log).
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The sans-IO link state (counters, presence, last heartbeat).
    pub fn link(&self) -> &NodeLink {
        &self.link
    }

    /// Mutable link state, for the board codecs' counters.
    pub fn link_mut(&mut self) -> &mut NodeLink {
        &mut self.link
    }

    fn node_u8(&self) -> u8 {
        self.link.node.get()
    }

    fn lost_error(&self, detail: &str) -> NodeError {
        NodeError::Disconnected {
            node: self.node_u8(),
            detail: detail.to_owned(),
        }
    }

    fn bus_failure(&mut self, e: CanError) -> Option<NodeError> {
        self.link.on_bus_error(&e, Instant::now());
        match e {
            // Transient: counted, the link goes on.
            CanError::BusError { .. } => None,
            CanError::Down { .. } => Some(self.lost_error(&e.to_string())),
            other => Some(NodeError::Bus(other)),
        }
    }

    /// Send on the bus, waiting out a full transmit queue (back-pressure,
    /// counted in `tx_queue_full`) within the link's bound.
    async fn send_frame(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let policy = self.link.config.tx_backpressure;
        send_with_backpressure(
            &mut self.bus,
            frame,
            &policy,
            &mut self.link.stats.tx_queue_full,
        )
        .await
    }

    /// Send a frame that is not a request (setpoints, SYNC). A full transmit
    /// queue is waited out within [`LinkConfig::tx_backpressure`]; a queue that
    /// stays full is [`CanError::TxBlocked`] (kind `Busy`).
    pub async fn send(&mut self, frame: &CanFrame) -> Result<(), NodeError> {
        match self.send_frame(frame).await {
            Ok(()) => {
                self.link.count_tx(frame);
                Ok(())
            }
            Err(e) => Err(self
                .bus_failure(e)
                .unwrap_or_else(|| self.lost_error("bus error while sending"))),
        }
    }

    /// Send a request and wait for its response; other frames of the node that
    /// arrive meanwhile are kept for [`next_frame`](Self::next_frame).
    pub async fn request(&mut self, command: u8, args: [u8; 6]) -> Result<[u8; 6], NodeError> {
        let frame = self.link.begin(command, args, Instant::now());
        if let Err(e) = self.send_frame(&frame).await {
            self.link.cancel();
            return Err(self
                .bus_failure(e)
                .unwrap_or_else(|| self.lost_error("bus error while sending")));
        }
        self.link.count_tx(&frame);
        loop {
            // Frames already waiting win over an elapsed deadline (tokio's
            // timeout polls the inner future first), so a slow caller never
            // turns a queued response or heartbeat into a timeout.
            let deadline = self.link.deadline();
            match tokio::time::timeout_at(deadline, self.bus.recv()).await {
                Err(_elapsed) => match self.link.poll(Instant::now()) {
                    Some(Expired::Request { command }) => {
                        return Err(if self.link.presence == Presence::Lost {
                            self.lost_error("no heartbeat and no response")
                        } else {
                            NodeError::Timeout {
                                node: self.node_u8(),
                                command,
                                timeout: self.link.config.request_timeout,
                            }
                        });
                    }
                    // A missing heartbeat does not end a request: its own deadline does.
                    Some(Expired::Heartbeat) | None => {}
                },
                Ok(Err(e)) => {
                    if let Some(err) = self.bus_failure(e) {
                        return Err(err);
                    }
                }
                Ok(Ok(frame)) => match self.link.on_frame(&frame, Instant::now()) {
                    Incoming::Response(r) => {
                        return r.outcome.map_err(|code| NodeError::Device {
                            node: self.node_u8(),
                            command,
                            code,
                        });
                    }
                    Incoming::Node(f) => {
                        self.keep(f);
                    }
                    Incoming::Consumed => {}
                },
            }
        }
    }

    fn keep(&mut self, f: CanFrame) {
        if self.backlog.len() >= self.link.config.backlog_capacity {
            self.backlog.pop_front();
            self.link.stats.rx_dropped += 1;
        }
        self.backlog.push_back(f);
    }

    /// Process every frame that is already waiting, without blocking, then
    /// check the heartbeat deadline. Board frames go to the backlog.
    pub async fn drain_ready(&mut self) -> Result<(), NodeError> {
        // `recv` polled once per frame, no timer: a zero deadline would wait
        // for the timer's next tick, a millisecond per setpoint in real time.
        while let Some(r) = super::recv_ready(&mut self.bus) {
            match r {
                Err(e) => {
                    if let Some(err) = self.bus_failure(e) {
                        return Err(err);
                    }
                }
                Ok(frame) => {
                    if let Incoming::Node(f) = self.link.on_frame(&frame, Instant::now()) {
                        self.keep(f);
                    }
                }
            }
        }
        self.link.poll(Instant::now());
        Ok(())
    }

    /// Take the oldest kept board frame, if any.
    pub fn take_kept(&mut self) -> Option<CanFrame> {
        self.backlog.pop_front()
    }

    /// Run one [`Command`] and interpret its response.
    pub async fn call<C: Command + Sync>(&mut self, command: &C) -> Result<C::Output, NodeError> {
        let payload = self.request(C::CODE, command.args()).await?;
        command
            .parse_response(&payload)
            .map_err(|source| NodeError::Protocol {
                node: self.node_u8(),
                source,
            })
    }

    /// The next stream/readback frame of the node, or `None` as soon as a
    /// [`Notice`] is waiting (take it with [`take_notice`](Self::take_notice)).
    /// Fails with `Disconnected` when heartbeats stop (and again every
    /// supervision timeout while they stay away) or the bus goes down.
    pub async fn next_frame(&mut self) -> Result<Option<CanFrame>, NodeError> {
        loop {
            if self.link.has_notice() {
                return Ok(None);
            }
            if let Some(f) = self.backlog.pop_front() {
                return Ok(Some(f));
            }
            let deadline = self.link.deadline();
            match tokio::time::timeout_at(deadline, self.bus.recv()).await {
                // Only when nothing is waiting is the deadline judged.
                Err(_elapsed) => {
                    if let Some(Expired::Heartbeat) = self.link.poll(Instant::now()) {
                        return Err(self.lost_error("no heartbeat within the supervision timeout"));
                    }
                }
                Ok(Err(e)) => {
                    if let Some(err) = self.bus_failure(e) {
                        return Err(err);
                    }
                }
                Ok(Ok(frame)) => {
                    if let Incoming::Node(f) = self.link.on_frame(&frame, Instant::now()) {
                        self.keep(f);
                    }
                }
            }
        }
    }

    /// The next notice (lost, back, boot-up, emergency), oldest first.
    pub fn take_notice(&mut self) -> Option<Notice> {
        self.link.take_notice()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::CanId;

    fn hb(state: u8) -> CanFrame {
        Heartbeat {
            state,
            flags_lo: 0,
            sample_index: 0,
        }
        .encode(NodeId::NF)
    }

    #[test]
    fn heartbeat_supervision_loses_and_regains_the_node() {
        let t0 = Instant::now();
        let cfg = LinkConfig::default();
        let mut link = NodeLink::new(NodeId::NF, cfg, t0);
        assert_eq!(link.presence(), Presence::Waiting);
        link.on_frame(&hb(5), t0 + Duration::from_millis(100));
        assert_eq!(link.presence(), Presence::Up);
        assert_eq!(link.poll(t0 + Duration::from_millis(449)), None);
        assert_eq!(
            link.poll(t0 + Duration::from_millis(450)),
            Some(Expired::Heartbeat)
        );
        assert_eq!(link.presence(), Presence::Lost);
        assert_eq!(link.take_notice(), Some(Notice::Lost));
        // Still lost a timeout later: reported again, but one disconnect only.
        assert_eq!(
            link.poll(t0 + Duration::from_millis(800)),
            Some(Expired::Heartbeat)
        );
        assert_eq!(link.stats.disconnects, 1);
        link.on_frame(&hb(0), t0 + Duration::from_millis(900));
        assert_eq!(link.take_notice(), Some(Notice::Back { state: 0 }));
        assert_eq!(link.take_notice(), Some(Notice::BootUp));
        assert_eq!(link.stats.reconnects, 1);
    }

    #[test]
    fn responses_must_match_command_and_token() {
        let t0 = Instant::now();
        let mut link = NodeLink::new(NodeId::NF, LinkConfig::default(), t0);
        let req = link.begin(0x02, [0; 6], t0);
        let token = req.data()[1];
        let stale = Response {
            command: 0x02,
            token: token.wrapping_sub(1),
            outcome: Ok([0; 6]),
        }
        .encode(NodeId::NF);
        assert_eq!(link.on_frame(&stale, t0), Incoming::Consumed);
        assert_eq!(link.stats.protocol_errors, 1);
        let good = Response {
            command: 0x02,
            token,
            outcome: Ok([1, 2, 3, 4, 5, 6]),
        };
        assert_eq!(
            link.on_frame(&good.encode(NodeId::NF), t0),
            Incoming::Response(good)
        );
        // Another node's frame is not ours.
        let other = Response { ..good }.encode(NodeId::FF);
        assert_eq!(link.on_frame(&other, t0), Incoming::Consumed);
        assert_eq!(link.stats.frames_rx, 2);
        // Timeout of a new request.
        link.begin(0x02, [0; 6], t0);
        assert_eq!(
            link.poll(t0 + Duration::from_millis(50)),
            Some(Expired::Request { command: 0x02 })
        );
        assert_eq!(link.stats.timeouts, 1);
        let junk = CanFrame::classic(CanId::Standard(0x590), &[1]).unwrap();
        assert_eq!(link.on_frame(&junk, t0), Incoming::Consumed);
        assert_eq!(link.stats.malformed, 1);
    }
}
