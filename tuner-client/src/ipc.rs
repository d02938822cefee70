//! The tuner's connection to one axis: the control and gains services (request/response)
//! and the status and trace streams.

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{Node, ZeroCopySend, ipc};
use ipc_types::{
    ControlReply, ControlRequest, GainsReply, GainsRequest, RequestKind, StatusSample, TraceSample,
    get_str, put_str, services,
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
    fn ports(&self) -> ipc_types::AxisPorts<'_> {
        ipc_types::AxisPorts::new(&self.node, &self.name)
    }

    /// Connects to the daemon of `name`; a clear error if none serves it.
    pub fn connect(name: &str) -> Result<Self, String> {
        ipc_types::validate_axis(name).map_err(|e| format!("--axis: {e}"))?;
        let node = services::node(&format!("tuner-client.{name}")).map_err(|e| e.to_string())?;
        let control = ipc_types::AxisPorts::new(&node, name)
            .control()
            .client()
            .map_err(|e| e.to_string())?;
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
        started(self.command_reply(kind, target_m, profile, pump)?)
    }

    /// A control request's reply, refused or not (its [`ipc_types::Refusal`] says why).
    pub fn command_reply(
        &self,
        kind: RequestKind,
        target_m: f64,
        profile: Option<&str>,
        pump: &mut dyn FnMut() -> Result<(), String>,
    ) -> Result<ControlReply, String> {
        let mut req = ControlRequest::new(kind);
        req.timestamp_ns = servo_rt::now_ns();
        req.target_m = target_m;
        if let Some(p) = profile {
            if p.len() > 31 {
                return Err(format!("--profile: name too long: {p:?}"));
            }
            put_str(&mut req.profile, p);
        }
        call(&self.control, req, &self.name, pump)
    }

    /// Starts an identification excitation ([`RequestKind::Identify`]); the daemon's message
    /// and the cycle it starts; `Err` with the daemon's reason if refused.
    pub fn identify(
        &self,
        excitation: ipc_types::ExcitationRequest,
        pump: &mut dyn FnMut() -> Result<(), String>,
    ) -> Result<(String, u64), String> {
        let mut req = ControlRequest::new(RequestKind::Identify);
        req.timestamp_ns = servo_rt::now_ns();
        req.excitation = excitation;
        started(call(&self.control, req, &self.name, pump)?)
    }

    /// A gains request; `Err` with the daemon's reason if refused.
    pub fn gains(
        &self,
        req: GainsRequest,
        pump: &mut dyn FnMut() -> Result<(), String>,
    ) -> Result<GainsReply, String> {
        let r = self.gains_reply(req, pump)?;
        if r.accepted == 1 {
            Ok(r)
        } else {
            Err(reason(&r.message))
        }
    }

    /// A gains request's reply, refused or not.
    pub fn gains_reply(
        &self,
        req: GainsRequest,
        pump: &mut dyn FnMut() -> Result<(), String>,
    ) -> Result<GainsReply, String> {
        call(&self.gains_client()?, req, &self.name, pump)
    }

    /// A client of the gains service.
    pub fn gains_client(
        &self,
    ) -> Result<Client<ipc::Service, GainsRequest, (), GainsReply, ()>, String> {
        self.ports().gains().client().map_err(|e| e.to_string())
    }

    /// The first status sample taken after this call: for a decision on the state, which a
    /// request just before may have changed.
    pub fn status_now(&self) -> Result<StatusSample, String> {
        self.status_since(servo_rt::now_ns())
    }

    /// Calls `each` with every new status sample until it returns false, on one
    /// subscriber: a client that watches costs the daemon nothing per sample.
    pub fn watch_status(&self, mut each: impl FnMut(&StatusSample) -> bool) -> Result<(), String> {
        let sub = self.status_subscriber()?;
        let mut since = 0;
        loop {
            let s = self.next_status(&sub, since)?;
            if !each(&s) {
                return Ok(());
            }
            since = s.timestamp_ns + 1;
        }
    }

    fn status_since(&self, t_ns: u64) -> Result<StatusSample, String> {
        self.next_status(&self.status_subscriber()?, t_ns)
    }

    fn status_subscriber(&self) -> Result<Subscriber<ipc::Service, StatusSample, ()>, String> {
        self.ports()
            .status()
            .subscriber()
            .map_err(|e| e.to_string())
    }

    /// The first status sample on `sub` taken at or after `t_ns`.
    fn next_status(
        &self,
        sub: &Subscriber<ipc::Service, StatusSample, ()>,
        t_ns: u64,
    ) -> Result<StatusSample, String> {
        let t0 = Instant::now();
        loop {
            if let Some(s) = services::newest(sub).filter(|s| s.timestamp_ns >= t_ns) {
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
        self.ports().trace().subscriber().map_err(|e| e.to_string())
    }
}

/// A control reply as the daemon's message and the cycle the request starts; `Err` with the
/// daemon's reason if refused.
fn started(r: ControlReply) -> Result<(String, u64), String> {
    let msg = reason(&r.message);
    match r.accepted {
        1 => Ok((msg, r.start_cycle)),
        _ => Err(msg),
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

/// The daemon's message, and where the rest is if the reply had to cut it.
pub fn reason(field: &[u8]) -> String {
    let msg = get_str(field);
    if msg.ends_with(ipc_types::CUT) {
        format!("{msg} (cut: the daemon's log has it whole)")
    } else {
        msg.to_string()
    }
}

/// `kappa 40 eps 0.02`: a parameter set for people.
pub fn show(params: &ipc_types::ParamSet) -> String {
    let pairs: Vec<String> = params.iter().map(|(n, v)| format!("{n} {v}")).collect();
    pairs.join("  ")
}

/// ISMC's κ, ε on the wire (the law's names through `control`, their one owner).
pub fn ismc_params(g: control::ismc::IsmcGains) -> ipc_types::ParamSet {
    let p = control::law_params::LawParams::from(g);
    let set = ipc_types::ParamSet::of(
        ipc_types::LawKind::Ismc as u32,
        p.iter().map(|(p, v)| (p.name, v)),
    );
    // Two names fit by construction.
    set.unwrap_or(ipc_types::ParamSet::EMPTY)
}

/// κ, ε of a parameter set; refused for another law's.
pub fn ismc_gains(params: &ipc_types::ParamSet) -> Result<control::ismc::IsmcGains, String> {
    match (params.get("kappa"), params.get("eps")) {
        (Some(k), Some(e)) => control::ismc::IsmcGains::new(k, e).map_err(|e| e.0),
        _ => Err(format!(
            "the daemon runs {}: only ISMC has gains to tune",
            ipc_types::LawKind::name_of(params.law)
        )),
    }
}
