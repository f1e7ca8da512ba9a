//! Latency statistics without allocation on the recording path: a histogram with 1 us bins up
//! to 10 ms and one overflow bin, plus the exact maximum.

const BINS: usize = 10_000;
const BIN_NS: u64 = 1_000;

#[derive(Debug, Clone)]
pub struct LoopStats {
    bins: Box<[u32; BINS + 1]>,
    count: u64,
    max_ns: u64,
}

impl Default for LoopStats {
    fn default() -> Self {
        Self::new()
    }
}

impl LoopStats {
    /// Allocates the histogram once.
    #[must_use]
    pub fn new() -> Self {
        let bins: Box<[u32; BINS + 1]> = vec![0u32; BINS + 1]
            .into_boxed_slice()
            .try_into()
            .expect("length");
        Self {
            bins,
            count: 0,
            max_ns: 0,
        }
    }

    /// Records one sample. No allocation.
    pub fn record(&mut self, ns: u64) {
        let bin = ((ns / BIN_NS) as usize).min(BINS);
        self.bins[bin] = self.bins[bin].saturating_add(1);
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    #[must_use]
    pub fn count(&self) -> u64 {
        self.count
    }

    #[must_use]
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// The upper edge of the bin holding quantile `q` (0..=1), in ns; the exact maximum for the
    /// overflow bin; 0 with no samples.
    #[must_use]
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &c) in self.bins.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                return if i == BINS {
                    self.max_ns
                } else {
                    ((i as u64 + 1) * BIN_NS).min(self.max_ns)
                };
            }
        }
        self.max_ns
    }

    pub fn reset(&mut self) {
        self.bins.fill(0);
        self.count = 0;
        self.max_ns = 0;
    }
}
