//! Muscle force distribution, the QP of eq. 10 (and the `L^T+` of eq. 12):
//!
//! ```text
//! min |f|^2 + sum(w (s+ + s-) + rho/2 (s+^2 + s-^2))
//!   s.t.   -L^T f + s+ - s- = tau_d,   f_min <= f <= f_max,  s+-  >= 0
//! ```
//!
//! The slack on the torque equality keeps the problem feasible whatever `tau_d` is. Its cost is
//! linear (an exact penalty): as long as `w` exceeds the equality's multipliers the solution is
//! exactly the constrained one, and when the muscles cannot produce `tau_d` within their force
//! range the solution misses it by the least total (L1) torque (the small quadratic term only
//! breaks ties); the outcome says by how much.
//! When no method solves it (numerical trouble, iteration limits, a non-finite input) the
//! outcome says so and the forces are a defined safe value chosen by the caller (see
//! [`Outcome`]). Never a panic.
//!
//! Two methods solve the same problem. The fast path ([`dual`]) is a projected Newton method on
//! the problem's dual, which has only one variable per joint (the multipliers of the torque
//! equality, bounded by `w`), warm-started from the previous solve: one or two iterations of a
//! few hundred floating-point operations in closed loop. When it does not converge within its
//! iteration limit the clarabel interior-point solver solves the primal problem above. Clarabel
//! is built once; every solve overwrites its matrix and vector data in place (same sparsity
//! pattern: the `L^T` block is stored dense, structural zeros kept), so the solver's memory is
//! reused between steps. The primal solution is unique (the objective is strictly convex in
//! `f`), so both give the same forces, to clarabel's tolerance.

mod dual;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use skeleton::VecQ;

/// Most muscles one problem may have (`shared_types::MAX_MUSCLES`).
pub use shared_types::MAX_MUSCLES;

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
    /// The dual method's data: columns of `-L^T`, the torque, the warm start.
    columns: [[f64; 4]; MAX_MUSCLES],
    tau: [f64; 4],
    lambda: [f64; 4],
    warm: bool,
    iterations: u32,
    solves: u64,
    failures: u64,
    interior_point_solves: u64,
}

impl std::fmt::Debug for ForceDistribution {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ForceDistribution")
            .field("muscles", &self.m)
            .field("dof", &self.n)
            .field("solves", &self.solves)
            .field("failures", &self.failures)
            .field("interior_point_solves", &self.interior_point_solves)
            .finish_non_exhaustive()
    }
}

/// Stationarity tolerance of the dual method on the torque, N m (a free multiplier's missing
/// torque); its Newton steps are exact on each quadratic piece, so it ends far below this.
const DUAL_TOLERANCE_NM: f64 = 1e-9;

/// Cost of a newton-metre of missed torque. The equality's multipliers are about
/// 2 f / moment arm (a few thousand here), so this is exact with a wide margin.
const SLACK_WEIGHT: f64 = 1e6;

/// A small quadratic cost on missed torque besides the linear one, so that an unreachable
/// torque has a unique answer whose dual is smooth enough for Newton's method: `rho/2 s^2` is
/// 50 per N m^2, nothing beside `w |s|` = 1e6 per N m (the nearest reachable torque in the L1
/// sense; among equally near ones, the smaller squared miss).
const SLACK_QUADRATIC_WEIGHT: f64 = 100.0;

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
        // P = diag(2 on the forces, rho on the slacks) (upper triangle, CSC); q = w on the slacks
        let p_col: Vec<usize> = (0..=nv).collect();
        let p_row: Vec<usize> = (0..nv).collect();
        let p_val: Vec<f64> = (0..nv)
            .map(|i| if i < m { 2.0 } else { SLACK_QUADRATIC_WEIGHT })
            .collect();
        let p = CscMatrix::new(nv, nv, p_col, p_row, p_val);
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
            columns: [[0.0; 4]; MAX_MUSCLES],
            tau: [0.0; 4],
            lambda: [0.0; 4],
            warm: false,
            iterations: 0,
            solves: 0,
            failures: 0,
            interior_point_solves: 0,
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
            self.warm = false;
            self.iterations = 0;
            return self.fail(fallback, forces);
        }
        for j in 0..m {
            for r in 0..n {
                self.columns[j][r] = -jacobian[j][r];
            }
        }
        for r in 0..n {
            self.tau[r] = tau_d[r];
        }
        let problem = dual::Problem {
            n,
            m,
            a: &self.columns,
            tau: &self.tau,
            f_min: &self.f_min,
            f_max: &self.f_max,
            w: SLACK_WEIGHT,
            rho: SLACK_QUADRATIC_WEIGHT,
            tolerance_nm: DUAL_TOLERANCE_NM,
        };
        if !self.warm {
            self.lambda = problem.cold_start();
        }
        if let Some(iterations) = problem.solve(&mut self.lambda, forces) {
            self.warm = true;
            self.iterations = iterations;
            let missing = problem.missing(&forces[..m]);
            return self.outcome(missing);
        }
        self.warm = false;
        self.solve_interior_point(jacobian, tau_d, fallback, forces)
    }

    /// The primal problem with clarabel (the fallback of [`ForceDistribution::solve`]).
    fn solve_interior_point(
        &mut self,
        jacobian: &[VecQ],
        tau_d: &VecQ,
        fallback: &[f64],
        forces: &mut [f64],
    ) -> Outcome {
        let (m, n) = (self.m, self.n);
        self.interior_point_solves += 1;
        self.iterations = 0;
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
        self.iterations = self.solver.info.iterations;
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
        self.outcome(f64::sqrt(missing))
    }

    fn outcome(&self, missing_nm: f64) -> Outcome {
        if missing_nm > self.tolerance_nm {
            Outcome::Unreachable { missing_nm }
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

    /// Iterations of the last solve: the dual method's Newton iterations, or the interior-point
    /// solver's when it fell back to it.
    #[must_use]
    pub fn last_iterations(&self) -> u32 {
        self.iterations
    }

    /// Solves so far and how many failed.
    #[must_use]
    pub fn counts(&self) -> (u64, u64) {
        (self.solves, self.failures)
    }

    /// Solves that fell back to the interior-point solver.
    #[must_use]
    pub fn interior_point_solves(&self) -> u64 {
        self.interior_point_solves
    }
}

#[cfg(test)]
mod tests;
