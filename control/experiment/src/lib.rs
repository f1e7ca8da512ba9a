//! The paper's experiments in one process, on the simulated robot: the system's own cores
//! composed in one process (`system`), pure functions that take the robot files' contents and
//! return results (no files, no clocks); the `anthrob` command does the IO.

pub mod learn;
pub mod results;
pub mod run;
pub mod score;
pub mod set;
pub mod system;

use controllers::{ControllerKind, HighLevel, MuscleJacobian};

pub use run::{RunError, RunResult, Setup, Trace};
pub use score::Scorer;

/// Runs `kind` for `cycles` consecutive trajectory cycles (one for the non-adaptive
/// controllers), carrying the adaptive weights from each cycle to the next.
pub fn run_cycles(
    setup: &Setup,
    kind: ControllerKind,
    cycles: u32,
    mut jacobian: impl FnMut() -> Box<dyn MuscleJacobian>,
    mut progress: impl FnMut(u32, f64),
) -> Result<Vec<RunResult>, RunError> {
    let n = if kind.is_adaptive() { cycles.max(1) } else { 1 };
    let mut results = Vec::new();
    let mut carry: Option<HighLevel> = None;
    for c in 1..=n {
        let (r, high) = run::run(setup, kind, jacobian(), carry.as_ref(), c, |f| {
            progress(c, f);
        })?;
        let stop = !r.stable;
        results.push(r);
        carry = Some(high);
        if stop {
            break;
        }
    }
    Ok(results)
}
