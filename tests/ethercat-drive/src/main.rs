//! TEST FIXTURE, not a product: an emulated EtherCAT CiA 402 servo drive (cyclic synchronous
//! torque) around the seed-000 wafer stage (`--model seed002 [--rate-hz HZ]`: the seed-002
//! linear motor, at 10 kHz by default), a stand-in for hardware in the `ethercat` tests.
//! It answers real EtherCAT frames (EtherType 0x88A4) on a raw AF_PACKET socket, one
//! SubDevice at position 0, with a distributed clock (`--no-dc`: without): once the
//! MainDevice starts SYNC0, the drive latches its inputs and applies its outputs on each
//! pulse instead of on each frame, as a DC-synchronous drive does.
//!
//! ```text
//! ethercat-drive --interface IF [--control FILE] [--refuse STATE=CODE] [--sii-stall-ms MS] [--no-dc]
//!                [--model seed000|seed002] [--rate-hz HZ]
//! ```
//!
//! Faults are injected through the control file, read whenever it changes (looked at every
//! 10 ms): its words are `fault=0xCODE` (a drive fault with that error code 0x603F, once per
//! change of the file), `silent` (answer no frame while the word is there) and `wrong-wkc`
//! (process data answered with a working counter one short). `--refuse safeop=0x001D`
//! refuses every request into SafeOp (or `preop`, `op`) with that AL status code.
//! `--sii-stall-ms 25` keeps the first EEPROM read busy for 25 ms, a host pause. In Op
//! without process data for 100 ms (the sync manager watchdog) it falls to SafeOp with AL
//! status code 0x001B and switches its power stage off. Frames of another EtherCAT header
//! type than PDUs (1) are echoed unprocessed (the raw ping-pong of the round-trip bench).

mod coe;
mod dc;
mod drive;
mod esc;
mod sii;

use ethercat_adapter::raw_socket::RawSocket;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

struct Cli {
    interface: String,
    control: Option<PathBuf>,
    refuse: Option<(u8, u16)>,
    sii_stall: Option<Duration>,
    dc: bool,
    model: drive::Model,
}

fn parse_state(s: &str) -> Option<u8> {
    match s {
        "preop" => Some(esc::al::PRE_OP),
        "safeop" => Some(esc::al::SAFE_OP),
        "op" => Some(esc::al::OP),
        _ => None,
    }
}

fn parse_hex(s: &str) -> Option<u16> {
    u16::from_str_radix(s.trim_start_matches("0x"), 16).ok()
}

fn parse() -> Result<Cli, String> {
    let mut args = std::env::args().skip(1);
    let mut cli = Cli {
        interface: String::new(),
        control: None,
        refuse: None,
        sii_stall: None,
        dc: true,
        model: drive::Model::Seed000,
    };
    let mut rate_hz = None;
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--interface" => cli.interface = value()?,
            "--control" => cli.control = Some(value()?.into()),
            "--refuse" => {
                let v = value()?;
                let (s, c) = v.split_once('=').unwrap_or((&v, "0x0011"));
                cli.refuse = Some((
                    parse_state(s).ok_or(format!("--refuse: unknown state {s:?}"))?,
                    parse_hex(c).ok_or(format!("--refuse: bad AL status code {c:?}"))?,
                ));
            }
            "--sii-stall-ms" => {
                let v = value()?;
                let ms = v
                    .parse()
                    .map_err(|_| format!("--sii-stall-ms: not ms: {v:?}"))?;
                cli.sii_stall = Some(Duration::from_millis(ms));
            }
            "--no-dc" => cli.dc = false,
            "--model" => {
                cli.model = match value()?.as_str() {
                    "seed000" => drive::Model::Seed000,
                    "seed002" => drive::Model::Seed002(10_000.0),
                    m => return Err(format!("--model: {m:?} is not seed000 or seed002")),
                }
            }
            "--rate-hz" => {
                let v = value()?;
                rate_hz = Some(v.parse().map_err(|_| format!("--rate-hz: not Hz: {v:?}"))?);
            }
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    if cli.interface.is_empty() {
        return Err("--interface IF is required".into());
    }
    match (cli.model, rate_hz) {
        (drive::Model::Seed002(_), Some(r)) if r >= 100.0 => cli.model = drive::Model::Seed002(r),
        (_, None) => {}
        _ => return Err("--rate-hz: for --model seed002 only, at least 100 Hz".into()),
    }
    Ok(cli)
}

/// What the control file asks for.
#[derive(Default)]
struct Control {
    text: String,
    silent: bool,
}

impl Control {
    /// Re-reads the file; applies a change to the ESC.
    fn look(&mut self, path: &PathBuf, esc: &mut esc::Esc) {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        if text == self.text {
            return;
        }
        self.silent = false;
        esc.faults.wrong_wkc = false;
        for word in text.split_whitespace() {
            match word {
                "silent" => self.silent = true,
                "wrong-wkc" => esc.faults.wrong_wkc = true,
                w => {
                    if let Some(code) = w.strip_prefix("fault=").and_then(parse_hex) {
                        esc.drive.pending_fault = Some(code);
                    }
                }
            }
        }
        eprintln!("ethercat-drive: control file now {:?}", text.trim());
        self.text = text;
    }
}

/// The sync manager watchdog: Op without process data for this long falls to SafeOp.
const SM_WATCHDOG: Duration = Duration::from_millis(100);

fn run(cli: Cli) -> Result<(), String> {
    let sock = RawSocket::open(&cli.interface)
        .map_err(|e| format!("{}: cannot open a raw socket: {e}", cli.interface))?;
    let mut esc = esc::Esc::new(drive::Drive::new(cli.model), cli.dc);
    esc.faults.refuse = cli.refuse;
    esc.faults.sii_stall = cli.sii_stall;
    let mut control = Control::default();
    let mut looked = Instant::now();
    let mut last_pd = Instant::now();
    let mut was_op = false;
    let mut buf = [0u8; 1600];
    let mut reported = Instant::now();
    eprintln!(
        "ethercat-drive: {} ({:?} stage at {:.0} Hz, {} N per N·m) on {}, {}",
        sii::NAME,
        cli.model,
        1.0 / esc.drive.period_s(),
        cli.model.force_per_nm(),
        cli.interface,
        if cli.dc {
            "distributed clock"
        } else {
            "no distributed clock"
        }
    );
    loop {
        while esc.sync0() {}
        if looked.elapsed() > Duration::from_millis(10) {
            looked = Instant::now();
            if let Some(path) = &cli.control {
                control.look(path, &mut esc);
            }
            if reported.elapsed() > Duration::from_secs(1) {
                reported = Instant::now();
                report(&esc);
            }
        }
        // The watchdog runs from the entry into Op or the last process data.
        if esc.in_op() && !was_op {
            last_pd = Instant::now();
        }
        was_op = esc.in_op();
        if last_pd.elapsed() > SM_WATCHDOG {
            esc.watchdog_expired();
        }
        let wait_us = esc
            .dc
            .as_ref()
            .map_or(10_000, |dc| dc.until_next_us(10_000));
        let Some(n) = sock
            .recv_within_us(&mut buf, wait_us)
            .map_err(|e| e.to_string())?
        else {
            continue;
        };
        // A pulse due before this frame came is taken first (the frame was sent after it).
        while esc.sync0() {}
        // EtherCAT frames from a MainDevice only (our own answers have the U/L bit set).
        if n < 16 || buf[12..14] != [0x88, 0xa4] || buf[6] & 0x02 != 0 || control.silent {
            continue;
        }
        // Not EtherCAT PDUs (header type 1): echoed as they are, the raw ping-pong that the
        // round-trip bench compares the drive's answers with.
        if buf[15] >> 4 != 1 {
            buf[6] |= 0x02;
            sock.send(&buf[..n]).map_err(|e| e.to_string())?;
            continue;
        }
        let len = (u16::from_le_bytes([buf[14], buf[15]]) & 0x07ff) as usize;
        let end = (16 + len).min(n);
        if esc.frame(&mut buf[16..end]) {
            last_pd = Instant::now();
        }
        buf[6] |= 0x02;
        sock.send(&buf[..n]).map_err(|e| e.to_string())?;
    }
}

/// The drive's cycles so far, for the tests to read in its log.
fn report(esc: &esc::Esc) {
    let sync0 = esc.dc.as_ref().map_or(String::new(), |dc| {
        format!("SYNC0 pulses {} ({} late), ", dc.pulses, dc.late)
    });
    eprintln!(
        "ethercat-drive: {sync0}cycles in Op {}, with a new frame {}, with two {}",
        esc.op_cycles, esc.op_cycles_fresh, esc.op_cycles_two
    );
}

fn main() -> ExitCode {
    match parse().and_then(run) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ethercat-drive: {e}");
            ExitCode::FAILURE
        }
    }
}
