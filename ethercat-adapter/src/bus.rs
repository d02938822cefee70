//! The EtherCAT MainDevice: the one module that knows `ethercrab` (pinned at 0.7.1, whose
//! API changes between minors). Bring-up (scan, identity, PDO assignment by SDO in PreOp,
//! distributed clocks and SYNC0, SafeOp, Op) and the cyclic exchange, all on the calling
//! thread: the frames go out and come back on our raw socket with a deadline, so a lost
//! frame costs a bounded wait and nothing else (no TX/RX thread to hand over to, no
//! executor).

use std::future::Future;
use std::pin::pin;
use std::task::{Context, Poll, Waker};
use std::time::Duration;

use ethercrab::error::Error;
use ethercrab::subdevice_group::{DcConfiguration, HasDc, NoDc, Op, PreOp, SafeOp};
use ethercrab::{
    Command, DcSync, MainDevice, MainDeviceConfig, PduRx, PduStorage, PduTx, RegisterAddress,
    SubDevice, SubDeviceGroup, SubDeviceRef, SubDeviceState, Timeouts, TxRxResponse,
};

use crate::raw_socket::RawSocket;

/// `$body` with `$g` the group in Op, whichever typestate it has.
macro_rules! with_group {
    ($group:expr, $g:ident => $body:expr) => {
        match $group {
            OpGroup::Free($g) => $body,
            OpGroup::Dc($g) => $body,
        }
    };
}
const MAX_SUBDEVICES: usize = 16;
const MAX_PDI: usize = 256;
const MAX_FRAMES: usize = 8;
static STORAGE: PduStorage<MAX_FRAMES, { PduStorage::element_size(1100) }> = PduStorage::new();

type Group<S, DC = NoDc> = SubDeviceGroup<MAX_SUBDEVICES, MAX_PDI, ethercrab::DefaultLock, S, DC>;

/// SYNC0 starts this long after its configuration: past the rest of the bring-up's frames
/// (an ESC gives no pulse for a start time already past when it is activated).
const SYNC0_START_DELAY: Duration = Duration::from_millis(100);

/// Exchanges whose DC system time places the SYNC0 edges on our clock.
const DC_PHASE_SAMPLES: u32 = 200;

/// The socket and ethercrab's frame queues: what turns futures into frames on the wire.
struct Io {
    sock: RawSocket,
    tx: PduTx<'static>,
    rx: PduRx<'static>,
    buf: [u8; 1600],
}

impl Io {
    /// Runs `fut` to completion, or until `deadline_ns` (then `None`, and the frames in
    /// flight are released with the future). Between polls it sends what ethercrab queued
    /// and waits for one frame, at most `slice_us` (0: until the deadline) so that
    /// ethercrab's own timers are polled too.
    fn run<F: Future>(&mut self, fut: F, deadline_ns: u64, slice_us: u64) -> Option<F::Output> {
        let mut fut = pin!(fut);
        let mut cx = Context::from_waker(Waker::noop());
        loop {
            if let Poll::Ready(v) = fut.as_mut().poll(&mut cx) {
                return Some(v);
            }
            while let Some(frame) = self.tx.next_sendable_frame() {
                // A frame that cannot be sent (link down) stays queued: tried again next
                // time round, until the deadline or ethercrab's timeout.
                let sent = frame.send_blocking(|d| {
                    self.sock.send(d).map_err(|_| Error::SendFrame)?;
                    Ok(d.len())
                });
                if sent.is_err() {
                    break;
                }
            }
            let now = servo_rt::now_ns();
            if now >= deadline_ns {
                return None;
            }
            let left_us = ((deadline_ns - now) / 1000).max(1);
            let wait_us = if slice_us > 0 {
                left_us.min(slice_us)
            } else {
                left_us
            };
            if let Ok(Some(n)) = self.sock.recv_within_us(&mut self.buf, wait_us) {
                // Frames of other MainDevices or late replies are not ours: ignored.
                let _ = self.rx.receive_frame(&self.buf[..n]);
            }
        }
    }

    /// Runs a bring-up step (ethercrab's own timeouts bound it).
    fn block_on<F: Future>(&mut self, fut: F) -> F::Output {
        self.run(fut, u64::MAX, 200).expect("no deadline")
    }
}

/// A SubDevice as the bus shows it.
#[derive(Debug, Clone)]
pub struct SubDeviceInfo {
    /// Position on the bus.
    pub position: u16,
    /// Configured station address.
    pub address: u16,
    /// Name from its EEPROM.
    pub name: String,
    /// (vendor, product, revision, serial).
    pub identity: (u32, u32, u32, u32),
    /// Whether it has a distributed clock.
    pub dc: bool,
    /// PDO assignment read back by SDO: (0x1C12 or 0x1C13, its PDOs).
    pub pdos: Vec<(u16, PdoList)>,
}

/// The PDOs assigned to one of 0x1C12, 0x1C13: [(PDO, [mapping entries])].
pub type PdoList = Vec<(u16, Vec<u32>)>;

/// The bus in PreOp, after the scan.
pub struct Bus {
    io: Io,
    md: &'static MainDevice<'static>,
    group: Group<PreOp>,
}

fn ethercat_error(what: &str, e: Error) -> String {
    format!("{what}: {e}")
}

/// The SubDevice at `position`, for its SDOs; an unknown position is one line.
fn preop_subdevice<'g>(
    group: &'g Group<PreOp>,
    md: &'static MainDevice<'static>,
    position: u16,
) -> Result<SubDeviceRef<'static, &'g SubDevice>, String> {
    group
        .subdevice(md, usize::from(position))
        .map_err(|e| ethercat_error(&format!("SubDevice {position}"), e))
}

impl Bus {
    /// Opens `interface`, scans the bus and takes every SubDevice to PreOp.
    pub fn scan(interface: &str) -> Result<Self, String> {
        let sock = RawSocket::open(interface).map_err(|e| {
            format!("{interface}: cannot open a raw EtherCAT socket: {e} (needs CAP_NET_RAW)")
        })?;
        let (tx, rx, pdu_loop) = STORAGE
            .try_split()
            .map_err(|_| "the EtherCAT frame storage is already in use".to_string())?;
        // Bring-up only (the cycle has its own reply timeout): long enough that a host
        // pause of tens of ms between a request and its answer is not a failed bring-up.
        let timeouts = Timeouts {
            state_transition: Duration::from_secs(3),
            pdu: Duration::from_millis(100),
            eeprom: Duration::from_millis(100),
            mailbox_response: Duration::from_millis(500),
            ..Timeouts::default()
        };
        let config = MainDeviceConfig {
            dc_static_sync_iterations: 1000,
            ..MainDeviceConfig::default()
        };
        let md: &'static MainDevice<'static> =
            Box::leak(Box::new(MainDevice::new(pdu_loop, timeouts, config)));
        let mut io = Io {
            sock,
            tx,
            rx,
            buf: [0; 1600],
        };
        let group = io
            .block_on(md.init_single_group::<MAX_SUBDEVICES, MAX_PDI>(ethercrab::std::ethercat_now))
            .map_err(|e| ethercat_error(&format!("{interface}: scan"), e))?;
        if group.is_empty() {
            return Err(format!(
                "{interface}: no EtherCAT SubDevice answered (check the cable and the interface)"
            ));
        }
        Ok(Self { io, md, group })
    }

    /// Every SubDevice, with its PDO assignment read back by SDO.
    pub fn describe(&mut self) -> Result<Vec<SubDeviceInfo>, String> {
        let md = self.md;
        let mut out = Vec::new();
        for (position, sd) in self.group.iter(md).enumerate() {
            let id = sd.identity();
            let mut pdos = Vec::new();
            for assign in [0x1c12u16, 0x1c13] {
                let read = async {
                    let n: u8 = sd.sdo_read(assign, 0).await?;
                    let mut list = Vec::new();
                    for i in 1..=n {
                        let pdo: u16 = sd.sdo_read(assign, i).await?;
                        let m: u8 = sd.sdo_read(pdo, 0).await?;
                        let mut entries = Vec::new();
                        for j in 1..=m {
                            entries.push(sd.sdo_read::<u32>(pdo, j).await?);
                        }
                        list.push((pdo, entries));
                    }
                    Ok::<_, Error>(list)
                };
                let list = self
                    .io
                    .block_on(read)
                    .map_err(|e| ethercat_error(&format!("{}: SDO {assign:#06x}", sd.name()), e))?;
                pdos.push((assign, list));
            }
            out.push(SubDeviceInfo {
                position: position as u16,
                address: sd.configured_address(),
                name: sd.name().to_string(),
                identity: (id.vendor_id, id.product_id, id.revision, id.serial),
                dc: sd.dc_support().any(),
                pdos,
            });
        }
        Ok(out)
    }

    /// Writes a PDO assignment by SDO (PreOp): `pdo` (0x1600 or 0x1A00) with `entries`,
    /// assigned alone to `assign` (0x1C12 or 0x1C13) of the SubDevice at `position`.
    pub fn assign_pdo(
        &mut self,
        position: u16,
        assign: u16,
        pdo: u16,
        entries: &[u32],
    ) -> Result<(), String> {
        let sd = preop_subdevice(&self.group, self.md, position)?;
        let write = async {
            sd.sdo_write(assign, 0, 0u8).await?;
            sd.sdo_write(pdo, 0, 0u8).await?;
            for (i, e) in entries.iter().enumerate() {
                sd.sdo_write(pdo, i as u8 + 1, *e).await?;
            }
            sd.sdo_write(pdo, 0, entries.len() as u8).await?;
            sd.sdo_write(assign, 1, pdo).await?;
            sd.sdo_write(assign, 0, 1u8).await
        };
        let name = sd.name().to_string();
        self.io
            .block_on(write)
            .map_err(|e| ethercat_error(&format!("{name}: writing PDO {pdo:#06x} by SDO"), e))
    }

    /// Reads an unsigned object of up to 32 bits by SDO.
    pub fn sdo_read_u32(&mut self, position: u16, index: u16) -> Result<u32, String> {
        let sd = preop_subdevice(&self.group, self.md, position)?;
        self.io
            .block_on(sd.sdo_read::<u32>(index, 0))
            .map_err(|e| ethercat_error(&format!("{}: SDO read {index:#06x}", sd.name()), e))
    }

    /// Writes a signed 8-bit object by SDO.
    pub fn sdo_write_i8(&mut self, position: u16, index: u16, v: i8) -> Result<(), String> {
        let sd = preop_subdevice(&self.group, self.md, position)?;
        self.io
            .block_on(sd.sdo_write(index, 0, v))
            .map_err(|e| ethercat_error(&format!("{}: SDO write {index:#06x}", sd.name()), e))
    }

    /// PreOp → SafeOp → Op (frames exchanged on the way, as a drive wants valid outputs
    /// before Op), with `sync0_ns`: DC SYNC0 at that cycle time on every SubDevice with a
    /// distributed clock, configured in PreOp. A refusal is one line: which SubDevice,
    /// which state, its AL status code.
    pub fn into_op(self, reply_timeout_ns: u64, sync0_ns: Option<u64>) -> Result<Cyclic, String> {
        let Bus {
            mut io,
            md,
            mut group,
        } = self;
        let names: Vec<(u16, String)> = group
            .iter(md)
            .map(|s| (s.configured_address(), s.name().to_string()))
            .collect();
        let refused = |io: &mut Io, to: &str, e: Error| refusal(io, md, &names, to, e);
        let (group, sync0) = match sync0_ns {
            None => {
                let safe = io.block_on(group.into_safe_op(md));
                (
                    OpGroup::Free(walk_to_op(&mut io, md, safe, &refused)?),
                    None,
                )
            }
            Some(period_ns) => {
                let reference = group
                    .iter(md)
                    .find(|s| s.dc_support().any())
                    .map(|s| s.configured_address())
                    .ok_or("bus: SYNC0 asked for, but no SubDevice has a distributed clock")?;
                for mut sd in group.iter_mut(md) {
                    if sd.dc_support().any() {
                        sd.set_dc_sync(DcSync::Sync0);
                    }
                }
                let dc = DcConfiguration {
                    start_delay: SYNC0_START_DELAY,
                    sync0_period: Duration::from_nanos(period_ns),
                    sync0_shift: Duration::ZERO,
                };
                // The PDI first: ethercrab's DC configuration leaves the FMMUs as they are.
                let pdi = io
                    .block_on(group.into_pre_op_pdi(md))
                    .map_err(|e| ethercat_error("bus: configuring the process data", e))?;
                let pdi = io
                    .block_on(pdi.configure_dc_sync(md, dc))
                    .map_err(|e| ethercat_error("bus: configuring DC SYNC0", e))?;
                let readback = io
                    .block_on(read_sync0(md, reference))
                    .map_err(|e| ethercat_error("bus: reading back SYNC0", e))?;
                let safe = io.block_on(pdi.into_safe_op(md));
                let group = walk_to_op(&mut io, md, safe, &refused)?;
                let offset_ns = dc_offset_ns(&mut io, md, &group, reply_timeout_ns)?;
                (
                    OpGroup::Dc(group),
                    Some(Sync0 {
                        readback,
                        offset_ns,
                    }),
                )
            }
        };
        let expected_wkc = with_group!(&group, g => g
            .iter(md)
            .map(|s| {
                let io = s.io_raw();
                u16::from(!io.inputs().is_empty()) + 2 * u16::from(!io.outputs().is_empty())
            })
            .sum());
        Ok(Cyclic {
            io,
            md,
            group,
            expected_wkc,
            reply_timeout_ns,
            sync0,
            frame_after_sync0_ns: None,
        })
    }
}

/// The line for a refused state change: the SubDevice in error and its AL status code.
fn refusal(
    io: &mut Io,
    md: &'static MainDevice<'static>,
    names: &[(u16, String)],
    to: &str,
    e: Error,
) -> String {
    for (addr, name) in names {
        let st = io.block_on(async {
            let s = Command::fprd(*addr, 0x0130).receive::<u16>(md).await?;
            let c = Command::fprd(*addr, 0x0134).receive::<u16>(md).await?;
            Ok::<_, Error>((s, c))
        });
        if let Ok((s, code)) = st {
            if s & 0x10 != 0 {
                return format!(
                    "SubDevice {addr:#06x} ({name}) refused {to}: AL status code {code:#06x} ({})",
                    ethercrab::AlStatusCode::from(code)
                );
            }
        }
    }
    format!("bus: going to {to}: {e}")
}

/// SafeOp (as `safe` went) → Op, exchanging process data until every SubDevice is there.
fn walk_to_op<DC>(
    io: &mut Io,
    md: &'static MainDevice<'static>,
    safe: Result<Group<SafeOp, DC>, Error>,
    refused: &dyn Fn(&mut Io, &str, Error) -> String,
) -> Result<Group<Op, DC>, String> {
    let safe = safe.map_err(|e| refused(io, "SAFE-OP", e))?;
    let group = io
        .block_on(safe.request_into_op(md))
        .map_err(|e| refused(io, "OP", e))?;
    let deadline = servo_rt::now_ns() + 3_000_000_000;
    loop {
        match io.block_on(group.tx_rx(md)) {
            Ok(r) if r.all_op() => return Ok(group),
            Ok(_) if servo_rt::now_ns() < deadline => std::thread::sleep(Duration::from_millis(1)),
            Ok(_) => return Err(refused(io, "OP", Error::StateTransition)),
            Err(e) => return Err(refused(io, "OP", e)),
        }
    }
}

/// SYNC0 as the SubDevice at `address` holds it after the configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sync0Registers {
    /// SYNC0 cycle time 0x09A0, ns.
    pub cycle_ns: u32,
    /// Sync activation 0x0981 (bit 0 cyclic operation, bit 1 SYNC0).
    pub activation: u8,
    /// Start time 0x0990, DC system time ns.
    pub start_ns: u64,
}

async fn read_sync0(md: &MainDevice<'_>, address: u16) -> Result<Sync0Registers, Error> {
    let reg = |r: RegisterAddress| Command::fprd(address, r.into());
    Ok(Sync0Registers {
        cycle_ns: reg(RegisterAddress::DcSync0CycleTime).receive(md).await?,
        activation: reg(RegisterAddress::DcSyncActive).receive(md).await?,
        start_ns: reg(RegisterAddress::DcSyncStartTime).receive(md).await?,
    })
}

/// DC system time − our clock, ns, as small as [`DC_PHASE_SAMPLES`] exchanges allow: each
/// frame read the reference clock between its sending and its return, so the clock minus
/// our time at the return bounds the offset from below. The SYNC0 edges placed with it are
/// never before the true ones (late by at most the shortest round trip): a frame sent at an
/// edge reaches the drive after its pulse.
fn dc_offset_ns(
    io: &mut Io,
    md: &'static MainDevice<'static>,
    group: &Group<Op, HasDc>,
    reply_timeout_ns: u64,
) -> Result<i64, String> {
    let mut best: Option<i64> = None;
    for _ in 0..DC_PHASE_SAMPLES {
        let sent = servo_rt::now_ns();
        let r = io.run(group.tx_rx_dc(md), sent + reply_timeout_ns, 0);
        let back = servo_rt::now_ns();
        if let Some(Ok(r)) = r {
            let bound = r.extra.dc_system_time as i64 - back as i64;
            best = Some(best.map_or(bound, |b| b.max(bound)));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    best.ok_or_else(|| "bus: no DC system time came back (DC sync frames all lost)".to_string())
}

/// SYNC0 as configured, and where its edges are on our clock.
#[derive(Debug, Clone, Copy)]
pub struct Sync0 {
    /// Read back from the reference SubDevice.
    pub readback: Sync0Registers,
    /// DC system time − our clock, ns.
    pub offset_ns: i64,
}

impl Sync0 {
    /// The first SYNC0 edge at or after `now_ns` on our clock (and not before SYNC0 starts).
    pub fn next_edge_ns(&self, now_ns: u64) -> u64 {
        let cycle = u64::from(self.readback.cycle_ns);
        let start = (self.readback.start_ns as i64 - self.offset_ns) as u64;
        if now_ns <= start {
            return start;
        }
        start + (now_ns - start).div_ceil(cycle) * cycle
    }
}

/// The group in Op, free-running or on DC SYNC0 (ethercrab's typestates).
enum OpGroup {
    Free(Group<Op>),
    Dc(Group<Op, HasDc>),
}

/// What one cyclic exchange saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exchange {
    /// Inputs fresh, every SubDevice in Op.
    Ok,
    /// The frame did not come back in time (or could not be sent).
    Lost,
    /// It came back with this working counter, not the expected one.
    WrongWkc(u16),
    /// A SubDevice is not in Op (its AL state).
    NotOp(u8),
}

/// The bus in Op: frames of the process data (LRW of the process data and a read of every
/// SubDevice's AL status; with DC, first the FRMW of the reference clock's system time that
/// keeps the other clocks on it).
pub struct Cyclic {
    io: Io,
    md: &'static MainDevice<'static>,
    group: OpGroup,
    expected_wkc: u16,
    reply_timeout_ns: u64,
    sync0: Option<Sync0>,
    frame_after_sync0_ns: Option<u64>,
}

fn outcome<T>(r: &TxRxResponse<MAX_SUBDEVICES, T>, expected_wkc: u16) -> Exchange {
    if r.working_counter != expected_wkc {
        return Exchange::WrongWkc(r.working_counter);
    }
    match r
        .subdevice_states
        .iter()
        .find(|s| **s != SubDeviceState::Op)
    {
        Some(s) => Exchange::NotOp(u8::from(*s)),
        None => Exchange::Ok,
    }
}

impl Cyclic {
    /// The process data of the SubDevice at `position`: writes its outputs with `write`,
    /// exchanges one frame, hands its inputs to `read`.
    pub fn exchange(
        &mut self,
        position: u16,
        write: impl FnOnce(&mut [u8]),
        read: impl FnOnce(&[u8]),
    ) -> Exchange {
        let md = self.md;
        let deadline = servo_rt::now_ns() + self.reply_timeout_ns;
        let (io, expected) = (&mut self.io, self.expected_wkc);
        let written = with_group!(&self.group, g => g
            .subdevice(md, usize::from(position))
            .map(|sd| write(sd.io_raw_mut().outputs())));
        if written.is_err() {
            return Exchange::Lost;
        }
        let (result, phase) = match &self.group {
            OpGroup::Dc(g) => match io.run(g.tx_rx_dc(md), deadline, 0) {
                Some(Ok(r)) => (outcome(&r, expected), Some(r.extra.cycle_start_offset)),
                _ => (Exchange::Lost, None),
            },
            OpGroup::Free(g) => match io.run(g.tx_rx(md), deadline, 0) {
                Some(Ok(r)) => (outcome(&r, expected), None),
                _ => (Exchange::Lost, None),
            },
        };
        if result == Exchange::Ok {
            with_group!(&self.group, g => if let Ok(sd) = g.subdevice(md, usize::from(position)) {
                read(sd.io_raw().inputs());
            });
        }
        self.frame_after_sync0_ns = phase.map(|d| d.as_nanos() as u64);
        result
    }

    /// A frame not back within this is lost, ns.
    pub fn reply_timeout_ns(&self) -> u64 {
        self.reply_timeout_ns
    }

    /// SYNC0, if the bus runs on it.
    pub fn sync0(&self) -> Option<Sync0> {
        self.sync0
    }

    /// Where the last good frame passed the reference clock in its SYNC0 cycle, ns after
    /// the edge (with SYNC0).
    pub fn frame_after_sync0_ns(&self) -> Option<u64> {
        self.frame_after_sync0_ns
    }

    /// The process data lengths of the SubDevice at `position` (outputs, inputs), bytes.
    pub fn lengths(&self, position: u16) -> Option<(usize, usize)> {
        with_group!(&self.group, g => {
            let sd = g.subdevice(self.md, usize::from(position)).ok()?;
            let io = sd.io_raw();
            Some((io.outputs().len(), io.inputs().len()))
        })
    }

    /// Asks every SubDevice back into Op (after it left it: acknowledging its error), one
    /// frame, within the reply timeout.
    pub fn request_op(&mut self) {
        let md = self.md;
        let deadline = servo_rt::now_ns() + self.reply_timeout_ns;
        // AL control: Op with the error acknowledged.
        let _ = self.io.run(
            Command::bwr(0x0120).ignore_wkc().send(md, 0x0018u16),
            deadline,
            0,
        );
    }
}
