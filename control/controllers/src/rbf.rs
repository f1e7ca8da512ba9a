//! Radial basis function networks (eq. 14-17) for the adaptive friction compensators.
//!
//! `Phi_k(x) = exp(-|x - c_k|^2 / sigma^2)`, output `Theta^T Phi`, and the adaptation law
//! `Theta' = -Gamma Phi r - Sigma Theta` integrated by explicit Euler at the high-level rate.
//! Centres lie on a regular grid over the normalised input range, `centres_per_input` per
//! dimension; inputs are normalised by the caller.

/// Most inputs of one network and most neurons (5 per input, two inputs).
pub const MAX_INPUTS: usize = 2;
pub const MAX_NEURONS: usize = 81;

#[derive(Debug, Clone, Copy)]
pub struct Rbf {
    inputs: usize,
    neurons: usize,
    centres: [[f64; MAX_INPUTS]; MAX_NEURONS],
    inv_width_sq: f64,
    weights: [f64; MAX_NEURONS],
    phi: [f64; MAX_NEURONS],
}

impl Rbf {
    /// A network with `inputs` (1 or 2) inputs and `per_input` centres per input spread evenly
    /// over `[lo, hi]`, all weights zero.
    #[must_use]
    pub fn new(inputs: usize, per_input: usize, lo: f64, hi: f64, width: f64) -> Self {
        let inputs = inputs.clamp(1, MAX_INPUTS);
        let per_input = per_input.clamp(2, 9);
        let neurons = per_input.pow(inputs as u32);
        let mut centres = [[0.0; MAX_INPUTS]; MAX_NEURONS];
        let at = |i: usize| lo + (hi - lo) * i as f64 / (per_input - 1) as f64;
        for (k, c) in centres.iter_mut().enumerate().take(neurons) {
            c[0] = at(k % per_input);
            if inputs == 2 {
                c[1] = at(k / per_input);
            }
        }
        Self {
            inputs,
            neurons,
            centres,
            inv_width_sq: 1.0 / (width * width),
            weights: [0.0; MAX_NEURONS],
            phi: [0.0; MAX_NEURONS],
        }
    }

    #[must_use]
    pub fn neurons(&self) -> usize {
        self.neurons
    }

    /// Evaluates the basis at `x` (normalised) and returns the output; the basis is kept for
    /// [`Rbf::adapt`]. A non-finite input gives zero and an all-zero basis (no adaptation).
    pub fn evaluate(&mut self, x: &[f64]) -> f64 {
        if x[..self.inputs].iter().any(|v| !v.is_finite()) {
            self.phi[..self.neurons].iter_mut().for_each(|p| *p = 0.0);
            return 0.0;
        }
        let mut out = 0.0;
        for k in 0..self.neurons {
            let mut d2 = 0.0;
            for i in 0..self.inputs {
                let d = x[i] - self.centres[k][i];
                d2 += d * d;
            }
            let p = (-d2 * self.inv_width_sq).exp();
            self.phi[k] = p;
            out += self.weights[k] * p;
        }
        out
    }

    /// Eq. 17 over `dt_s`: `Theta += dt (-Gamma Phi r - sigma Theta)` with the basis of the last
    /// evaluation. A non-finite error leaves the weights alone.
    pub fn adapt(&mut self, error: f64, gamma: f64, sigma: f64, dt_s: f64) {
        if !error.is_finite() {
            return;
        }
        for k in 0..self.neurons {
            self.weights[k] += dt_s * (-gamma * self.phi[k] * error - sigma * self.weights[k]);
        }
    }

    /// Norm of the weight vector (for monitoring).
    #[must_use]
    pub fn weight_norm(&self) -> f64 {
        self.weights[..self.neurons]
            .iter()
            .map(|w| w * w)
            .sum::<f64>()
            .sqrt()
    }

    #[must_use]
    pub fn weights(&self) -> &[f64] {
        &self.weights[..self.neurons]
    }

    /// Takes `weights` (one per neuron, all finite) as the network's; anything else is refused
    /// and changes nothing.
    pub fn set_weights(&mut self, weights: &[f64]) -> bool {
        if weights.len() != self.neurons || !weights.iter().all(|w| w.is_finite()) {
            return false;
        }
        self.weights[..self.neurons].copy_from_slice(weights);
        true
    }
}
