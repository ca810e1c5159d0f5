//! Preallocated histograms of the loop's compute time and wake-up jitter.

/// Bins on a log scale from 100 ns to about 100 ms, 10 per decade.
const BINS: usize = 61;
const SMALLEST: f64 = 1e-7;
const PER_DECADE: f64 = 10.0;

/// A fixed-size histogram of durations [s].
#[derive(Clone, Debug)]
pub struct Histogram {
    counts: [u64; BINS],
    count: u64,
    max: f64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: [0; BINS],
            count: 0,
            max: 0.0,
        }
    }
}

impl Histogram {
    pub fn record(&mut self, seconds: f64) {
        let bin = if seconds <= SMALLEST {
            0
        } else {
            (((seconds / SMALLEST).log10() * PER_DECADE).ceil() as usize).min(BINS - 1)
        };
        self.counts[bin] += 1;
        self.count += 1;
        if seconds > self.max {
            self.max = seconds;
        }
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn max(&self) -> f64 {
        self.max
    }

    /// Upper edge of the bin holding quantile `q` (0..1) [s]: an upper bound, within 26%.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = (q * self.count as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (bin, count) in self.counts.iter().enumerate() {
            seen += count;
            if seen >= rank {
                return (SMALLEST * 10f64.powf(bin as f64 / PER_DECADE)).min(self.max);
            }
        }
        self.max
    }
}

/// `p50 X us, p99 X us, p99.9 X us, max X us`: how every histogram is reported.
impl std::fmt::Display for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us",
            self.quantile(0.5) * 1e6,
            self.quantile(0.99) * 1e6,
            self.quantile(0.999) * 1e6,
            self.max() * 1e6
        )
    }
}

/// What the loop measured about itself.
#[derive(Clone, Debug, Default)]
pub struct LoopStats {
    pub cycles: u64,
    pub timeouts: u64,
    /// Cycles the robot's sequence counter shows were never received.
    pub lost_cycles: u64,
    /// Events dropped because the supervisor's ring was full (real time only).
    pub dropped_events: u64,
    /// From the state's arrival to the command's send [s].
    pub compute: Histogram,
    /// `compute` of the cycles the host did not interrupt (the loop's own work alone), when
    /// the loop's scheduling is watched ([`super::scheduling`]).
    pub compute_uninterrupted: Histogram,
    /// Cycles in whose own compute the host took the loop's core away.
    pub interrupted_cycles: u64,
    /// Whether the host's interruptions were watched (perf events allowed).
    pub scheduling_watched: bool,
    /// Deviation of the time between two wake-ups from the period [s].
    pub jitter: Histogram,
    /// Joint moves' planning on the worker beside the loop, each plan's own time [s].
    pub planning: Histogram,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_bound_the_recorded_values() {
        let mut h = Histogram::default();
        for i in 1..=1000 {
            h.record(i as f64 * 1e-6);
        }
        let p50 = h.quantile(0.5);
        assert!((500e-6..=500e-6 * 1.26).contains(&p50), "{p50}");
        assert_eq!(h.quantile(1.0), 1e-3);
        assert_eq!(h.max(), 1e-3);
    }
}
