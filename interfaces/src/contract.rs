//! The typed contract: each message type declares the service it travels on and
//! that service's quality of service, so that a channel and its message type are
//! bound at compile time and every participant opens a service with the same
//! settings ([`crate::ipc::open`], the one opener of each service).
//!
//! ```
//! use pixelstage_interfaces::contract::{Data, Message};
//! use pixelstage_interfaces::msg::Measurement;
//! use pixelstage_interfaces::names::Channel;
//! assert_eq!(Measurement::CHANNEL, Channel::Measurement);
//! assert_eq!(Measurement::service("r1"), "pixelstage/r1/vision/measurement");
//! ```

use core::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;

use crate::ipc::{qos, Qos};
use crate::msg::{
    Ack, Control, Display, Heartbeat, Measurement, PlantModel, Setpoint, StageTruth, SwapReply,
    SwapRequest, Telemetry, Tick,
};
use crate::names::{self, Channel};

/// A fixed-size message and the one service of a run that carries it.
pub trait Message: Debug + ZeroCopySend + Copy + 'static {
    /// The quality of service every participant of the service agrees on.
    const QOS: Qos;
    /// The service's name in run `run_id`.
    fn service(run_id: &str) -> String;
}

/// A message of a data channel between processes: its bit in the
/// acknowledgements' channel masks, and the event its publishers notify.
pub trait Data: Message {
    /// The channel.
    const CHANNEL: Channel;
}

macro_rules! data {
    ($($t:ty => $c:ident),* $(,)?) => {$(
        impl Message for $t {
            const QOS: Qos = qos(Channel::$c);
            fn service(run_id: &str) -> String {
                names::service_name(run_id, Channel::$c)
            }
        }
        impl Data for $t {
            const CHANNEL: Channel = Channel::$c;
        }
    )*};
}

data! {
    Display => Display,
    Measurement => Measurement,
    Setpoint => Setpoint,
    Telemetry => Telemetry,
    StageTruth => StageTruth,
    PlantModel => PlantModel,
}

/// A protocol message's quality of service: (history, buffer, publishers,
/// subscribers).
const fn qos4(history: usize, buffer: usize, max_publishers: usize, max_subscribers: usize) -> Qos {
    Qos {
        history,
        buffer,
        max_publishers,
        max_subscribers,
    }
}

macro_rules! protocol {
    ($($(#[$doc:meta])* $t:ty => $qos:expr, $service:expr;)*) => {$(
        $(#[$doc])*
        impl Message for $t {
            const QOS: Qos = $qos;
            fn service(run_id: &str) -> String {
                ($service)(run_id)
            }
        }
    )*};
}

/// Master -> worker in clock slot `slot`: its ticks.
pub fn tick_service(run_id: &str, slot: usize) -> String {
    names::tick_service(run_id, &slot.to_string())
}

/// The quality of service of the swap request and reply services.
const SWAP_QOS: Qos = qos4(0, 4, 4, 4);

protocol! {
    /// Worker -> master: acknowledgements. Every worker (and a swap's replacement)
    /// publishes; the master alone subscribes.
    Ack => qos4(0, 16, 16, 4), names::ack_service;
    /// The tick service of one clock slot (see [`tick_service`]);
    /// [`Message::service`] is slot 0's.
    Tick => qos4(0, 4, 2, 2), |run_id| tick_service(run_id, 0);
    /// Orchestrator -> every worker: start (the realtime epoch) and stop; a late
    /// subscriber gets the last one.
    Control => qos4(1, 4, 2, 16), names::control_service;
    /// Every process -> orchestrator and `pixelstage status`: heartbeats.
    Heartbeat => qos4(1, 64, 32, 8), names::heartbeat_service;
    /// `pixelstage swap` -> orchestrator.
    SwapRequest => SWAP_QOS, names::swap_request_service;
    /// Orchestrator -> `pixelstage swap`.
    SwapReply => SWAP_QOS, names::swap_reply_service;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn channel_of<M: Data>() -> (Channel, String) {
        (M::CHANNEL, M::service("r"))
    }

    #[test]
    fn each_data_message_names_its_own_channel_and_service() {
        let all = [
            channel_of::<Display>(),
            channel_of::<Measurement>(),
            channel_of::<Setpoint>(),
            channel_of::<Telemetry>(),
            channel_of::<StageTruth>(),
            channel_of::<PlantModel>(),
        ];
        for (c, service) in &all {
            assert_eq!(*service, names::service_name("r", *c));
        }
        // Every data channel but the frames (a slice with a header) has its type.
        let mut channels: Vec<Channel> = all.iter().map(|(c, _)| *c).collect();
        channels.push(Channel::Frames);
        channels.sort_by_key(|c| c.bit());
        assert_eq!(channels, Channel::ALL.to_vec());
    }

    #[test]
    fn protocol_services_are_distinct() {
        let mut names = vec![
            Ack::service("r"),
            Tick::service("r"),
            tick_service("r", 1),
            Control::service("r"),
            Heartbeat::service("r"),
            SwapRequest::service("r"),
            SwapReply::service("r"),
        ];
        let n = names.len();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), n);
    }
}
