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
use iceoryx2::port::listener::{Listener, ListenerCreateError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError};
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

use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::reader::ReaderCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::writer::WriterCreateError;
use iceoryx2::service::attribute::AttributeValue;
use iceoryx2::service::port_factory::client::ClientCreateError;
use iceoryx2::service::port_factory::server::ServerCreateError;

use crate::{
    ActuatorCommand, ControlReply, ControlRequest, EncoderSample, GainsReply, GainsRequest,
    PROTOCOL_VERSION, SetpointSample, StatusSample, TraceSample,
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
    /// A port could not be created because the service has all the ports it allows.
    #[error("service {service}: {what}")]
    Full {
        /// Service name.
        service: String,
        /// What is exhausted, as a sentence.
        what: &'static str,
    },
    /// The shared memory of the service belongs to another user.
    #[error(
        "service {service}: this user may not open the axis's shared memory (it belongs to the stack's service user); run as that user, see deploy/HOST.md, \"Who may touch the shared memory\""
    )]
    PermissionDenied {
        /// Service name.
        service: String,
    },
    /// Anything else iceoryx2 refused.
    #[error("service {service}: iceoryx2 refused: {detail}")]
    Other {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },
}

impl IpcError {
    fn other(service: &str, e: impl std::fmt::Debug) -> Self {
        IpcError::Other {
            service: service.into(),
            detail: format!("{e:?}"),
        }
    }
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
    let sn = ServiceName::new(&name).map_err(|e| IpcError::other(&name, e))?;
    Ok((name, sn))
}

fn protocol_attribute(
    name: &str,
    protocol: u32,
) -> Result<(AttributeKey, AttributeValue), IpcError> {
    let key = AttributeKey::try_from(PROTOCOL_KEY).map_err(|e| IpcError::other(name, e))?;
    let value = AttributeValue::try_from(protocol.to_string().as_str())
        .map_err(|e| IpcError::other(name, e))?;
    Ok((key, value))
}

fn verifier(name: &str, protocol: u32) -> Result<AttributeVerifier, IpcError> {
    let (key, value) = protocol_attribute(name, protocol)?;
    AttributeVerifier::new()
        .require(&key, &value)
        .map_err(|e| IpcError::other(name, e))
}

/// Reads the protocol attribute of an existing service, for the mismatch message.
fn protocol_of(sn: &ServiceName, pattern: MessagingPattern) -> String {
    let Ok(key) = AttributeKey::try_from(PROTOCOL_KEY) else {
        return "unknown".into();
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

/// A port-creation error of iceoryx2, classified by its variant.
trait PortError: std::fmt::Debug {
    /// What is exhausted, if the service has all the ports of this kind it allows.
    fn exhausted(&self) -> Option<&'static str>;
}

macro_rules! port_error {
    ($($ty:ty => $variant:path, $what:literal;)+) => {
        $(impl PortError for $ty {
            fn exhausted(&self) -> Option<&'static str> {
                matches!(self, $variant).then_some($what)
            }
        })+
    };
}

port_error! {
    PublisherCreateError => PublisherCreateError::ExceedsMaxSupportedPublishers,
        "it already has all the publishers it allows (is another plant side running on this axis?)";
    SubscriberCreateError => SubscriberCreateError::ExceedsMaxSupportedSubscribers,
        "it already has all the subscribers it allows";
    ServerCreateError => ServerCreateError::ExceedsMaxSupportedServers,
        "it already has a server (another servo-daemon serves this axis)";
    ClientCreateError => ClientCreateError::ExceedsMaxSupportedClients,
        "it already has all the clients it allows; close some tools";
    WriterCreateError => WriterCreateError::ExceedsMaxSupportedWriters,
        "it already has a writer (another servo-daemon?)";
    ReaderCreateError => ReaderCreateError::ExceedsMaxSupportedReaders,
        "it already has all the readers it allows";
    NotifierCreateError => NotifierCreateError::ExceedsMaxSupportedNotifiers,
        "it already has all the notifiers it allows (is another plant side running on this axis?)";
    ListenerCreateError => ListenerCreateError::ExceedsMaxSupportedListeners,
        "it already has all the listeners it allows";
}

fn port_err(name: &str, e: impl PortError) -> IpcError {
    match e.exhausted() {
        Some(what) => IpcError::Full {
            service: name.into(),
            what,
        },
        None => IpcError::other(name, e),
    }
}

/// A service could not be opened or created: a mismatch, missing rights, or else.
fn open_err(
    name: String,
    sn: &ServiceName,
    pattern: MessagingPattern,
    protocol: u32,
    e: impl std::fmt::Debug,
    mismatch: bool,
    denied: bool,
) -> IpcError {
    if mismatch {
        IpcError::ProtocolMismatch {
            theirs: protocol_of(sn, pattern),
            service: name,
            ours: protocol,
        }
    } else if denied {
        IpcError::PermissionDenied { service: name }
    } else {
        IpcError::other(&name, e)
    }
}

/// The services of one axis, opened with this build's protocol version and the project's
/// capacities: `AxisPorts::new(&node, axis).encoder().subscriber()`.
///
/// Every process opens a service through here (`open_or_create`, identical capacities), so
/// whichever starts first creates it and the order of start-up does not matter.
#[derive(Clone, Copy)]
pub struct AxisPorts<'a> {
    node: &'a Node<ipc::Service>,
    axis: &'a str,
    protocol: u32,
}

impl<'a> AxisPorts<'a> {
    /// The ports of `axis` through `node`, at [`PROTOCOL_VERSION`].
    pub fn new(node: &'a Node<ipc::Service>, axis: &'a str) -> Self {
        Self::with_protocol(node, axis, PROTOCOL_VERSION)
    }

    /// The same at another protocol version: only to show what a peer of another build
    /// sees (the emulator's hidden `--protocol-version`, tests).
    pub fn with_protocol(node: &'a Node<ipc::Service>, axis: &'a str, protocol: u32) -> Self {
        Self {
            node,
            axis,
            protocol,
        }
    }

    /// The axis.
    pub fn axis(&self) -> &'a str {
        self.axis
    }

    /// Any topic as a publish-subscribe stream of `T` (the named streams below are the
    /// stack's; the ping-pong bench compares the command blackboard with a stream).
    pub fn stream<T>(&self, topic: Topic) -> Stream<'a, T> {
        Stream {
            ports: *self,
            topic,
            _payload: std::marker::PhantomData,
        }
    }

    /// Plant → daemon: [`EncoderSample`].
    pub fn encoder(&self) -> Stream<'a, EncoderSample> {
        self.stream(Topic::Encoder)
    }

    /// Plant → daemon: the event raised after each [`EncoderSample`] (an event service of the
    /// encoder's name), so a loop can block until a sample comes instead of polling for it.
    pub fn encoder_ready(&self) -> Ready<'a> {
        Ready {
            ports: *self,
            topic: Topic::Encoder,
        }
    }

    /// Host → daemon: [`SetpointSample`].
    pub fn setpoint(&self) -> Stream<'a, SetpointSample> {
        self.stream(Topic::Setpoint)
    }

    /// Daemon → anyone: [`TraceSample`].
    pub fn trace(&self) -> Stream<'a, TraceSample> {
        self.stream(Topic::Trace)
    }

    /// Daemon → anyone: [`StatusSample`] (a subscriber gets the newest at once, from the
    /// history).
    pub fn status(&self) -> Stream<'a, StatusSample> {
        self.stream(Topic::Status)
    }

    /// Daemon → plant: the command blackboard.
    pub fn command(&self) -> CommandChannel<'a> {
        CommandChannel { ports: *self }
    }

    /// Client ↔ daemon: enable, disable, move, reset, shutdown, status.
    pub fn control(&self) -> Rpc<'a, ControlRequest, ControlReply> {
        Rpc {
            ports: *self,
            topic: Topic::Control,
            _payload: std::marker::PhantomData,
        }
    }

    /// Tuner ↔ daemon: gains get and set.
    pub fn gains(&self) -> Rpc<'a, GainsRequest, GainsReply> {
        Rpc {
            ports: *self,
            topic: Topic::Gains,
            _payload: std::marker::PhantomData,
        }
    }

    fn names(&self, topic: Topic) -> Result<(String, ServiceName), IpcError> {
        service_name(self.axis, topic)
    }
}

/// A publish-subscribe service of an axis.
pub struct Stream<'a, T> {
    ports: AxisPorts<'a>,
    topic: Topic,
    _payload: std::marker::PhantomData<T>,
}

impl<T: std::fmt::Debug + ZeroCopySend + 'static> Stream<'_, T> {
    fn factory(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        IpcError,
    > {
        let (name, sn) = self.ports.names(self.topic)?;
        let c = caps(self.topic);
        let res = self
            .ports
            .node
            .service_builder(&sn)
            .publish_subscribe::<T>()
            .max_publishers(c.publishers)
            .max_subscribers(c.subscribers)
            .subscriber_max_buffer_size(c.max_buffer)
            .history_size(c.history)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .max_nodes(32)
            .open_or_create_with_attributes(&verifier(&name, self.ports.protocol)?);
        res.map_err(|e| {
            use PublishSubscribeOpenError as O;
            use PublishSubscribeOpenOrCreateError as E;
            let mismatch = matches!(
                e,
                E::PublishSubscribeOpenError(O::IncompatibleAttributes | O::IncompatibleTypes)
            );
            let denied = matches!(
                e,
                E::PublishSubscribeOpenError(O::InsufficientPermissions)
                    | E::PublishSubscribeCreateError(
                        iceoryx2::service::builder::publish_subscribe::PublishSubscribeCreateError::InsufficientPermissions
                    )
            );
            open_err(name, &sn, MessagingPattern::PublishSubscribe, self.ports.protocol, e, mismatch, denied)
        })
    }

    /// A publisher.
    pub fn publisher(&self) -> Result<Publisher<ipc::Service, T, ()>, IpcError> {
        self.publisher_on(self.factory()?)
    }

    /// The one publisher of the stream (the plant side's encoder): refused while a live
    /// process publishes on it. Dead processes' ports must be cleaned up first
    /// ([`cleanup_and_count_alive`]); two processes starting in the same instant can both
    /// pass the check.
    pub fn sole_publisher(&self) -> Result<Publisher<ipc::Service, T, ()>, IpcError> {
        let f = self.factory()?;
        if f.dynamic_config().number_of_publishers() > 0 {
            return Err(IpcError::Full {
                service: self.topic.service_name(self.ports.axis),
                what: "it already has a live publisher: another plant side (plant-emulator or an I/O adapter) runs on this axis; stop it first",
            });
        }
        self.publisher_on(f)
    }

    fn publisher_on(
        &self,
        f: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    ) -> Result<Publisher<ipc::Service, T, ()>, IpcError> {
        f.publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| port_err(&self.topic.service_name(self.ports.axis), e))
    }

    /// A subscriber with the stack's own buffer for this service (the loop wants the
    /// newest sample; a trace reader wants them all).
    pub fn subscriber(&self) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
        self.subscriber_with_buffer(caps(self.topic).buffer)
    }

    /// A subscriber with a buffer of `buffer` samples (at most the service's largest:
    /// [`TRACE_BUFFER`] for the trace, [`RECORD_BUFFER`] for the encoder, command and
    /// setpoint streams).
    pub fn subscriber_with_buffer(
        &self,
        buffer: usize,
    ) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
        self.factory()?
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, caps(self.topic).max_buffer))
            .create()
            .map_err(|e| port_err(&self.topic.service_name(self.ports.axis), e))
    }
}

/// The event beside a stream: its publisher notifies after each sample.
pub struct Ready<'a> {
    ports: AxisPorts<'a>,
    topic: Topic,
}

impl Ready<'_> {
    fn factory(
        &self,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, IpcError> {
        let (name, sn) = self.ports.names(self.topic)?;
        let res = self
            .ports
            .node
            .service_builder(&sn)
            .event()
            .max_notifiers(2)
            .max_listeners(8)
            .max_nodes(32)
            .open_or_create_with_attributes(&verifier(&name, self.ports.protocol)?);
        res.map_err(|e| {
            use iceoryx2::service::builder::event::{
                EventCreateError as C, EventOpenError as O, EventOpenOrCreateError as E,
            };
            let mismatch = matches!(e, E::EventOpenError(O::IncompatibleAttributes));
            let denied = matches!(
                e,
                E::EventOpenError(O::InsufficientPermissions)
                    | E::EventCreateError(C::InsufficientPermissions)
            );
            open_err(
                name,
                &sn,
                MessagingPattern::Event,
                self.ports.protocol,
                e,
                mismatch,
                denied,
            )
        })
    }

    /// The publisher's side.
    pub fn notifier(&self) -> Result<Notifier<ipc::Service>, IpcError> {
        self.factory()?
            .notifier_builder()
            .create()
            .map_err(|e| port_err(&self.topic.service_name(self.ports.axis), e))
    }

    /// A reader's side.
    pub fn listener(&self) -> Result<Listener<ipc::Service>, IpcError> {
        self.factory()?
            .listener_builder()
            .create()
            .map_err(|e| port_err(&self.topic.service_name(self.ports.axis), e))
    }
}

/// The key of the command entry on the command blackboard.
pub const COMMAND_KEY: u64 = 0;

type Board = iceoryx2::service::port_factory::blackboard::PortFactory<ipc::Service, u64>;

/// The daemon's end of the command channel: the one writer of the `command` blackboard.
///
/// The command is a blackboard entry (the newest command), not a publish-subscribe stream:
/// a plant only ever wants the newest command, and a blackboard update takes no loan, so
/// the real-time loop writes it without allocating (an iceoryx2 0.10 publisher allocates a
/// small shared-state object per loan).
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

/// The command blackboard of an axis.
pub struct CommandChannel<'a> {
    ports: AxisPorts<'a>,
}

impl CommandChannel<'_> {
    fn open(&self) -> Result<Option<Board>, IpcError> {
        use iceoryx2::service::builder::blackboard::BlackboardOpenError as O;
        let (name, sn) = self.ports.names(Topic::Command)?;
        match self
            .ports
            .node
            .service_builder(&sn)
            .blackboard_opener::<u64>()
            .max_readers(8)
            .max_nodes(32)
            .open_with_attributes(&verifier(&name, self.ports.protocol)?)
        {
            Ok(b) => Ok(Some(b)),
            Err(O::DoesNotExist) => Ok(None),
            Err(e) => {
                let mismatch = matches!(e, O::IncompatibleAttributes | O::IncompatibleKeys);
                let denied = matches!(e, O::InsufficientPermissions);
                Err(open_err(
                    name,
                    &sn,
                    MessagingPattern::Blackboard,
                    self.ports.protocol,
                    e,
                    mismatch,
                    denied,
                ))
            }
        }
    }

    fn create(&self) -> Result<Option<Board>, IpcError> {
        let (name, sn) = self.ports.names(Topic::Command)?;
        let (key, value) = protocol_attribute(&name, self.ports.protocol)?;
        let spec = iceoryx2::service::attribute::AttributeSpecifier::new()
            .define(&key, &value)
            .map_err(|e| IpcError::other(&name, e))?;
        // Created by someone else meanwhile: the caller opens it on the next round.
        Ok(self
            .ports
            .node
            .service_builder(&sn)
            .blackboard_creator::<u64>()
            .max_readers(8)
            .max_nodes(32)
            .add::<ActuatorCommand>(COMMAND_KEY, NO_COMMAND)
            .create_with_attributes(&spec)
            .ok())
    }

    /// The daemon's writer: opens the blackboard or creates it.
    ///
    /// After a daemon was killed, its entry handle stays taken for as long as the old
    /// blackboard lives: until its dead node is cleaned up and the plant side, seeing no
    /// commands, has closed its reader (the plant contract says it does). This waits up to
    /// 5 s for that.
    pub fn writer(&self) -> Result<CommandWriter, IpcError> {
        let name = Topic::Command.service_name(self.ports.axis);
        let t0 = std::time::Instant::now();
        loop {
            let board = (0..20)
                .find_map(|_| match self.open() {
                    Ok(Some(b)) => Some(Ok(b)),
                    Err(e) => Some(Err(e)),
                    Ok(None) => match self.create() {
                        Ok(Some(b)) => Some(Ok(b)),
                        Ok(None) => {
                            std::thread::sleep(std::time::Duration::from_millis(5));
                            None
                        }
                        Err(e) => Some(Err(e)),
                    },
                })
                .unwrap_or_else(|| Err(IpcError::other(&name, "cannot open or create")))?;
            let writer = board
                .writer_builder()
                .create()
                .map_err(|e| port_err(&name, e))?;
            match writer.entry::<ActuatorCommand>(&COMMAND_KEY) {
                Ok(entry) => {
                    return Ok(CommandWriter {
                        entry,
                        _writer: writer,
                        _board: board,
                    });
                }
                Err(iceoryx2::port::writer::EntryHandleMutError::HandleAlreadyExists)
                    if t0.elapsed() < std::time::Duration::from_secs(5) =>
                {
                    cleanup_and_count_alive("");
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                Err(e) => return Err(IpcError::other(&name, e)),
            }
        }
    }

    /// The plant side's reader: `None` while no daemon has created the channel (call
    /// again later).
    pub fn reader(&self) -> Result<Option<CommandReader>, IpcError> {
        let name = Topic::Command.service_name(self.ports.axis);
        let Some(board) = self.open()? else {
            return Ok(None);
        };
        let reader = board
            .reader_builder()
            .create()
            .map_err(|e| port_err(&name, e))?;
        let entry = reader
            .entry::<ActuatorCommand>(&COMMAND_KEY)
            .map_err(|e| IpcError::other(&name, e))?;
        Ok(Some(CommandReader {
            entry,
            _reader: reader,
            _board: board,
        }))
    }
}

type RequestResponseFactory<Req, Rep> =
    iceoryx2::service::port_factory::request_response::PortFactory<ipc::Service, Req, (), Rep, ()>;

/// A request-response service of the daemon (control or gains): one server, many clients.
pub struct Rpc<'a, Req, Rep> {
    ports: AxisPorts<'a>,
    topic: Topic,
    _payload: std::marker::PhantomData<(Req, Rep)>,
}

impl<Req, Rep> Rpc<'_, Req, Rep>
where
    Req: std::fmt::Debug + ZeroCopySend + 'static,
    Rep: std::fmt::Debug + ZeroCopySend + 'static,
{
    fn factory(&self, create: bool) -> Result<RequestResponseFactory<Req, Rep>, IpcError> {
        use RequestResponseOpenError as O;
        use RequestResponseOpenOrCreateError as E;
        let (name, sn) = self.ports.names(self.topic)?;
        let builder = self
            .ports
            .node
            .service_builder(&sn)
            .request_response::<Req, Rep>()
            .max_servers(1)
            .max_clients(16)
            .max_active_requests_per_client(2)
            .max_response_buffer_size(2)
            .max_nodes(32);
        let v = verifier(&name, self.ports.protocol)?;
        let classify = |e: &O| {
            (
                matches!(
                    e,
                    O::IncompatibleAttributes | O::IncompatibleRequestOrResponseType
                ),
                matches!(e, O::InsufficientPermissions),
            )
        };
        let p = self.ports.protocol;
        let pattern = MessagingPattern::RequestResponse;
        if create {
            builder.open_or_create_with_attributes(&v).map_err(|e| {
                let (mismatch, denied) = match &e {
                    E::RequestResponseOpenError(o) => classify(o),
                    E::RequestResponseCreateError(
                        iceoryx2::service::builder::request_response::RequestResponseCreateError::InsufficientPermissions,
                    ) => (false, true),
                    _ => (false, false),
                };
                open_err(name, &sn, pattern, p, e, mismatch, denied)
            })
        } else {
            builder.open_with_attributes(&v).map_err(|e| match e {
                O::DoesNotExist => IpcError::NotAvailable {
                    service: name,
                    hint: "no servo-daemon serves this axis; start one or check --axis",
                },
                e => {
                    let (mismatch, denied) = classify(&e);
                    open_err(name, &sn, pattern, p, e, mismatch, denied)
                }
            })
        }
    }

    /// The daemon's server. The service allows one: a second daemon on the same axis gets
    /// [`IpcError::Full`].
    pub fn server(&self) -> Result<Server<ipc::Service, Req, (), Rep, ()>, IpcError> {
        self.factory(true)?
            .server_builder()
            .create()
            .map_err(|e| port_err(&self.topic.service_name(self.ports.axis), e))
    }

    /// A client; [`IpcError::NotAvailable`] if no daemon serves the axis.
    pub fn client(&self) -> Result<Client<ipc::Service, Req, (), Rep, ()>, IpcError> {
        self.factory(false)?
            .client_builder()
            .create()
            .map_err(|e| port_err(&self.topic.service_name(self.ports.axis), e))
    }
}

/// A node for a process of the stack, without iceoryx2's own signal handlers (every binary
/// handles SIGINT/SIGTERM itself).
pub fn node(name: &str) -> Result<Node<ipc::Service>, IpcError> {
    // iceoryx2's own warnings (e.g. "no config file") are not for the operator.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let nn = NodeName::new(name).map_err(|e| IpcError::other(name, e))?;
    NodeBuilder::new()
        .name(&nn)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| {
            let denied = matches!(
                e,
                iceoryx2::node::NodeCreationFailure::InsufficientPermissions
            ) || may_not_enter_the_root();
            if denied {
                IpcError::PermissionDenied {
                    service: format!("node {name}"),
                }
            } else {
                IpcError::other(&format!("node {name}"), e)
            }
        })
}

/// Whether this user may not list iceoryx2's directory of nodes: iceoryx2 then fails a node
/// with an `InternalError`, which says nothing of the cause.
fn may_not_enter_the_root() -> bool {
    let root = Config::global_config().global.root_path().to_string();
    std::fs::read_dir(std::path::Path::new(&root).join("nodes"))
        .is_err_and(|e| e.kind() == std::io::ErrorKind::PermissionDenied)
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
