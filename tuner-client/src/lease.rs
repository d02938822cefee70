//! The lease a tuning session holds its trial gains under. The daemon withdraws trial gains
//! whose lease runs out; the session renews it from [`crate::live::Tap::pump`], which runs
//! whenever the tuner waits on the machine, so a tuner that stops making progress (killed,
//! Ctrl-C, a host stall) lets it lapse, and the committed gains come back at a cycle
//! boundary without anyone's help.

use std::time::{Duration, Instant};

use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::prelude::ipc;
use ipc_types::{GainsReply, GainsRequest};

use crate::ipc::Axis;

/// The lease of a tuning session's trials, ms: long enough for a host stall of the VM
/// (several ms) many times over, short enough that a killed tuner's gains are gone within
/// a second.
pub const LEASE_MS: u32 = 1000;

/// Renewals per lease: one lost or late renewal does not let the lease lapse.
const RENEWALS_PER_LEASE: u32 = 4;

type Pending = PendingResponse<ipc::Service, GainsRequest, (), GainsReply, ()>;

/// Renews the trial in force while `active`.
pub struct Lease {
    client: Client<ipc::Service, GainsRequest, (), GainsReply, ()>,
    lease_ms: u32,
    renewed: Instant,
    pending: Option<Pending>,
    /// A trial of this session is in force (or was, until the daemon says otherwise).
    pub active: bool,
}

impl Lease {
    /// On `axis`, for leases of `lease_ms`.
    pub fn new(axis: &Axis, lease_ms: u32) -> Result<Self, String> {
        Ok(Self {
            client: axis.gains_client()?,
            lease_ms,
            renewed: Instant::now(),
            pending: None,
            active: false,
        })
    }

    /// The lease of a trial request.
    pub fn lease_ms(&self) -> u32 {
        self.lease_ms
    }

    /// A trial was just accepted: its lease runs from now.
    pub fn started(&mut self) {
        self.active = true;
        self.renewed = Instant::now();
    }

    /// Renews when a renewal is due, without waiting for the answer (the trace must be
    /// drained meanwhile). A refused renewal means the daemon withdrew the trial: the trace
    /// says when, and the experiment's cut sees it.
    pub fn tick(&mut self) {
        if let Some(p) = &self.pending {
            match p.receive() {
                Ok(Some(r)) => {
                    self.active &= r.payload().accepted == 1;
                    self.pending = None;
                }
                Ok(None) => {}
                Err(_) => self.pending = None,
            }
        }
        let every = Duration::from_millis(u64::from(self.lease_ms / RENEWALS_PER_LEASE));
        if self.active && self.pending.is_none() && self.renewed.elapsed() >= every {
            self.renewed = Instant::now();
            let req = GainsRequest::renew(self.lease_ms).by("tuner-client");
            self.pending = self.client.send_copy(req).ok();
        }
    }
}
