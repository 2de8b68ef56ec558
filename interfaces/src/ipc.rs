//! iceoryx2 plumbing shared by every process: the run's domain, nodes, and each
//! channel's service with the one set of quality-of-service settings every
//! participant must agree on.

use core::fmt::Debug;

use iceoryx2::node::{NodeCreationFailure, NodeListFailure};
use iceoryx2::port::listener::{ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::service_name::ServiceNameError;
use iceoryx2_cal::named_concept::NamedConceptRemoveError;

use crate::contract::{self, Message};
use crate::msg::{FrameHeader, Tick};
use crate::names::{self, Channel};

/// An iceoryx2 call failed: `what` says which, `failure` what iceoryx2 answered.
///
/// Its `Display` is the whole message (`iceoryx2: <what>: <iceoryx2's error>`), so
/// it reports no [`std::error::Error::source`]: a source would print iceoryx2's
/// error twice in the `{:#}` chains the processes log. The typed error is the
/// [`IpcError::failure`] field.
#[derive(Debug, Clone, thiserror::Error)]
#[error("iceoryx2: {what}: {failure}")]
pub struct IpcError {
    /// The operation, with the service or node it was on.
    pub what: String,
    /// iceoryx2's own error, by the kind of operation that failed.
    pub failure: IpcFailure,
}

/// iceoryx2's error of each kind of operation pixelstage calls, with iceoryx2's own
/// error enum (and, as `Display`, iceoryx2's own message).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum IpcFailure {
    /// A name that must be a semantic string: a node name, or the domain prefix
    /// (a file name) in the config.
    #[error(transparent)]
    Name(#[from] SemanticStringError),
    /// A service name.
    #[error(transparent)]
    ServiceName(#[from] ServiceNameError),
    /// Node creation.
    #[error(transparent)]
    NodeCreate(#[from] NodeCreationFailure),
    /// Listing the nodes of a domain.
    #[error(transparent)]
    NodeList(#[from] NodeListFailure),
    /// Opening a publish-subscribe service that must exist.
    #[error(transparent)]
    PubSubOpen(#[from] PublishSubscribeOpenError),
    /// Opening or creating a publish-subscribe service.
    #[error(transparent)]
    PubSubOpenOrCreate(#[from] PublishSubscribeOpenOrCreateError),
    /// Opening or creating an event service.
    #[error(transparent)]
    EventOpenOrCreate(#[from] EventOpenOrCreateError),
    /// Publisher creation.
    #[error(transparent)]
    PublisherCreate(#[from] PublisherCreateError),
    /// Subscriber creation.
    #[error(transparent)]
    SubscriberCreate(#[from] SubscriberCreateError),
    /// Notifier creation.
    #[error(transparent)]
    NotifierCreate(#[from] NotifierCreateError),
    /// Listener creation.
    #[error(transparent)]
    ListenerCreate(#[from] ListenerCreateError),
    /// Loaning a sample.
    #[error(transparent)]
    Loan(#[from] LoanError),
    /// Sending a sample.
    #[error(transparent)]
    Send(#[from] SendError),
    /// Receiving a sample.
    #[error(transparent)]
    Receive(#[from] ReceiveError),
    /// Notifying an event.
    #[error(transparent)]
    Notify(#[from] NotifierNotifyError),
    /// A listener's wait (its `Display` would print `Self::…`, hence the name here).
    #[error("ListenerWaitError::{0:?}")]
    ListenerWait(#[from] ListenerWaitError),
    /// Removing a domain's management segment.
    #[error(transparent)]
    RemoveMgmtSegment(#[from] NamedConceptRemoveError),
}

/// Turn an iceoryx2 error into an [`IpcError`] naming the operation.
pub fn ctx<T, E: Into<IpcFailure>>(
    r: Result<T, E>,
    what: impl FnOnce() -> String,
) -> Result<T, IpcError> {
    r.map_err(|e| IpcError {
        what: what(),
        failure: e.into(),
    })
}

/// The iceoryx2 config of run `run_id`: its own file prefix, so that its shared
/// memory and records are separate from every other run's and can be found by name.
pub fn run_config(run_id: &str) -> Result<Config, IpcError> {
    let mut cfg = Config::default();
    let prefix = names::domain_prefix(run_id);
    cfg.global.prefix = ctx(FileName::new(prefix.as_bytes()), || {
        format!("domain prefix {prefix:?}")
    })?;
    Ok(cfg)
}

/// Quiet iceoryx2's own logger (it prints to stderr) unless IOX2_LOG_LEVEL is set.
pub fn quiet_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// Create a node named `name` in run `run_id`'s domain. Signal handling is left to
/// the process.
pub fn node(run_id: &str, name: &str) -> Result<Node<ipc::Service>, IpcError> {
    let cfg = run_config(run_id)?;
    let node_name = ctx(NodeName::new(name), || format!("node name {name:?}"))?;
    ctx(
        NodeBuilder::new()
            .name(&node_name)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>(),
        || format!("create node {name:?}"),
    )
}

/// Quality of service of one publish-subscribe service.
#[derive(Debug, Clone, Copy)]
pub struct Qos {
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    /// Largest subscriber buffer.
    pub buffer: usize,
    /// Publishers at most (two so that a replacement can attach before the old one leaves).
    pub max_publishers: usize,
    /// Subscribers at most.
    pub max_subscribers: usize,
}

/// The settings of each data channel.
pub const fn qos(channel: Channel) -> Qos {
    let (history, buffer, max_subscribers) = match channel {
        Channel::Display => (1, 16, 8),
        // The locator, its replacement during a swap, and extra subscribers.
        Channel::Frames => (0, 2, 8),
        Channel::Measurement => (0, 64, 8),
        Channel::Setpoint => (1, 64, 8),
        // The recorder drains telemetry every few ms in realtime mode.
        Channel::Telemetry => (0, 4096, 4),
        Channel::StageTruth => (1, 64, 4),
        Channel::PlantModel => (1, 8, 4),
    };
    Qos {
        history,
        buffer,
        max_publishers: 2,
        max_subscribers,
    }
}

/// Open (or create) the service of message type `M` in run `run_id`, with the
/// quality of service its contract declares: the one opener of each service.
pub fn open<M: Message>(
    node: &Node<ipc::Service>,
    run_id: &str,
) -> Result<PortFactory<ipc::Service, M, ()>, IpcError> {
    open_with(node, &M::service(run_id), M::QOS, true)
}

/// The service of `M` in run `run_id`, which must exist already (a tool attaching
/// to a running run creates nothing).
pub fn attach<M: Message>(
    node: &Node<ipc::Service>,
    run_id: &str,
) -> Result<PortFactory<ipc::Service, M, ()>, IpcError> {
    open_with(node, &M::service(run_id), M::QOS, false)
}

/// The tick service of clock slot `slot`.
pub fn open_tick(
    node: &Node<ipc::Service>,
    run_id: &str,
    slot: usize,
) -> Result<PortFactory<ipc::Service, Tick, ()>, IpcError> {
    open_with(node, &contract::tick_service(run_id, slot), Tick::QOS, true)
}

/// A publisher on the service of `M`.
pub fn publisher<M: Message>(node: &Node<ipc::Service>, run_id: &str) -> Result<Pub<M>, IpcError> {
    ctx(open(node, run_id)?.publisher_builder().create(), || {
        format!("create publisher on {:?}", M::service(run_id))
    })
}

/// A subscriber on the service of `M`, with the buffer its contract declares.
pub fn subscriber<M: Message>(node: &Node<ipc::Service>, run_id: &str) -> Result<Sub<M>, IpcError> {
    ctx(
        open(node, run_id)?
            .subscriber_builder()
            .buffer_size(M::QOS.buffer)
            .create(),
        || format!("create subscriber on {:?}", M::service(run_id)),
    )
}

fn open_with<T: Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    name: &str,
    q: Qos,
    create: bool,
) -> Result<PortFactory<ipc::Service, T, ()>, IpcError> {
    let sn = ctx(ServiceName::new(name), || format!("service name {name:?}"))?;
    let b = node
        .service_builder(&sn)
        .publish_subscribe::<T>()
        .history_size(q.history)
        .subscriber_max_buffer_size(q.buffer)
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .enable_safe_overflow(true);
    if create {
        ctx(b.open_or_create(), || format!("open service {name:?}"))
    } else {
        ctx(b.open(), || format!("open service {name:?}"))
    }
}

/// Open (or create) the frame service: `[u8]` pixels with a [`FrameHeader`].
pub fn frames(
    node: &Node<ipc::Service>,
    run_id: &str,
) -> Result<PortFactory<ipc::Service, [u8], FrameHeader>, IpcError> {
    let name = names::service_name(run_id, Channel::Frames);
    let q = qos(Channel::Frames);
    let sn = ctx(ServiceName::new(&name), || format!("service name {name:?}"))?;
    ctx(
        node.service_builder(&sn)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .history_size(q.history)
            .subscriber_max_buffer_size(q.buffer)
            .subscriber_max_borrowed_samples(2)
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .enable_safe_overflow(true)
            .open_or_create(),
        || format!("open service {name:?}"),
    )
}

/// Open (or create) an event service by name.
pub fn event(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, IpcError> {
    let sn = ctx(ServiceName::new(name), || format!("service name {name:?}"))?;
    ctx(
        node.service_builder(&sn)
            .event()
            .max_notifiers(16)
            .max_listeners(4)
            .open_or_create(),
        || format!("open event service {name:?}"),
    )
}

/// Open (or create) the event service that publishers of `channel` notify (every
/// opener uses these limits: a replacement and extra subscribers may attach).
pub fn channel_event(
    node: &Node<ipc::Service>,
    run_id: &str,
    channel: Channel,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, IpcError> {
    let name = names::channel_event(run_id, channel);
    let sn = ctx(ServiceName::new(&name), || format!("service name {name:?}"))?;
    ctx(
        node.service_builder(&sn)
            .event()
            .max_notifiers(8)
            .max_listeners(16)
            .open_or_create(),
        || format!("open event service {name:?}"),
    )
}

/// The iceoryx2 service flavour every pixelstage process uses (inter-process).
pub type Svc = ipc::Service;

/// A publisher of fixed-size messages.
pub type Pub<T> = Publisher<ipc::Service, T, ()>;
/// A subscriber of fixed-size messages.
pub type Sub<T> = Subscriber<ipc::Service, T, ()>;

/// Publish one fixed-size message by copying it into a loaned sample.
pub fn send<T: Debug + ZeroCopySend + Copy>(publisher: &Pub<T>, value: T) -> Result<(), IpcError> {
    let sample = ctx(publisher.loan_uninit(), || "loan sample".to_string())?;
    ctx(sample.write_payload(value).send(), || {
        "send sample".to_string()
    })?;
    Ok(())
}

/// Remove the stale resources of every dead node in run `run_id`'s domain; returns
/// how many dead nodes were found.
pub fn cleanup_dead_nodes(run_id: &str) -> Result<usize, IpcError> {
    let cfg = run_config(run_id)?;
    let mut dead = 0;
    ctx(
        Node::<ipc::Service>::list(&cfg, |state| {
            if let NodeState::Dead(view) = state {
                dead += 1;
                let _ = view.try_remove_stale_resources();
            }
            CallbackProgression::Continue
        }),
        || "list nodes".to_string(),
    )?;
    Ok(dead)
}

/// How many nodes (alive or dead) run `run_id`'s domain still has.
pub fn node_count(run_id: &str) -> Result<usize, IpcError> {
    let cfg = run_config(run_id)?;
    let mut n = 0;
    ctx(
        Node::<ipc::Service>::list(&cfg, |_| {
            n += 1;
            CallbackProgression::Continue
        }),
        || "list nodes".to_string(),
    )?;
    Ok(n)
}

/// Remove what is left of run `run_id`'s domain once no node is left in it: stale
/// resources of dead nodes, then the domain's node-counter segment (which iceoryx2
/// keeps for the life of a domain; a run's domain ends with the run). Returns true
/// if the domain is now empty.
pub fn remove_domain_if_empty(run_id: &str) -> Result<bool, IpcError> {
    cleanup_dead_nodes(run_id)?;
    if node_count(run_id)? > 0 {
        return Ok(false);
    }
    let cfg = run_config(run_id)?;
    // SAFETY: the domain is this run's alone and no node is left in it, so no other
    // process is using the segment.
    ctx(
        unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Svc>(&cfg) },
        || format!("remove the management segment of domain {run_id}"),
    )?;
    Ok(true)
}

/// Block on `listener` for at most `timeout`, draining its events. A signal that
/// interrupts the wait is not an error: the caller checks its own flags next.
pub fn wait_event(
    listener: &iceoryx2::port::listener::Listener<Svc>,
    timeout: core::time::Duration,
) -> Result<(), IpcError> {
    match listener.timed_wait(|_| {}, timeout) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => ctx(Err(e), || "wait for event".to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_domain_prefix_is_a_name_failure() {
        let e = run_config("a/b").unwrap_err();
        assert!(
            matches!(
                e.failure,
                IpcFailure::Name(SemanticStringError::InvalidContent)
            ),
            "{e:?}"
        );
        let msg = e.to_string();
        assert!(
            msg.starts_with("iceoryx2: domain prefix \"pxs_a/b_\": "),
            "{msg}"
        );
        assert!(
            msg.ends_with("SemanticStringError::InvalidContent"),
            "{msg}"
        );
    }

    #[test]
    fn too_long_node_name_is_a_name_failure() {
        let name = "n".repeat(NodeName::max_len() + 1);
        let e = node("ipc-error-test", &name).unwrap_err();
        assert!(
            matches!(
                e.failure,
                IpcFailure::Name(SemanticStringError::ExceedsMaximumLength)
            ),
            "{e:?}"
        );
        assert!(e.what.starts_with("node name "), "{e:?}");
        assert!(e.to_string().contains("ExceedsMaximumLength"), "{e}");
    }

    #[test]
    fn ctx_keeps_the_variant() {
        let r: Result<(), _> = ctx(Err(LoanError::OutOfMemory), || "loan sample".to_string());
        let e = r.unwrap_err();
        assert_eq!(e.failure, IpcFailure::Loan(LoanError::OutOfMemory));
        assert_eq!(
            e.to_string(),
            "iceoryx2: loan sample: LoanError::OutOfMemory"
        );
        let r: Result<(), _> = ctx(Err(ListenerWaitError::InternalFailure), || {
            "wait for event".to_string()
        });
        assert_eq!(
            r.unwrap_err().to_string(),
            "iceoryx2: wait for event: ListenerWaitError::InternalFailure"
        );
    }
}
