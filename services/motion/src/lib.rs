//! The motion service: the axis plants, their controllers and the servo loop.
//!
//! [`model`] is the one model of an axis (Eq. 12's form, its poles and its motor
//! parameters) that the plants, the controllers and the supervisor's
//! identification share; [`plant`] and [`controller`] are plain algorithms; [`servo`] combines them into the
//! two-axis loop, which drives a stage through the [`stage_io::StageIo`] seam (the
//! simulated [`stage_io::SimStage`]); [`service`] wires that loop to iceoryx2.

pub mod controller;
pub mod dcmotor;
pub mod excite;
pub mod margins;
pub mod model;
pub mod plant;
pub mod service;
pub mod servo;
pub mod stage;
pub mod stage_io;
pub mod step;
