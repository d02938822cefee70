//! The tuner's connection to one axis: the control and gains services (request/response)
//! and the status and trace streams.

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{Node, ZeroCopySend, ipc};
use ipc_types::{
    ControlReply, ControlRequest, GainsReply, GainsRequest, PROTOCOL_VERSION, RequestKind,
    StatusSample, TraceSample, get_str, put_str, services,
};

/// How long a request may wait for its reply.
const REPLY_TIMEOUT: Duration = Duration::from_secs(5);

/// A connected axis.
pub struct Axis {
    /// The axis name.
    pub name: String,
    node: Node<ipc::Service>,
    control: Client<ipc::Service, ControlRequest, (), ControlReply, ()>,
}

impl Axis {
    /// Connects to the daemon of `name`; a clear error if none serves it.
    pub fn connect(name: &str) -> Result<Self, String> {
        ipc_types::validate_axis(name).map_err(|e| format!("--axis: {e}"))?;
        let node = services::node(&format!("tuner-client.{name}")).map_err(|e| e.to_string())?;
        let control =
            services::control_client(&node, name, PROTOCOL_VERSION).map_err(|e| e.to_string())?;
        Ok(Self {
            name: name.to_string(),
            node,
            control,
        })
    }

    /// A control request; the daemon's message and, for a move, the cycle it starts; `Err`
    /// with the daemon's reason if refused. `pump` runs while the reply is awaited (the tuner
    /// drains the trace meanwhile).
    pub fn command(
        &self,
        kind: RequestKind,
        target_m: f64,
        profile: Option<&str>,
        pump: &mut dyn FnMut() -> Result<(), String>,
    ) -> Result<(String, u64), String> {
        let mut req = ControlRequest::new(kind);
        req.timestamp_ns = ipc_types::monotonic_ns();
        req.target_m = target_m;
        if let Some(p) = profile {
            if p.len() > 31 {
                return Err(format!("--profile: name too long: {p:?}"));
            }
            put_str(&mut req.profile, p);
        }
        let r = call(&self.control, req, &self.name, pump)?;
        let msg = get_str(&r.message).to_string();
        if r.accepted == 1 {
            Ok((msg, r.start_cycle))
        } else {
            Err(msg)
        }
    }

    /// A gains request (get or set); `Err` with the daemon's reason if refused.
    pub fn gains(
        &self,
        req: GainsRequest,
        pump: &mut dyn FnMut() -> Result<(), String>,
    ) -> Result<GainsReply, String> {
        let client = services::gains_client(&self.node, &self.name, PROTOCOL_VERSION)
            .map_err(|e| e.to_string())?;
        let r = call(&client, req, &self.name, pump)?;
        if r.accepted == 1 {
            Ok(r)
        } else {
            Err(get_str(&r.message).to_string())
        }
    }

    /// The next status sample (published at ≈ 10 Hz).
    pub fn status(&self) -> Result<StatusSample, String> {
        let sub = services::status_subscriber(&self.node, &self.name, PROTOCOL_VERSION)
            .map_err(|e| e.to_string())?;
        let t0 = Instant::now();
        loop {
            if let Some(s) = services::newest(&sub) {
                return Ok(s);
            }
            if t0.elapsed() > Duration::from_secs(3) {
                return Err(format!(
                    "no status from the servo-daemon of axis {} within 3 s",
                    self.name
                ));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// A subscriber to the trace stream.
    pub fn trace(&self) -> Result<Subscriber<ipc::Service, TraceSample, ()>, String> {
        services::trace_subscriber(&self.node, &self.name, PROTOCOL_VERSION)
            .map_err(|e| e.to_string())
    }
}

/// No work while waiting for a reply.
pub fn idle() -> Result<(), String> {
    Ok(())
}

/// Sends one request and waits for the reply, running `pump` between polls.
fn call<Req, Rep>(
    client: &Client<ipc::Service, Req, (), Rep, ()>,
    req: Req,
    axis: &str,
    pump: &mut dyn FnMut() -> Result<(), String>,
) -> Result<Rep, String>
where
    Req: std::fmt::Debug + Copy + ZeroCopySend,
    Rep: std::fmt::Debug + Copy + ZeroCopySend,
{
    let pending = client
        .send_copy(req)
        .map_err(|e| format!("cannot send the request: {e:?}"))?;
    let t0 = Instant::now();
    loop {
        match pending.receive() {
            Ok(Some(r)) => return Ok(*r.payload()),
            Ok(None) => {}
            Err(e) => return Err(format!("no reply: {e:?}")),
        }
        if t0.elapsed() > REPLY_TIMEOUT {
            return Err(format!(
                "no reply from the servo-daemon of axis {axis} within {} s",
                REPLY_TIMEOUT.as_secs()
            ));
        }
        pump()?;
        std::thread::sleep(Duration::from_micros(200));
    }
}
