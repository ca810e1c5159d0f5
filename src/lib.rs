//! selfcal: self-calibration of a KUKA LBR iiwa 7 R800 with a magnetic kinematic coupling and
//! three precision spheres, run as a real-time robot-side daemon.
//!
//! See `ARCHITECTURE.md` for the bird's-eye view and the invariants.

pub mod calib;
pub mod campaign;
pub mod config;
pub mod control;
pub mod cpu;
pub mod emit;
pub mod files;
pub mod hal;
pub mod logging;
pub mod model;
pub mod planner;
pub mod run;
pub mod service;
pub mod sim;
pub mod store;
pub mod text;
pub mod tracker;
pub mod wire;
