//! The simulated laser tracker: the simulator publishes its true TCP every step
//! ([`TruthTap`]), and the tracker reads it when asked and adds its datasheet's error.
//!
//! The tap is a sequence lock: the simulator (on the control loop's thread) writes without
//! waiting, the tracker (on the campaign's) retries a read that overlapped a write.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering, fence};

use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::SmallRng;

use super::scenario;
use crate::tracker::{Tracker, TrackerError, TrackerReading};

/// The simulator's true TCP (world, mm) and its clock, published every step.
#[derive(Debug, Default)]
pub struct TruthTap {
    sequence: AtomicU64,
    values: [AtomicU64; 4],
}

impl TruthTap {
    /// Writes a new TCP and time (one writer).
    pub fn publish(&self, tcp: &Vector3<f64>, time_s: f64) {
        let sequence = self.sequence.load(Ordering::Relaxed);
        self.sequence
            .store(sequence.wrapping_add(1), Ordering::Relaxed);
        fence(Ordering::Release);
        for (slot, value) in self.values.iter().zip([tcp.x, tcp.y, tcp.z, time_s]) {
            slot.store(value.to_bits(), Ordering::Relaxed);
        }
        self.sequence
            .store(sequence.wrapping_add(2), Ordering::Release);
    }

    /// The last published TCP and time, and whether anything was published.
    pub fn read(&self) -> Option<(Vector3<f64>, f64)> {
        loop {
            let before = self.sequence.load(Ordering::Acquire);
            if before % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let values = self
                .values
                .each_ref()
                .map(|slot| f64::from_bits(slot.load(Ordering::Relaxed)));
            fence(Ordering::Acquire);
            if self.sequence.load(Ordering::Relaxed) == before {
                return (before > 0)
                    .then(|| (Vector3::new(values[0], values[1], values[2]), values[3]));
            }
        }
    }
}

/// The range the simulated tracker measures in [m] (a FARO ION's absolute distance meter).
pub const RANGE_M: (f64, f64) = (0.2, 35.0);

/// The simulated tracker: reads the tap, adds the datasheet's error.
pub struct SimulatedTracker {
    tap: Arc<TruthTap>,
    spec: scenario::Tracker,
    rng: SmallRng,
}

impl SimulatedTracker {
    pub fn new(tap: Arc<TruthTap>, spec: scenario::Tracker, seed: u64) -> Self {
        Self {
            tap,
            spec,
            rng: SmallRng::seed_from_u64(seed),
        }
    }
}

impl Tracker for SimulatedTracker {
    /// Reads the simulator's own clock with the TCP: the robot's time is not needed.
    fn measure(&mut self, _robot_time_s: f64) -> Result<TrackerReading, TrackerError> {
        let (tcp, time_s) = self
            .tap
            .read()
            .ok_or_else(|| TrackerError::Unreachable("the simulator has not stepped yet".into()))?;
        let distance_m = (tcp - Vector3::from(self.spec.position_mm)).norm() * 1e-3;
        if !(RANGE_M.0..=RANGE_M.1).contains(&distance_m) {
            return Err(TrackerError::OutOfRange {
                distance_m,
                min_m: RANGE_M.0,
                max_m: RANGE_M.1,
            });
        }
        let (position_mm, sigma_mm) = super::tracker_reading(&self.spec, &tcp, &mut self.rng);
        Ok(TrackerReading {
            position_mm,
            time_s,
            sigma_mm,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_read_sees_the_last_whole_write() {
        let tap = Arc::new(TruthTap::default());
        assert!(tap.read().is_none());
        let writer = {
            let tap = Arc::clone(&tap);
            std::thread::spawn(move || {
                for k in 0..200_000u32 {
                    let v = f64::from(k);
                    tap.publish(&Vector3::new(v, v, v), v);
                }
            })
        };
        let mut last = -1.0;
        while !writer.is_finished() {
            if let Some((tcp, time)) = tap.read() {
                // Never a torn read (the four values of one write), never back in time.
                assert!(
                    tcp.x == time && tcp.y == time && tcp.z == time,
                    "{tcp} {time}"
                );
                assert!(time >= last);
                last = time;
            }
        }
        writer.join().unwrap();
        assert_eq!(tap.read().unwrap().1, 199_999.0);
    }

    #[test]
    fn a_target_out_of_range_is_refused_with_the_distance() {
        let tap = Arc::new(TruthTap::default());
        let spec = scenario::Tracker::default();
        let far = Vector3::from(spec.position_mm) + Vector3::new(40_000.0, 0.0, 0.0);
        tap.publish(&far, 1.0);
        let mut tracker = SimulatedTracker::new(Arc::clone(&tap), spec, 1);
        let error = tracker.measure(0.0).unwrap_err();
        assert!(
            error.to_string().contains("40.00 m from the tracker"),
            "{error}"
        );
        tap.publish(&Vector3::new(500.0, 0.0, 400.0), 2.0);
        let reading = tracker.measure(0.0).unwrap();
        assert!(
            (reading.position_mm - Vector3::new(500.0, 0.0, 400.0)).norm()
                < 10.0 * reading.sigma_mm
        );
        assert_eq!(reading.time_s, 2.0);
    }
}
