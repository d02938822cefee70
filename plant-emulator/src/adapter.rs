//! The plant side of the I/O boundary: what any plant process (this emulator or a hardware
//! adapter) does on the services of an axis. The contract is written down in
//! `deploy/PLANT_CONTRACT.md`; this module is its one implementation, generic over the
//! [`Hardware`] it drives, so the emulator's own code (the model, noise, faults) sits behind
//! the same boundary a real amplifier and encoder would.
//!
//! In realtime the plant owns the clock, as an encoder latched by a sync signal does: at each
//! sync instant t_k of its own absolute-time timer it latches sample k and publishes it,
//! stamped t_k, and never waits for the controller. The command of cycle k takes effect
//! when it is written (its stamp), d_k after t_k; until then the force in effect stays. A
//! command that misses its whole period takes effect one period late and is counted late.
//! In lockstep (tests, replays) the plant instead waits for the command of each sample, so a
//! run is a pure function of its inputs.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use ipc_types::services::{self, CommandReader};
use ipc_types::{ActuatorCommand, AxisPorts, EncoderSample, command_flags, encoder_flags};
use servo_rt::{now_ns, sleep_for, sleep_until};

/// The physical side: an encoder latched at each sync instant and an actuator driven
/// between them.
pub trait Hardware {
    /// Ends the period that began at the previous latch (the physics up to `t_ns`) and
    /// latches the position at the sync instant `t_ns`, m.
    fn latch_m(&mut self, t_ns: u64) -> f64;
    /// Drives `force_n` from `at_ns` on (inside the current period).
    fn drive(&mut self, force_n: f64, at_ns: u64);
    /// The safe input from `at_ns` on: the daemon's safe command `force_n`, or no command at
    /// all (0). A stage with a brake engages it instead.
    fn drive_safe(&mut self, force_n: f64, at_ns: u64) {
        self.drive(force_n, at_ns);
    }
    /// What the I/O reports beside the position of the last latch (a drive's fault, a
    /// fieldbus that did not bring the sample): added to the sample's flags.
    fn status(&self) -> SampleStatus {
        SampleStatus::default()
    }
    /// The first sync instant at or after `now_ns` when the plant's own timer paces the
    /// cycles: now, or the next edge of a clock the hardware runs on (a DC SYNC0), which
    /// the instants then follow, a whole number of periods apart.
    fn first_sync_ns(&mut self, now_ns: u64) -> u64 {
        now_ns
    }
    /// Until when in the period of the last latch the hardware takes the loop's command the
    /// moment it is written (it can send it at once: a second frame in the period), or
    /// `None`: the command goes out when the period closes, with the next latch.
    fn takes_commands_until_ns(&self) -> Option<u64> {
        None
    }
}

/// What a [`Hardware`] reports with a sample: [`encoder_flags`] bits and, with
/// `DRIVE_FAULT`, the drive's error code.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SampleStatus {
    /// [`encoder_flags`] bits.
    pub flags: u32,
    /// The drive's error code.
    pub fault_code: u32,
}

impl SampleStatus {
    /// A drive fault with its error code.
    pub fn drive_fault(code: u16) -> Self {
        Self {
            flags: encoder_flags::DRIVE_FAULT,
            fault_code: u32::from(code),
        }
    }

    /// The bus did not bring the sample.
    pub fn bus_fault() -> Self {
        Self {
            flags: encoder_flags::BUS_FAULT,
            fault_code: 0,
        }
    }
}

/// What to do with a sample about to be published (fault injection; a hardware adapter
/// publishes every sample as it is).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Publish {
    /// Publish it.
    Now(EncoderSample),
    /// Do not publish it.
    Drop,
    /// Publish it after this many µs.
    Late(EncoderSample, u64),
    /// Hang (publish nothing, read nothing) for this many µs, then publish it.
    Freeze(EncoderSample, u64),
}

/// Turns each sample into a [`Publish`] decision.
pub trait SampleFilter {
    /// The decision for `sample`.
    fn filter(&mut self, sample: EncoderSample) -> Publish;
}

/// Publishes every sample unchanged.
pub struct PassThrough;

impl SampleFilter for PassThrough {
    fn filter(&mut self, sample: EncoderSample) -> Publish {
        Publish::Now(sample)
    }
}

/// Who paces the cycles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// The plant's own absolute-time timer (hardware's behaviour).
    Own,
    /// Each sample waits for the command of the one before (bit-identical runs).
    Lockstep {
        /// Busy-poll for the command this long, ns ...
        spin_ns: u64,
        /// ... then sleep this long between polls, ns.
        sleep_ns: u64,
    },
}

/// Timing of the adapter.
#[derive(Debug, Clone, Copy)]
pub struct Timing {
    /// The plant's period, ns.
    pub period_ns: u64,
    /// Periods without a new command before the plant gets its safe input (zero force).
    pub command_timeout_cycles: u64,
    /// Who paces the cycles.
    pub pace: Pace,
}

/// Longest lateness of the plant process itself that is integrated as time the stage lived
/// through (a sync instant latched but published late). Past it the stage's time is taken as
/// paused, and counted: an emulated stage lives inside the host, and a host that stops for
/// milliseconds (this VM does, on both cores at once) stops its world too; on hardware the
/// latch never stalls.
pub const MAX_CATCH_UP_NS: u64 = 1_000_000;

/// Counters of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Samples published.
    pub samples: u64,
    /// Commands applied.
    pub commands: u64,
    /// Commands that took effect after the period of their sample.
    pub late_commands: u64,
    /// Periods on the safe input because no command came.
    pub zero_force_periods: u64,
    /// Times the command stream stopped (entries into zero force).
    pub command_losses: u64,
    /// Sync instants the plant process itself woke too late to publish (it latched them,
    /// the stage moved on).
    pub unpublished: u64,
    /// Stalls of the plant process longer than [`MAX_CATCH_UP_NS`] (time taken as paused).
    pub paused: u64,
}

/// Something for the operator's log (the adapter itself never logs).
#[derive(Debug, Clone)]
pub enum Event {
    /// No command for the current cycle within the timeout: zero force from here.
    CommandsLost {
        /// The cycle that got no command.
        cycle: u64,
    },
    /// Commands arrive again.
    CommandsResumed {
        /// The first cycle that got one.
        cycle: u64,
    },
    /// The command channel went away with its daemon (or never was) and is looked for again.
    Reconnecting,
}

/// The command side of the contract, for both paces: which command takes effect in which
/// period, lateness, the timeout to the safe input. Pure: time comes in as arguments.
#[derive(Debug, Clone)]
pub struct Commands {
    timeout_periods: u64,
    /// The newest command read and not yet in effect (written after its period's end).
    pending: Option<ActuatorCommand>,
    /// (cycle, stamp) of the newest command taken, to tell a new one from a re-read.
    last: Option<(u64, u64)>,
    /// Periods since a command last took effect.
    idle: u64,
    /// On the safe input for want of commands.
    lost: bool,
    /// A command took effect in the open period before it closed ([`Commands::take_now`]).
    taken: bool,
    /// The force in effect, as the samples report it.
    pub applied_n: f64,
    /// Counters.
    pub counters: Counters,
}

impl Commands {
    /// No command yet: the plant starts on its safe input.
    pub fn new(timeout_periods: u64) -> Self {
        Self {
            timeout_periods,
            pending: None,
            last: None,
            idle: 0,
            lost: true,
            taken: false,
            applied_n: 0.0,
            counters: Counters::default(),
        }
    }

    /// Takes the newest command on the channel if it is one not seen yet.
    pub fn offer(&mut self, newest: Option<ActuatorCommand>) {
        let Some(c) = newest else { return };
        if self.last != Some((c.cycle, c.timestamp_ns)) {
            self.last = Some((c.cycle, c.timestamp_ns));
            self.pending = Some(c);
        }
    }

    /// Closes period `cycle`, [start_ns, end_ns): the pending command takes effect in it if
    /// it was written before `end_ns`, at its stamp (at `start_ns` if it was written
    /// earlier: late); without one for the timeout, the safe input. Drives `hw`; does not
    /// latch.
    pub fn close<H: Hardware>(
        &mut self,
        hw: &mut H,
        cycle: u64,
        start_ns: u64,
        end_ns: u64,
        on_event: &mut impl FnMut(Event),
    ) {
        let taken = std::mem::take(&mut self.taken);
        match self.pending {
            Some(c) if c.timestamp_ns < end_ns => {
                self.pending = None;
                self.take(hw, c, cycle, start_ns, on_event);
            }
            _ if taken => {}
            _ => self.starve(hw, cycle, start_ns, on_event),
        }
    }

    /// The pending command takes effect now, inside the open period `cycle` that began at
    /// `start_ns` (for hardware that sends it at once); true once it is the period's own
    /// command (of `cycle` or a later one), not a late one of a period before.
    pub fn take_now<H: Hardware>(
        &mut self,
        hw: &mut H,
        cycle: u64,
        start_ns: u64,
        on_event: &mut impl FnMut(Event),
    ) -> bool {
        let Some(c) = self.pending.take() else {
            return false;
        };
        self.take(hw, c, cycle, start_ns, on_event);
        self.taken = true;
        c.cycle >= cycle
    }

    fn take<H: Hardware>(
        &mut self,
        hw: &mut H,
        c: ActuatorCommand,
        cycle: u64,
        start_ns: u64,
        on_event: &mut impl FnMut(Event),
    ) {
        if self.lost {
            self.lost = false;
            on_event(Event::CommandsResumed { cycle });
        }
        // A non-finite command never reaches the actuator.
        let f = if c.force_n.is_finite() {
            c.force_n
        } else {
            0.0
        };
        let at = c.timestamp_ns.max(start_ns);
        if c.flags & command_flags::SAFE != 0 {
            hw.drive_safe(f, at);
        } else {
            hw.drive(f, at);
        }
        self.applied_n = f;
        self.idle = 0;
        self.counters.commands += 1;
        if c.cycle < cycle {
            self.counters.late_commands += 1;
        }
    }

    fn starve<H: Hardware>(
        &mut self,
        hw: &mut H,
        cycle: u64,
        start_ns: u64,
        on_event: &mut impl FnMut(Event),
    ) {
        self.idle += 1;
        if self.idle > self.timeout_periods {
            self.lose(hw, cycle, start_ns, on_event);
        } else if self.lost {
            self.counters.zero_force_periods += 1;
        }
    }

    /// No command within the timeout: the safe input (zero force, or the brake) from
    /// `start_ns`, for period `cycle` and on until a command comes.
    pub fn lose<H: Hardware>(
        &mut self,
        hw: &mut H,
        cycle: u64,
        start_ns: u64,
        on_event: &mut impl FnMut(Event),
    ) {
        self.counters.zero_force_periods += 1;
        if !self.lost {
            self.lost = true;
            self.counters.command_losses += 1;
            on_event(Event::CommandsLost { cycle });
            hw.drive_safe(0.0, start_ns);
            self.applied_n = 0.0;
        }
    }

    /// On the safe input for want of commands.
    pub fn lost(&self) -> bool {
        self.lost
    }

    /// The flags of the next sample.
    pub fn sample_flags(&self) -> u32 {
        if self.lost {
            encoder_flags::NO_COMMAND
        } else {
            0
        }
    }
}

/// How long the daemon has been silent, in this process's own time: a pause of the plant
/// process (longer than [`MAX_CATCH_UP_NS`] between two looks, as a stall of the whole host
/// is) is not silence of the daemon, which was stalled with it. Pure: time comes in as
/// arguments.
#[derive(Debug, Clone, Copy)]
pub struct Silence {
    since_ns: u64,
    last_look_ns: u64,
}

impl Silence {
    /// Heard from the daemon at `now_ns`.
    pub fn heard(now_ns: u64) -> Self {
        Self {
            since_ns: now_ns,
            last_look_ns: now_ns,
        }
    }

    /// A look at `now_ns` that found nothing new: how long the daemon has been silent, ns.
    pub fn look(&mut self, now_ns: u64) -> u64 {
        let gap = now_ns.saturating_sub(self.last_look_ns);
        if gap > MAX_CATCH_UP_NS {
            self.since_ns += gap;
        }
        self.last_look_ns = now_ns;
        now_ns.saturating_sub(self.since_ns)
    }
}

/// The command channel as the plant side keeps it: a daemon that has stopped commanding for
/// the timeout is gone, so its reader is closed (its blackboard can then go away, and a new
/// daemon creates a fresh one) and the channel is looked for again every 10 ms. The dead
/// daemon's resources are removed off the cycle, by [`EventThread`] on
/// [`Event::Reconnecting`]: else the link could open the dead daemon's channel again.
pub struct CommandLink<'a> {
    ports: &'a AxisPorts<'a>,
    reader: Option<CommandReader>,
    give_up_ns: u64,
    last_cycle: u64,
    silence: Silence,
    last_try_ns: u64,
}

impl<'a> CommandLink<'a> {
    /// Opens the channel if the daemon has created it (else it is looked for later).
    pub fn open(ports: &'a AxisPorts<'a>, give_up: Duration) -> Result<Self, services::IpcError> {
        let now = now_ns();
        Ok(Self {
            reader: ports.command().reader()?,
            ports,
            give_up_ns: give_up.as_nanos() as u64,
            last_cycle: u64::MAX,
            silence: Silence::heard(now),
            last_try_ns: now,
        })
    }

    /// The newest command, if a daemon is there; fails only if the channel cannot be opened
    /// for a reason other than its absence.
    pub fn newest(
        &mut self,
        on_event: &mut impl FnMut(Event),
    ) -> Result<Option<ActuatorCommand>, services::IpcError> {
        let now = now_ns();
        if let Some(r) = &self.reader {
            let c = r.read();
            if c.cycle != self.last_cycle {
                self.last_cycle = c.cycle;
                self.silence = Silence::heard(now);
            } else if self.silence.look(now) > self.give_up_ns {
                self.reader = None;
                self.last_try_ns = now;
                on_event(Event::Reconnecting);
            }
        }
        if self.reader.is_none() && now - self.last_try_ns >= 10_000_000 {
            self.last_try_ns = now;
            self.reader = self.ports.command().reader()?;
            self.silence = Silence::heard(now);
        }
        Ok(self.reader.as_ref().map(|r| r.read()))
    }
}

/// Takes the events of [`run`] off the cycle: a thread (spawn it before the cycle's thread
/// turns real-time, so that it does not inherit that) that hands each to `handle` and, on
/// [`Event::Reconnecting`], removes the resources of dead processes (a dead-node scan takes
/// tens of ms, which the cycle must never spend).
pub struct EventThread {
    queue: std::sync::Arc<crossbeam_queue::ArrayQueue<Event>>,
    thread: std::thread::JoinHandle<()>,
}

impl EventThread {
    /// Starts the thread; it ends once `stop` is set and the queue is empty.
    pub fn spawn(
        stop: &'static AtomicBool,
        mut handle: impl FnMut(&Event) + Send + 'static,
    ) -> Self {
        let queue = std::sync::Arc::new(crossbeam_queue::ArrayQueue::new(64));
        let q = std::sync::Arc::clone(&queue);
        let thread = std::thread::spawn(move || {
            loop {
                let done = stop.load(Ordering::Relaxed);
                while let Some(ev) = q.pop() {
                    handle(&ev);
                    if matches!(ev, Event::Reconnecting) {
                        services::cleanup_and_count_alive("");
                    }
                }
                if done {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        Self { queue, thread }
    }

    /// Queues an event (from the cycle: no allocation, no lock; a full queue drops it).
    pub fn push(&self, ev: Event) {
        let _ = self.queue.push(ev);
    }

    /// Waits for the thread (after `stop` is set).
    pub fn join(self) {
        let _ = self.thread.join();
    }
}

/// Where the plant side's samples go: the encoder stream, and the event raised after each
/// sample, which a daemon waiting with `wake = "event"` blocks on.
pub struct SampleOut {
    encoder: Publisher<ipc::Service, EncoderSample, ()>,
    ready: Notifier<ipc::Service>,
}

impl SampleOut {
    /// The axis's one plant side: refused while another one is alive.
    pub fn open(ports: &AxisPorts<'_>) -> Result<Self, services::IpcError> {
        Ok(Self {
            encoder: ports.encoder().sole_publisher()?,
            ready: ports.encoder_ready().notifier()?,
        })
    }

    /// Publishes `s`, then wakes whoever waits for it; whether the sample went out.
    fn send(&self, s: EncoderSample) -> bool {
        let sent = self.encoder.send_copy(s).is_ok();
        // A listener that cannot be woken is a dead one: the sample is on the stream anyway.
        let _ = self.ready.notify();
        sent
    }
}

/// Runs the contract until `stop` is set (or the command channel fails).
pub fn run<H: Hardware, F: SampleFilter>(
    hw: &mut H,
    filter: &mut F,
    out: &SampleOut,
    link: &mut CommandLink<'_>,
    timing: Timing,
    stop: &AtomicBool,
    mut on_event: impl FnMut(Event),
) -> Result<Counters, services::IpcError> {
    let mut cmds = Commands::new(timing.command_timeout_cycles);
    match timing.pace {
        Pace::Own => run_own_clock(
            hw,
            filter,
            out,
            link,
            timing,
            stop,
            &mut cmds,
            &mut on_event,
        )?,
        Pace::Lockstep { spin_ns, sleep_ns } => run_lockstep(
            hw,
            filter,
            out,
            link,
            timing,
            (spin_ns, sleep_ns),
            stop,
            &mut cmds,
            &mut on_event,
        )?,
    }
    Ok(cmds.counters)
}

/// [`run`] with its events handed to `events`, then `stop` set and `events` joined, so
/// every event is handled before the caller reports the counters.
pub fn run_and_join<H: Hardware, F: SampleFilter>(
    hw: &mut H,
    filter: &mut F,
    out: &SampleOut,
    link: &mut CommandLink<'_>,
    timing: Timing,
    stop: &AtomicBool,
    events: EventThread,
) -> Result<Counters, services::IpcError> {
    let c = run(hw, filter, out, link, timing, stop, |ev| events.push(ev));
    stop.store(true, Ordering::Relaxed);
    events.join();
    c
}

/// A plant side's `[watchdog]`: when commands stop.
#[derive(Debug, Clone, Copy, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogSection {
    /// Periods of wall time without the command of the current cycle after which the stage
    /// gets the safe force (the emulator's zero, a drive's safe action).
    pub command_timeout_cycles: u64,
}

impl Default for WatchdogSection {
    fn default() -> Self {
        Self {
            command_timeout_cycles: 50,
        }
    }
}

/// A plant side's `[realtime]`: the scheduling of its cycle's thread (it stands in for
/// hardware, or drives it, so it may run at SCHED_FIFO too).
#[derive(Debug, Clone, Copy, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeSection {
    /// Core to pin to.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority 1-99 (none: SCHED_OTHER).
    pub priority: Option<u8>,
}

/// Makes the calling thread the cycle's thread (pinned, SCHED_FIFO as asked). A plant side
/// runs on without what is refused, with one warning: the daemon's watchdog judges it.
pub fn setup_realtime(rt: RealtimeSection) {
    let rt = servo_rt::thread::setup_current(servo_rt::RtRequest {
        cpu: rt.cpu,
        priority: rt.priority,
        prefault_stack_bytes: 0,
    });
    if !rt.ok() {
        tracing::warn!(
            "real-time setup incomplete ({}); running without it",
            rt.reasons()
        );
    }
}

/// The plant's own clock: latch and publish at each sync instant, close each period with
/// whatever command came in it.
#[allow(clippy::too_many_arguments)]
fn run_own_clock<H: Hardware, F: SampleFilter>(
    hw: &mut H,
    filter: &mut F,
    out: &SampleOut,
    link: &mut CommandLink<'_>,
    timing: Timing,
    stop: &AtomicBool,
    cmds: &mut Commands,
    on_event: &mut impl FnMut(Event),
) -> Result<(), services::IpcError> {
    let period = timing.period_ns;
    let mut k: u64 = 0;
    let mut t = hw.first_sync_ns(now_ns());
    sleep_until(t);
    let mut y = hw.latch_m(t);
    publish(filter, out, sample(k, t, y, cmds, hw), &mut cmds.counters);
    take_on_arrival(hw, link, cmds, k, t, on_event)?;
    while !stop.load(Ordering::Relaxed) {
        sleep_until(t + period);
        let woke = now_ns();
        cmds.offer(link.newest(on_event)?);
        // Every sync instant up to now: the stage lived through them whether or not this
        // process was awake to see them.
        let mut due = ((woke - t) / period).max(1);
        if due * period > MAX_CATCH_UP_NS {
            // Skipped, on the same grid (a hardware clock's edges stay where they are).
            cmds.counters.paused += 1;
            t += (due - 1) * period;
            due = 1;
        }
        for _ in 0..due {
            cmds.close(hw, k, t, t + period, on_event);
            k += 1;
            t += period;
            y = hw.latch_m(t);
        }
        cmds.counters.unpublished += due - 1;
        publish(filter, out, sample(k, t, y, cmds, hw), &mut cmds.counters);
        take_on_arrival(hw, link, cmds, k, t, on_event)?;
    }
    Ok(())
}

/// For hardware that sends a command the moment it comes ([`Hardware::takes_commands_until_ns`]):
/// polls for the loop's command of period `k` (begun at `t`) until it is in effect or the
/// hardware's deadline passes. Not while the commands are lost: nobody is writing them.
fn take_on_arrival<H: Hardware>(
    hw: &mut H,
    link: &mut CommandLink<'_>,
    cmds: &mut Commands,
    k: u64,
    t: u64,
    on_event: &mut impl FnMut(Event),
) -> Result<(), services::IpcError> {
    let Some(until) = hw.takes_commands_until_ns() else {
        return Ok(());
    };
    while !cmds.lost() && now_ns() < until {
        cmds.offer(link.newest(on_event)?);
        if cmds.take_now(hw, k, t, on_event) {
            break;
        }
        std::hint::spin_loop();
    }
    Ok(())
}

/// Lockstep: sample k, then the command of cycle k (waited for up to the timeout), which
/// takes effect at once; plant time is k periods, the wall clock only bounds the wait.
/// Without commands the plant runs at its period, flagging its samples `NO_COMMAND`.
#[allow(clippy::too_many_arguments)]
fn run_lockstep<H: Hardware, F: SampleFilter>(
    hw: &mut H,
    filter: &mut F,
    out: &SampleOut,
    link: &mut CommandLink<'_>,
    timing: Timing,
    (spin_ns, sleep_ns): (u64, u64),
    stop: &AtomicBool,
    cmds: &mut Commands,
    on_event: &mut impl FnMut(Event),
) -> Result<(), services::IpcError> {
    let period = timing.period_ns;
    let timeout_ns = period * timing.command_timeout_cycles;
    let mut k: u64 = 0;
    let y = hw.latch_m(0);
    let mut published = publish(
        filter,
        out,
        sample(k, now_ns(), y, cmds, hw),
        &mut cmds.counters,
    );
    let mut deadline = published + timeout_ns;
    while !stop.load(Ordering::Relaxed) {
        let start = k * period;
        match link.newest(on_event)?.filter(|c| c.cycle == k) {
            Some(c) => {
                cmds.offer(Some(ActuatorCommand {
                    timestamp_ns: start,
                    ..c
                }));
                cmds.close(hw, k, start, start + period, on_event);
            }
            None => {
                let now = now_ns();
                if now < deadline {
                    if now - published >= spin_ns {
                        sleep_for(sleep_ns.min(deadline - now));
                    } else {
                        std::hint::spin_loop();
                    }
                    continue;
                }
                cmds.lose(hw, k, start, on_event);
            }
        }
        k += 1;
        let y = hw.latch_m(k * period);
        published = publish(
            filter,
            out,
            sample(k, now_ns(), y, cmds, hw),
            &mut cmds.counters,
        );
        deadline = if cmds.lost() {
            // Self-clocked: absolute deadlines; after a stall resynchronise, never catch up.
            let next = deadline + period;
            if published > next {
                published + period
            } else {
                next
            }
        } else {
            published + timeout_ns
        };
    }
    Ok(())
}

fn sample<H: Hardware>(k: u64, t_ns: u64, y: f64, cmds: &Commands, hw: &H) -> EncoderSample {
    let status = hw.status();
    EncoderSample {
        cycle: k,
        timestamp_ns: t_ns,
        position_m: y,
        applied_force_n: cmds.applied_n,
        flags: cmds.sample_flags() | status.flags,
        reserved: status.fault_code,
    }
}

/// Publishes `s` as the filter says; returns the time it went out.
fn publish<F: SampleFilter>(
    filter: &mut F,
    out: &SampleOut,
    s: EncoderSample,
    c: &mut Counters,
) -> u64 {
    let decided = match filter.filter(s) {
        Publish::Now(s) => Some(s),
        Publish::Drop => None,
        Publish::Late(s, us) | Publish::Freeze(s, us) => {
            sleep_for(us * 1000);
            Some(s)
        }
    };
    if let Some(s) = decided {
        if out.send(s) {
            c.samples += 1;
        }
    }
    now_ns()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stand-in for the I/O that records what the adapter asked of it.
    #[derive(Default)]
    struct FakeHardware {
        /// (force, at, safe) per drive.
        driven: Vec<(f64, u64, bool)>,
    }

    impl Hardware for FakeHardware {
        fn latch_m(&mut self, _t_ns: u64) -> f64 {
            0.0
        }
        fn drive(&mut self, force_n: f64, at_ns: u64) {
            self.driven.push((force_n, at_ns, false));
        }
        fn drive_safe(&mut self, force_n: f64, at_ns: u64) {
            self.driven.push((force_n, at_ns, true));
        }
    }

    const T: u64 = 200_000;

    fn command(cycle: u64, at_ns: u64, force_n: f64) -> Option<ActuatorCommand> {
        Some(ActuatorCommand {
            cycle,
            timestamp_ns: at_ns,
            force_n,
            flags: command_flags::ENABLED,
            reserved: 0,
        })
    }

    /// Closes period `k` of a plant started at 0, with `newest` read at its end.
    fn period(c: &mut Commands, hw: &mut FakeHardware, k: u64, newest: Option<ActuatorCommand>) {
        c.offer(newest);
        c.close(hw, k, k * T, (k + 1) * T, &mut |_| {});
    }

    #[test]
    fn a_command_takes_effect_at_its_stamp_inside_its_period() {
        let (mut c, mut hw) = (Commands::new(100), FakeHardware::default());
        period(&mut c, &mut hw, 0, command(0, 30_000, 5.0));
        assert_eq!(hw.driven, vec![(5.0, 30_000, false)]);
        assert_eq!((c.counters.commands, c.counters.late_commands), (1, 0));
        assert_eq!(c.sample_flags(), 0);
    }

    #[test]
    fn a_command_that_misses_its_period_takes_effect_in_the_next_and_is_late() {
        let (mut c, mut hw) = (Commands::new(100), FakeHardware::default());
        period(&mut c, &mut hw, 0, command(0, 30_000, 5.0));
        // Written after the end of period 1: period 1 keeps 5 N.
        period(&mut c, &mut hw, 1, command(1, 2 * T + 10_000, 7.0));
        assert_eq!(hw.driven.len(), 1, "{:?}", hw.driven);
        // It takes effect in period 2, at its stamp, counted late.
        period(&mut c, &mut hw, 2, None);
        assert_eq!(hw.driven[1], (7.0, 2 * T + 10_000, false));
        assert_eq!((c.counters.commands, c.counters.late_commands), (2, 1));
    }

    #[test]
    fn a_command_taken_the_moment_it_comes_is_its_periods_and_the_close_keeps_it() {
        // Timeout 1: a close that counted the period as one without a command would lose
        // the commands after two periods of them being taken on arrival.
        let (mut c, mut hw) = (Commands::new(1), FakeHardware::default());
        let on = &mut |_| {};
        for k in 0..5u64 {
            // A late one of the period before first (it is not the period's own), then its own.
            c.offer(command(k.saturating_sub(1), k * T + 5_000, -1.0));
            assert_eq!(c.take_now(&mut hw, k, k * T, on), k == 0);
            c.offer(command(k, k * T + 40_000, k as f64));
            assert!(c.take_now(&mut hw, k, k * T, on));
            c.close(&mut hw, k, k * T, (k + 1) * T, on);
            assert_eq!(c.sample_flags(), 0, "period {k}");
        }
        assert_eq!(hw.driven.last(), Some(&(4.0, 4 * T + 40_000, false)));
        assert_eq!((c.counters.commands, c.counters.late_commands), (10, 4));
        assert_eq!(c.counters.zero_force_periods, 0);
        // Nothing more comes: the timeout runs from the last one taken.
        c.close(&mut hw, 5, 5 * T, 6 * T, on);
        assert_eq!(c.sample_flags(), 0);
        c.close(&mut hw, 6, 6 * T, 7 * T, on);
        assert_eq!(c.sample_flags(), encoder_flags::NO_COMMAND);
    }

    #[test]
    fn the_same_command_read_twice_is_applied_once() {
        let (mut c, mut hw) = (Commands::new(100), FakeHardware::default());
        period(&mut c, &mut hw, 0, command(0, 30_000, 5.0));
        period(&mut c, &mut hw, 1, command(0, 30_000, 5.0));
        assert_eq!(hw.driven.len(), 1);
        assert_eq!(c.counters.commands, 1);
    }

    #[test]
    fn the_daemon_is_silent_only_for_the_time_this_process_was_awake_to_hear_it() {
        let mut s = Silence::heard(0);
        // Looking every period: silence grows with the clock.
        for k in 1..=100u64 {
            assert_eq!(s.look(k * 200_000), k * 200_000);
        }
        // The plant itself paused for 40 ms (a stall of the host): not the daemon's silence.
        let t = 100 * 200_000 + 40_000_000;
        assert_eq!(s.look(t), 100 * 200_000);
        assert_eq!(s.look(t + 200_000), 101 * 200_000);
        // A gap up to MAX_CATCH_UP_NS is no pause.
        assert_eq!(
            s.look(t + 200_000 + MAX_CATCH_UP_NS),
            101 * 200_000 + MAX_CATCH_UP_NS
        );
        assert_eq!(Silence::heard(t).look(t + 200_000), 200_000);
    }

    #[test]
    fn without_commands_for_the_timeout_the_plant_gets_its_safe_input() {
        let (mut c, mut hw) = (Commands::new(3), FakeHardware::default());
        let mut events = Vec::new();
        let mut on = |e: Event| events.push(format!("{e:?}"));
        c.offer(command(0, 10_000, 5.0));
        c.close(&mut hw, 0, 0, T, &mut on);
        for k in 1..=3 {
            c.close(&mut hw, k, k * T, (k + 1) * T, &mut on);
            assert_eq!(c.sample_flags(), 0, "period {k} is within the timeout");
        }
        c.close(&mut hw, 4, 4 * T, 5 * T, &mut on);
        assert_eq!(hw.driven.last(), Some(&(0.0, 4 * T, true)));
        assert_eq!(c.sample_flags(), encoder_flags::NO_COMMAND);
        assert_eq!((c.counters.command_losses, c.applied_n), (1, 0.0));
        // A command again: back on it, and said so.
        c.offer(command(5, 5 * T + 20_000, 6.0));
        c.close(&mut hw, 5, 5 * T, 6 * T, &mut on);
        assert_eq!(hw.driven.last(), Some(&(6.0, 5 * T + 20_000, false)));
        assert_eq!(c.sample_flags(), 0);
        assert!(events[0].starts_with("CommandsResumed"), "{events:?}");
        assert!(events[1].starts_with("CommandsLost"), "{events:?}");
        assert!(events[2].starts_with("CommandsResumed"), "{events:?}");
    }

    #[test]
    fn a_safe_command_goes_to_the_safe_input_and_a_non_finite_one_is_zero() {
        let (mut c, mut hw) = (Commands::new(100), FakeHardware::default());
        let mut safe = command(0, 10_000, 3.0);
        safe.as_mut().unwrap().flags = command_flags::SAFE;
        period(&mut c, &mut hw, 0, safe);
        period(&mut c, &mut hw, 1, command(1, T + 10_000, f64::NAN));
        assert_eq!(
            hw.driven,
            vec![(3.0, 10_000, true), (0.0, T + 10_000, false)]
        );
    }
}
