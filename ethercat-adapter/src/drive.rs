//! The drive as the plant side's [`Hardware`]: each sync instant is one bus cycle (one
//! frame): the controlword and target torque of the command in effect go out, the
//! statusword and position come back and are the sample. With [`Frames::Two`] the loop's
//! command goes out the moment it comes, in a second frame of the same period. Bus faults
//! and drive faults are counted and flagged on the samples; the CiA 402 state machine
//! follows the loop's command.

use plant_emulator::adapter::{Hardware, SampleStatus};

use crate::bus::{Cyclic, Exchange};
use crate::cia402::{self, DriveState, SafeAction};
use crate::pdo::{Inputs, Layout, Outputs};
use crate::scaling::Scaling;
use crate::stats::CycleTimes;

/// Modes of operation: cyclic synchronous torque.
pub const MODE_CST: i8 = 10;

/// Something for the log, off the cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveEvent {
    /// The drive changed state.
    State {
        /// From.
        from: DriveState,
        /// To.
        to: DriveState,
        /// Its error code 0x603F at the time.
        error_code: u16,
    },
    /// The bus went bad (the first bad cycle of a run, and each change of what is wrong in
    /// it: a lost frame and then wrong working counters are two).
    BusFault(Exchange),
    /// Good frames again after this many bad ones.
    BusBack(u64),
    /// Each cycle's timing.
    Cycle(CycleTimes),
}

/// Frames per bus cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frames {
    /// One: the loop's command goes out with the next cycle's frame.
    One,
    /// Two: the inputs at the sync instant, then the loop's command as soon as it is
    /// written, up to the last instant whose frame is back before the next sync instant.
    /// On DC SYNC0 the drive applies it at the next pulse, a period sooner than one frame.
    Two,
}

/// Counters of the bus.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusCounters {
    /// Cycles exchanged.
    pub cycles: u64,
    /// Frames lost (not back within the reply timeout, or not sent: link down).
    pub lost_frames: u64,
    /// Frames back with the wrong working counter.
    pub wrong_wkc: u64,
    /// Cycles in which a SubDevice was not in Op.
    pub not_op: u64,
    /// Requests to return to Op.
    pub op_requests: u64,
    /// Second frames (commands sent in their own period), and of them those lost.
    pub command_frames: u64,
    /// See `command_frames`.
    pub command_frames_lost: u64,
}

/// The axis's drive on the bus.
pub struct EthercatDrive<E: FnMut(DriveEvent)> {
    bus: Cyclic,
    position: u16,
    layout: Layout,
    scaling: Scaling,
    safe: SafeAction,
    /// The loop's command: Enabled (with its force) or safe.
    want_enabled: bool,
    /// Cycles the loop has been asking for the drive, and whether it was in Fault then.
    enabled_cycles: u64,
    fault_at_enable: bool,
    /// A fault came while the loop drove the drive: its error code, reported on every sample
    /// and not reset until the loop's command goes safe (the loop faults on it, the operator
    /// resets the loop). Without the latch the fault reset would follow at once, and a loop
    /// that missed those few samples (a host stall) would drive on never knowing.
    latched_fault: Option<u16>,
    force_n: f64,
    last_cw: u16,
    inputs: Inputs,
    state: DriveState,
    position_m: f64,
    bad_run: u64,
    /// What the last bad cycle of the run saw.
    last_bad: Option<Exchange>,
    status: SampleStatus,
    /// Bus counters.
    pub counters: BusCounters,
    last_cycle_ns: u64,
    frames: Frames,
    period_ns: u64,
    /// The last sync instant, and the deadline for its second frame.
    sync_ns: u64,
    command_until_ns: u64,
    /// Sync instant → the last second frame back, ns, for the next cycle's times.
    command_out_ns: Option<u64>,
    on_event: E,
}

/// Cycles the drive has to leave Fault after the loop asked for it (fault reset).
const RESET_WINDOW: u64 = 20;

/// Cycles between two requests to return to Op.
const OP_REQUEST_EVERY: u64 = 50;

impl<E: FnMut(DriveEvent)> EthercatDrive<E> {
    /// The drive at `position` on a bus in Op, cycling every `period_ns` with `frames`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        bus: Cyclic,
        position: u16,
        layout: Layout,
        scaling: Scaling,
        safe: SafeAction,
        frames: Frames,
        period_ns: u64,
        on_event: E,
    ) -> Self {
        Self {
            bus,
            position,
            layout,
            scaling,
            safe,
            want_enabled: false,
            enabled_cycles: 0,
            fault_at_enable: false,
            latched_fault: None,
            force_n: 0.0,
            last_cw: 0,
            inputs: Inputs::default(),
            state: DriveState::NotReady,
            position_m: 0.0,
            bad_run: 0,
            last_bad: None,
            status: SampleStatus::default(),
            counters: BusCounters::default(),
            last_cycle_ns: 0,
            frames,
            period_ns,
            sync_ns: 0,
            command_until_ns: 0,
            command_out_ns: None,
            on_event,
        }
    }

    /// Whether the samples report the drive's fault: while the loop drives it, except for
    /// the reset window after the loop was enabled on a drive still in Fault (the operator
    /// reset the loop; this enable is the drive's fault reset). A fault that stays past the
    /// window, or comes while driving, faults the loop. While the loop is safe there is
    /// nothing to report to (it faulted with the code already, or the operator reset it).
    fn reports_fault(&self, state: DriveState) -> bool {
        let faulted = matches!(state, DriveState::Fault | DriveState::FaultReaction);
        faulted
            && self.want_enabled
            && !(self.fault_at_enable && self.enabled_cycles <= RESET_WINDOW)
    }

    fn outputs(&self) -> Outputs {
        let enabled = self.want_enabled && self.state == DriveState::OperationEnabled;
        Outputs {
            controlword: cia402::controlword(
                self.state,
                self.want_enabled && self.latched_fault.is_none(),
                self.safe,
                self.last_cw,
            ),
            target_torque: if enabled {
                self.scaling.torque_permille(self.force_n)
            } else {
                0
            },
            mode: MODE_CST,
        }
    }

    /// One bus cycle.
    fn cycle(&mut self) {
        let start = servo_rt::now_ns();
        let mut times = CycleTimes {
            cycle_ns: if self.last_cycle_ns == 0 {
                0
            } else {
                start - self.last_cycle_ns
            },
            round_trip_ns: None,
            after_sync0_ns: None,
            command_out_ns: self.command_out_ns.take(),
        };
        self.last_cycle_ns = start;
        if self.want_enabled {
            if self.enabled_cycles == 0 {
                self.fault_at_enable = self.state == DriveState::Fault;
            }
            self.enabled_cycles += 1;
        } else {
            self.enabled_cycles = 0;
            self.latched_fault = None;
        }
        let out = self.outputs();
        let layout = self.layout;
        let mut inputs = self.inputs;
        let result = self.bus.exchange(
            self.position,
            |buf| layout.write_outputs(&out, buf),
            |buf| inputs = layout.inputs(buf),
        );
        self.counters.cycles += 1;
        match result {
            Exchange::Ok => {
                times.round_trip_ns = Some(servo_rt::now_ns() - start);
                times.after_sync0_ns = self.bus.frame_after_sync0_ns();
                self.last_cw = out.controlword;
                self.inputs = inputs;
                if self.bad_run > 0 {
                    (self.on_event)(DriveEvent::BusBack(self.bad_run));
                    self.bad_run = 0;
                    self.last_bad = None;
                }
                let state = DriveState::of(inputs.statusword);
                if state != self.state {
                    (self.on_event)(DriveEvent::State {
                        from: self.state,
                        to: state,
                        error_code: inputs.error_code,
                    });
                    self.state = state;
                }
                self.position_m = self.scaling.position_m(inputs.position);
                if self.latched_fault.is_none() && self.reports_fault(state) {
                    self.latched_fault = Some(inputs.error_code);
                }
                self.status = match self.latched_fault {
                    Some(code) => SampleStatus::drive_fault(code),
                    None => SampleStatus::default(),
                };
            }
            bad => {
                match bad {
                    Exchange::Lost => self.counters.lost_frames += 1,
                    Exchange::WrongWkc(_) => self.counters.wrong_wkc += 1,
                    _ => self.counters.not_op += 1,
                }
                let kind = std::mem::discriminant(&bad);
                if self.last_bad.map(|b| std::mem::discriminant(&b)) != Some(kind) {
                    (self.on_event)(DriveEvent::BusFault(bad));
                }
                self.last_bad = Some(bad);
                self.bad_run += 1;
                if matches!(bad, Exchange::NotOp(_)) && self.bad_run % OP_REQUEST_EVERY == 1 {
                    self.counters.op_requests += 1;
                    self.bus.request_op();
                }
                // The position is the last one the bus brought; the sample says it is not fresh.
                self.status = SampleStatus::bus_fault();
            }
        }
        (self.on_event)(DriveEvent::Cycle(times));
    }

    /// The second frame: the command just written goes out now if its frame can be back
    /// before the next sync instant; else with the next cycle's frame. The controlword is
    /// the cycle's (the state machine steps once a cycle: a second word could undo its
    /// fault-reset edge), the torque the new command's.
    fn send_command(&mut self) {
        if self.frames == Frames::One || servo_rt::now_ns() >= self.command_until_ns {
            return;
        }
        servo_rt::alloc::count_this_thread(true);
        let out = Outputs {
            controlword: self.last_cw,
            ..self.outputs()
        };
        let layout = self.layout;
        let r = self
            .bus
            .exchange(self.position, |buf| layout.write_outputs(&out, buf), |_| {});
        self.counters.command_frames += 1;
        if r == Exchange::Ok {
            self.command_out_ns = Some(servo_rt::now_ns() - self.sync_ns);
        } else {
            // The next cycle's frame carries the command again, and judges the bus.
            self.counters.command_frames_lost += 1;
        }
        servo_rt::alloc::count_this_thread(false);
    }
}

impl<E: FnMut(DriveEvent)> Hardware for EthercatDrive<E> {
    fn latch_m(&mut self, t_ns: u64) -> f64 {
        // The bus cycle's allocations are counted (there must be none after bring-up).
        servo_rt::alloc::count_this_thread(true);
        self.cycle();
        servo_rt::alloc::count_this_thread(false);
        self.sync_ns = t_ns;
        self.command_until_ns = t_ns + self.period_ns - self.bus.reply_timeout_ns();
        self.position_m
    }

    fn drive(&mut self, force_n: f64, _at_ns: u64) {
        self.want_enabled = true;
        self.force_n = force_n;
        self.send_command();
    }

    fn drive_safe(&mut self, _force_n: f64, _at_ns: u64) {
        self.want_enabled = false;
        self.force_n = 0.0;
        self.send_command();
    }

    fn takes_commands_until_ns(&self) -> Option<u64> {
        (self.frames == Frames::Two).then_some(self.command_until_ns)
    }

    fn status(&self) -> SampleStatus {
        self.status
    }

    fn first_sync_ns(&mut self, now_ns: u64) -> u64 {
        // With SYNC0 the cycle starts on its edges: the frame then finds the inputs the
        // drive latched at the pulse, and its outputs are there for the next one.
        self.bus.sync0().map_or(now_ns, |s| s.next_edge_ns(now_ns))
    }
}
