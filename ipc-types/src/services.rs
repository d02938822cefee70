//! The services of one axis, their capacities, and the protocol check done when a port
//! opens them.
//!
//! Every process opens a service with the same builder here (`open_or_create`, identical
//! capacities), so whichever starts first creates it and the order of start-up does not
//! matter. The creator stamps the service with the attribute `servo.protocol = N`; an opener
//! requires the same value, and a peer of another version gets
//! [`IpcError::ProtocolMismatch`] naming the service and both versions.

use iceoryx2::node::NodeView;
use iceoryx2::port::client::Client;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeVerifier};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::builder::request_response::{
    RequestResponseOpenError, RequestResponseOpenOrCreateError,
};

use crate::{
    ActuatorCommand, ControlReply, ControlRequest, EncoderSample, GainsReply, GainsRequest,
    SetpointSample, StatusSample, TraceSample,
};

/// The attribute that carries the protocol version.
pub const PROTOCOL_KEY: &str = "servo.protocol";

/// Largest subscriber buffer of the trace service: a lockstep run publishes faster than real
/// time, and a recorder or test must be able to fall this many samples behind.
pub const TRACE_BUFFER: usize = 8192;

/// Largest subscriber buffer of the encoder, command and setpoint services: the loop reads
/// them with a small buffer (it wants the newest sample), but a recorder must be able to fall
/// this many samples (1.6 s at 5 kHz) behind without losing one.
pub const RECORD_BUFFER: usize = 8192;

/// A failure to set up IPC, in words an operator can act on.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The peer speaks another protocol version.
    #[error(
        "protocol version mismatch on service {service}: it speaks version {theirs}, this process speaks {ours}; run matching builds of the servo stack"
    )]
    ProtocolMismatch {
        /// Service name.
        service: String,
        /// The version the service was created with.
        theirs: String,
        /// Ours.
        ours: u32,
    },
    /// The service does not exist (for a client: no daemon serves the axis).
    #[error("service {service} does not exist: {hint}")]
    NotAvailable {
        /// Service name.
        service: String,
        /// What to do.
        hint: &'static str,
    },
    /// A port could not be created because the service is full.
    #[error("service {service}: {what}")]
    Full {
        /// Service name.
        service: String,
        /// What is exhausted.
        what: String,
    },
    /// Anything else iceoryx2 refused.
    #[error("service {service}: {detail}")]
    Other {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },
}

/// The services of an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// Plant → daemon: [`EncoderSample`].
    Encoder,
    /// Daemon → plant: [`ActuatorCommand`].
    Command,
    /// Host → daemon: [`SetpointSample`].
    Setpoint,
    /// Daemon → anyone: [`TraceSample`].
    Trace,
    /// Daemon → anyone: [`StatusSample`].
    Status,
    /// Client ↔ daemon: [`ControlRequest`] / [`ControlReply`].
    Control,
    /// Tuner ↔ daemon: [`GainsRequest`] / [`GainsReply`].
    Gains,
}

impl Topic {
    /// The last part of the service name.
    pub fn suffix(self) -> &'static str {
        match self {
            Topic::Encoder => "encoder",
            Topic::Command => "command",
            Topic::Setpoint => "setpoint",
            Topic::Trace => "trace",
            Topic::Status => "status",
            Topic::Control => "control",
            Topic::Gains => "gains",
        }
    }

    /// `servo/<axis>/<topic>`.
    pub fn service_name(self, axis: &str) -> String {
        format!("servo/{axis}/{}", self.suffix())
    }
}

/// Capacities of a publish-subscribe service.
#[derive(Debug, Clone, Copy)]
struct PubSubCaps {
    publishers: usize,
    subscribers: usize,
    /// The buffer of the stack's own subscribers (the loop's).
    buffer: usize,
    /// The largest buffer a subscriber may ask for (a recorder's).
    max_buffer: usize,
    history: usize,
}

fn caps(topic: Topic) -> PubSubCaps {
    match topic {
        // Two publishers/servers: a restarted process may open before the dead one's port
        // is cleaned up.
        Topic::Encoder | Topic::Command | Topic::Setpoint => PubSubCaps {
            publishers: 2,
            subscribers: 8,
            buffer: 8,
            max_buffer: RECORD_BUFFER,
            history: 1,
        },
        Topic::Trace => PubSubCaps {
            publishers: 2,
            subscribers: 4,
            buffer: TRACE_BUFFER,
            max_buffer: TRACE_BUFFER,
            history: 0,
        },
        Topic::Status => PubSubCaps {
            publishers: 2,
            subscribers: 16,
            buffer: 2,
            max_buffer: 2,
            history: 1,
        },
        Topic::Control | Topic::Gains => PubSubCaps {
            publishers: 1,
            subscribers: 16,
            buffer: 2,
            max_buffer: 2,
            history: 0,
        },
    }
}

fn service_name(axis: &str, topic: Topic) -> Result<(String, ServiceName), IpcError> {
    let name = topic.service_name(axis);
    let sn = ServiceName::new(&name).map_err(|e| IpcError::Other {
        service: name.clone(),
        detail: format!("{e:?}"),
    })?;
    Ok((name, sn))
}

fn verifier(name: &str, protocol: u32) -> Result<AttributeVerifier, IpcError> {
    let other = |e: &dyn std::fmt::Debug| IpcError::Other {
        service: name.into(),
        detail: format!("{e:?}"),
    };
    let key = AttributeKey::try_from(PROTOCOL_KEY).map_err(|e| other(&e))?;
    let value = protocol.to_string();
    let value = iceoryx2::service::attribute::AttributeValue::try_from(value.as_str())
        .map_err(|e| other(&e))?;
    AttributeVerifier::new()
        .require(&key, &value)
        .map_err(|e| other(&e))
}

/// Reads the protocol attribute of an existing service, for the mismatch message.
fn protocol_of(sn: &ServiceName, pattern: MessagingPattern) -> String {
    let key = match AttributeKey::try_from(PROTOCOL_KEY) {
        Ok(k) => k,
        Err(_) => return "unknown".into(),
    };
    match ipc::Service::details(sn, Config::global_config(), pattern) {
        Ok(Some(d)) => {
            let mut found = String::from("none");
            d.static_details.attributes().iter_key_values(&key, |v| {
                found = v.to_string();
                CallbackProgression::Stop
            });
            found
        }
        _ => "unknown".into(),
    }
}

/// Opens (or creates) a publish-subscribe service of an axis with the project's capacities
/// and the protocol check.
fn pubsub<T: std::fmt::Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    axis: &str,
    topic: Topic,
    protocol: u32,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    IpcError,
> {
    let (name, sn) = service_name(axis, topic)?;
    let c = caps(topic);
    let res = node
        .service_builder(&sn)
        .publish_subscribe::<T>()
        .max_publishers(c.publishers)
        .max_subscribers(c.subscribers)
        .subscriber_max_buffer_size(c.max_buffer)
        .history_size(c.history)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .max_nodes(32)
        .open_or_create_with_attributes(&verifier(&name, protocol)?);
    match res {
        Ok(f) => Ok(f),
        Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleAttributes
            | PublishSubscribeOpenError::IncompatibleTypes,
        )) => Err(IpcError::ProtocolMismatch {
            theirs: protocol_of(&sn, MessagingPattern::PublishSubscribe),
            service: name,
            ours: protocol,
        }),
        Err(e) => Err(IpcError::Other {
            service: name,
            detail: format!("{e:?}"),
        }),
    }
}

fn port_err(name: &str, e: impl std::fmt::Debug) -> IpcError {
    let detail = format!("{e:?}");
    if detail.contains("Exceeds") {
        IpcError::Full {
            service: name.into(),
            what: detail,
        }
    } else {
        IpcError::Other {
            service: name.into(),
            detail,
        }
    }
}

/// A publisher on `topic` of `axis`.
pub fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    axis: &str,
    topic: Topic,
    protocol: u32,
) -> Result<Publisher<ipc::Service, T, ()>, IpcError> {
    let f = pubsub::<T>(node, axis, topic, protocol)?;
    f.publisher_builder()
        .max_loaned_samples(2)
        .create()
        .map_err(|e| port_err(&topic.service_name(axis), e))
}

/// A subscriber on `topic` of `axis` with a buffer of `buffer` samples (at most the
/// service's largest: [`TRACE_BUFFER`] for the trace, [`RECORD_BUFFER`] for the encoder and
/// setpoint streams).
pub fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    axis: &str,
    topic: Topic,
    protocol: u32,
    buffer: usize,
) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
    let f = pubsub::<T>(node, axis, topic, protocol)?;
    f.subscriber_builder()
        .buffer_size(buffer.clamp(1, caps(topic).max_buffer))
        .create()
        .map_err(|e| port_err(&topic.service_name(axis), e))
}

/// The encoder publisher of the plant side.
pub fn encoder_publisher(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Publisher<ipc::Service, EncoderSample, ()>, IpcError> {
    publisher(node, axis, Topic::Encoder, protocol)
}

/// The encoder subscriber of the daemon (or a monitor).
pub fn encoder_subscriber(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Subscriber<ipc::Service, EncoderSample, ()>, IpcError> {
    subscriber(
        node,
        axis,
        Topic::Encoder,
        protocol,
        caps(Topic::Encoder).buffer,
    )
}

/// The key of the command entry on the command blackboard.
pub const COMMAND_KEY: u64 = 0;

type Board = iceoryx2::service::port_factory::blackboard::PortFactory<ipc::Service, u64>;

/// The daemon's end of the command channel: the one writer of the `command` blackboard.
///
/// The command is a blackboard entry (the newest command), not a publish-subscribe stream:
/// a plant only ever wants the command of its current cycle, and a blackboard update takes
/// no loan, so the real-time loop writes it without allocating (an iceoryx2 0.10 publisher
/// allocates a small shared-state object per loan).
pub struct CommandWriter {
    entry: iceoryx2::port::writer::EntryHandleMut<ipc::Service, u64, ActuatorCommand>,
    _writer: iceoryx2::port::writer::Writer<ipc::Service, u64>,
    _board: Board,
}

impl CommandWriter {
    /// Publishes `cmd` (no allocation, no syscall).
    #[inline]
    pub fn write(&self, cmd: ActuatorCommand) {
        self.entry.update_with_copy(cmd);
    }
}

/// The plant's end of the command channel: a reader of the `command` blackboard.
pub struct CommandReader {
    entry: iceoryx2::port::reader::EntryHandle<ipc::Service, u64, ActuatorCommand>,
    _reader: iceoryx2::port::reader::Reader<ipc::Service, u64>,
    _board: Board,
}

impl CommandReader {
    /// The newest command.
    #[inline]
    pub fn read(&self) -> ActuatorCommand {
        *self.entry.get()
    }
}

/// The command before any daemon wrote one: for no cycle, zero force, safe.
pub const NO_COMMAND: ActuatorCommand = ActuatorCommand {
    cycle: u64::MAX,
    timestamp_ns: 0,
    force_n: 0.0,
    flags: crate::command_flags::SAFE,
    reserved: 0,
};

fn board_open(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Option<Board>, IpcError> {
    let (name, sn) = service_name(axis, Topic::Command)?;
    match node
        .service_builder(&sn)
        .blackboard_opener::<u64>()
        .max_readers(8)
        .max_nodes(32)
        .open_with_attributes(&verifier(&name, protocol)?)
    {
        Ok(b) => Ok(Some(b)),
        Err(iceoryx2::service::builder::blackboard::BlackboardOpenError::DoesNotExist) => Ok(None),
        Err(
            iceoryx2::service::builder::blackboard::BlackboardOpenError::IncompatibleAttributes
            | iceoryx2::service::builder::blackboard::BlackboardOpenError::IncompatibleKeys,
        ) => Err(IpcError::ProtocolMismatch {
            theirs: protocol_of(&sn, MessagingPattern::Blackboard),
            service: name,
            ours: protocol,
        }),
        Err(e) => Err(IpcError::Other {
            service: name,
            detail: format!("{e:?}"),
        }),
    }
}

/// The command writer of the daemon: opens the command blackboard or creates it.
///
/// After a daemon was killed, its entry handle stays taken for as long as the old
/// blackboard lives: until its dead node is cleaned up and the plant side, seeing no
/// commands, has closed its reader (the plant contract says it does). This waits up to 5 s
/// for that.
pub fn command_writer(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<CommandWriter, IpcError> {
    let t0 = std::time::Instant::now();
    loop {
        match try_command_writer(node, axis, protocol) {
            Err(IpcError::Other { detail, .. })
                if detail.contains("HandleAlreadyExists")
                    && t0.elapsed() < std::time::Duration::from_secs(5) =>
            {
                cleanup_and_count_alive("");
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            r => return r,
        }
    }
}

fn try_command_writer(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<CommandWriter, IpcError> {
    let (name, sn) = service_name(axis, Topic::Command)?;
    let mut board = None;
    for _ in 0..20 {
        if let Some(b) = board_open(node, axis, protocol)? {
            board = Some(b);
            break;
        }
        let key = AttributeKey::try_from(PROTOCOL_KEY).map_err(|e| IpcError::Other {
            service: name.clone(),
            detail: format!("{e:?}"),
        })?;
        let value = protocol.to_string();
        let value = iceoryx2::service::attribute::AttributeValue::try_from(value.as_str())
            .map_err(|e| IpcError::Other {
                service: name.clone(),
                detail: format!("{e:?}"),
            })?;
        let spec = iceoryx2::service::attribute::AttributeSpecifier::new()
            .define(&key, &value)
            .map_err(|e| IpcError::Other {
                service: name.clone(),
                detail: format!("{e:?}"),
            })?;
        match node
            .service_builder(&sn)
            .blackboard_creator::<u64>()
            .max_readers(8)
            .max_nodes(32)
            .add::<ActuatorCommand>(COMMAND_KEY, NO_COMMAND)
            .create_with_attributes(&spec)
        {
            Ok(b) => {
                board = Some(b);
                break;
            }
            // Created by someone else meanwhile: open it on the next round.
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(5)),
        }
    }
    let board = board.ok_or_else(|| IpcError::Other {
        service: name.clone(),
        detail: "cannot open or create".into(),
    })?;
    let writer = board
        .writer_builder()
        .create()
        .map_err(|e| match format!("{e:?}") {
            d if d.contains("Exceeds") => IpcError::Full {
                service: name.clone(),
                what: "it already has a writer (another servo-daemon?)".into(),
            },
            d => IpcError::Other {
                service: name.clone(),
                detail: d,
            },
        })?;
    let entry = writer
        .entry::<ActuatorCommand>(&COMMAND_KEY)
        .map_err(|e| IpcError::Other {
            service: name.clone(),
            detail: format!("{e:?}"),
        })?;
    Ok(CommandWriter {
        entry,
        _writer: writer,
        _board: board,
    })
}

/// The command reader of the plant side: `None` while no daemon has created the channel
/// (call again later).
pub fn command_reader(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Option<CommandReader>, IpcError> {
    let name = Topic::Command.service_name(axis);
    let Some(board) = board_open(node, axis, protocol)? else {
        return Ok(None);
    };
    let reader = board
        .reader_builder()
        .create()
        .map_err(|e| port_err(&name, e))?;
    let entry = reader
        .entry::<ActuatorCommand>(&COMMAND_KEY)
        .map_err(|e| IpcError::Other {
            service: name,
            detail: format!("{e:?}"),
        })?;
    Ok(Some(CommandReader {
        entry,
        _reader: reader,
        _board: board,
    }))
}

/// The setpoint-stream subscriber of the daemon.
pub fn setpoint_subscriber(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Subscriber<ipc::Service, SetpointSample, ()>, IpcError> {
    subscriber(
        node,
        axis,
        Topic::Setpoint,
        protocol,
        caps(Topic::Setpoint).buffer,
    )
}

/// The setpoint-stream publisher of a host.
pub fn setpoint_publisher(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Publisher<ipc::Service, SetpointSample, ()>, IpcError> {
    publisher(node, axis, Topic::Setpoint, protocol)
}

/// The trace publisher of the daemon.
pub fn trace_publisher(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Publisher<ipc::Service, TraceSample, ()>, IpcError> {
    publisher(node, axis, Topic::Trace, protocol)
}

/// A trace subscriber with the largest buffer.
pub fn trace_subscriber(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Subscriber<ipc::Service, TraceSample, ()>, IpcError> {
    subscriber(node, axis, Topic::Trace, protocol, TRACE_BUFFER)
}

/// The status publisher of the daemon.
pub fn status_publisher(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Publisher<ipc::Service, StatusSample, ()>, IpcError> {
    publisher(node, axis, Topic::Status, protocol)
}

/// A status subscriber (it receives the newest status at once, from the history).
pub fn status_subscriber(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Subscriber<ipc::Service, StatusSample, ()>, IpcError> {
    subscriber(node, axis, Topic::Status, protocol, 2)
}

type RequestResponseFactory<Req, Rep> =
    iceoryx2::service::port_factory::request_response::PortFactory<ipc::Service, Req, (), Rep, ()>;

/// A request-response service of the daemon (control or gains): one server, the protocol check.
fn request_response_service<
    Req: std::fmt::Debug + ZeroCopySend + 'static,
    Rep: std::fmt::Debug + ZeroCopySend + 'static,
>(
    node: &Node<ipc::Service>,
    axis: &str,
    topic: Topic,
    protocol: u32,
    create: bool,
) -> Result<RequestResponseFactory<Req, Rep>, IpcError> {
    let (name, sn) = service_name(axis, topic)?;
    let builder = node
        .service_builder(&sn)
        .request_response::<Req, Rep>()
        .max_servers(1)
        .max_clients(16)
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2)
        .max_nodes(32);
    let v = verifier(&name, protocol)?;
    let mismatch = |name: String| IpcError::ProtocolMismatch {
        theirs: protocol_of(&sn, MessagingPattern::RequestResponse),
        service: name,
        ours: protocol,
    };
    if create {
        match builder.open_or_create_with_attributes(&v) {
            Ok(f) => Ok(f),
            Err(RequestResponseOpenOrCreateError::RequestResponseOpenError(
                RequestResponseOpenError::IncompatibleAttributes
                | RequestResponseOpenError::IncompatibleRequestOrResponseType,
            )) => Err(mismatch(name)),
            Err(e) => Err(IpcError::Other {
                service: name,
                detail: format!("{e:?}"),
            }),
        }
    } else {
        match builder.open_with_attributes(&v) {
            Ok(f) => Ok(f),
            Err(RequestResponseOpenError::DoesNotExist) => Err(IpcError::NotAvailable {
                service: name,
                hint: "no servo-daemon serves this axis; start one or check --axis",
            }),
            Err(
                RequestResponseOpenError::IncompatibleAttributes
                | RequestResponseOpenError::IncompatibleRequestOrResponseType,
            ) => Err(mismatch(name)),
            Err(e) => Err(IpcError::Other {
                service: name,
                detail: format!("{e:?}"),
            }),
        }
    }
}

/// The control server of the daemon. The service allows one server: a second daemon on the
/// same axis gets [`IpcError::Full`].
pub fn control_server(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Server<ipc::Service, ControlRequest, (), ControlReply, ()>, IpcError> {
    server(node, axis, Topic::Control, protocol)
}

/// A control client; fails with [`IpcError::NotAvailable`] if no daemon serves the axis.
pub fn control_client(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Client<ipc::Service, ControlRequest, (), ControlReply, ()>, IpcError> {
    client(node, axis, Topic::Control, protocol)
}

/// The gains server of the daemon (one per axis, like the control server).
pub fn gains_server(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Server<ipc::Service, GainsRequest, (), GainsReply, ()>, IpcError> {
    server(node, axis, Topic::Gains, protocol)
}

/// A gains client; fails with [`IpcError::NotAvailable`] if no daemon serves the axis.
pub fn gains_client(
    node: &Node<ipc::Service>,
    axis: &str,
    protocol: u32,
) -> Result<Client<ipc::Service, GainsRequest, (), GainsReply, ()>, IpcError> {
    client(node, axis, Topic::Gains, protocol)
}

fn server<
    Req: std::fmt::Debug + ZeroCopySend + 'static,
    Rep: std::fmt::Debug + ZeroCopySend + 'static,
>(
    node: &Node<ipc::Service>,
    axis: &str,
    topic: Topic,
    protocol: u32,
) -> Result<Server<ipc::Service, Req, (), Rep, ()>, IpcError> {
    request_response_service::<Req, Rep>(node, axis, topic, protocol, true)?
        .server_builder()
        .create()
        .map_err(|e| port_err(&topic.service_name(axis), e))
}

fn client<
    Req: std::fmt::Debug + ZeroCopySend + 'static,
    Rep: std::fmt::Debug + ZeroCopySend + 'static,
>(
    node: &Node<ipc::Service>,
    axis: &str,
    topic: Topic,
    protocol: u32,
) -> Result<Client<ipc::Service, Req, (), Rep, ()>, IpcError> {
    request_response_service::<Req, Rep>(node, axis, topic, protocol, false)?
        .client_builder()
        .create()
        .map_err(|e| port_err(&topic.service_name(axis), e))
}

/// A node for a process of the stack, without iceoryx2's own signal handlers (every binary
/// handles SIGINT/SIGTERM itself), after removing the resources of dead processes.
pub fn node(name: &str) -> Result<Node<ipc::Service>, IpcError> {
    // iceoryx2's own warnings (e.g. "no config file") are not for the operator.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let nn = NodeName::new(name).map_err(|e| IpcError::Other {
        service: name.into(),
        detail: format!("{e:?}"),
    })?;
    let node = NodeBuilder::new()
        .name(&nn)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| IpcError::Other {
            service: format!("node {name}"),
            detail: format!("{e:?}"),
        })?;
    Ok(node)
}

/// Removes the stale resources of dead processes and reports how many live nodes carry
/// `name` (a second daemon for an axis checks this before it starts).
pub fn cleanup_and_count_alive(name: &str) -> usize {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let mut alive = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        match state {
            NodeState::Alive(view) => {
                if let Some(d) = view.details() {
                    if d.name().as_str() == name {
                        alive += 1;
                    }
                }
            }
            NodeState::Dead(view) => {
                let _ = view.try_remove_stale_resources();
            }
            _ => {}
        }
        CallbackProgression::Continue
    });
    alive
}

/// Takes every waiting sample and returns the newest (a subscriber may hold older ones).
#[inline]
pub fn newest<T: std::fmt::Debug + Copy + ZeroCopySend>(
    sub: &Subscriber<ipc::Service, T, ()>,
) -> Option<T> {
    let mut last = None;
    while let Ok(Some(s)) = sub.receive() {
        last = Some(*s.payload());
    }
    last
}
