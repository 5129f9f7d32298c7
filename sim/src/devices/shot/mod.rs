//! A virtual Optosigma / Sigma Koki SHOT stage controller (a SHOT-702 by
//! default, or any [`ShotModel`]) on the plant's stage.
//!
//! The controller speaks the SHOT command set through the codec of
//! [`bpc_drivers::shot::codec`] (device side: `ShotCommand::decode`,
//! [`Status::encode`], [`QueryReady::encode_reply`]): one command per CR LF line,
//! one reply line per command, CR LF terminated.
//!
//! Axis 1 is the PSD stage: the plant's [`Stage`], in plant pulses. The other
//! axes of the model (2 on a SHOT-702 or 302GS, 4 on a 304GS) drive no optics
//! here, but the controller runs them as a real one runs a motor output with
//! nothing on it: each counts its pulses and moves at its speed in the
//! controller's time (the `now` of [`ShotController::receive`]), so `Q:`
//! reports them and `!:` is busy while any axis moves. `W` addresses every
//! axis: `A:W+P1000-P20` (one signed pulse field per axis, as Sigma Koki's
//! software and common open drivers send it), `H:W`, `R:W`, `L:W`. Axes the
//! model lacks are `NG`.
//!
//! Behaviour:
//! - `A:<n>±P<p>` / `M:<n>±P<p>` and the `W` forms set pending targets
//!   (absolute from the logical origin, or relative to the present position);
//!   a pulse count beyond the model's range ([`ShotModel::max_pulses`]:
//!   ±268 435 455 on a SHOT-702) is `NG`, and so is an axis-1 target outside
//!   the stage's travel (the limits [`Stage::move_to`] enforces, checked here
//!   so the line that carries the bad number is the one refused); a `W` form
//!   must give one field per axis of the model;
//! - `G:` starts the pending moves (`NG` without one); a move takes time (the
//!   bench calls [`Stage::advance`] every sample, through `Plant::step`; the
//!   other axes advance with `now`);
//! - `H:` drives to the mechanical origin and makes it the logical origin
//!   again; `R:` makes the present position the logical origin (the
//!   controller's counter only: the stage does not move, so the PSD sees
//!   nothing);
//! - `L:<n>`, `L:W`, `L:E` stop where the axes are;
//! - `D:<n>S<min>F<max>R<ms>` is checked (`1 ≤ S ≤ F ≤ 500000`, `R ≤ 1000`) and
//!   sets the axis' travel speed to `F` (constant speed: the start speed and
//!   the acceleration time are stored, not modelled);
//! - `H:`, `R:`, `A:`, `M:`, `G:`, `D:` while any axis moves are `NG`;
//! - `Q:` positions (logical pulses), ACK1 `X` if the last command was `NG`, else
//!   `K`; ACK2 always `K` (the plant has no limit sensors: travel is enforced on
//!   the target); ACK3 `B`/`R`; `!:` `B`/`R`; `?:V` the configured version;
//! - malformed or unknown lines are `NG`.
//!
//! The serial line is modelled apart, where the bytes are:
//! [`crate::virtual_bench::uart::DeviceUart`] gives a host at the wrong baud rate
//! what a real UART does (framing errors both ways).
//!
//! Fault injection ([`ShotFaults`]): stop answering (input swallowed, nothing
//! executed), junk bytes before every reply.

use std::time::Duration;

use bpc_drivers::serial::line::{LineEvent, LineSplitter};
use bpc_drivers::shot::codec::{
    AxisSel, CommandAck, Go, Home, LimitAck, MAX_ACCEL_MS, MAX_SPEED_PPS, MoveAbsolute,
    MoveRelative, Pulses, QueryReady, QueryStatus, QueryVersion, SetOrigin, SetSpeed, ShotCommand,
    Status, Stop,
};
use bpc_drivers::shot::{MAX_LINE, Motion, ShotModel};

use crate::plant::stage::{Stage, StageSpec};

/// The axis the stage is on.
pub const STAGE_AXIS: u8 = 1;

/// Speed of the axes without optics until a `D:` sets it, pulses per second.
pub const FREE_AXIS_SPEED_PPS: f64 = 2000.0;

/// Faults the controller can be told to show.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ShotFaults {
    /// Stop answering: input is swallowed unread, nothing is executed.
    pub silent: bool,
    /// Junk emitted before every reply.
    pub garbage: Option<Vec<u8>>,
}

/// The virtual controller (see the module docs).
#[derive(Debug, Clone)]
pub struct ShotController {
    model: ShotModel,
    version: String,
    input: LineSplitter,
    /// Per axis (index = axis − 1): pulses of the logical origin (axis 1 in
    /// plant pulses, the others in their own).
    origins: Vec<i64>,
    /// Per axis: the target set by `A:`/`M:`, waiting for `G:` (same units).
    pending: Vec<Option<i64>>,
    /// Axes 2.. (index = axis − 2): motors with nothing on them.
    free: Vec<Stage>,
    /// The controller's time of the last input, for the free axes.
    last_now: Duration,
    last_accepted: bool,
    speed: Option<SetSpeed>,
    faults: ShotFaults,
}

impl Default for ShotController {
    fn default() -> Self {
        Self::new("V1.00")
    }
}

enum Reply {
    Ack(bool),
    Status(Status),
    Ready(Motion),
    Version,
}

impl ShotController {
    /// A SHOT-702 whose `?:V` answers `version`, logical origins at the
    /// mechanical ones.
    pub fn new(version: impl Into<String>) -> Self {
        Self::with_model(ShotModel::Shot702, version)
    }

    /// A controller of `model` whose `?:V` answers `version`.
    pub fn with_model(model: ShotModel, version: impl Into<String>) -> Self {
        let axes = usize::from(model.axes());
        let max = model.max_pulses();
        let free = (1..axes)
            .map(|_| {
                Stage::new(StageSpec {
                    pulses_per_m: 1.0,
                    travel_pulses: (-max, max),
                    speed_pulses_per_s: FREE_AXIS_SPEED_PPS,
                })
            })
            .collect();
        ShotController {
            model,
            version: version.into(),
            input: LineSplitter::new(MAX_LINE),
            origins: vec![0; axes],
            pending: vec![None; axes],
            free,
            last_now: Duration::ZERO,
            last_accepted: true,
            speed: None,
            faults: ShotFaults::default(),
        }
    }

    /// The model it behaves as.
    pub fn model(&self) -> ShotModel {
        self.model
    }

    /// The faults in effect.
    pub fn faults(&self) -> &ShotFaults {
        &self.faults
    }

    /// Change the faults (at start or at run time).
    pub fn set_faults(&mut self, faults: ShotFaults) {
        self.faults = faults;
    }

    /// The last accepted `D:` profile, if any.
    pub fn speed(&self) -> Option<SetSpeed> {
        self.speed
    }

    /// Position of the stage axis from the logical origin, pulses (what `Q:` reports).
    pub fn position_pulses(&self, stage: &Stage) -> i64 {
        stage.position_pulses() - self.origins[0]
    }

    /// Position of `axis` (from 1) from its logical origin, pulses, as `Q:`
    /// reports it (`None` for an axis the model lacks).
    pub fn axis_position_pulses(&self, axis: u8, stage: &Stage) -> Option<i64> {
        let i = usize::from(axis).checked_sub(1)?;
        let mechanical = if i == 0 {
            stage.position_pulses()
        } else {
            self.free.get(i - 1)?.position_pulses()
        };
        Some(mechanical - self.origins[i])
    }

    /// Bytes from the host at the controller's time `now`; commands `stage`;
    /// returns the reply bytes. `now` runs the axes without optics (the
    /// stage's own motion time is the plant's).
    pub fn receive(&mut self, bytes: &[u8], now: Duration, stage: &mut Stage) -> Vec<u8> {
        let dt = now.saturating_sub(self.last_now).as_secs_f64();
        self.last_now = self.last_now.max(now);
        for axis in &mut self.free {
            axis.advance(dt);
        }
        let mut out = Vec::new();
        if self.faults.silent {
            return out;
        }
        self.input.push(bytes);
        while let Some(event) = self.input.next_event() {
            let reply = match event {
                LineEvent::Line(line) if line.trim().is_empty() => continue,
                LineEvent::Line(line) => self.handle(line.trim(), stage),
                // Leading noise: the line itself follows.
                LineEvent::Garbage {
                    line_rejected: false,
                    ..
                } => continue,
                LineEvent::Garbage { .. } | LineEvent::Overlong { .. } => Reply::Ack(false),
            };
            if let Reply::Ack(ok) = reply {
                self.last_accepted = ok;
            }
            if let Some(junk) = &self.faults.garbage {
                out.extend_from_slice(junk);
            }
            match reply {
                Reply::Ack(ok) => out.extend_from_slice(if ok { b"OK\r\n" } else { b"NG\r\n" }),
                Reply::Status(s) => s.encode(&mut out),
                Reply::Ready(m) => QueryReady::encode_reply(m, &mut out),
                Reply::Version => {
                    out.extend_from_slice(self.version.as_bytes());
                    out.extend_from_slice(b"\r\n");
                }
            }
        }
        out
    }

    fn busy(&self, stage: &Stage) -> bool {
        stage.busy() || self.free.iter().any(Stage::busy)
    }

    fn motion(&self, stage: &Stage) -> Motion {
        if self.busy(stage) {
            Motion::Busy
        } else {
            Motion::Ready
        }
    }

    /// The axes (indices from 0) a selection addresses; `None` if the model lacks it.
    fn selected(&self, sel: AxisSel) -> Option<Vec<usize>> {
        let n = usize::from(self.model.axes());
        match sel {
            AxisSel::All => Some((0..n).collect()),
            AxisSel::One(a) if (1..=n).contains(&usize::from(a)) => Some(vec![usize::from(a) - 1]),
            AxisSel::One(_) => None,
        }
    }

    fn mechanical(&self, i: usize, stage: &Stage) -> i64 {
        if i == 0 {
            stage.position_pulses()
        } else {
            self.free[i - 1].position_pulses()
        }
    }

    fn stop_axes(&mut self, axes: &[usize], stage: &mut Stage) {
        for &i in axes {
            if i == 0 {
                stage.stop();
            } else {
                self.free[i - 1].stop();
            }
        }
    }

    fn handle(&mut self, line: &str, stage: &mut Stage) -> Reply {
        let prefix = line.get(..2).unwrap_or("");
        let ok = match prefix {
            "Q:" => {
                return match QueryStatus::decode(line) {
                    Ok(_) => Reply::Status(self.status(stage)),
                    Err(_) => Reply::Ack(false),
                };
            }
            "!:" => {
                return match QueryReady::decode(line) {
                    Ok(_) => Reply::Ready(self.motion(stage)),
                    Err(_) => Reply::Ack(false),
                };
            }
            "?:" => {
                return match QueryVersion::decode(line) {
                    Ok(_) => Reply::Version,
                    Err(_) => Reply::Ack(false),
                };
            }
            "L:" => match Stop::decode(line) {
                Ok(Stop::Emergency) => {
                    self.stop_axes(&self.selected(AxisSel::All).unwrap_or_default(), stage);
                    true
                }
                Ok(Stop::Axis(sel)) => match self.selected(sel) {
                    Some(axes) => {
                        self.stop_axes(&axes, stage);
                        true
                    }
                    None => false,
                },
                Err(_) => false,
            },
            _ if self.busy(stage) => false,
            "H:" => Home::decode(line).is_ok_and(|cmd| match self.selected(cmd.axis) {
                Some(axes) => self.home(&axes, stage),
                None => false,
            }),
            "R:" => SetOrigin::decode(line).is_ok_and(|cmd| match self.selected(cmd.axis) {
                Some(axes) => {
                    for i in axes {
                        self.origins[i] = self.mechanical(i, stage);
                        self.pending[i] = None;
                    }
                    true
                }
                None => false,
            }),
            "A:" => MoveAbsolute::decode(line)
                .is_ok_and(|cmd| self.set_targets(&cmd.target, false, stage)),
            "M:" => MoveRelative::decode(line)
                .is_ok_and(|cmd| self.set_targets(&cmd.target, true, stage)),
            "G:" => Go::decode(line).is_ok_and(|_| self.go(stage)),
            "D:" => SetSpeed::decode(line).is_ok_and(|cmd| {
                let ok = usize::from(cmd.axis) <= self.free.len() + 1
                    && cmd.min_pps >= 1
                    && cmd.min_pps <= cmd.max_pps
                    && cmd.max_pps <= MAX_SPEED_PPS
                    && cmd.accel_ms <= MAX_ACCEL_MS;
                if ok {
                    let pps = f64::from(cmd.max_pps);
                    if cmd.axis == STAGE_AXIS {
                        self.speed = Some(cmd);
                        stage.set_speed_pulses_per_s(pps);
                    } else {
                        self.free[usize::from(cmd.axis) - 2].set_speed_pulses_per_s(pps);
                    }
                }
                ok
            }),
            _ => false,
        };
        Reply::Ack(ok)
    }

    fn home(&mut self, axes: &[usize], stage: &mut Stage) -> bool {
        if axes.contains(&0) && stage.move_to(0).is_err() {
            return false;
        }
        for &i in axes {
            if i > 0 {
                // In travel: the free axes' travel is the model's range.
                let _ = self.free[i - 1].move_to(0);
            }
            self.origins[i] = 0;
            self.pending[i] = None;
        }
        true
    }

    /// Pending targets from an `A:`/`M:` target; all or nothing.
    fn set_targets(&mut self, target: &Pulses, relative: bool, stage: &Stage) -> bool {
        let requested: Vec<(usize, i64)> = match target {
            Pulses::One { axis, pulses } => match self.selected(AxisSel::One(*axis)) {
                Some(axes) => vec![(axes[0], *pulses)],
                None => return false,
            },
            Pulses::All(values) if values.len() == self.pending.len() => {
                values.iter().copied().enumerate().collect()
            }
            Pulses::All(_) => return false,
        };
        let max = self.model.max_pulses();
        let mut targets = Vec::with_capacity(requested.len());
        for (i, pulses) in requested {
            if pulses.abs() > max {
                return false;
            }
            let base = if relative {
                self.mechanical(i, stage)
            } else {
                self.origins[i]
            };
            let t = base + pulses;
            let (min, max_t) = if i == 0 {
                stage.spec().travel_pulses
            } else {
                (-max, max)
            };
            if !(min..=max_t).contains(&t) {
                return false;
            }
            targets.push((i, t));
        }
        for (i, t) in targets {
            self.pending[i] = Some(t);
        }
        true
    }

    fn go(&mut self, stage: &mut Stage) -> bool {
        if self.pending.iter().all(Option::is_none) {
            return false;
        }
        for i in 0..self.pending.len() {
            if let Some(t) = self.pending[i].take() {
                // Checked when set: in travel.
                let _ = if i == 0 {
                    stage.move_to(t)
                } else {
                    self.free[i - 1].move_to(t)
                };
            }
        }
        true
    }

    fn status(&self, stage: &Stage) -> Status {
        Status {
            positions_pulses: (1..=self.model.axes())
                .map(|a| self.axis_position_pulses(a, stage).unwrap_or(0))
                .collect(),
            command: if self.last_accepted {
                CommandAck::Accepted
            } else {
                CommandAck::Error
            },
            limits: LimitAck::Normal,
            motion: self.motion(stage),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::stage::StageSpec;

    fn stage() -> Stage {
        Stage::new(StageSpec {
            pulses_per_m: 1e6,
            travel_pulses: (-10_000, 10_000),
            speed_pulses_per_s: 2000.0,
        })
    }

    fn send(c: &mut ShotController, s: &mut Stage, line: &str) -> String {
        let out = c.receive(format!("{line}\r\n").as_bytes(), Duration::ZERO, s);
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn absolute_move_takes_time_and_reports_busy_then_ready() {
        let (mut c, mut s) = (ShotController::default(), stage());
        assert_eq!(send(&mut c, &mut s, "A:1+P1000"), "OK\r\n");
        assert!(!s.busy(), "A: alone does not move");
        assert_eq!(send(&mut c, &mut s, "G:"), "OK\r\n");
        assert_eq!(send(&mut c, &mut s, "!:"), "B\r\n");
        assert_eq!(send(&mut c, &mut s, "A:1+P0"), "NG\r\n", "busy");
        s.advance(0.25);
        assert_eq!(
            send(&mut c, &mut s, "Q:"),
            "       500,         0,X,K,B\r\n"
        );
        s.advance(0.25);
        assert_eq!(send(&mut c, &mut s, "!:"), "R\r\n");
        assert_eq!(
            send(&mut c, &mut s, "Q:"),
            "      1000,         0,X,K,R\r\n"
        );
        assert_eq!(send(&mut c, &mut s, "G:"), "NG\r\n", "no pending move");
    }

    #[test]
    fn logical_origin_relative_moves_and_home() {
        let (mut c, mut s) = (ShotController::default(), stage());
        send(&mut c, &mut s, "A:1-P2000");
        send(&mut c, &mut s, "G:");
        s.advance(2.0);
        assert_eq!(send(&mut c, &mut s, "R:1"), "OK\r\n");
        assert_eq!(s.position_pulses(), -2000, "R: does not move the stage");
        assert_eq!(
            send(&mut c, &mut s, "Q:"),
            "         0,         0,K,K,R\r\n"
        );
        assert_eq!(send(&mut c, &mut s, "M:1+P500"), "OK\r\n");
        send(&mut c, &mut s, "G:");
        s.advance(1.0);
        assert_eq!(s.position_pulses(), -1500);
        assert_eq!(
            send(&mut c, &mut s, "Q:"),
            "       500,         0,K,K,R\r\n"
        );
        // Absolute targets are logical: A:1+P0 goes back to the R: point.
        send(&mut c, &mut s, "A:1+P0");
        send(&mut c, &mut s, "G:");
        s.advance(1.0);
        assert_eq!(s.position_pulses(), -2000);
        assert_eq!(send(&mut c, &mut s, "H:1"), "OK\r\n");
        s.advance(2.0);
        assert_eq!(s.position_pulses(), 0);
        assert_eq!(
            send(&mut c, &mut s, "Q:"),
            "         0,         0,K,K,R\r\n"
        );
    }

    #[test]
    fn out_of_travel_missing_axes_and_malformed_lines_are_ng() {
        let (mut c, mut s) = (ShotController::default(), stage());
        assert_eq!(send(&mut c, &mut s, "A:1+P10001"), "NG\r\n");
        assert_eq!(send(&mut c, &mut s, "M:1-P10001"), "NG\r\n");
        assert_eq!(send(&mut c, &mut s, "G:"), "NG\r\n");
        for bad in [
            // A SHOT-702 has two axes.
            "A:3+P1",
            "H:3",
            "L:4",
            "A:W+P1",
            "A:W+P1+P2+P3",
            // ±268 435 455 pulses at most.
            "A:2+P268435456",
            "M:W+P0-P268435456",
            "A:1P10",
            "X:",
            "Q:1",
            "?:X",
            "D:1S10F5R1",
        ] {
            assert_eq!(send(&mut c, &mut s, bad), "NG\r\n", "{bad}");
        }
        assert_eq!(
            c.receive(b"A:\x011+P1\r\n", Duration::ZERO, &mut s),
            b"NG\r\n"
        );
        assert_eq!(send(&mut c, &mut s, "D:1S100F1000R200"), "OK\r\n");
        assert_eq!(c.speed().unwrap().max_pps, 1000);
        assert_eq!(send(&mut c, &mut s, "?:V"), "V1.00\r\n");
        assert!(!s.busy());
    }

    #[test]
    fn both_axis_moves_drive_axis_two_too() {
        // The `W` form Sigma Koki's software sends: axis 1 is the stage,
        // axis 2 a motor with nothing on it, moving in the controller's time.
        let (mut c, mut s) = (ShotController::default(), stage());
        assert_eq!(send(&mut c, &mut s, "A:W+P1000-P400"), "OK\r\n");
        assert_eq!(send(&mut c, &mut s, "G:"), "OK\r\n");
        let at = |c: &mut ShotController, s: &mut Stage, t: f64, line: &str| {
            let out = c.receive(
                format!("{line}\r\n").as_bytes(),
                Duration::from_secs_f64(t),
                s,
            );
            String::from_utf8(out).unwrap()
        };
        s.advance(0.1);
        assert_eq!(
            at(&mut c, &mut s, 0.1, "Q:"),
            "       200,-      200,K,K,B\r\n"
        );
        s.advance(0.4);
        // Axis 2 is done (400 pulses at 2000 pps), the stage is not.
        assert_eq!(
            at(&mut c, &mut s, 0.5, "Q:"),
            "      1000,-      400,K,K,R\r\n"
        );
        assert_eq!(at(&mut c, &mut s, 0.5, "M:W+P0+P100"), "OK\r\n");
        assert_eq!(at(&mut c, &mut s, 0.5, "G:"), "OK\r\n");
        assert_eq!(at(&mut c, &mut s, 0.5, "!:"), "B\r\n");
        assert_eq!(
            at(&mut c, &mut s, 1.0, "Q:"),
            "      1000,-      300,K,K,R\r\n"
        );
        // One-axis commands to axis 2 work as on a real controller.
        assert_eq!(at(&mut c, &mut s, 1.0, "R:2"), "OK\r\n");
        assert_eq!(
            at(&mut c, &mut s, 1.0, "Q:"),
            "      1000,         0,K,K,R\r\n"
        );
        assert_eq!(at(&mut c, &mut s, 1.0, "A:2+P50"), "OK\r\n");
        assert_eq!(at(&mut c, &mut s, 1.0, "G:"), "OK\r\n");
        assert_eq!(at(&mut c, &mut s, 1.0, "L:2"), "OK\r\n");
        assert_eq!(
            at(&mut c, &mut s, 2.0, "Q:"),
            "      1000,         0,K,K,R\r\n"
        );
        assert_eq!(at(&mut c, &mut s, 2.0, "H:W"), "OK\r\n");
        s.advance(1.0);
        assert_eq!(
            at(&mut c, &mut s, 3.0, "Q:"),
            "         0,         0,K,K,R\r\n"
        );
        assert_eq!(s.position_pulses(), 0);
    }

    #[test]
    fn the_pulse_range_is_the_models() {
        // ±268 435 455 on a SHOT-702; the 9-digit field on a SHOT-302GS.
        for (model, reply) in [
            (ShotModel::Shot702, "NG\r\n"),
            (ShotModel::Shot302Gs, "OK\r\n"),
        ] {
            let (mut c, mut s) = (ShotController::with_model(model, "V1"), stage());
            assert_eq!(send(&mut c, &mut s, "A:2+P268435456"), reply, "{model}");
            assert_eq!(send(&mut c, &mut s, "A:2-P268435455"), "OK\r\n", "{model}");
        }
        let (mut c, mut s) = (
            ShotController::with_model(ShotModel::Shot304Gs, "V1"),
            stage(),
        );
        assert_eq!(send(&mut c, &mut s, "A:W+P1+P2+P3+P4"), "OK\r\n");
        assert_eq!(send(&mut c, &mut s, "A:W+P1+P2"), "NG\r\n");
        assert_eq!(
            send(&mut c, &mut s, "Q:"),
            "         0,         0,         0,         0,X,K,R\r\n"
        );
    }

    #[test]
    fn stop_holds_the_stage_where_it_is() {
        for stop in ["L:1", "L:W", "L:E"] {
            let (mut c, mut s) = (ShotController::default(), stage());
            send(&mut c, &mut s, "A:1+P4000");
            send(&mut c, &mut s, "G:");
            s.advance(0.5);
            assert_eq!(send(&mut c, &mut s, stop), "OK\r\n");
            s.advance(1.0);
            assert_eq!(s.position_pulses(), 1000, "{stop}");
            assert_eq!(send(&mut c, &mut s, "!:"), "R\r\n");
        }
    }

    #[test]
    fn faults_silence_and_garble() {
        let (mut c, mut s) = (ShotController::default(), stage());
        c.set_faults(ShotFaults {
            silent: true,
            ..ShotFaults::default()
        });
        assert_eq!(send(&mut c, &mut s, "A:1+P10"), "");
        assert_eq!(send(&mut c, &mut s, "G:"), "");
        assert!(!s.busy(), "swallowed, not executed");
        c.set_faults(ShotFaults {
            garbage: Some(vec![0x00, 0xFE]),
            ..ShotFaults::default()
        });
        assert_eq!(
            c.receive(b"!:\r\n", Duration::ZERO, &mut s),
            b"\x00\xFER\r\n"
        );
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(256))]

            #[test]
            fn every_line_gets_one_reply_and_nothing_panics(
                lines in proptest::collection::vec("[A-Z!?:+0-9PSFRWE-]{0,12}", 0..20),
                noise in proptest::collection::vec(any::<u8>(), 0..64),
            ) {
                let (mut c, mut s) = (ShotController::default(), stage());
                c.receive(&noise, Duration::ZERO, &mut s);
                c.receive(b"\r\n", Duration::ZERO, &mut s);
                let mut wire = Vec::new();
                let mut expected = 0;
                for l in &lines {
                    wire.extend_from_slice(l.as_bytes());
                    wire.extend_from_slice(b"\r\n");
                    expected += usize::from(!l.trim().is_empty());
                }
                let out = c.receive(&wire, Duration::ZERO, &mut s);
                let replies = out.windows(2).filter(|w| w == b"\r\n").count();
                prop_assert_eq!(replies, expected);
                let (min, max) = s.spec().travel_pulses;
                s.advance(100.0);
                prop_assert!((min..=max).contains(&s.position_pulses()));
            }
        }
    }
}
