//! Every iceoryx2 service name, in one place.
//!
//! A run has an id; every service name starts with it, so two runs on one machine
//! never see each other's messages (they also live in separate iceoryx2 domains,
//! see [`crate::ipc`]).
//!
//! ```
//! use pixelstage_interfaces::names::{Channel, service_name};
//! assert_eq!(service_name("r1", Channel::Frames), "pixelstage/r1/vision/frames");
//! ```

/// The data channels between processes. Each has a bit in the masks of
/// [`crate::msg::Ack`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    /// supervisor -> vision: what the LCD shows.
    Display,
    /// camera -> locator, recorder: frames.
    Frames,
    /// locator -> motion, supervisor: measurements.
    Measurement,
    /// supervisor -> motion: setpoints.
    Setpoint,
    /// motion -> supervisor, recorder: per-tick telemetry.
    Telemetry,
    /// motion -> camera: the true stage pose (simulation only).
    StageTruth,
    /// supervisor -> motion: identified plant models.
    PlantModel,
}

impl Channel {
    /// All channels.
    pub const ALL: [Channel; 7] = [
        Channel::Display,
        Channel::Frames,
        Channel::Measurement,
        Channel::Setpoint,
        Channel::Telemetry,
        Channel::StageTruth,
        Channel::PlantModel,
    ];

    /// Bit of this channel in a channel mask.
    pub const fn bit(self) -> u64 {
        1 << (self as u32)
    }

    /// Path of the channel below the run prefix.
    pub const fn path(self) -> &'static str {
        match self {
            Channel::Display => "supervisor/display",
            Channel::Frames => "vision/frames",
            Channel::Measurement => "vision/measurement",
            Channel::Setpoint => "supervisor/setpoint",
            Channel::Telemetry => "motion/telemetry",
            Channel::StageTruth => "motion/stage-truth",
            Channel::PlantModel => "supervisor/plant-model",
        }
    }
}

/// Name of a data channel's publish-subscribe service in run `run_id`.
pub fn service_name(run_id: &str, channel: Channel) -> String {
    format!("pixelstage/{run_id}/{}", channel.path())
}

/// Publish-subscribe service carrying [`crate::msg::Tick`]s to one worker.
pub fn tick_service(run_id: &str, worker: &str) -> String {
    format!("pixelstage/{run_id}/clock/tick/{worker}")
}

/// Event service that wakes one worker for its tick.
pub fn wake_event(run_id: &str, worker: &str) -> String {
    format!("pixelstage/{run_id}/clock/wake/{worker}")
}

/// Publish-subscribe service carrying [`crate::msg::Ack`]s to the clock master.
pub fn ack_service(run_id: &str) -> String {
    format!("pixelstage/{run_id}/clock/ack")
}

/// Event service that wakes the clock master when an acknowledgement is sent.
pub fn ack_event(run_id: &str) -> String {
    format!("pixelstage/{run_id}/clock/ack-event")
}

/// Publish-subscribe service carrying [`crate::msg::Control`] (start / stop).
pub fn control_service(run_id: &str) -> String {
    format!("pixelstage/{run_id}/control")
}

/// Prefix of every runtime file (shared memory, node and service records) of run
/// `run_id`: the run's own iceoryx2 domain.
pub fn domain_prefix(run_id: &str) -> String {
    format!("pxs_{run_id}_")
}

/// The orchestrator's swap request service of a run.
pub fn swap_request_service(run_id: &str) -> String {
    format!("pixelstage/{run_id}/orchestrator/swap-request")
}

/// The orchestrator's swap reply service of a run.
pub fn swap_reply_service(run_id: &str) -> String {
    format!("pixelstage/{run_id}/orchestrator/swap-reply")
}

/// Publish-subscribe service carrying every process's [`crate::msg::Heartbeat`].
pub fn heartbeat_service(run_id: &str) -> String {
    format!("pixelstage/{run_id}/heartbeat")
}

/// Event service a publisher of `channel` notifies after publishing (realtime runs
/// with `run.wait = "event"` or `"spin"`), so that its subscribers need not poll.
pub fn channel_event(run_id: &str, channel: Channel) -> String {
    format!("pixelstage/{run_id}/{}/published", channel.path())
}

/// Environment variable carrying the run's log folder (where a process leaves its
/// latency histograms when it stops).
pub const ENV_LOG_DIR: &str = "PIXELSTAGE_LOG_DIR";
/// Environment variable carrying how often the process was restarted before.
pub const ENV_RESTARTS: &str = "PIXELSTAGE_RESTARTS";
/// Environment variable carrying the run id to a service process.
pub const ENV_RUN_ID: &str = "PIXELSTAGE_RUN_ID";
/// Environment variable carrying the worker's name (its `[[process]] name`).
pub const ENV_WORKER: &str = "PIXELSTAGE_WORKER";
/// Environment variable carrying the worker's index in the process list.
pub const ENV_WORKER_INDEX: &str = "PIXELSTAGE_WORKER_INDEX";
/// Environment variable carrying the process generation.
pub const ENV_GENERATION: &str = "PIXELSTAGE_GENERATION";
/// Environment variable carrying the resolved launch spec as JSON.
pub const ENV_SPEC: &str = "PIXELSTAGE_SPEC";
/// A restarted motion process (simulation): where its axes are, `x_um,y_um` (the
/// orchestrator sets it from the last telemetry of the process it replaces).
pub const ENV_RESUME_AXES_UM: &str = "PIXELSTAGE_RESUME_AXES_UM";

/// Environment variable: the simulated plant's whole state, from the newest
/// telemetry of the motion process a new one replaces: `tick;u_x,u_y;s0,...,s9`
/// (the tick it is valid after, the drive commands, each axis's plant state).
pub const ENV_RESUME_PLANT: &str = "PIXELSTAGE_RESUME_PLANT";
/// Fault injection for the fault matrix (`pixelstage_node::Fault`): what this
/// process does wrong and at which tick, e.g. `hang@1500`, `exit0@1500`,
/// `exit1@0/gen1` (only in generation 1: a replacement that dies at once).
pub const ENV_FAULT: &str = "PIXELSTAGE_FAULT";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channel_bits_are_distinct() {
        let mut mask = 0u64;
        for c in Channel::ALL {
            assert_eq!(mask & c.bit(), 0, "{c:?} shares a bit");
            mask |= c.bit();
        }
    }

    #[test]
    fn two_runs_have_disjoint_names() {
        for c in Channel::ALL {
            assert_ne!(service_name("a", c), service_name("b", c));
        }
        assert_ne!(domain_prefix("a"), domain_prefix("b"));
    }
}
