//! Muscle force distribution, the QP of eq. 10 (and the `L^T+` of eq. 12):
//!
//! ```text
//! min |f|^2 + w sum(s+ + s-)   s.t.   -L^T f + s+ - s- = tau_d,   f_min <= f <= f_max,  s+-  >= 0
//! ```
//!
//! The slack on the torque equality keeps the problem feasible whatever `tau_d` is. Its cost is
//! linear (an exact penalty): as long as `w` exceeds the equality's multipliers the solution is
//! exactly the constrained one, and when the muscles cannot produce `tau_d` within their force
//! range the solution misses it by the least total (L1) torque; the outcome says by how much. When the solver itself fails (numerical trouble, iteration limit, a
//! non-finite input) the outcome says so and the forces are a defined safe value chosen by the
//! caller (see [`Outcome`]). Never a panic.
//!
//! The clarabel solver is built once; every solve overwrites its matrix and vector data in
//! place (same sparsity pattern: the `L^T` block is stored dense, structural zeros kept), so the
//! solver's memory is reused between steps.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use skeleton::VecQ;

/// Most muscles one problem may have.
pub const MAX_MUSCLES: usize = 16;

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// `tau_d` is met within `tolerance_nm`.
    Solved,
    /// The force bounds do not allow `tau_d`: the forces give the nearest reachable torque;
    /// `missing_nm` is the norm of what is left out.
    Unreachable { missing_nm: f64 },
    /// The solver failed (or an input was not finite); the forces are the fallback.
    Failed,
}

/// The problem could not be set up (bad dimensions or settings); a configuration error.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    #[error("force distribution: {0} muscles, expected 1 to {MAX_MUSCLES}")]
    MuscleCount(usize),
    #[error("force distribution: {0} degrees of freedom, expected 3 or 4")]
    Dof(usize),
    #[error("force distribution: force bounds of muscle {0} are not 0 <= f_min < f_max")]
    Bounds(usize),
    #[error("force distribution: the solver refused the problem: {0}")]
    Solver(String),
}

/// A reusable force-distribution QP for one robot.
pub struct ForceDistribution {
    m: usize,
    n: usize,
    solver: DefaultSolver<f64>,
    a_values: Vec<f64>,
    b: Vec<f64>,
    f_min: [f64; MAX_MUSCLES],
    f_max: [f64; MAX_MUSCLES],
    tolerance_nm: f64,
    solves: u64,
    failures: u64,
}

impl std::fmt::Debug for ForceDistribution {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ForceDistribution")
            .field("muscles", &self.m)
            .field("dof", &self.n)
            .field("solves", &self.solves)
            .field("failures", &self.failures)
            .finish_non_exhaustive()
    }
}

/// Cost of a newton-metre of missed torque. The equality's multipliers are about
/// 2 f / moment arm (a few thousand here), so this is exact with a wide margin.
const SLACK_WEIGHT: f64 = 1e6;

fn settings() -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .max_iter(50)
        // forces to a micro-newton and torques to 1e-7 are plenty; iterative refinement of each
        // KKT solve costs a third of the time for digits nobody uses
        .tol_gap_abs(1e-7)
        .tol_gap_rel(1e-7)
        .tol_feas(1e-7)
        .iterative_refinement_enable(false)
        .build()
        .expect("static solver settings are valid")
}

impl ForceDistribution {
    /// A problem for `dof` joints and muscles with these bounds.
    pub fn new(dof: usize, f_min: &[f64], f_max: &[f64]) -> Result<Self, SetupError> {
        let m = f_min.len();
        if m == 0 || m > MAX_MUSCLES || f_max.len() != m {
            return Err(SetupError::MuscleCount(m));
        }
        if !(3..=4).contains(&dof) {
            return Err(SetupError::Dof(dof));
        }
        for i in 0..m {
            if !(f_min[i].is_finite()
                && f_max[i].is_finite()
                && f_min[i] >= 0.0
                && f_min[i] < f_max[i])
            {
                return Err(SetupError::Bounds(i));
            }
        }
        let n = dof;
        // variables: f (m), s+ (n), s- (n)
        let nv = m + 2 * n;
        // P = diag(2 ... 2) on the forces only (upper triangle, CSC); q = w on the slacks
        let p_col: Vec<usize> = (0..=nv).map(|j| j.min(m)).collect();
        let p_row: Vec<usize> = (0..m).collect();
        let p = CscMatrix::new(nv, nv, p_col, p_row, vec![2.0; m]);
        let q: Vec<f64> = (0..nv)
            .map(|i| if i < m { 0.0 } else { SLACK_WEIGHT })
            .collect();
        // A rows: [0, n) equality, [n, n+m) -f <= -f_min, [n+m, n+2m) f <= f_max,
        // [n+2m, n+2m+2n) -s <= 0
        let rows = n + 2 * m + 2 * n;
        let mut col_ptr = Vec::with_capacity(nv + 1);
        let mut row_val = Vec::new();
        let mut a_values = Vec::new();
        col_ptr.push(0);
        for j in 0..m {
            for r in 0..n {
                row_val.push(r);
                // -L^T, filled per solve; a neutral value of typical scale (moment arms of cm)
                // for the solver's initial equilibration
                a_values.push(if (j + r) % 2 == 0 { 0.03 } else { -0.03 });
            }
            row_val.push(n + j);
            a_values.push(-1.0);
            row_val.push(n + m + j);
            a_values.push(1.0);
            col_ptr.push(row_val.len());
        }
        for (k, sign) in [(0, 1.0), (1, -1.0)] {
            for r in 0..n {
                row_val.push(r);
                a_values.push(sign);
                row_val.push(n + 2 * m + k * n + r);
                a_values.push(-1.0);
                col_ptr.push(row_val.len());
            }
        }
        let a = CscMatrix::new(rows, nv, col_ptr, row_val, a_values.clone());
        let mut b = vec![0.0; rows];
        for j in 0..m {
            b[n + j] = -f_min[j];
            b[n + m + j] = f_max[j];
        }
        let cones = [
            SupportedConeT::ZeroConeT(n),
            SupportedConeT::NonnegativeConeT(2 * m + 2 * n),
        ];
        let solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings())
            .map_err(|e| SetupError::Solver(e.to_string()))?;
        let mut lo = [0.0; MAX_MUSCLES];
        let mut hi = [0.0; MAX_MUSCLES];
        lo[..m].copy_from_slice(f_min);
        hi[..m].copy_from_slice(f_max);
        Ok(Self {
            m,
            n,
            solver,
            a_values,
            b,
            f_min: lo,
            f_max: hi,
            tolerance_nm: 1e-4,
            solves: 0,
            failures: 0,
        })
    }

    #[must_use]
    pub fn muscle_count(&self) -> usize {
        self.m
    }

    /// Solves for the forces. `jacobian[i]` is row `i` of L (dl_i/dq); `tau_d` the torque to
    /// produce (only the first `dof` entries are used). On [`Outcome::Failed`] `forces` holds
    /// `fallback` clamped to the bounds.
    pub fn solve(
        &mut self,
        jacobian: &[VecQ],
        tau_d: &VecQ,
        fallback: &[f64],
        forces: &mut [f64],
    ) -> Outcome {
        let (m, n) = (self.m, self.n);
        self.solves += 1;
        let finite = jacobian[..m]
            .iter()
            .all(|l| l.iter().all(|x| x.is_finite()))
            && tau_d.iter().all(|x| x.is_finite());
        if !finite {
            return self.fail(fallback, forces);
        }
        for j in 0..m {
            for r in 0..n {
                self.a_values[j * (n + 2) + r] = -jacobian[j][r];
            }
        }
        for r in 0..n {
            self.b[r] = tau_d[r];
        }
        if self.solver.update_A(&self.a_values).is_err() || self.solver.update_b(&self.b).is_err() {
            return self.fail(fallback, forces);
        }
        self.solver.solve();
        match self.solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            _ => return self.fail(fallback, forces),
        }
        let x = &self.solver.solution.x;
        if x.iter().any(|v| !v.is_finite()) {
            return self.fail(fallback, forces);
        }
        for j in 0..m {
            // interior-point solutions sit a hair inside the bounds; clamp the last digits
            forces[j] = x[j].clamp(self.f_min[j], self.f_max[j]);
        }
        let mut missing = 0.0;
        for r in 0..n {
            let s = x[m + r] - x[m + n + r];
            missing += s * s;
        }
        let missing = f64::sqrt(missing);
        if missing > self.tolerance_nm {
            Outcome::Unreachable {
                missing_nm: missing,
            }
        } else {
            Outcome::Solved
        }
    }

    fn fail(&mut self, fallback: &[f64], forces: &mut [f64]) -> Outcome {
        self.failures += 1;
        for j in 0..self.m {
            let v = fallback.get(j).copied().unwrap_or(self.f_min[j]);
            forces[j] = if v.is_finite() {
                v.clamp(self.f_min[j], self.f_max[j])
            } else {
                self.f_min[j]
            };
        }
        Outcome::Failed
    }

    /// Interior-point iterations of the last solve.
    #[must_use]
    pub fn last_iterations(&self) -> u32 {
        self.solver.info.iterations
    }

    /// Solves so far and how many failed.
    #[must_use]
    pub fn counts(&self) -> (u64, u64) {
        (self.solves, self.failures)
    }
}

#[cfg(test)]
mod tests;
