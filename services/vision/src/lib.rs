//! The vision service: what the camera sees ([`render`]), where the target is in it
//! ([`locate`]), and the two processes that run them ([`camera`], [`locator`]).

pub mod calibrate;
pub mod camera;
pub mod crlb;
pub mod display;
pub mod lcd;
pub mod linalg;
pub mod locate;
pub mod locator;
pub mod noise;
pub mod png;
pub mod render;
pub mod scene;
pub mod sink;
pub mod source;
pub mod synth;
pub mod targets;
