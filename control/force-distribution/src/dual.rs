//! The force-distribution QP solved through its dual, by a semismooth Newton method
//! warm-started from the previous solve: the fast path of [`crate::ForceDistribution`].
//!
//! With `A = -L^T` (column `a_j` per muscle) the problem is
//!
//! ```text
//! min |f|^2 + sum_i (w |s_i| + rho/2 s_i^2)   s.t.   A f + s = tau,   f_min <= f <= f_max
//! ```
//!
//! Its Lagrangian `|f|^2 + phi(s) - lambda^T (A f + s - tau)` is minimised over the box by
//! `f_j(lambda) = clamp(a_j . lambda / 2, f_min_j, f_max_j)` and over the slack by
//! `s_i(lambda) = sign(lambda_i) max(|lambda_i| - w, 0) / rho` (no slack while the multiplier is
//! below the penalty `w`: the exact penalty). The dual is therefore the unconstrained
//!
//! ```text
//! max G(lambda) = |f|^2 - lambda^T (A f - tau) - sum_i max(|lambda_i| - w, 0)^2 / (2 rho)
//! ```
//!
//! a concave, piecewise quadratic function of only `n` (3 or 4) variables with gradient
//! `tau - A f - s` and generalised Hessian `-(1/2 sum_{j free} a_j a_j^T + diag(1/rho where
//! |lambda_i| > w))`, the free muscles being those strictly inside their bounds. Each iteration
//! solves that `n x n` system (regularised in proportion to the gradient, so that a direction
//! no free muscle can push gets a step of the penalty's scale) and searches along it (Armijo).
//! On each quadratic piece the Newton step is exact, so the iteration ends once the set of free
//! muscles is right: one or two iterations from the previous step's multipliers in closed loop.
//! The primal solution is unique (strictly convex in `f`), so the forces are the same as any
//! other exact method's. Everything lives on the stack; nothing allocates.

use crate::MAX_MUSCLES;

/// Most joint coordinates.
const N: usize = 4;

/// Newton iterations before the caller falls back to the interior-point solver.
pub(crate) const MAX_ITERATIONS: u32 = 100;

/// Halvings of the step in one line search.
const MAX_HALVINGS: u32 = 60;

/// Armijo's sufficient-ascent fraction.
const ARMIJO: f64 = 1e-4;

/// The problem data of one solve.
pub(crate) struct Problem<'a> {
    pub n: usize,
    pub m: usize,
    /// Columns of `A = -L^T`: `a[j]` is muscle `j`'s (negated) moment-arm row.
    pub a: &'a [[f64; N]; MAX_MUSCLES],
    pub tau: &'a [f64; N],
    pub f_min: &'a [f64; MAX_MUSCLES],
    pub f_max: &'a [f64; MAX_MUSCLES],
    /// The linear penalty `w` on missed torque.
    pub w: f64,
    /// The quadratic penalty `rho` on missed torque.
    pub rho: f64,
    /// Stationarity tolerance, N m.
    pub tolerance_nm: f64,
}

/// Where the dual is at one `lambda`.
struct Point {
    f: [f64; MAX_MUSCLES],
    free: [bool; MAX_MUSCLES],
    /// Multipliers beyond the penalty (their slack is not zero).
    beyond: [bool; N],
    /// `tau - A f - s`, the gradient of `G`.
    grad: [f64; N],
    g: f64,
}

impl Problem<'_> {
    fn at(&self, lambda: &[f64; N]) -> Point {
        let (n, m) = (self.n, self.m);
        let mut p = Point {
            f: [0.0; MAX_MUSCLES],
            free: [false; MAX_MUSCLES],
            beyond: [false; N],
            grad: [0.0; N],
            g: 0.0,
        };
        p.grad[..n].copy_from_slice(&self.tau[..n]);
        let mut g = 0.0;
        for j in 0..m {
            let a = &self.a[j];
            let mut al = 0.0;
            for r in 0..n {
                al += a[r] * lambda[r];
            }
            let u = 0.5 * al;
            let f = if u <= self.f_min[j] {
                self.f_min[j]
            } else if u >= self.f_max[j] {
                self.f_max[j]
            } else {
                p.free[j] = true;
                u
            };
            p.f[j] = f;
            g += f * f - f * al;
            for r in 0..n {
                p.grad[r] -= a[r] * f;
            }
        }
        for r in 0..n {
            g += lambda[r] * self.tau[r];
            let excess = lambda[r].abs() - self.w;
            if excess > 0.0 {
                p.beyond[r] = true;
                g -= excess * excess / (2.0 * self.rho);
                p.grad[r] -= excess.copysign(lambda[r]) / self.rho;
            }
        }
        p.g = g;
        p
    }

    /// Solves from `lambda` (the warm start, updated in place) and writes the forces. Returns
    /// the iterations taken, or `None` when the method did not converge (the caller falls back).
    pub(crate) fn solve(&self, lambda: &mut [f64; N], forces: &mut [f64]) -> Option<u32> {
        let n = self.n;
        if lambda.iter().any(|l| !l.is_finite()) {
            *lambda = [0.0; N];
        }
        let mut p = self.at(lambda);
        let mut iterations = 0;
        loop {
            let norm = p.grad[..n].iter().fold(0.0_f64, |x, g| x.max(g.abs()));
            if norm <= self.tolerance_nm {
                break;
            }
            if iterations == MAX_ITERATIONS {
                return None;
            }
            iterations += 1;
            // (1/2 sum_{j free} a_j a_j^T + diag(1/rho beyond) + mu I) d = grad
            let mut h = [[0.0; N]; N];
            for j in (0..self.m).filter(|&j| p.free[j]) {
                let a = &self.a[j];
                for r in 0..n {
                    for c in 0..=r {
                        h[r][c] += 0.5 * a[r] * a[c];
                    }
                }
            }
            let mu = norm / self.w;
            for r in 0..n {
                h[r][r] += mu + if p.beyond[r] { 1.0 / self.rho } else { 0.0 };
            }
            let d = cholesky_solve(&h, &p.grad, n)?;
            let slope: f64 = (0..n).map(|r| p.grad[r] * d[r]).sum();
            if slope.is_nan() || slope <= 0.0 {
                return None;
            }
            if slope <= 1e3 * f64::EPSILON * p.g.abs() {
                // the ascent the step promises is below the rounding of G: the Newton step is
                // taken as it is (the quadratic model is exact here), kept if it lowers the
                // gradient
                let mut trial = *lambda;
                for r in 0..n {
                    trial[r] += d[r];
                }
                let q = self.at(&trial);
                let after = q.grad[..n].iter().fold(0.0_f64, |x, g| x.max(g.abs()));
                if after >= norm {
                    return None;
                }
                *lambda = trial;
                p = q;
                continue;
            }
            let mut t = 1.0;
            let mut accepted = false;
            for _ in 0..MAX_HALVINGS {
                let mut trial = *lambda;
                for r in 0..n {
                    trial[r] += t * d[r];
                }
                let q = self.at(&trial);
                if q.g >= p.g + ARMIJO * t * slope {
                    *lambda = trial;
                    p = q;
                    accepted = true;
                    break;
                }
                t *= 0.5;
            }
            if !accepted {
                return None;
            }
        }
        forces[..self.m].copy_from_slice(&p.f[..self.m]);
        Some(iterations)
    }

    /// A cold start: the multipliers of the minimum-norm torque with every muscle free,
    /// `lambda = 2 (A A^T)^-1 tau` (zero if that system is singular).
    pub(crate) fn cold_start(&self) -> [f64; N] {
        let n = self.n;
        let mut h = [[0.0; N]; N];
        for a in &self.a[..self.m] {
            for r in 0..n {
                for c in 0..=r {
                    h[r][c] += a[r] * a[c];
                }
            }
        }
        let mut b = [0.0; N];
        for r in 0..n {
            h[r][r] *= 1.0 + 1e-12;
            b[r] = 2.0 * self.tau[r];
        }
        let mut lambda = cholesky_solve(&h, &b, n).unwrap_or([0.0; N]);
        for l in &mut lambda {
            *l = if l.is_finite() {
                l.clamp(-self.w, self.w)
            } else {
                0.0
            };
        }
        lambda
    }

    /// The norm of the torque the forces miss, `|tau - A f|`.
    pub(crate) fn missing(&self, forces: &[f64]) -> f64 {
        let mut s = [0.0; N];
        s[..self.n].copy_from_slice(&self.tau[..self.n]);
        for (a, f) in self.a[..self.m].iter().zip(forces) {
            for r in 0..self.n {
                s[r] -= a[r] * f;
            }
        }
        s[..self.n].iter().map(|x| x * x).sum::<f64>().sqrt()
    }
}

/// Solves the `k x k` symmetric positive definite system (lower triangle of `h`) by Cholesky;
/// `None` when it is not positive definite.
fn cholesky_solve(h: &[[f64; N]; N], b: &[f64; N], k: usize) -> Option<[f64; N]> {
    let mut l = [[0.0; N]; N];
    for r in 0..k {
        for c in 0..=r {
            let mut s = h[r][c];
            for q in 0..c {
                s -= l[r][q] * l[c][q];
            }
            if r == c {
                if s.is_nan() || s <= 0.0 {
                    return None;
                }
                l[r][r] = s.sqrt();
            } else {
                l[r][c] = s / l[c][c];
            }
        }
    }
    let mut y = [0.0; N];
    for r in 0..k {
        let mut s = b[r];
        for q in 0..r {
            s -= l[r][q] * y[q];
        }
        y[r] = s / l[r][r];
    }
    let mut x = [0.0; N];
    for r in (0..k).rev() {
        let mut s = y[r];
        for q in r + 1..k {
            s -= l[q][r] * x[q];
        }
        x[r] = s / l[r][r];
    }
    Some(x)
}
