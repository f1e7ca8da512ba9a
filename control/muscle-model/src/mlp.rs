//! A one-hidden-layer perceptron with tanh units, its batch gradient, and L-BFGS training.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// Most hidden units and inputs/outputs, for the allocation-free forward pass.
pub const MAX_HIDDEN: usize = 64;
pub const MAX_IO: usize = 16;

/// y = W2 tanh(W1 x' + b1) + b2 on standardised inputs and outputs.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Mlp {
    pub inputs: usize,
    pub hidden: usize,
    pub outputs: usize,
    /// Row-major hidden x inputs.
    pub w1: Vec<f64>,
    pub b1: Vec<f64>,
    /// Row-major outputs x hidden.
    pub w2: Vec<f64>,
    pub b2: Vec<f64>,
    pub input_mean: Vec<f64>,
    pub input_scale: Vec<f64>,
    pub output_mean: Vec<f64>,
    pub output_scale: Vec<f64>,
}

impl Mlp {
    fn param_count(inputs: usize, hidden: usize, outputs: usize) -> usize {
        hidden * inputs + hidden + outputs * hidden + outputs
    }

    /// Checks the shapes (after loading a file).
    #[must_use]
    pub fn is_well_formed(&self) -> bool {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        self.inputs > 0
            && self.inputs <= MAX_IO
            && self.outputs > 0
            && self.outputs <= MAX_IO
            && self.hidden > 0
            && self.hidden <= MAX_HIDDEN
            && self.w1.len() == self.hidden * self.inputs
            && self.b1.len() == self.hidden
            && self.w2.len() == self.outputs * self.hidden
            && self.b2.len() == self.outputs
            && self.input_mean.len() == self.inputs
            && self.input_scale.len() == self.inputs
            && self.output_mean.len() == self.outputs
            && self.output_scale.len() == self.outputs
            && [
                &self.w1,
                &self.b1,
                &self.w2,
                &self.b2,
                &self.input_mean,
                &self.input_scale,
                &self.output_mean,
                &self.output_scale,
            ]
            .iter()
            .all(|v| finite(v))
            && self
                .input_scale
                .iter()
                .chain(&self.output_scale)
                .all(|s| *s > 0.0)
    }

    /// `x` (physical units) standardised; no allocation.
    fn standardised(&self, x: &[f64]) -> [f64; MAX_IO] {
        let mut xs = [0.0; MAX_IO];
        for i in 0..self.inputs {
            xs[i] = (x[i] - self.input_mean[i]) / self.input_scale[i];
        }
        xs
    }

    /// The hidden layer's activations for `x` (physical units); no allocation.
    fn hidden_layer(&self, x: &[f64]) -> [f64; MAX_HIDDEN] {
        self.hidden_of(&self.standardised(x))
    }

    /// The hidden layer's activations for standardised inputs.
    fn hidden_of(&self, xs: &[f64; MAX_IO]) -> [f64; MAX_HIDDEN] {
        let mut h = [0.0; MAX_HIDDEN];
        for j in 0..self.hidden {
            let row = &self.w1[j * self.inputs..(j + 1) * self.inputs];
            let a: f64 = row
                .iter()
                .zip(&xs[..self.inputs])
                .map(|(w, x)| w * x)
                .sum::<f64>()
                + self.b1[j];
            h[j] = a.tanh();
        }
        h
    }

    /// Output `k` in physical units, from the hidden layer's activations.
    fn output(&self, k: usize, h: &[f64; MAX_HIDDEN]) -> f64 {
        let row = &self.w2[k * self.hidden..(k + 1) * self.hidden];
        let o: f64 = row
            .iter()
            .zip(&h[..self.hidden])
            .map(|(w, h)| w * h)
            .sum::<f64>()
            + self.b2[k];
        o * self.output_scale[k] + self.output_mean[k]
    }

    /// Forward pass in physical units; no allocation.
    pub fn forward(&self, x: &[f64], y: &mut [f64]) {
        let h = self.hidden_layer(x);
        for k in 0..self.outputs {
            y[k] = self.output(k, &h);
        }
    }

    /// Forward pass and the exact derivative of every output by every input, in physical
    /// units (`dydx[k][i] = dy_k/dx_i`: one pass through the tanh layer); no allocation.
    pub fn forward_with_derivative(
        &self,
        x: &[f64],
        y: &mut [f64],
        dydx: &mut [[f64; MAX_IO]; MAX_IO],
    ) {
        let h = self.hidden_layer(x);
        // d tanh(a) / da = 1 - tanh(a)^2
        let mut slope = [0.0; MAX_HIDDEN];
        for j in 0..self.hidden {
            slope[j] = 1.0 - h[j] * h[j];
        }
        for k in 0..self.outputs {
            y[k] = self.output(k, &h);
            let row = &self.w2[k * self.hidden..(k + 1) * self.hidden];
            for i in 0..self.inputs {
                let d: f64 = (0..self.hidden)
                    .map(|j| row[j] * slope[j] * self.w1[j * self.inputs + i])
                    .sum();
                dydx[k][i] = d * self.output_scale[k] / self.input_scale[i];
            }
        }
    }

    /// One gradient step of `0.5 |y - t|^2` on one sample (in standardised outputs, as the
    /// training's loss) at `rate`: `x` and `target` in physical units. Returns the sample's RMS
    /// error over the outputs before the step, in physical units. No allocation.
    pub fn learn_sample(&mut self, x: &[f64], target: &[f64], rate: f64) -> f64 {
        let (ni, nh, no) = (self.inputs, self.hidden, self.outputs);
        let xs = self.standardised(x);
        let h = self.hidden_of(&xs);
        let mut e = [0.0; MAX_IO];
        let mut squares = 0.0;
        for k in 0..no {
            let y = self.output(k, &h);
            squares += (y - target[k]).powi(2);
            e[k] = (y - target[k]) / self.output_scale[k];
        }
        // the hidden layer's share of the error, through the weights before the step
        let mut dh = [0.0; MAX_HIDDEN];
        for k in 0..no {
            for j in 0..nh {
                dh[j] += e[k] * self.w2[k * nh + j];
            }
        }
        for k in 0..no {
            for j in 0..nh {
                self.w2[k * nh + j] -= rate * e[k] * h[j];
            }
            self.b2[k] -= rate * e[k];
        }
        for j in 0..nh {
            let da = dh[j] * (1.0 - h[j] * h[j]);
            self.b1[j] -= rate * da;
            for i in 0..ni {
                self.w1[j * ni + i] -= rate * da * xs[i];
            }
        }
        (squares / no as f64).sqrt()
    }

    /// The Euclidean distance between the weights of two networks of the same shape (the
    /// standardisation is not a weight), or infinity for networks of different shapes.
    #[must_use]
    pub fn weight_distance(&self, other: &Mlp) -> f64 {
        if (self.inputs, self.hidden, self.outputs) != (other.inputs, other.hidden, other.outputs) {
            return f64::INFINITY;
        }
        self.weights()
            .zip(other.weights())
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// Brings the weights back to within `radius` of `anchor`'s along the line between them;
    /// whether they were beyond it. No allocation.
    pub fn clamp_to(&mut self, anchor: &Mlp, radius: f64) -> bool {
        let d = self.weight_distance(anchor);
        if !d.is_finite() || d <= radius {
            return false;
        }
        let f = radius / d;
        for (w, a) in [
            (&mut self.w1, &anchor.w1),
            (&mut self.b1, &anchor.b1),
            (&mut self.w2, &anchor.w2),
            (&mut self.b2, &anchor.b2),
        ] {
            for (x, y) in w.iter_mut().zip(a) {
                *x = y + (*x - y) * f;
            }
        }
        true
    }

    fn weights(&self) -> impl Iterator<Item = f64> + '_ {
        self.w1
            .iter()
            .chain(&self.b1)
            .chain(&self.w2)
            .chain(&self.b2)
            .copied()
    }

    fn params(&self) -> Vec<f64> {
        self.weights().collect()
    }

    fn set_params(&mut self, p: &[f64]) {
        let (a, rest) = p.split_at(self.w1.len());
        let (b, rest) = rest.split_at(self.b1.len());
        let (c, d) = rest.split_at(self.w2.len());
        self.w1.copy_from_slice(a);
        self.b1.copy_from_slice(b);
        self.w2.copy_from_slice(c);
        self.b2.copy_from_slice(d);
    }
}

/// Training data, standardised.
#[derive(Debug, Clone)]
struct Data {
    n: usize,
    x: Vec<f64>,
    y: Vec<f64>,
}

fn mean_scale(v: &[f64], dim: usize, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut mean = vec![0.0; dim];
    let mut var = vec![0.0; dim];
    for s in 0..n {
        for d in 0..dim {
            mean[d] += v[s * dim + d] / n as f64;
        }
    }
    for s in 0..n {
        for d in 0..dim {
            var[d] += (v[s * dim + d] - mean[d]).powi(2) / n as f64;
        }
    }
    (mean, var.iter().map(|x| x.sqrt().max(1e-9)).collect())
}

/// Loss 0.5 mean squared error (standardised outputs) and its gradient.
fn loss_and_gradient(net: &Mlp, params: &[f64], data: &Data, grad: &mut [f64]) -> f64 {
    let (ni, nh, no) = (net.inputs, net.hidden, net.outputs);
    let (w1, rest) = params.split_at(nh * ni);
    let (b1, rest) = rest.split_at(nh);
    let (w2, b2) = rest.split_at(no * nh);
    grad.fill(0.0);
    let (gw1, rest) = grad.split_at_mut(nh * ni);
    let (gb1, rest) = rest.split_at_mut(nh);
    let (gw2, gb2) = rest.split_at_mut(no * nh);
    let mut h = [0.0; MAX_HIDDEN];
    let mut dh = [0.0; MAX_HIDDEN];
    let mut loss = 0.0;
    let inv_n = 1.0 / data.n as f64;
    for s in 0..data.n {
        let x = &data.x[s * ni..(s + 1) * ni];
        let y = &data.y[s * no..(s + 1) * no];
        for j in 0..nh {
            let a: f64 = w1[j * ni..(j + 1) * ni]
                .iter()
                .zip(x)
                .map(|(w, x)| w * x)
                .sum::<f64>()
                + b1[j];
            h[j] = a.tanh();
            dh[j] = 0.0;
        }
        for k in 0..no {
            let row = &w2[k * nh..(k + 1) * nh];
            let o: f64 = row.iter().zip(&h[..nh]).map(|(w, h)| w * h).sum::<f64>() + b2[k];
            let e = (o - y[k]) * inv_n;
            loss += 0.5 * (o - y[k]).powi(2) * inv_n;
            gb2[k] += e;
            for j in 0..nh {
                gw2[k * nh + j] += e * h[j];
                dh[j] += e * row[j];
            }
        }
        for j in 0..nh {
            let da = dh[j] * (1.0 - h[j] * h[j]);
            gb1[j] += da;
            for i in 0..ni {
                gw1[j * ni + i] += da * x[i];
            }
        }
    }
    loss
}

/// Progress of training, reported after each iteration.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub iteration: usize,
    pub max_iterations: usize,
    /// Root-mean-square error on the training set, in output units (metres).
    pub train_rmse: f64,
}

/// Trains an MLP on `x` (n x inputs, row-major) and `y` (n x outputs) with L-BFGS.
pub fn train(
    x: &[f64],
    y: &[f64],
    inputs: usize,
    outputs: usize,
    hidden: usize,
    seed: u64,
    max_iterations: usize,
    mut on_progress: impl FnMut(Progress),
) -> Mlp {
    let n = x.len() / inputs;
    let (input_mean, input_scale) = mean_scale(x, inputs, n);
    let (output_mean, output_scale) = mean_scale(y, outputs, n);
    let data = Data {
        n,
        x: (0..n * inputs)
            .map(|i| (x[i] - input_mean[i % inputs]) / input_scale[i % inputs])
            .collect(),
        y: (0..n * outputs)
            .map(|i| (y[i] - output_mean[i % outputs]) / output_scale[i % outputs])
            .collect(),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n1 = Normal::new(0.0, (1.0 / inputs as f64).sqrt()).expect("finite std");
    let n2 = Normal::new(0.0, (1.0 / hidden as f64).sqrt()).expect("finite std");
    let mut net = Mlp {
        inputs,
        hidden,
        outputs,
        w1: (0..hidden * inputs).map(|_| n1.sample(&mut rng)).collect(),
        b1: (0..hidden).map(|_| n1.sample(&mut rng) * 0.5).collect(),
        w2: (0..outputs * hidden).map(|_| n2.sample(&mut rng)).collect(),
        b2: vec![0.0; outputs],
        input_mean,
        input_scale,
        output_mean,
        output_scale,
    };
    let p_count = Mlp::param_count(inputs, hidden, outputs);
    let mut p = net.params();
    let mut g = vec![0.0; p_count];
    let mut loss = loss_and_gradient(&net, &p, &data, &mut g);
    // L-BFGS with memory 12 and a backtracking (Armijo) line search
    let memory = 12;
    let mut s_hist: Vec<Vec<f64>> = Vec::new();
    let mut y_hist: Vec<Vec<f64>> = Vec::new();
    let mut p_new = vec![0.0; p_count];
    let mut g_new = vec![0.0; p_count];
    let rms_scale = (net.output_scale.iter().map(|s| s * s).sum::<f64>() / outputs as f64).sqrt();
    for it in 0..max_iterations {
        // two-loop recursion: d = -H g
        let mut q = g.clone();
        let mut alphas = vec![0.0; s_hist.len()];
        for i in (0..s_hist.len()).rev() {
            let rho = 1.0 / dot(&y_hist[i], &s_hist[i]);
            alphas[i] = rho * dot(&s_hist[i], &q);
            axpy(-alphas[i], &y_hist[i], &mut q);
        }
        if let (Some(s), Some(yv)) = (s_hist.last(), y_hist.last()) {
            let gamma = dot(s, yv) / dot(yv, yv);
            for v in &mut q {
                *v *= gamma;
            }
        }
        for i in 0..s_hist.len() {
            let rho = 1.0 / dot(&y_hist[i], &s_hist[i]);
            let beta = rho * dot(&y_hist[i], &q);
            axpy(alphas[i] - beta, &s_hist[i], &mut q);
        }
        let mut d: Vec<f64> = q.iter().map(|v| -v).collect();
        let mut slope = dot(&g, &d);
        if slope >= 0.0 {
            // not a descent direction: restart from steepest descent
            s_hist.clear();
            y_hist.clear();
            d = g.iter().map(|v| -v).collect();
            slope = dot(&g, &d);
        }
        let mut step = if s_hist.is_empty() {
            1e-2 / (dot(&g, &g).sqrt() + 1e-12)
        } else {
            1.0
        };
        let mut accepted = false;
        for _ in 0..30 {
            for i in 0..p_count {
                p_new[i] = p[i] + step * d[i];
            }
            let l_new = loss_and_gradient(&net, &p_new, &data, &mut g_new);
            if l_new.is_finite() && l_new <= loss + 1e-4 * step * slope {
                let s: Vec<f64> = p_new.iter().zip(&p).map(|(a, b)| a - b).collect();
                let yv: Vec<f64> = g_new.iter().zip(&g).map(|(a, b)| a - b).collect();
                if dot(&s, &yv) > 1e-12 {
                    s_hist.push(s);
                    y_hist.push(yv);
                    if s_hist.len() > memory {
                        s_hist.remove(0);
                        y_hist.remove(0);
                    }
                }
                p.copy_from_slice(&p_new);
                g.copy_from_slice(&g_new);
                loss = l_new;
                accepted = true;
                break;
            }
            step *= 0.5;
        }
        on_progress(Progress {
            iteration: it + 1,
            max_iterations,
            train_rmse: (2.0 * loss).sqrt() * rms_scale,
        });
        if !accepted {
            break;
        }
    }
    net.set_params(&p);
    net
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// Root-mean-square error of the net over samples, in output units (all outputs pooled), and
/// per output.
#[must_use]
pub fn rmse(net: &Mlp, x: &[f64], y: &[f64]) -> (f64, Vec<f64>) {
    let n = x.len() / net.inputs;
    let mut out = [0.0; MAX_IO];
    let mut per = vec![0.0; net.outputs];
    for s in 0..n {
        net.forward(&x[s * net.inputs..(s + 1) * net.inputs], &mut out);
        for k in 0..net.outputs {
            per[k] += (out[k] - y[s * net.outputs + k]).powi(2);
        }
    }
    let total = (per.iter().sum::<f64>() / (n * net.outputs) as f64).sqrt();
    (total, per.iter().map(|v| (v / n as f64).sqrt()).collect())
}
