//! The EtherCAT frame round trip beside a raw AF_PACKET ping-pong of frames of the same
//! size on the same interface, in one run, the two alternating period by period: what
//! ethercrab and the drive add to the wire.
//!
//! ```sh
//! # a veth pair, the emulated drive (tests/ethercat-drive) in a namespace on its far end:
//! cargo run --release -p ethercat-adapter --example rtt_bench -- ecm0 10000
//! ```
//! The drive echoes frames that are not EtherCAT PDUs unprocessed: those are the ping-pong.

use ethercat_adapter::bus::{Bus, Exchange};
use ethercat_adapter::raw_socket::RawSocket;
use ethercat_adapter::stats::Histogram;

const PERIOD_NS: u64 = 200_000;

fn main() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let interface = args.next().ok_or("usage: rtt_bench INTERFACE [FRAMES]")?;
    let n: u64 = args
        .next()
        .map_or(Ok(10_000), |s| s.parse())
        .map_err(|e| format!("FRAMES: {e}"))?;
    let mut cyclic = Bus::scan(&interface)?.into_op(PERIOD_NS, None)?;
    // The cyclic frame as ethercrab sends it: an LRW of the process data and an FPRD of the
    // AL status, in one Ethernet frame.
    let (outs, ins) = cyclic.lengths(0).ok_or("no SubDevice 0")?;
    let len = 14 + 2 + (12 + outs + ins) + 12 + 2;
    let sock = RawSocket::open(&interface).map_err(|e| e.to_string())?;
    let mut frame = vec![0u8; len.max(60)];
    frame[0..6].fill(0xff);
    frame[6..12].copy_from_slice(&[0x10; 6]);
    frame[12..14].copy_from_slice(&[0x88, 0xa4]);
    // EtherCAT header type 0: not PDUs, echoed by the drive as it is.
    frame[14..16].copy_from_slice(&((len - 16) as u16).to_le_bytes());
    let (mut ecat, mut raw) = (Histogram::default(), Histogram::default());
    let (mut lost, mut raw_lost) = (0, 0);
    let mut buf = [0u8; 1600];
    // One period an EtherCAT frame, the next a raw one, so that both see the same host:
    // a load that comes and goes during the run falls on both alike.
    let mut t = servo_rt::now_ns();
    for _ in 0..n {
        t = t.max(servo_rt::now_ns()) + PERIOD_NS;
        servo_rt::sleep_until(t);
        let start = servo_rt::now_ns();
        match cyclic.exchange(0, |_| {}, |_| {}) {
            Exchange::Ok => ecat.record(servo_rt::now_ns() - start),
            _ => lost += 1,
        }
        // Each socket sees the other's replies too: ours are drained here, untimed (the
        // bus skips the raw echo waiting in its socket at its next frame, one read more
        // in its round trip).
        while let Ok(Some(_)) = sock.recv_within_us(&mut buf, 0) {}
        t += PERIOD_NS;
        servo_rt::sleep_until(t);
        let start = servo_rt::now_ns();
        sock.send(&frame).map_err(|e| e.to_string())?;
        let mut back = false;
        while let Ok(Some(m)) = sock.recv_within_us(&mut buf, PERIOD_NS / 1000) {
            if m >= 16 && buf[15] >> 4 == 0 && buf[6] & 0x02 != 0 {
                raw.record(servo_rt::now_ns() - start);
                back = true;
                break;
            }
        }
        raw_lost += u64::from(!back);
    }
    let q = |h: &Histogram| [0.5, 0.99, 0.999].map(|p| h.quantile_us(p) as f64);
    let (e, r) = (q(&ecat), q(&raw));
    println!(
        "frames of {len} bytes, {n} each, alternating, one every {} µs; lost: {lost} EtherCAT, {raw_lost} raw",
        PERIOD_NS / 1000
    );
    println!(
        "EtherCAT round trip (ethercrab + drive): {}",
        ecat.summary()
    );
    println!("raw AF_PACKET ping-pong (same size):     {}", raw.summary());
    println!(
        "ratio p50 {:.2}  p99 {:.2}  p99.9 {:.2}",
        e[0] / r[0].max(1.0),
        e[1] / r[1].max(1.0),
        e[2] / r[2].max(1.0)
    );
    Ok(())
}
