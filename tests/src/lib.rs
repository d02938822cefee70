//! Helpers for the end-to-end tests: locate the real binaries, write per-test configs,
//! start and stop processes, talk to the daemon with `tuner-client`, and watch the axis's
//! services from the test process.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ipc_types::{EncoderSample, TraceSample, services};
use plant_emulator::adapter::MAX_CATCH_UP_NS;

/// The directory of the release binaries (`cargo build --workspace --release`).
pub fn bin_dir() -> PathBuf {
    // target/release/deps/<test binary> -> target/release
    let exe = std::env::current_exe().expect("test binary path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target dir")
        .to_path_buf()
}

/// A binary of the workspace; panics with the command to run if it is not built.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is missing: run `cargo build --workspace --release` first",
        p.display()
    );
    p
}

/// The loop thread at SCHED_FIFO 80 on core 1 (the emulators run at 70 on core 0), so that
/// builds running beside the tests do not starve the loop.
pub const RT: &str = "cpu = 1\npriority = 80";

/// Takes this test binary's turn for a stack that keeps the CPUs busy: SCHED_FIFO threads
/// (two such stacks at once on 2 cores run into the kernel's RT throttling, 50 ms of every
/// second by default, which the watchdog rightly takes for missing samples), or a lockstep
/// loop at full speed (whose trace subscribers must keep up).
pub fn realtime_turn() -> std::sync::MutexGuard<'static, ()> {
    static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    // A failed test poisons the lock; the next one still gets its turn.
    TURN.lock().unwrap_or_else(|e| e.into_inner())
}

/// A unique axis name for one test (tests run in parallel).
pub fn axis(test: &str) -> String {
    let mut a = format!("t{}-{test}", std::process::id());
    a.truncate(32);
    a
}

/// A scratch directory for one test.
pub fn scratch(axis: &str) -> PathBuf {
    let d = std::env::temp_dir().join("servo-tests").join(axis);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

/// Writes `text` to `dir/name` and returns the path.
pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write config");
    p
}

/// A daemon config for the wafer stage (ISMC, SMC mode, the wafer-exchange move).
pub fn ismc_daemon_config(axis: &str, extra_rt: &str, max_bad_cycles: u32) -> String {
    let loop_setup = loop_setup(extra_rt, max_bad_cycles);
    format!(
        r#"axis = "{axis}"
rate_hz = 5000.0
[law]
law = "ismc"
mode = "smc"
kappa = 40.0
eps = 0.02
{loop_setup}[limits]
position_m = 1.0
error_m = 0.5
command_n = 10000.0
[profiles.default]
velocity_mps = 1.0
accel_mps2 = 10.0
jerk_mps3 = 1000.0
[profiles.slow]
velocity_mps = 0.05
accel_mps2 = 0.5
jerk_mps3 = 50.0
"#
    )
}

/// The `[realtime]` and `[watchdog]` sections every test daemon shares: memory not locked
/// (the tests run many daemons), `extra_rt` for core and priority, 50 ms sample age.
fn loop_setup(extra_rt: &str, max_bad_cycles: u32) -> String {
    format!(
        r#"[realtime]
lock_memory = false
{extra_rt}
[watchdog]
max_bad_cycles = {max_bad_cycles}
max_sample_age_us = 50000
lockstep_timeout_ms = 100
"#
    )
}

/// A daemon config for the linear-motor stage (PFVSTA, the Fig. 6 gains) at 10 kHz.
pub fn pfvsta_daemon_config(axis: &str, extra_rt: &str, max_bad_cycles: u32) -> String {
    let loop_setup = loop_setup(extra_rt, max_bad_cycles);
    format!(
        r#"axis = "{axis}"
rate_hz = 10000.0
[law]
law = "pfvsta"
k1 = 33.0
k2 = 10000.0
xi = 0.5
a = 0.5
h1 = {{ per_accel = 0.01, base = 40.0 }}
h2 = {{ per_accel = 0.01, base = 20.0 }}
{loop_setup}[limits]
position_m = 1.0
error_m = 0.05
command_n = 100.0
[profiles.default]
velocity_mps = 0.1
accel_mps2 = 10.0
jerk_mps3 = 2000.0
"#
    )
}

/// The wafer-stage emulator config: f_d = −20 N, 1 nm noise (seed 5000).
pub fn wafer_plant_config(axis: &str, timeout_cycles: u64, faults: &str) -> String {
    format!(
        r#"axis = "{axis}"
[plant]
model = "seed000"
[stage]
force_disturbance_n = {{ at_s = 0.0, value = -20.0 }}
noise_std_m = 1e-9
noise_seed = 5000
[watchdog]
command_timeout_cycles = {timeout_cycles}
[realtime]
cpu = 0
priority = 70
[poll]
spin_us = 20
sleep_us = 10
{faults}
"#
    )
}

/// The linear-motor emulator config: the 0.1 V step disturbance at 0.2 s, 0.1 µm noise.
pub fn linear_plant_config(axis: &str, timeout_cycles: u64) -> String {
    format!(
        r#"axis = "{axis}"
[plant]
model = "seed002"
rate_hz = 10000.0
[stage]
force_disturbance_n = {{ at_s = 0.2, value = 0.1 }}
noise_std_m = 1e-7
noise_seed = 2
[watchdog]
command_timeout_cycles = {timeout_cycles}
[realtime]
cpu = 0
priority = 70
[poll]
spin_us = 20
sleep_us = 10
"#
    )
}

/// Starts `recorder --axis AXIS record --out FILE extra..` and waits until it is subscribed.
pub fn start_recorder(axis: &str, dir: &Path, out: &Path, extra: &[&str]) -> Proc {
    let mut args = vec!["--axis", axis, "record", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let p = Proc::start("recorder", &args, dir.join("recorder.log"));
    let t0 = Instant::now();
    while !p.log_text().contains("recording axis") {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "recorder did not start: {}",
            p.log_text()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    p
}

/// Stops the recorder `rec` (SIGTERM: its file is then whole) and runs `tuner-client` with
/// `args` on what it recorded; fails on either's error. The tool's (stdout, stderr).
pub fn from_the_recording(rec: &mut Proc, args: &[&str]) -> (String, String) {
    assert_eq!(
        rec.terminate(Duration::from_secs(20)),
        Some(0),
        "{}",
        rec.log_text()
    );
    let o = run("tuner-client", args);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{stderr}");
    (String::from_utf8_lossy(&o.stdout).into_owned(), stderr)
}

/// Lockstep needs no real-time priority; the plant at SCHED_FIFO, spinning on its core,
/// would only crowd out the trace readers (a test's, the tuner's).
pub fn calm(plant_cfg: String) -> String {
    plant_cfg.replace("priority = 70", "")
}

/// A plant config whose stage is braked while no Enabled loop drives it: under the −20 N
/// force a disabled stage would otherwise drift for as long as the enable takes to come
/// (in lockstep, seconds of plant time).
pub fn braked(plant_cfg: String) -> String {
    plant_cfg.replace("[stage]\n", "[stage]\nbrake_when_safe = true\n")
}

/// An emulator and a daemon for one axis, from their config texts (written to `servo.toml`
/// and `plant.toml` in the axis's scratch directory).
pub struct Stack {
    /// The scratch directory: configs and logs.
    pub dir: PathBuf,
    /// The plant-emulator.
    pub plant: Proc,
    /// The servo-daemon.
    pub daemon: Proc,
}

impl Stack {
    /// Starts the daemon (with `daemon_args` after its `--config`), waits for its status,
    /// then the plant: a plant that starts alone runs free (no command to wait for), and the
    /// daemon would then start by skipping to the newest of its samples.
    pub fn start(axis: &str, daemon_cfg: &str, plant_cfg: &str, daemon_args: &[&str]) -> Stack {
        let dir = scratch(axis);
        let dcfg = write(&dir, "servo.toml", daemon_cfg);
        let pcfg = write(&dir, "plant.toml", plant_cfg);
        let mut args = vec!["--config", dcfg.to_str().unwrap()];
        args.extend_from_slice(daemon_args);
        let daemon = Proc::start("servo-daemon", &args, dir.join("servo.log"));
        status(axis, Duration::from_secs(10));
        // A lockstep daemon needs a lockstep plant; every other clock has the plant's own.
        let mut plant_args = vec!["--config", pcfg.to_str().unwrap()];
        if daemon_args.contains(&"lockstep") {
            plant_args.extend(["--clock", "lockstep"]);
        }
        let plant = Proc::start("plant-emulator", &plant_args, dir.join("plant.log"));
        Stack { dir, plant, daemon }
    }

    /// Shuts the daemon down (its last trace samples go out first; it must exit 0), then
    /// the plant.
    pub fn stop(mut self, axis: &str) {
        command_ok(axis, &["shutdown"]);
        assert_eq!(
            self.daemon.wait(Duration::from_secs(10)),
            Some(0),
            "{}",
            self.daemon.log_text()
        );
        self.plant.terminate(Duration::from_secs(5));
    }
}

/// The wafer stage (−20 N, 1 nm noise, braked while disabled) under the ISMC daemon with a
/// 50 ms watchdog (longer than this VM's stalls while other builds run), enabled. `rt` is
/// the loop's `[realtime]` lines; in lockstep the emulator runs at SCHED_OTHER (see [`calm`]).
pub fn wafer_stack(axis: &str, rt: &str, lockstep: bool) -> Stack {
    let mut plant_cfg = braked(wafer_plant_config(axis, 100, ""));
    let mut clock: &[&str] = &[];
    if lockstep {
        plant_cfg = calm(plant_cfg);
        clock = &["--clock", "lockstep"];
    }
    let stack = Stack::start(axis, &ismc_daemon_config(axis, rt, 250), &plant_cfg, clock);
    command_ok(axis, &["enable"]);
    stack
}

/// A process started by a test; killed (SIGKILL) when dropped if still running.
pub struct Proc {
    /// The child.
    pub child: Child,
    /// Where its stderr goes.
    pub log: PathBuf,
}

impl Proc {
    /// Starts `bin args`, stderr to `log`.
    pub fn start(bin_name: &str, args: &[&str], log: PathBuf) -> Self {
        let f = std::fs::File::create(&log).expect("log file");
        let child = Command::new(bin(bin_name))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(f)
            .spawn()
            .expect("spawn");
        Self { child, log }
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGKILL, and reap.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM, then wait up to `timeout` for the exit; returns its status code.
    pub fn terminate(&mut self, timeout: Duration) -> Option<i32> {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.pid().to_string())
            .status();
        self.wait(timeout)
    }

    /// Waits up to `timeout` for the exit.
    pub fn wait(&mut self, timeout: Duration) -> Option<i32> {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Ok(Some(s)) = self.child.try_wait() {
                return s.code();
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    /// The stderr written so far.
    pub fn log_text(&self) -> String {
        let mut s = String::new();
        if let Ok(mut f) = std::fs::File::open(&self.log) {
            let _ = f.read_to_string(&mut s);
        }
        s
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.kill9();
        }
    }
}

/// Runs a binary to completion.
pub fn run(bin_name: &str, args: &[&str]) -> Output {
    Command::new(bin(bin_name))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run")
}

/// `BIN args..`: (exit code, stdout, stderr). The code is `None` if a signal (an abort on
/// panic) ended it.
pub fn exec(bin_name: &str, args: &[&str]) -> (Option<i32>, String, String) {
    let out = run(bin_name, args);
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `recorder info FILE --json extra..`, which must succeed.
pub fn info_json(file: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["info", file.to_str().unwrap(), "--json"];
    args.extend_from_slice(extra);
    let (code, out, err) = exec("recorder", &args);
    assert_eq!(code, Some(0), "info {}: {err}", file.display());
    serde_json::from_str(out.trim()).expect("info JSON")
}

/// Messages on the channel whose topic ends with `/stream`, in `info`'s JSON.
pub fn channel_count(info: &serde_json::Value, stream: &str) -> u64 {
    info["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| {
            c["topic"]
                .as_str()
                .unwrap()
                .ends_with(&format!("/{stream}"))
        })
        .map_or(0, |c| c["messages"].as_u64().unwrap())
}

/// 4 KiB of xorshift noise, the same bytes every run: a file that is not a recording.
pub fn noise() -> Vec<u8> {
    let mut noise = Vec::new();
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for _ in 0..4096 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        noise.push(x as u8);
    }
    noise
}

/// `tuner-client --axis AXIS args...`: (accepted, stdout+stderr).
pub fn tuner(axis: &str, args: &[&str]) -> (bool, String) {
    let mut a = vec!["--axis", axis];
    a.extend_from_slice(args);
    let out = run("tuner-client", &a);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// `tuner-client gains get --json`: the gains in force, their version and the committed one.
pub fn gains_json(axis: &str) -> serde_json::Value {
    let (ok, text) = tuner(axis, &["gains", "get", "--json"]);
    assert!(ok, "{text}");
    serde_json::from_str(text.trim()).expect("gains JSON")
}

/// Whether a `tune --json` table `rows` ran all `n` experiments, or fewer because the
/// update proposed the very gains just tried (the tuner stops there, converged).
pub fn all_or_converged(rows: &serde_json::Value, n: usize) -> bool {
    let rows = rows.as_array().map(Vec::as_slice).unwrap_or_default();
    let converged = rows.last().is_some_and(|r| r["next"] == r["tried"]);
    rows.len() == n || (rows.len() > 1 && rows.len() < n && converged)
}

/// The daemon's status as JSON (waits up to `timeout` for a daemon to answer).
pub fn status(axis: &str, timeout: Duration) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let (ok, text) = tuner(axis, &["status", "--json"]);
        if ok {
            return serde_json::from_str(text.trim()).expect("status JSON");
        }
        assert!(t0.elapsed() < timeout, "no status from axis {axis}: {text}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits until `cond(status)` holds; returns the status that satisfied it.
pub fn wait_status(
    axis: &str,
    timeout: Duration,
    what: &str,
    cond: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let s = status(axis, timeout);
        if cond(&s) {
            return s;
        }
        assert!(
            t0.elapsed() < timeout,
            "timed out waiting for {what}; last status {s}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Sends a control command that must be accepted; retries while the daemon reports no
/// sample yet (the plant is starting). Returns the daemon's message.
pub fn command_ok(axis: &str, args: &[&str]) -> String {
    let t0 = Instant::now();
    loop {
        let (ok, text) = tuner(axis, args);
        if ok {
            return text;
        }
        if t0.elapsed() > Duration::from_secs(10) {
            let (_, status) = tuner(axis, &["status"]);
            panic!("tuner-client {args:?} refused: {text}\nstatus: {status}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The last number in a message such as "enabled at cycle 1234".
pub fn cycle_in(msg: &str) -> u64 {
    msg.split_whitespace()
        .filter_map(|w| w.trim_matches(|c: char| !c.is_ascii_digit()).parse().ok())
        .next_back()
        .expect("a cycle number")
}

/// Collects every sample of a service of the axis on a thread of the test process.
pub struct Recorder<T> {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Vec<T>>>,
}

impl<T: Send + 'static> Recorder<T> {
    /// Stops and returns what was collected.
    pub fn finish(mut self) -> Vec<T> {
        self.stop.store(true, Ordering::SeqCst);
        self.handle
            .take()
            .expect("running")
            .join()
            .expect("recorder thread")
    }
}

fn recorder<T: Copy + Send + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(
    axis: &str,
    open: fn(
        &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
        &str,
    ) -> iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, T, ()>,
) -> Recorder<T> {
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = Arc::clone(&stop);
    let axis = axis.to_string();
    let (tx, rx) = std::sync::mpsc::channel();
    let handle = std::thread::spawn(move || {
        let node = services::node(&format!("test-recorder.{axis}")).expect("node");
        let sub = open(&node, &axis);
        tx.send(()).expect("ready");
        let mut v = Vec::with_capacity(1 << 20);
        loop {
            let stopping = s2.load(Ordering::SeqCst);
            let mut got = false;
            while let Ok(Some(s)) = sub.receive() {
                v.push(*s.payload());
                got = true;
            }
            if stopping {
                break;
            }
            if !got {
                std::thread::sleep(Duration::from_micros(50));
            }
        }
        v
    });
    rx.recv().expect("recorder ready");
    Recorder {
        stop,
        handle: Some(handle),
    }
}

/// Records the trace of `axis`.
pub fn record_trace(axis: &str) -> Recorder<TraceSample> {
    recorder(axis, |n, a| {
        ipc_types::AxisPorts::new(n, a)
            .trace()
            .subscriber()
            .expect("trace subscriber")
    })
}

/// Records the encoder samples of `axis`.
pub fn record_encoder(axis: &str) -> Recorder<EncoderSample> {
    recorder(axis, |n, a| {
        ipc_types::AxisPorts::new(n, a)
            .encoder()
            .subscriber()
            .expect("encoder subscriber")
    })
}

/// A control request of `kind` (a move: to `target_m`) straight over the axis's control
/// service: why the daemon refused it ([`ipc_types::Refusal::None`]: accepted), and its words.
pub fn control_reply(
    axis: &str,
    kind: ipc_types::RequestKind,
    target_m: f64,
) -> (ipc_types::Refusal, String) {
    let node = services::node(&format!("test-control.{axis}")).expect("node");
    let client = ipc_types::AxisPorts::new(&node, axis)
        .control()
        .client()
        .expect("control client");
    let mut req = ipc_types::ControlRequest::new(kind);
    req.target_m = target_m;
    let pending = client.send_copy(req).expect("send");
    let t0 = Instant::now();
    let reply = loop {
        if let Some(r) = pending.receive().expect("receive") {
            break *r.payload();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "no reply to {kind:?}"
        );
        std::thread::sleep(Duration::from_millis(1));
    };
    let why = ipc_types::Refusal::try_from(reply.refusal).expect("a refusal code");
    assert_eq!(reply.accepted == 1, why == ipc_types::Refusal::None);
    (why, ipc_types::get_str(&reply.message).to_string())
}

/// The newest command on the axis (None if no daemon ever created the channel).
pub fn current_command(axis: &str) -> Option<ipc_types::ActuatorCommand> {
    let node = services::node(&format!("test-command.{axis}")).ok()?;
    let r = ipc_types::AxisPorts::new(&node, axis)
        .command()
        .reader()
        .ok()??;
    Some(r.read())
}

/// The Python of a virtual environment with the `mcap` package: `$MCAP_PYTHON` (set by
/// .ci/run), else one made under target/ on first use.
pub fn mcap_python() -> PathBuf {
    if let Some(p) = std::env::var_os("MCAP_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = bin_dir().join("..").join("mcap-venv");
    let py = venv.join("bin").join("python");
    let ok = |py: &Path| {
        Command::new(py)
            .args(["-c", "import mcap, zstandard"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !ok(&py) {
        let made = Command::new("python3")
            .args(["-m", "venv", venv.to_str().unwrap()])
            .status()
            .expect("python3 -m venv");
        assert!(made.success(), "python3 -m venv failed");
        let pip = Command::new(venv.join("bin").join("pip"))
            .args(["install", "-q", "mcap", "zstandard"])
            .status()
            .expect("pip");
        assert!(pip.success(), "pip install mcap zstandard failed");
    }
    py
}

/// Whether two encoder samples, `a` before `b`, lie on the plant's own grid of `period_ns`:
/// stamped exactly the cycles apart, or one cycle apart across a stall of the plant process
/// that it took as paused time (the instants it slept through, more than
/// [`MAX_CATCH_UP_NS`], skipped on the same grid: a whole number of periods).
pub fn on_the_plants_grid(a: &EncoderSample, b: &EncoderSample, period_ns: u64) -> bool {
    let dt = b.timestamp_ns - a.timestamp_ns;
    let dc = b.cycle - a.cycle;
    dt == dc * period_ns || (dc == 1 && dt % period_ns == 0 && dt > MAX_CATCH_UP_NS)
}

/// The periods from the one sample `from` first shows to the one sample `to` first shows
/// (indices into `samples`, in order): exact where the plant published every period; where
/// it latched periods it could not publish (a stall of its own), the range they leave open.
pub fn periods_between(
    samples: &[EncoderSample],
    from: usize,
    to: usize,
) -> std::ops::RangeInclusive<u64> {
    let after_previous = |i: usize| {
        if i == 0 {
            samples[0].cycle
        } else {
            samples[i - 1].cycle + 1
        }
    };
    (after_previous(to) - samples[from].cycle)..=(samples[to].cycle - after_previous(from))
}

/// The sync instants a plant-emulator latched but could not publish in time (its exit line,
/// in `log`): the gaps its encoder stream has by design.
pub fn plant_unpublished(log: &str) -> u64 {
    let line = log
        .lines()
        .rfind(|l| l.contains("plant-emulator: stopped:"))
        .unwrap_or_else(|| panic!("the plant did not log its exit: {log}"));
    let before = line
        .split(" sync instants latched but not published")
        .next()
        .expect("the unpublished count");
    before
        .rsplit(' ')
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count in {line:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(cycle: u64, timestamp_ns: u64) -> EncoderSample {
        EncoderSample {
            cycle,
            timestamp_ns,
            position_m: 0.0,
            applied_force_n: 0.0,
            flags: 0,
            reserved: 0,
        }
    }

    #[test]
    fn a_pause_of_the_plant_is_on_its_grid_from_the_first_whole_period_past_the_limit() {
        let t = 3_838_512_442_584;
        // (cycle after 1021, ns after it, on the grid): CI's case first, six periods slept
        // through (1.2 ms > 1 ms) and taken as paused time; then four cycles in four periods;
        // then off the grid: not a whole number of periods, or a pause no longer than the
        // limit.
        for (cycle, dt, on) in [
            (1022, 1_200_000, true),
            (1025, 800_000, true),
            (1022, 1_300_000, false),
            (1022, 1_000_000, false),
            (1022, 210_000, false),
        ] {
            assert_eq!(
                on_the_plants_grid(&at(1021, t), &at(cycle, t + dt), 200_000),
                on,
                "cycle {cycle} {dt} ns after 1021"
            );
        }
    }
}
