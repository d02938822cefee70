//! The daemon's ports, each opened on the thread that uses it (iceoryx2 ports belong to
//! their thread): the control plane's servers and status publisher, the loop's encoder,
//! command and setpoint ports, the trace publisher.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::services::{self, CommandWriter};
use ipc_types::{AxisPorts, EncoderSample, IpcError, SetpointSample, StatusSample};

use crate::control_plane::Servers;

/// Why the daemon cannot open its ports.
#[derive(Debug, thiserror::Error)]
pub enum PortsError {
    /// Another daemon is alive on the axis.
    #[error("axis {axis} already has a running servo-daemon; stop it before starting another")]
    AxisTaken {
        /// The axis.
        axis: String,
    },
    /// iceoryx2 refused.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// The control plane's ports.
pub struct PlanePorts {
    /// Keeps the ports alive.
    pub node: Node<ipc::Service>,
    /// The control and gains servers.
    pub servers: Servers,
    /// The status publisher.
    pub status: Publisher<ipc::Service, StatusSample, ()>,
}

/// Opens the control plane's ports; refuses a second daemon on the axis (after cleaning up
/// after dead ones).
pub fn plane(axis: &str) -> Result<PlanePorts, PortsError> {
    let node_name = format!("servo-daemon.{axis}");
    if services::cleanup_and_count_alive(&node_name) > 0 {
        return Err(PortsError::AxisTaken { axis: axis.into() });
    }
    let node = services::node(&node_name)?;
    let ports = AxisPorts::new(&node, axis);
    let control = ports.control().server().map_err(|e| match e {
        IpcError::Full { .. } => PortsError::AxisTaken { axis: axis.into() },
        e => e.into(),
    })?;
    let servers = Servers {
        control,
        gains: ports.gains().server()?,
    };
    let status = ports.status().publisher()?;
    Ok(PlanePorts {
        node,
        servers,
        status,
    })
}

/// The ports the loop uses, opened on the loop thread before it starts.
pub struct LoopPorts {
    /// Keeps the ports alive.
    pub node: Node<ipc::Service>,
    /// Encoder samples from the plant side.
    pub encoder: Subscriber<ipc::Service, EncoderSample, ()>,
    /// Commands to the plant side.
    pub command: CommandWriter,
    /// The external setpoint stream, if that is the source.
    pub setpoint: Option<Subscriber<ipc::Service, SetpointSample, ()>>,
    /// The plant's sample event, if the loop blocks on it (`wake = "event"`).
    pub encoder_ready: Option<Listener<ipc::Service>>,
}

/// Opens the loop's ports: the setpoint stream with `stream`, the sample event with `event`.
pub fn loop_ports(axis: &str, stream: bool, event: bool) -> Result<LoopPorts, IpcError> {
    let node = services::node(&format!("servo-loop.{axis}"))?;
    let ports = AxisPorts::new(&node, axis);
    let encoder = ports.encoder().subscriber()?;
    let command = ports.command().writer()?;
    let setpoint = match stream {
        true => Some(ports.setpoint().subscriber()?),
        false => None,
    };
    let encoder_ready = match event {
        true => Some(ports.encoder_ready().listener()?),
        false => None,
    };
    Ok(LoopPorts {
        encoder,
        command,
        setpoint,
        encoder_ready,
        node,
    })
}
