//! The figures of a run from the true joint trajectory: |Delta q| (eq. 13, the truth against
//! the reference) per cycle, its mean and maximum, and the steady-state error of each held pose
//! (the mean over its last 0.5 s). The in-process experiment and the report of a
//! multi-process run (from the sim's trace) score with the same code.

use skeleton::{Configuration, VecQ, joint_error};
use trajectory::Trajectory;

/// The last part of each hold over which the steady-state error is averaged.
pub const STEADY_WINDOW_S: f64 = 0.5;

/// Accumulates the figures cycle by cycle.
#[derive(Debug, Clone)]
pub struct Scorer {
    has_elbow: bool,
    holds: Vec<(usize, f64, f64)>,
    steady_sum: Vec<f64>,
    elbow_sum: Vec<f64>,
    steady_n: Vec<u64>,
    sum: f64,
    max: f64,
    n: u64,
}

impl Scorer {
    #[must_use]
    pub fn new(trajectory: &Trajectory, has_elbow: bool) -> Self {
        let holds = trajectory.holds();
        let h = holds.len();
        Self {
            has_elbow,
            holds,
            steady_sum: vec![0.0; h],
            elbow_sum: vec![0.0; h],
            steady_n: vec![0; h],
            sum: 0.0,
            max: 0.0,
            n: 0,
        }
    }

    /// Scores the true configuration at time `t` against the reference `reference` of that
    /// time; returns Delta q (elbow component zero without an elbow).
    pub fn add(&mut self, t: f64, truth: &Configuration, reference: &Configuration) -> VecQ {
        let mut dq = joint_error(truth, reference);
        if !self.has_elbow {
            dq[3] = 0.0;
        }
        let e = dq.norm();
        self.sum += e;
        self.max = self.max.max(e);
        self.n += 1;
        for (h, (_, start, end)) in self.holds.iter().enumerate() {
            if t >= end - STEADY_WINDOW_S.min(end - start) && t < *end {
                self.steady_sum[h] += e;
                self.elbow_sum[h] += dq[3].abs();
                self.steady_n[h] += 1;
            }
        }
        dq
    }

    #[must_use]
    pub fn mean(&self) -> f64 {
        self.sum / self.n.max(1) as f64
    }

    #[must_use]
    pub fn max(&self) -> f64 {
        self.max
    }

    /// Cycles scored.
    #[must_use]
    pub fn count(&self) -> u64 {
        self.n
    }

    /// Mean |Delta q| over the last 0.5 s of each hold (NaN for a hold the run did not reach).
    #[must_use]
    pub fn steady_state(&self) -> Vec<f64> {
        Self::means(&self.steady_sum, &self.steady_n)
    }

    /// The elbow's part of it; empty without an elbow.
    #[must_use]
    pub fn elbow_steady_state(&self) -> Vec<f64> {
        if self.has_elbow {
            Self::means(&self.elbow_sum, &self.steady_n)
        } else {
            Vec::new()
        }
    }

    /// The trajectory pose index of each hold.
    #[must_use]
    pub fn hold_poses(&self) -> Vec<usize> {
        self.holds.iter().map(|(i, _, _)| *i).collect()
    }

    fn means(sum: &[f64], n: &[u64]) -> Vec<f64> {
        sum.iter()
            .zip(n)
            .map(|(s, &c)| if c > 0 { s / c as f64 } else { f64::NAN })
            .collect()
    }
}
