//! The loop's IPC calls (receive, send_copy) must not allocate once the ports are connected.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use ipc_types::{ActuatorCommand, AxisPorts, EncoderSample, services};

struct Counting;
static ON: AtomicBool = AtomicBool::new(false);
static N: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to System.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if ON.load(Ordering::Relaxed) {
            N.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract.
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static A: Counting = Counting;

fn count<R>(f: impl FnOnce() -> R) -> (R, u64) {
    N.store(0, Ordering::SeqCst);
    ON.store(true, Ordering::SeqCst);
    let r = f();
    ON.store(false, Ordering::SeqCst);
    (r, N.load(Ordering::SeqCst))
}

#[test]
fn loop_side_ipc_calls_allocate_nothing_after_connection() {
    let axis = format!("alloc-{}", std::process::id());
    let node = services::node("alloc-test").unwrap();
    // The plant side publishes encoder samples; the loop receives them.
    let encoder = AxisPorts::new(&node, &axis).encoder().publisher().unwrap();
    let sub = AxisPorts::new(&node, &axis).encoder().subscriber().unwrap();
    // The loop writes commands; the plant side reads them.
    let writer = AxisPorts::new(&node, &axis).command().writer().unwrap();
    let reader = AxisPorts::new(&node, &axis)
        .command()
        .reader()
        .unwrap()
        .unwrap();
    let sample = EncoderSample {
        cycle: 0,
        timestamp_ns: 0,
        position_m: 0.0,
        applied_force_n: 0.0,
        flags: 0,
        reserved: 0,
    };
    let cmd = ActuatorCommand {
        cycle: 0,
        timestamp_ns: 0,
        force_n: 1.0,
        flags: 0,
        reserved: 0,
    };
    for _ in 0..10 {
        encoder.send_copy(sample).unwrap();
        while sub.receive().unwrap().is_some() {}
        writer.write(cmd);
    }
    let mut sent = 0;
    let (_, receives) = count(|| {
        for i in 0..1000 {
            if i % 2 == 0 {
                // Sending is the plant's business; only the receive is counted below.
                ON.store(false, Ordering::SeqCst);
                encoder.send_copy(sample).unwrap();
                sent += 1;
                ON.store(true, Ordering::SeqCst);
            }
            let _ = sub.receive().unwrap();
        }
    });
    let (_, writes) = count(|| {
        for i in 0..1000 {
            writer.write(ActuatorCommand { cycle: i, ..cmd });
        }
    });
    let (last, reads) = count(|| {
        let mut last = cmd;
        for _ in 0..1000 {
            last = reader.read();
        }
        last
    });
    assert_eq!(sent, 500);
    assert_eq!(last.cycle, 999);
    assert_eq!(
        (receives, writes, reads),
        (0, 0, 0),
        "allocations in 1000 receive / command write / command read"
    );
}
