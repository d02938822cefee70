//! The EtherCAT SubDevice controller: ESC memory (registers and process RAM), the
//! datagrams of a frame (addressing, working counter, auto-increment), the AL state
//! machine, SII EEPROM access, the mailbox sync managers and the FMMUs.

use crate::coe::{self, Dictionary};
use crate::dc::DcClock;
use crate::drive::Drive;
use crate::sii;
use std::time::{Duration, Instant};

/// AL states (register 0x0130).
pub mod al {
    /// Init.
    pub const INIT: u8 = 1;
    /// Pre-operational.
    pub const PRE_OP: u8 = 2;
    /// Safe-operational.
    pub const SAFE_OP: u8 = 4;
    /// Operational.
    pub const OP: u8 = 8;
}

/// AL status code of a refused state change (ETG1000.6 table 11).
pub const AL_INVALID_STATE_CHANGE: u16 = 0x0011;
/// AL status code of the sync manager watchdog (no process data for its time in Op).
pub const AL_SM_WATCHDOG: u16 = 0x001b;

/// Faults injected into the ESC itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EscFaults {
    /// Answer process data with a working counter one short.
    pub wrong_wkc: bool,
    /// Refuse requests into this AL state with this AL status code.
    pub refuse: Option<(u8, u16)>,
    /// Keep the first EEPROM read busy this long: a host pause between the MainDevice's
    /// read request and its answer, as this VM's stalls of several ms make one.
    pub sii_stall: Option<Duration>,
}

/// One SubDevice.
pub struct Esc {
    mem: Vec<u8>,
    eeprom: Vec<u8>,
    /// The object dictionary.
    pub od: Dictionary,
    /// The drive behind the PDI.
    pub drive: Drive,
    /// Injected ESC faults.
    pub faults: EscFaults,
    mbox_in_full: bool,
    /// The EEPROM read held busy by `faults.sii_stall`, done at this instant.
    sii_busy_until: Option<Instant>,
    /// The distributed clock, if the ESC has one.
    pub dc: Option<DcClock>,
    /// Process data cycles (SYNC0 pulses with DC, else cyclic frames) in Op, and of them
    /// those with a process-data frame since the one before: with SYNC0, a frame each
    /// period between two pulses is the MainDevice in phase with the drive.
    pub op_cycles: u64,
    /// See `op_cycles`.
    pub op_cycles_fresh: u64,
    /// Of `op_cycles_fresh`, those with two or more process-data frames (the MainDevice
    /// sent its command in a second frame of the period).
    pub op_cycles_two: u64,
    frames_since_cycle: u32,
    /// Local time of the frame being processed, ns.
    rx_local_ns: u64,
}

const AL_CONTROL: u16 = 0x0120;
const AL_STATUS: u16 = 0x0130;
const AL_CODE: u16 = 0x0134;
const SII_CONTROL: u16 = 0x0502;
const SII_DATA: u16 = 0x0508;
/// SII control/status: an EEPROM operation in progress.
const SII_BUSY: u16 = 0x8000;
const STATION: u16 = 0x0010;
/// ESC features: DC available (bit 2), 64-bit (bit 3), enhanced DC sync (bit 8, 0x0981 usable).
const FEATURES: u16 = 0x0008;
const FEATURES_DC: u16 = 0x010c;
const DC_PORT0_TIME: u16 = 0x0900;
const DC_SYSTEM_TIME: u16 = 0x0910;
const DC_RECEIVE_TIME: u16 = 0x0918;
const DC_OFFSET: u16 = 0x0920;
const DC_TIME_DIFFERENCE: u16 = 0x092c;
const DC_SYNC_ACTIVATION: u16 = 0x0981;
const DC_START_TIME: u16 = 0x0990;
const DC_SYNC0_CYCLE: u16 = 0x09a0;

impl Esc {
    /// A SubDevice in Init, with a distributed clock if `dc`.
    pub fn new(drive: Drive, dc: bool) -> Self {
        let mut esc = Self {
            mem: vec![0; 0x2000],
            eeprom: sii::image(),
            od: Dictionary::default(),
            drive,
            faults: EscFaults::default(),
            mbox_in_full: false,
            sii_busy_until: None,
            dc: dc.then(DcClock::new),
            op_cycles: 0,
            op_cycles_fresh: 0,
            op_cycles_two: 0,
            frames_since_cycle: 0,
            rx_local_ns: 0,
        };
        if dc {
            esc.put16(FEATURES, FEATURES_DC);
        }
        // Type, revision, build; 8 FMMUs, 8 SMs, 8 KiB RAM; port 0 EBUS.
        esc.mem[0..8].copy_from_slice(&[0x11, 0x01, 0x00, 0x00, 8, 8, 8, 0x0f]);
        // DL status: link and communication on port 0.
        esc.put16(0x0110, 0x0210);
        esc.put16(AL_STATUS, u16::from(al::INIT));
        esc
    }

    fn get16(&self, a: u16) -> u16 {
        u16::from_le_bytes([self.mem[a as usize], self.mem[a as usize + 1]])
    }

    fn put16(&mut self, a: u16, v: u16) {
        self.mem[a as usize..a as usize + 2].copy_from_slice(&v.to_le_bytes());
    }

    fn get64(&self, a: u16) -> u64 {
        let a = a as usize;
        u64::from_le_bytes(self.mem[a..a + 8].try_into().expect("8 bytes"))
    }

    fn put64(&mut self, a: u16, v: u64) {
        self.mem[a as usize..a as usize + 8].copy_from_slice(&v.to_le_bytes());
    }

    /// The system time now: local time + offset 0x0920 (0 without a clock).
    fn system_time(&self) -> u64 {
        let local = self.dc.as_ref().map_or(0, DcClock::local_ns);
        local.wrapping_add(self.get64(DC_OFFSET))
    }

    /// Whether the AL state is Op.
    pub fn in_op(&self) -> bool {
        self.state() == al::OP
    }

    fn state(&self) -> u8 {
        self.mem[AL_STATUS as usize] & 0x0f
    }

    /// Processes every datagram of an EtherCAT frame's payload (after the 2-byte frame
    /// header) in place. Returns whether a process-data datagram passed (one bus cycle).
    pub fn frame(&mut self, pdus: &mut [u8]) -> bool {
        // The frame's arrival on port 0, for a latch of the receive times.
        self.rx_local_ns = self.dc.as_ref().map_or(0, DcClock::local_ns);
        let mut at = 0;
        let mut cyclic = false;
        while at + 12 <= pdus.len() {
            let cmd = pdus[at];
            let len = (u16::from_le_bytes([pdus[at + 6], pdus[at + 7]]) & 0x07ff) as usize;
            let more = pdus[at + 7] & 0x80 != 0;
            let end = at + 10 + len;
            if end + 2 > pdus.len() {
                return cyclic;
            }
            let (head, rest) = pdus[at..end + 2].split_at_mut(10);
            let (data, wkc) = rest.split_at_mut(len);
            let mut w = u16::from_le_bytes([wkc[0], wkc[1]]);
            let adp = u16::from_le_bytes([head[2], head[3]]);
            let ado = u16::from_le_bytes([head[4], head[5]]);
            let logical = u32::from_le_bytes([head[2], head[3], head[4], head[5]]);
            // Auto-increment and broadcast addressing count the position up as the frame
            // passes; this drive is the only SubDevice, position 0.
            let bump =
                |head: &mut [u8]| head[2..4].copy_from_slice(&adp.wrapping_add(1).to_le_bytes());
            // ARMW (13) and FRMW (14): the addressed SubDevice reads (the DC reference
            // clock's system time), every other one writes.
            w += match cmd {
                1..=3 => {
                    bump(head);
                    if adp == 0 {
                        self.physical(cmd - 1, ado, data)
                    } else {
                        0
                    }
                }
                13 => {
                    bump(head);
                    self.physical(u8::from(adp != 0), ado, data)
                }
                4..=6 if adp == self.get16(STATION) => self.physical(cmd - 4, ado, data),
                4..=6 => 0,
                14 => self.physical(u8::from(adp != self.get16(STATION)), ado, data),
                7..=9 => {
                    bump(head);
                    self.physical(cmd - 7, ado, data)
                }
                10..=12 => {
                    cyclic = true;
                    self.logical(cmd - 10, logical, data)
                }
                _ => 0,
            };
            wkc.copy_from_slice(&w.to_le_bytes());
            at = end + 2;
            if !more {
                break;
            }
        }
        if cyclic {
            self.frames_since_cycle += 1;
            // Free run: the frame is the drive's cycle. With SYNC0, the pulse is.
            if !self.dc.as_ref().is_some_and(DcClock::sync0_running) {
                self.process_data_cycle();
            }
        }
        cyclic
    }

    /// Takes the SYNC0 pulses that are due, each a process data cycle; `false` when none is.
    pub fn sync0(&mut self) -> bool {
        let Some(dc) = &mut self.dc else {
            return false;
        };
        if !dc.take_pulse() {
            return false;
        }
        self.process_data_cycle();
        true
    }

    /// One cycle of the drive: the outputs received drive it (in Op), the inputs of the next
    /// frame are latched (from SafeOp).
    fn process_data_cycle(&mut self) {
        if self.state() == al::OP {
            self.op_cycles += 1;
            self.op_cycles_fresh += u64::from(self.frames_since_cycle > 0);
            self.op_cycles_two += u64::from(self.frames_since_cycle > 1);
            self.od.unpack_outputs(&self.mem[sii::PD_OUT as usize..]);
            self.drive.cycle(&mut self.od);
        }
        self.frames_since_cycle = 0;
        if self.state() >= al::SAFE_OP {
            let mut inputs = [0u8; 64];
            let n = self.od.len(1).min(64);
            self.od.pack_inputs(&mut inputs[..n]);
            let a = sii::PD_IN as usize;
            self.mem[a..a + n].copy_from_slice(&inputs[..n]);
        }
    }

    /// A physical read (kind 0), write (1) or read-write (2, and the read-multiple-write
    /// commands) at `ado`; returns the working-counter increment.
    fn physical(&mut self, kind: u8, ado: u16, data: &mut [u8]) -> u16 {
        let a = ado as usize;
        let Some(range) = self.mem.get(a..a + data.len()).map(|_| a..a + data.len()) else {
            return 0;
        };
        match kind {
            0 => {
                self.before_read(ado, data.len());
                // Broadcast reads OR into the frame; with one SubDevice it is a copy.
                for (d, m) in data.iter_mut().zip(&self.mem[range]) {
                    *d |= *m;
                }
                1
            }
            1 => {
                self.mem[range].copy_from_slice(data);
                self.after_write(ado, data.len());
                1
            }
            _ => {
                self.before_read(ado, data.len());
                let old = self.mem[range.clone()].to_vec();
                self.mem[range].copy_from_slice(data);
                data.copy_from_slice(&old);
                self.after_write(ado, data.len());
                3
            }
        }
    }

    fn touches(ado: u16, len: usize, reg: u16) -> bool {
        (ado as usize..ado as usize + len).contains(&(reg as usize))
    }

    fn before_read(&mut self, ado: u16, len: usize) {
        // Reading the last byte of the drive's mailbox empties it.
        let last = sii::MBOX_IN + sii::MBOX_LEN - 1;
        if Self::touches(ado, len, last) {
            self.mbox_in_full = false;
        }
        // SM status registers: mailbox full (bit 3).
        self.mem[0x0805] = 0;
        self.mem[0x080d] = if self.mbox_in_full { 0x08 } else { 0 };
        if self.sii_busy_until.is_some_and(|t| Instant::now() >= t) {
            self.sii_busy_until = None;
            self.sii_done();
        }
        if self.dc.is_some() && Self::touches(ado, len, DC_SYSTEM_TIME) {
            self.put64(DC_SYSTEM_TIME, self.system_time());
        }
    }

    fn after_write(&mut self, ado: u16, len: usize) {
        if Self::touches(ado, len, AL_CONTROL) {
            self.al_request(self.mem[AL_CONTROL as usize]);
        }
        if Self::touches(ado, len, SII_CONTROL + 1) {
            self.sii_command();
        }
        if Self::touches(ado, len, sii::MBOX_OUT + sii::MBOX_LEN - 1) {
            self.mailbox();
        }
        if self.dc.is_some() {
            self.dc_write(ado, len);
        }
    }

    /// Writes to the DC registers that do something beyond holding the value.
    fn dc_write(&mut self, ado: u16, len: usize) {
        if Self::touches(ado, len, DC_PORT0_TIME) {
            // The latch: port 0's receive time (32 bits) and the processing unit's (64).
            let t = self.rx_local_ns;
            self.mem[DC_PORT0_TIME as usize..DC_PORT0_TIME as usize + 4]
                .copy_from_slice(&(t as u32).to_le_bytes());
            self.put64(DC_RECEIVE_TIME, t);
        }
        if Self::touches(ado, len, DC_SYSTEM_TIME) {
            // A MainDevice's system time for this clock's control loop: only the difference
            // is kept (this clock is the reference and is not steered).
            let diff = self.get64(DC_SYSTEM_TIME).wrapping_sub(self.system_time()) as u32;
            self.mem[DC_TIME_DIFFERENCE as usize..DC_TIME_DIFFERENCE as usize + 4]
                .copy_from_slice(&diff.to_le_bytes());
        }
        if Self::touches(ado, len, DC_SYNC_ACTIVATION) {
            let activation = self.mem[DC_SYNC_ACTIVATION as usize];
            let start = self.get64(DC_START_TIME);
            let cycle = u64::from(u32::from_le_bytes(
                self.mem[DC_SYNC0_CYCLE as usize..DC_SYNC0_CYCLE as usize + 4]
                    .try_into()
                    .expect("4 bytes"),
            ));
            let offset = self.get64(DC_OFFSET);
            let Some(dc) = &mut self.dc else { return };
            // Cyclic operation and SYNC0 (bits 0 and 1) start the pulses.
            if activation & 0x03 != 0x03 {
                dc.stop_sync0();
                eprintln!("ethercat-drive: SYNC0 off (activation {activation:#04x})");
                return;
            }
            match dc.start_sync0(start, cycle, offset) {
                Ok(()) => eprintln!(
                    "ethercat-drive: SYNC0 cycle time {cycle} ns, activation {activation:#04x}, from system time {start}"
                ),
                Err(e) => eprintln!("ethercat-drive: {e}"),
            }
        }
    }

    fn al_request(&mut self, control: u8) {
        let (want, ack) = (control & 0x0f, control & 0x10 != 0);
        let now = self.state();
        let error = self.mem[AL_STATUS as usize] & 0x10 != 0;
        if error && !ack && want != al::INIT {
            return;
        }
        let legal = match want {
            al::INIT => true,
            al::PRE_OP => true,
            al::SAFE_OP => now >= al::PRE_OP,
            al::OP => now >= al::SAFE_OP,
            _ => false,
        };
        let refused = self
            .faults
            .refuse
            .filter(|(s, _)| *s == want && now != want);
        match (legal, refused) {
            (true, None) => {
                self.mem[AL_STATUS as usize] = want;
                self.put16(AL_CODE, 0);
                if want == al::INIT {
                    self.mbox_in_full = false;
                }
            }
            (_, Some((_, code))) => self.refuse(now, code),
            (false, None) => self.refuse(now, AL_INVALID_STATE_CHANGE),
        }
    }

    /// No process data for the watchdog's time: from Op to SafeOp with an error, and the
    /// drive's power stage off, as a real drive does when its master goes quiet.
    pub fn watchdog_expired(&mut self) {
        if self.state() == al::OP {
            self.refuse(al::SAFE_OP, AL_SM_WATCHDOG);
            self.drive.power_off();
        }
    }

    fn refuse(&mut self, now: u8, code: u16) {
        self.mem[AL_STATUS as usize] = now | 0x10;
        self.put16(AL_CODE, code);
    }

    fn sii_command(&mut self) {
        if let Some(stall) = self.faults.sii_stall.take() {
            self.sii_busy_until = Some(Instant::now() + stall);
            let control = self.get16(SII_CONTROL);
            self.put16(SII_CONTROL, control | SII_BUSY);
            return;
        }
        self.sii_done();
    }

    fn sii_done(&mut self) {
        let control = self.get16(SII_CONTROL);
        if control & 0x0100 != 0 {
            let word = self.get16(SII_CONTROL + 2) as usize;
            for i in 0..4 {
                let b = self.eeprom.get(word * 2 + i).copied().unwrap_or(0xff);
                self.mem[SII_DATA as usize + i] = b;
            }
        }
        // Done: not busy, no error, 4-byte reads.
        self.put16(SII_CONTROL, control & 0x00ff & !0x40);
    }

    fn mailbox(&mut self) {
        let a = sii::MBOX_OUT as usize;
        let req = self.mem[a..a + sii::MBOX_LEN as usize].to_vec();
        let pre_op = self.state() == al::PRE_OP;
        if let Some(resp) = coe::serve(&mut self.od, &req, pre_op) {
            let b = sii::MBOX_IN as usize;
            self.mem[b..b + sii::MBOX_LEN as usize].fill(0);
            self.mem[b..b + resp.len()].copy_from_slice(&resp);
            self.mbox_in_full = true;
        }
    }

    /// A logical read (0), write (1) or read-write (2) through the FMMUs.
    fn logical(&mut self, kind: u8, start: u32, data: &mut [u8]) -> u16 {
        if self.state() < al::SAFE_OP {
            return 0;
        }
        let mut w = 0;
        for f in 0..8 {
            let r = 0x0600 + 16 * f;
            let m = &self.mem[r..r + 16];
            if m[12] & 1 == 0 {
                continue;
            }
            let log = u32::from_le_bytes([m[0], m[1], m[2], m[3]]);
            let len = u32::from(u16::from_le_bytes([m[4], m[5]]));
            let phys = u16::from_le_bytes([m[8], m[9]]) as usize;
            let (reads, writes) = (m[11] & 1 != 0, m[11] & 2 != 0);
            let lo = log.max(start);
            let hi = (log + len).min(start + data.len() as u32);
            if lo >= hi {
                continue;
            }
            let (d, p, n) = (
                (lo - start) as usize,
                phys + (lo - log) as usize,
                (hi - lo) as usize,
            );
            if reads && kind != 1 {
                data[d..d + n].copy_from_slice(&self.mem[p..p + n]);
                w += 1;
            }
            if writes && kind != 0 {
                self.mem[p..p + n].copy_from_slice(&data[d..d + n]);
                w += 2;
            }
        }
        if kind == 1 {
            w /= 2;
        }
        if self.faults.wrong_wkc && w > 0 {
            w - 1
        } else {
            w
        }
    }
}
