//! The laser tracker as a campaign sees it: ask for a measurement at the moment the robot
//! holds still, get the target's position in the world frame with the tracker's own time, or
//! an error that says what went wrong. The robot has [`crate::hal::Backend`]; the tracker gets
//! the same treatment, so the tracker campaign runs the same against the simulated tracker
//! ([`crate::sim::tracker`]) and a real one behind its bridge.

use nalgebra::Vector3;

/// One measurement of the target (the spherically mounted retro-reflector on the tool).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerReading {
    /// The target's centre in the world frame [mm].
    pub position_mm: Vector3<f64>,
    /// The tracker's own clock when it measured [s].
    pub time_s: f64,
    /// The tracker's estimate of its standard deviation per axis at this distance [mm].
    pub sigma_mm: f64,
}

/// Why a tracker gave no measurement.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TrackerError {
    /// The tracker answered but measured nothing: the beam is broken, the target not found,
    /// the reading unstable. The campaign tries the configuration again.
    #[error("the tracker refused the measurement: {0}")]
    Refused(String),
    /// The target is nearer or farther than the tracker measures.
    #[error(
        "the target is {distance_m:.2} m from the tracker, outside its range of {min_m} to {max_m} m: move the tracker or leave the configuration out"
    )]
    OutOfRange {
        distance_m: f64,
        min_m: f64,
        max_m: f64,
    },
    /// The tracker (or its bridge) cannot be reached. The campaign stops, resumable.
    #[error("the tracker cannot be reached: {0}; check it and its bridge, then resume")]
    Unreachable(String),
}

/// A laser tracker.
pub trait Tracker {
    /// Measures the target now (the robot holds still while it does); `robot_time_s` is the
    /// robot's clock at the request, for the tracker's (or its bridge's) log.
    fn measure(&mut self, robot_time_s: f64) -> Result<TrackerReading, TrackerError>;
}

impl<T: Tracker + ?Sized> Tracker for Box<T> {
    fn measure(&mut self, robot_time_s: f64) -> Result<TrackerReading, TrackerError> {
        (**self).measure(robot_time_s)
    }
}

pub mod grpc;
