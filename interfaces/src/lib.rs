//! Contracts shared by every pixelstage process: message types ([`msg`]), service
//! names ([`names`]), the time base ([`time`]), the launch-file schema ([`launch`])
//! and the iceoryx2 settings every participant agrees on ([`ipc`]).
//!
//! Processes share nothing else, so a process can be replaced by any program that
//! speaks these contracts.

pub mod contract;
pub mod ipc;
pub mod launch;
pub mod msg;
pub mod names;
pub mod protocol;
pub mod recording;
pub mod time;
