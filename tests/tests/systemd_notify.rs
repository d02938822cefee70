//! systemd integration with a fake NOTIFY_SOCKET: the daemon says READY=1 once its loop runs,
//! pings WATCHDOG=1 while the loop makes progress, and stops pinging when the loop stalls
//! (a lockstep loop waiting for a frozen plant), then resumes when it moves again.

use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use servo_tests::*;

/// The messages that arrive within `window`.
fn messages(sock: &UnixDatagram, window: Duration) -> Vec<String> {
    let t0 = Instant::now();
    let mut out = Vec::new();
    let mut buf = [0u8; 512];
    while t0.elapsed() < window {
        sock.set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        if let Ok(n) = sock.recv(&mut buf) {
            out.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
    }
    out
}

fn signal(pid: u32, sig: &str) {
    assert!(
        Command::new("kill")
            .arg(sig)
            .arg(pid.to_string())
            .status()
            .unwrap()
            .success()
    );
}

#[test]
fn daemon_sends_ready_and_pings_the_watchdog_only_while_the_loop_advances() {
    let axis = axis("sd-notify");
    let dir = scratch(&axis);
    // Lockstep with a long sample timeout: a frozen plant stops the loop's cycles.
    let dcfg = ismc_daemon_config(&axis, RT, 1_000_000)
        .replace("lockstep_timeout_ms = 100", "lockstep_timeout_ms = 60000");
    let dcfg = write(&dir, "servo.toml", &dcfg);
    // The plant at SCHED_OTHER: a spinning FIFO emulator on this 2-core VM would starve the
    // daemon's ordinary control thread, which is what sends the pings (on a real box the unit
    // runs every thread of the daemon at FIFO and the plant is hardware).
    let pcfg = write(
        &dir,
        "plant.toml",
        &calm(wafer_plant_config(&axis, 1000, "")),
    );
    let sock_path = dir.join("notify.sock");
    let _ = std::fs::remove_file(&sock_path);
    let sock = UnixDatagram::bind(&sock_path).unwrap();

    let plant = Proc::start(
        "plant-emulator",
        &["--config", pcfg.to_str().unwrap(), "--clock", "lockstep"],
        dir.join("plant.log"),
    );
    let log = dir.join("servo.log");
    let child = Command::new(bin("servo-daemon"))
        .args(["--config", dcfg.to_str().unwrap(), "--clock", "lockstep"])
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "200000") // pings every 100 ms
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut daemon = Proc { child, log };

    let first = messages(&sock, Duration::from_secs(2));
    assert!(
        first.iter().any(|m| m.lines().any(|l| l == "READY=1")),
        "no READY=1: {first:?}\n{}",
        daemon.log_text()
    );
    let pings = |m: &[String]| m.iter().filter(|m| m.as_str() == "WATCHDOG=1").count();
    assert!(pings(&first) >= 5, "too few pings while running: {first:?}");

    // Freeze the plant: the lockstep loop waits for its next sample and stops advancing.
    signal(plant.pid(), "-STOP");
    let _ = messages(&sock, Duration::from_millis(300)); // pings already under way
    let stalled = messages(&sock, Duration::from_secs(1));
    assert_eq!(
        pings(&stalled),
        0,
        "pinged while the loop stalled: {stalled:?}"
    );

    signal(plant.pid(), "-CONT");
    let resumed = messages(&sock, Duration::from_secs(1));
    assert!(
        pings(&resumed) >= 3,
        "no pings after the loop resumed: {resumed:?}"
    );

    command_ok(&axis, &["shutdown"]);
    let last = messages(&sock, Duration::from_millis(500));
    assert!(last.iter().any(|m| m == "STOPPING=1"), "{last:?}");
    assert_eq!(
        daemon.wait(Duration::from_secs(10)),
        Some(0),
        "{}",
        daemon.log_text()
    );
}
