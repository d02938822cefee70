//! systemd readiness and watchdog (sd_notify), from the control thread.
//!
//! READY=1 goes out once the real-time loop has run its first cycles; WATCHDOG=1 only while
//! the loop's cycle counter moves, so a stalled loop (stuck in a wait, starved, or dead)
//! stops the pings and systemd restarts the unit. Without NOTIFY_SOCKET (not started by
//! systemd) every call is a no-op. The protocol is one datagram per message on a Unix
//! socket (a path, or an abstract name when it starts with '@'); std has all of it.

use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::{Duration, Instant};

/// The notification socket of the service manager.
struct Socket {
    sock: UnixDatagram,
    addr: SocketAddr,
}

impl Socket {
    fn from_env() -> Option<Self> {
        let path = std::env::var_os("NOTIFY_SOCKET")?;
        let bytes = path.as_encoded_bytes();
        let addr = if let Some(name) = bytes.strip_prefix(b"@") {
            use std::os::linux::net::SocketAddrExt;
            SocketAddr::from_abstract_name(name).ok()?
        } else {
            SocketAddr::from_pathname(std::path::Path::new(&path)).ok()?
        };
        Some(Self {
            sock: UnixDatagram::unbound().ok()?,
            addr,
        })
    }

    fn send(&self, msg: &str) {
        // Best effort, like sd_notify(3): a missing manager must not stop the daemon.
        let _ = self.sock.send_to_addr(msg.as_bytes(), &self.addr);
    }
}

/// Tells systemd when the daemon is ready and that its loop is alive.
pub struct Supervisor {
    socket: Option<Socket>,
    ping_every: Option<Duration>,
    ready: bool,
    last_cycles: u64,
    last_ping: Instant,
}

impl Supervisor {
    /// From the environment systemd gives a `Type=notify` service (NOTIFY_SOCKET, and
    /// WATCHDOG_USEC with WatchdogSec=); pings go out at half the watchdog period.
    pub fn from_env() -> Self {
        let socket = Socket::from_env();
        let for_us =
            std::env::var("WATCHDOG_PID").map_or(true, |p| p.parse() == Ok(std::process::id()));
        let ping_every = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .filter(|_| for_us)
            .map(|us| Duration::from_micros(us / 2));
        Self {
            socket,
            ping_every,
            ready: false,
            last_cycles: 0,
            last_ping: Instant::now(),
        }
    }

    /// Called by the control thread every few ms with the loop's cycle count.
    pub fn tick(&mut self, cycles: u64) {
        let Some(socket) = &self.socket else { return };
        if !self.ready && cycles > 0 {
            socket.send("READY=1\nSTATUS=loop running");
            self.ready = true;
        }
        let Some(every) = self.ping_every else { return };
        if self.ready && cycles != self.last_cycles && self.last_ping.elapsed() >= every {
            socket.send("WATCHDOG=1");
            self.last_cycles = cycles;
            self.last_ping = Instant::now();
        }
    }

    /// Says the daemon is going down (on SIGTERM or a shutdown request).
    pub fn stopping(&self) {
        if let Some(s) = &self.socket {
            s.send("STOPPING=1");
        }
    }
}
