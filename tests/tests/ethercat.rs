//! The EtherCAT adapter against the emulated CiA 402 drive (`tests/ethercat-drive`, a test
//! fixture) over a veth pair: each test has its own network namespace with the drive in it,
//! and the adapter and servo-daemon outside (shared memory is not network-namespaced).
//! Needs root (netns, raw sockets). Every test's name says `ethercat`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use servo_tests::*;

/// A private network namespace holding one end of a veth pair; the other end is in ours.
/// Removed on drop (also when the test fails).
struct Netns {
    name: String,
    /// Our end: the adapter's interface.
    main_if: String,
    /// The drive's end, in the namespace.
    drive_if: String,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Netns {
    fn new() -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let id = format!(
            "{}{}",
            std::process::id() % 100_000,
            N.fetch_add(1, Ordering::Relaxed)
        );
        let ns = Netns {
            name: format!("ecat{id}"),
            main_if: format!("ecm{id}"),
            drive_if: format!("ecs{id}"),
        };
        let (n, m, d) = (&ns.name, &ns.main_if, &ns.drive_if);
        ip(&["netns", "add", n]).expect("a network namespace (run the tests as root)");
        ip(&["link", "add", m, "type", "veth", "peer", "name", d]).unwrap();
        ip(&["link", "set", d, "netns", n]).unwrap();
        ip(&["link", "set", m, "up"]).unwrap();
        ip(&["-n", n, "link", "set", d, "up"]).unwrap();
        ns
    }

    fn link(&self, up: bool) {
        ip(&["link", "set", &self.main_if, if up { "up" } else { "down" }]).unwrap();
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = ip(&["link", "del", &self.main_if]);
        let _ = ip(&["netns", "del", &self.name]);
    }
}

/// The emulated drive, in the namespace, at SCHED_FIFO on core 0 (it stands in for
/// hardware, which does not share a CPU with the host); killed on drop.
struct Drive {
    child: Child,
    control: PathBuf,
}

impl Drive {
    fn start(ns: &Netns, dir: &Path, extra: &[&str]) -> Self {
        let control = dir.join("drive.control");
        std::fs::write(&control, "").unwrap();
        let log = std::fs::File::create(dir.join("drive.log")).unwrap();
        let exe = bin("ethercat-drive");
        let mut args: Vec<&str> = vec!["netns", "exec", &ns.name];
        // SCHED_FIFO on core 0 where util-linux has the tools (CI's VM does).
        if Command::new("chrt").arg("--version").output().is_ok() {
            args.extend(["chrt", "-f", "75", "taskset", "-c", "0"]);
        }
        args.extend([exe.to_str().unwrap(), "--interface", &ns.drive_if]);
        args.extend(["--control", control.to_str().unwrap()]);
        args.extend_from_slice(extra);
        let child = Command::new("ip")
            .args(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("spawn ethercat-drive");
        // Its socket is open within a few ms; an adapter that scans earlier retries nothing.
        std::thread::sleep(Duration::from_millis(300));
        Drive { child, control }
    }

    /// Writes the fixture's control file (see tests/ethercat-drive).
    fn inject(&self, words: &str) {
        std::fs::write(&self.control, words).unwrap();
    }
}

impl Drop for Drive {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

const MAX_BAD_CYCLES: u32 = 250;

/// The adapter's config; `extra`: sections added after `[drive]` (`[pdo]`, `[bus]`).
fn adapter_config(axis: &str, ifname: &str, extra: &str) -> String {
    format!(
        r#"axis = "{axis}"
interface = "{ifname}"
rate_hz = 5000.0
[drive]
counts_per_m = 1e9
force_per_nm = 100.0
max_force_n = 2000.0
safe = "quick-stop"
{extra}
[watchdog]
command_timeout_cycles = 100
[realtime]
cpu = 0
priority = 70
"#
    )
}

/// Daemon (ISMC, 5 kHz, following the plant), then the adapter on the namespace's veth.
struct EcatStack {
    daemon: Proc,
    adapter: Proc,
}

impl EcatStack {
    fn start(axis: &str, ns: &Netns, extra: &str) -> Self {
        Self::start_with(
            axis,
            &ismc_daemon_config(axis, RT, MAX_BAD_CYCLES),
            &adapter_config(axis, &ns.main_if, extra),
        )
    }

    /// The same from the daemon's and the adapter's config texts.
    fn start_with(axis: &str, daemon_cfg: &str, adapter_cfg: &str) -> Self {
        let dir = scratch(axis);
        let dcfg = write(&dir, "servo.toml", daemon_cfg);
        let acfg = write(&dir, "ethercat.toml", adapter_cfg);
        let daemon = Proc::start(
            "servo-daemon",
            &["--config", dcfg.to_str().unwrap()],
            dir.join("servo.log"),
        );
        status(axis, Duration::from_secs(10));
        let adapter = Proc::start(
            "ethercat-adapter",
            &["--config", acfg.to_str().unwrap()],
            dir.join("adapter.log"),
        );
        wait_log(&adapter, "ethercat-adapter: axis", Duration::from_secs(20));
        EcatStack { daemon, adapter }
    }

    /// Stops the daemon, then the adapter (SIGTERM: it logs its counters); returns its log.
    fn stop(mut self, axis: &str) -> String {
        command_ok(axis, &["shutdown"]);
        self.daemon.wait(Duration::from_secs(10));
        assert_eq!(
            self.adapter.terminate(Duration::from_secs(10)),
            Some(0),
            "{}",
            self.adapter.log_text()
        );
        self.adapter.log_text()
    }
}

/// Waits until `p`'s log holds `what` (fails with the log if it exits or times out).
fn wait_log(p: &Proc, what: &str, timeout: Duration) -> String {
    let t0 = Instant::now();
    loop {
        let log = p.log_text();
        if log.contains(what) {
            return log;
        }
        assert!(
            t0.elapsed() < timeout,
            "no {what:?} within {timeout:?} in:\n{log}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The number before `key` in the log's last line with it ("3 lost frames").
fn count_before(log: &str, key: &str) -> u64 {
    let at = log
        .rfind(key)
        .unwrap_or_else(|| panic!("no {key:?} in {log}"));
    log[..at]
        .split_whitespace()
        .last()
        .unwrap()
        .trim_matches(',')
        .parse()
        .unwrap()
}

/// The number after `key` ("bus cycle allocations 0").
fn count_after(log: &str, key: &str) -> u64 {
    let at = log
        .rfind(key)
        .unwrap_or_else(|| panic!("no {key:?} in {log}"))
        + key.len();
    log[at..]
        .split_whitespace()
        .next()
        .unwrap()
        .trim_matches(',')
        .parse()
        .unwrap()
}

fn lines_in_order(log: &str, wanted: &[&str]) -> Result<(), String> {
    let mut from = 0;
    for w in wanted {
        match log[from..].find(w) {
            Some(i) => from += i + w.len(),
            None => return Err(format!("{w:?} missing or out of order in:\n{log}")),
        }
    }
    Ok(())
}

/// The drive in its namespace, the stack on it, and the axis enabled: where the move and
/// fault tests start. Bind all three: dropping them (stack, drive, namespace) ends the test.
fn enabled_stack(axis: &str) -> (Netns, Drive, EcatStack) {
    let ns = Netns::new();
    let drive = Drive::start(&ns, &scratch(axis), &[]);
    let stack = EcatStack::start(axis, &ns, "");
    command_ok(axis, &["enable"]);
    (ns, drive, stack)
}

#[test]
fn ethercat_bring_up_assigns_the_configured_pdos_by_sdo_and_walks_cia402_in_order() {
    let _rt = realtime_turn();
    let axis = axis("ecat-bringup");
    let ns = Netns::new();
    let _drive = Drive::start(&ns, &scratch(&axis), &[]);
    // Not the default mapping: what is read back must be what this config asked for.
    let pdo = r#"[pdo]
rx = ["target-torque", "controlword"]
tx = ["statusword", "position-actual", "error-code"]"#;
    let stack = EcatStack::start(&axis, &ns, pdo);
    let log = stack.adapter.log_text();
    assert!(
        log.contains("0x1c12 → PDO 0x1600: 0x6071:00 16 bits, 0x6040:00 16 bits\n"),
        "{log}"
    );
    assert!(
        log.contains(
            "0x1c13 → PDO 0x1a00: 0x6041:00 16 bits, 0x6064:00 32 bits, 0x603f:00 16 bits\n"
        ),
        "{log}"
    );
    command_ok(&axis, &["enable"]);
    wait_log(
        &stack.adapter,
        "→ Operation Enabled",
        Duration::from_secs(5),
    );
    command_ok(&axis, &["disable"]);
    let log = wait_log(&stack.adapter, "Quick Stop Active", Duration::from_secs(5));
    lines_in_order(
        &log,
        &[
            "drive: Not Ready To Switch On → Switch On Disabled",
            "drive: Switch On Disabled → Ready To Switch On",
            "drive: Ready To Switch On → Switched On",
            "drive: Switched On → Operation Enabled",
            "drive: Operation Enabled → Quick Stop Active",
        ],
    )
    .unwrap();
    let log = stack.stop(&axis);
    assert_eq!(count_after(&log, "bus cycle allocations"), 0, "{log}");
}

#[test]
fn ethercat_drive_refusing_safe_op_gives_one_clear_line() {
    // Its own network namespace and veth pair too: setting them up and tearing them down
    // holds the kernel's RTNL lock, which stalls the frames of a closed-loop test beside it.
    let _rt = realtime_turn();
    let axis = axis("ecat-refuse");
    let ns = Netns::new();
    let dir = scratch(&axis);
    let _drive = Drive::start(&ns, &dir, &["--refuse", "safeop=0x001d"]);
    let acfg = write(
        &dir,
        "ethercat.toml",
        &adapter_config(&axis, &ns.main_if, ""),
    );
    let out = run("ethercat-adapter", &["--config", acfg.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(
        last.contains("SubDevice 0x1000")
            && last.contains("refused SAFE-OP: AL status code 0x001d"),
        "{err}"
    );
}

#[test]
fn ethercat_probe_rides_out_a_host_pause_in_an_eeprom_read() {
    // Its own network namespace and veth pair too: setting them up and tearing them down
    // holds the kernel's RTNL lock, which stalls the frames of a closed-loop test beside it.
    let _rt = realtime_turn();
    // 40 ms: past ethercrab's default EEPROM timeout (10 ms), within this VM's pauses.
    let ns = Netns::new();
    let dir = scratch(&axis("ecat-probe"));
    let _drive = Drive::start(&ns, &dir, &["--sii-stall-ms", "40"]);
    let out = run("ethercat-adapter", &["probe", "--interface", &ns.main_if]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.starts_with("SubDevice 0 at 0x1000"), "{stdout}");
}

#[test]
fn ethercat_adapter_config_errors_name_the_file_the_key_and_the_reason() {
    let axis = axis("ecat-config");
    let dir = scratch(&axis);
    let cases = [
        (
            "bad-pdo.toml",
            adapter_config(
                &axis,
                "lo",
                "[pdo]\nrx = [\"controlword\"]\ntx = [\"statusword\", \"position-actual\"]",
            ),
            "pdo.rx: must map target-torque",
        ),
        (
            "bad-dc.toml",
            adapter_config(&axis, "lo", DC_SYNC0).replace("rate_hz = 5000.0", "rate_hz = 3000.0"),
            "bus.distributed_clocks: SYNC0 needs a period of whole ns",
        ),
        (
            "bad-report.toml",
            adapter_config(&axis, "lo", "[bus]\nreport_every_s = 0.0"),
            "bus.report_every_s: must be in (0, 86400] s",
        ),
        (
            "bad-frames.toml",
            adapter_config(&axis, "lo", "[bus]\nframes_per_cycle = 2"),
            "bus.frames_per_cycle: 2 needs bus.distributed_clocks = \"sync0\"",
        ),
        (
            "bad-frames3.toml",
            adapter_config(&axis, "lo", &format!("{DC_SYNC0}\nframes_per_cycle = 3")),
            "bus.frames_per_cycle: must be 1 or 2, got 3",
        ),
    ];
    for (name, text, why) in cases {
        let p = write(&dir, name, &text);
        let out = run("ethercat-adapter", &["--config", p.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name}");
        assert!(err.contains(&format!("{}: {why}", p.display())), "{err}");
    }
}

/// The daemon's status once the wafer-exchange move to `target_m` is done.
fn move_and_settle(axis: &str, target_m: f64) -> serde_json::Value {
    command_ok(axis, &["move", "--to", &target_m.to_string()]);
    std::thread::sleep(Duration::from_millis(1500));
    wait_status(axis, Duration::from_secs(5), "the move settled", |s| {
        s["state"] != "enabled" || (s["position_m"].as_f64().unwrap() - target_m).abs() < 1e-6
    })
}

/// The wafer-exchange move (0.2 m) on an enabled axis at rest: J = Σ e² over the 0.15 s
/// after the setpoint ends (`control::ismc::wafer_exchange`), and max |e| in that window.
fn wafer_exchange_cost(axis: &str) -> (f64, f64) {
    let rec = record_trace(axis);
    // At rest first, so that the integrators have settled on the disturbance.
    std::thread::sleep(Duration::from_millis(500));
    command_ok(axis, &["move", "--to", "0.2"]);
    std::thread::sleep(Duration::from_millis(1000));
    let trace = rec.finish();
    let end = trace
        .iter()
        .rposition(|t| t.flags & ipc_types::trace_flags::PROFILE_ACTIVE != 0)
        .expect("the move in the trace");
    let window: Vec<f64> = trace[end + 1..].iter().take(750).map(|t| t.e_m).collect();
    assert_eq!(window.len(), 750, "the trace ends before the window does");
    let j = window.iter().map(|e| e * e).sum();
    (j, window.iter().fold(0.0, |m: f64, e| m.max(e.abs())))
}

#[test]
fn ethercat_closed_loop_wafer_exchange_move_completes_beside_the_emulator() {
    let _rt = realtime_turn();
    let axis = axis("ecat-move");
    let (_ns, _drive, stack) = enabled_stack(&axis);
    let (j, max_e) = wafer_exchange_cost(&axis);
    let there = wait_status(&axis, Duration::from_secs(5), "the move settled", |s| {
        s["state"] != "enabled" || (s["position_m"].as_f64().unwrap() - 0.2).abs() < 1e-6
    });
    assert_eq!(there["state"], "enabled", "{there}");
    let back = move_and_settle(&axis, 0.0);
    assert_eq!(back["state"], "enabled", "{back}");
    assert!(back["error_m"].as_f64().unwrap().abs() < 1e-6, "{back}");
    eprintln!(
        "ethercat move: J {j:.3e} m², max |e| {max_e:.3e} m in the window; {} cycles, command delay p50 {} p99 {} µs, missed {}",
        back["cycles"],
        back["command_delay"]["p50_us"],
        back["command_delay"]["p99_us"],
        back["missed_samples"]
    );
    let log = stack.stop(&axis);
    for l in log
        .lines()
        .filter(|l| l.contains("round trip") || l.contains("stopped:") || l.contains("cycle time"))
    {
        eprintln!("{l}");
    }
    assert_eq!(count_after(&log, "bus cycle allocations"), 0, "{log}");
    // The same move on the plant emulator, same clock mode (the loop following the plant).
    let emu = servo_tests::axis("ecat-move-emu");
    let stack = wafer_stack(&emu, RT, false);
    let (j_emu, max_e_emu) = wafer_exchange_cost(&emu);
    stack.stop(&emu);
    eprintln!(
        "emulator move: J {j_emu:.3e} m², max |e| {max_e_emu:.3e} m; EtherCAT/emulator J ratio {:.2}",
        j / j_emu
    );
    assert!(j.is_finite() && j_emu.is_finite());
}

#[test]
fn ethercat_drive_fault_faults_the_loop_with_its_error_code() {
    let _rt = realtime_turn();
    let axis = axis("ecat-dfault");
    let (_ns, drive, stack) = enabled_stack(&axis);
    wait_log(
        &stack.adapter,
        "→ Operation Enabled",
        Duration::from_secs(5),
    );
    drive.inject("fault=0x7500");
    let st = wait_status(&axis, Duration::from_secs(5), "the drive fault", |s| {
        s["state"] == "faulted"
    });
    assert_eq!(st["last_fault"], "drive fault", "{st}");
    assert!(
        st["fault_detail"]
            .as_str()
            .unwrap()
            .starts_with("drive fault 0x7500"),
        "{st}"
    );
    wait_log(
        &stack.adapter,
        "Operation Enabled → Fault (error code 0x7500)",
        Duration::from_secs(2),
    );
    // The fault stays until the loop is reset: the adapter does not reset the drive while
    // the loop still drives it (a loop that missed the flagged samples would drive on).
    std::thread::sleep(Duration::from_millis(200));
    let log = stack.adapter.log_text();
    assert!(
        !log.contains("drive: Fault →"),
        "the drive was reset behind the loop: {log}"
    );
    // Reset and enable: the adapter resets the drive's fault and walks it back.
    drive.inject("");
    command_ok(&axis, &["reset"]);
    command_ok(&axis, &["enable"]);
    wait_status(&axis, Duration::from_secs(5), "enabled again", |s| {
        s["state"] == "enabled"
    });
    stack.stop(&axis);
}

#[test]
fn ethercat_link_down_mid_move_faults_in_the_configured_cycles_and_recovers_after_reset() {
    let _rt = realtime_turn();
    let axis = axis("ecat-link");
    let (ns, _drive, stack) = enabled_stack(&axis);
    // Twice: the second recovery starts from a bus that has been through one.
    for (round, target) in [(1, 0.2), (2, 0.0)] {
        command_ok(&axis, &["move", "--to", &target.to_string()]);
        std::thread::sleep(Duration::from_millis(100));
        let before = status(&axis, Duration::from_secs(5))["cycle"]
            .as_u64()
            .unwrap();
        ns.link(false);
        let st = wait_status(&axis, Duration::from_secs(5), "the fault", |s| {
            s["state"] == "faulted"
        });
        assert_eq!(st["last_fault"], "fieldbus fault", "{st}");
        let after = st["fault_cycle"].as_u64().unwrap() - before;
        // The watchdog's cycles, plus the few between reading the cycle and the link going down.
        assert!(
            after > u64::from(MAX_BAD_CYCLES) && after < u64::from(MAX_BAD_CYCLES) + 2500,
            "round {round}: faulted {after} cycles after the link went down: {st}"
        );
        ns.link(true);
        // The drive's watchdog took it out of Op; the adapter brings it back once frames flow.
        let backs = |log: &str| log.matches("bus: back after").count();
        let t0 = std::time::Instant::now();
        while backs(&stack.adapter.log_text()) < round {
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "round {round}: no 'bus: back'"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        command_ok(&axis, &["reset"]);
        command_ok(&axis, &["enable"]);
        let st = wait_status(&axis, Duration::from_secs(5), "enabled again", |s| {
            s["state"] == "enabled"
        });
        assert_eq!(
            st["loop_allocations"], 0,
            "round {round}: the loop allocated through a link-down: {st}"
        );
    }
    let log = stack.stop(&axis);
    assert!(
        count_before(&log, "lost frames") > u64::from(MAX_BAD_CYCLES),
        "{log}"
    );
    assert_eq!(count_after(&log, "bus cycle allocations"), 0, "{log}");
}

#[test]
fn ethercat_wrong_working_counter_faults_after_the_configured_count() {
    let _rt = realtime_turn();
    let axis = axis("ecat-wkc");
    let (_ns, drive, stack) = enabled_stack(&axis);
    wait_log(
        &stack.adapter,
        "→ Operation Enabled",
        Duration::from_secs(5),
    );
    drive.inject("wrong-wkc");
    let st = wait_status(&axis, Duration::from_secs(5), "the fault", |s| {
        s["state"] == "faulted"
    });
    assert_eq!(st["last_fault"], "fieldbus fault", "{st}");
    drive.inject("");
    let log = stack.stop(&axis);
    assert!(log.contains("bus: WrongWkc(2)"), "{log}");
    assert!(
        count_before(&log, "wrong working counters") > u64::from(MAX_BAD_CYCLES),
        "{log}"
    );
}

const DC_SYNC0: &str = "[bus]\ndistributed_clocks = \"sync0\"";

/// The drive's periods so far (SYNC0 pulses in Op), of them those with a frame and those
/// with two, from the last report in its log.
fn drive_cycles(drive_log: &str) -> [u64; 3] {
    ["cycles in Op", "with a new frame", "with two"].map(|k| count_after(drive_log, k))
}

/// What a wafer-exchange move on DC SYNC0 showed.
struct DcMove {
    /// J over the window, m², and max |e| there, m.
    j: f64,
    max_e: f64,
    /// The drive's periods during the move, with a frame, with two.
    cycles: u64,
    fresh: u64,
    two: u64,
    /// The adapter's log to its stop, and the drive's.
    log: String,
    drive_log: String,
}

/// The wafer-exchange move and back on DC SYNC0 with `frames` frames per cycle, the
/// histograms logged each second.
fn dc_move(name: &str, frames: u32) -> DcMove {
    let axis = axis(name);
    let ns = Netns::new();
    let dir = scratch(&axis);
    let _drive = Drive::start(&ns, &dir, &[]);
    let stack = EcatStack::start(
        &axis,
        &ns,
        &format!("{DC_SYNC0}\nframes_per_cycle = {frames}\nreport_every_s = 1.0"),
    );
    let drive_log = || std::fs::read_to_string(dir.join("drive.log")).unwrap();
    // The drive reports each second: from one after the bring-up (whose frames come a
    // millisecond apart) to one after the moves.
    std::thread::sleep(Duration::from_millis(1100));
    let before = drive_cycles(&drive_log());
    command_ok(&axis, &["enable"]);
    let (j, max_e) = wafer_exchange_cost(&axis);
    let back = move_and_settle(&axis, 0.0);
    assert_eq!(back["state"], "enabled", "{back}");
    assert!(back["error_m"].as_f64().unwrap().abs() < 1e-6, "{back}");
    std::thread::sleep(Duration::from_millis(1100));
    let after = drive_cycles(&drive_log());
    let [cycles, fresh, two] = [0, 1, 2].map(|i| after[i] - before[i]);
    let log = stack.stop(&axis);
    eprintln!(
        "ethercat DC move, {frames} frame(s) per cycle: J {j:.3e} m², max |e| {max_e:.3e} m; SYNC0 periods in Op {cycles}, with a frame {fresh}, with two {two}; command delay p50 {} p99 {} µs, missed {}",
        back["command_delay"]["p50_us"], back["command_delay"]["p99_us"], back["missed_samples"]
    );
    for l in log.lines().filter(|l| {
        !l.contains("so far")
            && [
                "round trip",
                "after SYNC0",
                "cycle time",
                "command frame",
                "stopped:",
            ]
            .iter()
            .any(|k| l.contains(k))
    }) {
        eprintln!("{l}");
    }
    assert_eq!(count_after(&log, "bus cycle allocations"), 0, "{log}");
    DcMove {
        j,
        max_e,
        cycles,
        fresh,
        two,
        log,
        drive_log: drive_log(),
    }
}

#[test]
fn ethercat_dc_sync0_at_the_loop_period_is_read_back_and_the_loop_runs_on_it() {
    let _rt = realtime_turn();
    let m = dc_move("ecat-dc", 1);
    // Read back by the adapter from the drive's registers, and as the drive took it.
    assert!(
        m.log
            .contains("DC: SYNC0 cycle time 200000 ns, activation 0x03"),
        "{}",
        m.log
    );
    assert!(
        m.log.contains("one frame per cycle, on DC SYNC0"),
        "{}",
        m.log
    );
    assert!(
        m.drive_log
            .contains("SYNC0 cycle time 200000 ns, activation 0x03"),
        "{}",
        m.drive_log
    );
    // The drive ran on its pulses, and our frames came one between each two of them
    // (a host stall costs a few: counted, not failed on).
    assert!(m.cycles > 10_000, "{} SYNC0 cycles in Op", m.cycles);
    assert!(
        m.fresh as f64 > 0.95 * m.cycles as f64,
        "{} of {} SYNC0 periods had a frame",
        m.fresh,
        m.cycles
    );
    // The histograms are in the log while it runs ("so far"), not only at the stop.
    assert!(m.log.contains("so far, frame after SYNC0: n "), "{}", m.log);
    assert!(m.log.contains("frame after SYNC0: n "), "{}", m.log);
    assert!(
        m.j.is_finite() && m.max_e < 1e-3,
        "J {} max |e| {}",
        m.j,
        m.max_e
    );
}

#[test]
fn ethercat_two_frames_per_cycle_send_the_command_in_its_own_period() {
    let _rt = realtime_turn();
    let one = dc_move("ecat-frames1", 1);
    // Only where a host stall held a frame past its pulse into the next period.
    assert!(
        (one.two as f64) < 0.02 * one.cycles as f64,
        "one frame per cycle, yet {} of {} periods had two",
        one.two,
        one.cycles
    );
    assert_eq!(count_before(&one.log, " command frames"), 0, "{}", one.log);
    let two = dc_move("ecat-frames2", 2);
    assert!(
        two.log
            .contains("two frames (inputs, then the command as it comes) per cycle, on DC SYNC0"),
        "{}",
        two.log
    );
    // The command of nearly every period went out in it (a host stall costs a few: counted).
    assert!(
        two.two as f64 > 0.95 * two.cycles as f64,
        "{} of {} SYNC0 periods had the command's frame",
        two.two,
        two.cycles
    );
    assert!(
        two.log.contains("sync → command frame back: n "),
        "{}",
        two.log
    );
    eprintln!("J two frames / one frame: {:.3}", two.j / one.j);
}

#[test]
fn ethercat_dc_asked_of_a_drive_without_dc_says_so_and_runs_free() {
    let _rt = realtime_turn();
    let axis = axis("ecat-nodc");
    let ns = Netns::new();
    let _drive = Drive::start(&ns, &scratch(&axis), &["--no-dc"]);
    let stack = EcatStack::start(&axis, &ns, DC_SYNC0);
    let log = stack.adapter.log_text();
    let line = log
        .lines()
        .find(|l| l.contains("has no distributed clock"))
        .unwrap_or_else(|| panic!("no line on the missing DC in:\n{log}"));
    assert!(
        line.contains("ethercat.toml: bus.distributed_clocks = \"sync0\" but EmuDrive CST has no distributed clock: free run"),
        "{line}"
    );
    assert!(log.contains("one frame per cycle, free run"), "{log}");
    command_ok(&axis, &["enable"]);
    wait_log(
        &stack.adapter,
        "→ Operation Enabled",
        Duration::from_secs(5),
    );
    stack.stop(&axis);
}

/// `measure --to TARGET_M` on an Enabled axis at rest: its JSON.
fn measure_move(axis: &str, target_m: f64) -> serde_json::Value {
    let out = command_ok(axis, &["measure", "--to", &target_m.to_string(), "--json"]);
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"))
}

/// The rate the seed-002 loop runs at over veth here: PFVSTA's 10 kHz leaves 100 µs for a
/// frame's round trip, whose p99.9 on this VM is about that (bench/ethercat-rtt).
const LINEAR_RATE: &str = "rate_hz = 5000.0";

#[test]
fn ethercat_seed002_drive_runs_the_pfvsta_move_beside_the_emulator() {
    let _rt = realtime_turn();
    let axis = axis("ecat-linear");
    let ns = Netns::new();
    let dir = scratch(&axis);
    let _drive = Drive::start(&ns, &dir, &["--model", "seed002", "--rate-hz", "5000"]);
    let daemon =
        pfvsta_daemon_config(&axis, RT, MAX_BAD_CYCLES).replace("rate_hz = 10000.0", LINEAR_RATE);
    // The fixture's seed-002 drive: 2 per N·m, so a per mille of torque is 0.004.
    let adapter = adapter_config(&axis, &ns.main_if, DC_SYNC0)
        .replace("force_per_nm = 100.0", "force_per_nm = 2.0")
        .replace("max_force_n = 2000.0", "max_force_n = 100.0");
    let stack = EcatStack::start_with(&axis, &daemon, &adapter);
    command_ok(&axis, &["enable"]);
    std::thread::sleep(Duration::from_millis(500));
    let ecat = measure_move(&axis, 0.05);
    let st = status(&axis, Duration::from_secs(5));
    assert_eq!(st["state"], "enabled", "{st}");
    assert!(
        (st["position_m"].as_f64().unwrap() - 0.05).abs() < 1e-4,
        "the move did not complete: {st}"
    );
    let log = stack.stop(&axis);
    assert_eq!(count_after(&log, "bus cycle allocations"), 0, "{log}");
    // The same move on the emulated seed-002 stage at the same rate, following the plant.
    let emu = servo_tests::axis("ecat-linear-emu");
    let plant = braked(linear_plant_config(&emu, 200)).replace("rate_hz = 10000.0", LINEAR_RATE);
    let daemon =
        pfvsta_daemon_config(&emu, RT, MAX_BAD_CYCLES).replace("rate_hz = 10000.0", LINEAR_RATE);
    let stack = Stack::start(&emu, &daemon, &plant, &[]);
    command_ok(&emu, &["enable"]);
    std::thread::sleep(Duration::from_millis(500));
    let emulated = measure_move(&emu, 0.05);
    stack.stop(&emu);
    let j = |m: &serde_json::Value| m["cost_m2"].as_f64().unwrap();
    let max_e = |m: &serde_json::Value| m["max_abs_error_m"].as_f64().unwrap();
    eprintln!(
        "seed-002 PFVSTA 5 kHz move 0.05 m: EtherCAT J {:.3e} m², max |e| {:.3e} m, missed {}; emulator J {:.3e} m², max |e| {:.3e} m, missed {}; J ratio {:.2}",
        j(&ecat),
        max_e(&ecat),
        ecat["missed"],
        j(&emulated),
        max_e(&emulated),
        emulated["missed"],
        j(&ecat) / j(&emulated)
    );
    assert!(j(&ecat).is_finite() && j(&emulated).is_finite());
}

/// A restarted adapter is a new publisher of samples: iceoryx2 connects the daemon's loop
/// to it, allocating, on the loop's thread (a manual session of link-downs and adapter
/// restarts showed "loop allocations 280", 35 a restart). That is start-up, not the loop's
/// cycle: the counter is armed again after it, as at the daemon's start.
#[test]
fn ethercat_adapter_restart_is_a_start_up_for_the_loop_allocation_count() {
    let _rt = realtime_turn();
    let axis = axis("ecat-restart");
    let (ns, _drive, mut stack) = enabled_stack(&axis);
    let dir = scratch(&axis);
    for round in 1..=2 {
        ns.link(false);
        wait_status(&axis, Duration::from_secs(5), "the fault", |s| {
            s["state"] == "faulted"
        });
        assert_eq!(stack.adapter.terminate(Duration::from_secs(10)), Some(0));
        ns.link(true);
        // Silent for longer than the warm-up: the plant is gone.
        std::thread::sleep(Duration::from_millis(500));
        stack.adapter = Proc::start(
            "ethercat-adapter",
            &["--config", dir.join("ethercat.toml").to_str().unwrap()],
            dir.join(format!("adapter{round}.log")),
        );
        wait_log(
            &stack.adapter,
            "ethercat-adapter: axis",
            Duration::from_secs(20),
        );
        command_ok(&axis, &["reset"]);
        command_ok(&axis, &["enable"]);
        let st = wait_status(&axis, Duration::from_secs(5), "enabled again", |s| {
            s["state"] == "enabled"
        });
        // Past the warm-up: the count is armed again and the loop's cycle allocates nothing.
        std::thread::sleep(Duration::from_millis(500));
        let st2 = status(&axis, Duration::from_secs(5));
        assert_eq!(st2["state"], "enabled", "{st2}");
        assert_eq!(
            st2["loop_allocations"], 0,
            "round {round}: the loop allocated through an adapter restart: {st} {st2}"
        );
    }
    stack.stop(&axis);
}
