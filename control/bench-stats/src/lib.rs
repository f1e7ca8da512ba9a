//! Latency distributions for benchmarks.
//!
//! Timings on a shared 2-vCPU VM are noisy, so benchmarks report distributions (p50, p99,
//! p99.9, max) and the ratio of each figure to a baseline workload measured in the same
//! process, which cancels much of the machine's speed. Never used for pass/fail.

use std::time::{Duration, Instant};

/// Percentiles of a set of samples, in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distribution {
    pub count: usize,
    pub p50_ns: f64,
    pub p99_ns: f64,
    pub p999_ns: f64,
    pub max_ns: f64,
    pub mean_ns: f64,
}

impl Distribution {
    /// Percentiles by nearest rank. `None` for no samples.
    #[must_use]
    pub fn from_ns(samples: &mut [f64]) -> Option<Self> {
        if samples.is_empty() {
            return None;
        }
        samples.sort_by(f64::total_cmp);
        let at = |q: f64| {
            samples[((q * samples.len() as f64).ceil() as usize).clamp(1, samples.len()) - 1]
        };
        Some(Self {
            count: samples.len(),
            p50_ns: at(0.50),
            p99_ns: at(0.99),
            p999_ns: at(0.999),
            max_ns: samples[samples.len() - 1],
            mean_ns: samples.iter().sum::<f64>() / samples.len() as f64,
        })
    }

    /// One line: `name  p50  p99  p99.9  max` in microseconds.
    #[must_use]
    pub fn line(&self, name: &str) -> String {
        format!(
            "{name:<32} n={:<8} p50 {:>8.2} us  p99 {:>8.2} us  p99.9 {:>8.2} us  max {:>9.2} us",
            self.count,
            self.p50_ns / 1e3,
            self.p99_ns / 1e3,
            self.p999_ns / 1e3,
            self.max_ns / 1e3
        )
    }

    /// The same figures as multiples of a baseline's p50.
    #[must_use]
    pub fn ratio_line(&self, name: &str, baseline: &Distribution) -> String {
        let b = baseline.p50_ns.max(1e-9);
        format!(
            "{name:<32} vs baseline p50: p50 {:>7.2}x  p99 {:>7.2}x  p99.9 {:>7.2}x  max {:>8.2}x",
            self.p50_ns / b,
            self.p99_ns / b,
            self.p999_ns / b,
            self.max_ns / b
        )
    }
}

/// Times `iterations` calls of `f` one by one.
pub fn measure(iterations: usize, mut f: impl FnMut()) -> Distribution {
    let mut samples = Vec::with_capacity(iterations);
    for _ in 0..iterations {
        let t = Instant::now();
        f();
        samples.push(duration_ns(t.elapsed()));
    }
    Distribution::from_ns(&mut samples).expect("at least one iteration")
}

#[must_use]
pub fn duration_ns(d: Duration) -> f64 {
    d.as_secs_f64() * 1e9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_by_nearest_rank() {
        let mut s: Vec<f64> = (1..=1000).map(f64::from).collect();
        let d = Distribution::from_ns(&mut s).unwrap();
        assert_eq!(d.p50_ns, 500.0);
        assert_eq!(d.p99_ns, 990.0);
        assert_eq!(d.p999_ns, 999.0);
        assert_eq!(d.max_ns, 1000.0);
        assert!((d.mean_ns - 500.5).abs() < 1e-9);
        assert!(Distribution::from_ns(&mut []).is_none());
    }
}
