//! A set of runs: every controller on every trajectory of a family and every variant of the
//! true plant, run on worker threads (each run is deterministic on its own, so the rows do
//! not depend on how many threads ran them), and the figures over the set: per controller
//! and cycle, the median and the worst of the mean, maximum and steady-state errors, how many
//! runs left the safety bound, and the targets each run missed.
//!
//! The set's file (`set.toml`) names its robots (the plant variants: ordinary robot files
//! whose `[true_plant]` sections differ), its trajectories and the learned model they share.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use controllers::{ControllerKind, MuscleJacobian};
use serde::{Deserialize, Serialize};

use crate::results::ResultRow;
use crate::{RunError, RunResult, Setup, run_cycles};

/// A `set.toml`: paths relative to the file's folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetFile {
    pub set: SetHeader,
    /// The true-plant variants, each a robot file.
    pub robots: Vec<String>,
    pub trajectories: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetHeader {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// The learned muscle model every variant's controllers use (they all share the nominal
    /// description).
    pub model: String,
}

/// How one true plant differs from the robot file it is made from: factors on top of that
/// file's own `[true_plant]` section.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantVariant {
    pub name: String,
    /// Both segments' masses and inertias.
    pub mass_scale: f64,
    pub joint_friction_scale: f64,
    pub routing_friction_scale: f64,
    pub spring_stiffness_scale: f64,
    pub motor_resistance_scale: f64,
}

/// Why a plant variant cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum VariantError {
    #[error("the robot file is not TOML: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("the robot file's [true_plant] section is not a table")]
    NotATable,
    #[error("the robot file has no [segments] table")]
    NoSegments,
    #[error("cannot write the variant: {0}")]
    Write(#[from] toml::ser::Error),
}

impl PlantVariant {
    /// Four corners of the range the controllers must hold over (masses ±20 %, joint and
    /// routing friction x0.5 to x2, springs ±10 %, motor resistance up to +10 %): each
    /// factor at one of its ends, the four chosen so that every factor is at each end twice
    /// and no two factors always move together (a half fraction of the two-level design).
    #[must_use]
    pub fn corners() -> Vec<Self> {
        let v = |name: &str, mass, friction, spring, resistance| Self {
            name: name.to_owned(),
            mass_scale: mass,
            joint_friction_scale: friction,
            routing_friction_scale: friction,
            spring_stiffness_scale: spring,
            motor_resistance_scale: resistance,
        };
        vec![
            v("light-slick-soft", 0.8, 0.5, 0.9, 1.0),
            v("heavy-sticky-soft", 1.2, 2.0, 0.9, 1.1),
            v("heavy-slick-stiff", 1.2, 0.5, 1.1, 1.0),
            v("light-sticky-stiff", 0.8, 2.0, 1.1, 1.1),
        ]
    }

    /// One line saying what this variant is.
    #[must_use]
    pub fn summary(&self) -> String {
        format!(
            "masses x{}, joint friction x{}, routing friction x{}, springs x{}, motor resistance x{}",
            self.mass_scale,
            self.joint_friction_scale,
            self.routing_friction_scale,
            self.spring_stiffness_scale,
            self.motor_resistance_scale
        )
    }

    /// The robot file `base` (its text) with this variant's `[true_plant]` section: the
    /// nominal description (what the controllers read) unchanged, the section's factors
    /// multiplied by this variant's. Comments are not kept; a header says what the file is.
    ///
    /// # Errors
    /// `base` is not a robot file's TOML.
    pub fn apply(&self, base: &str, base_name: &str) -> Result<String, VariantError> {
        let mut doc: toml::Table = base.parse()?;
        let segments: Vec<String> = doc
            .get("segments")
            .and_then(toml::Value::as_table)
            .ok_or(VariantError::NoSegments)?
            .keys()
            .cloned()
            .collect();
        let section = doc
            .entry("true_plant")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or(VariantError::NotATable)?;
        let mut scale = |key: &str, factor: f64| {
            let old = section
                .get(key)
                .and_then(toml::Value::as_float)
                .unwrap_or(1.0);
            section.insert(key.to_owned(), toml::Value::Float(old * factor));
        };
        scale("spring_stiffness_scale", self.spring_stiffness_scale);
        scale("motor_resistance_scale", self.motor_resistance_scale);
        scale("joint_friction_scale", self.joint_friction_scale);
        scale("routing_friction_scale", self.routing_friction_scale);
        let masses = section
            .entry("mass_scale")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or(VariantError::NotATable)?;
        for s in segments {
            let old = masses
                .get(&s)
                .and_then(toml::Value::as_float)
                .unwrap_or(1.0);
            masses.insert(s, toml::Value::Float(old * self.mass_scale));
        }
        let body = toml::to_string(&doc)?;
        Ok(format!(
            "# Generated by `anthrob generate` from {base_name}: the same nominal description, a \
             true plant with\n# {} on top of that file's own [true_plant] section.\n\n{body}",
            self.summary()
        ))
    }
}

/// One run of the set: which trajectory, which plant variant, and its row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetRow {
    pub trajectory: String,
    pub plant: String,
    #[serde(flatten)]
    pub row: ResultRow,
}

/// A set's `set-results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetResultsFile {
    pub schema: u32,
    pub set: String,
    pub rows: Vec<SetRow>,
}

impl SetResultsFile {
    pub const SCHEMA: u32 = 1;

    /// # Errors
    /// A number cannot be written (not for the rows' types).
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }
}

/// A job's rows, once it has run.
type Slot = Option<Result<Vec<RunResult>, RunError>>;

/// One case of the set: a trajectory on a plant, with the names its rows get.
#[derive(Debug, Clone)]
pub struct Case {
    pub trajectory: String,
    pub plant: String,
    pub setup: Setup,
}

/// Runs every controller on every case, `cycles` cycles for the adaptive ones, on `threads`
/// worker threads. `done(simulated_s)` is called after each (case, controller). The rows come
/// in case order, then controller order, then cycle: the same for any number of threads.
///
/// # Errors
/// The first (in that order) run that could not be set up.
pub fn run_set(
    cases: &[Case],
    kinds: &[ControllerKind],
    cycles: u32,
    threads: usize,
    jacobian: &(dyn Fn() -> Box<dyn MuscleJacobian> + Sync),
    done: &(dyn Fn(f64) + Sync),
) -> Result<Vec<SetRow>, RunError> {
    let jobs: Vec<(usize, ControllerKind)> = (0..cases.len())
        .flat_map(|c| kinds.iter().map(move |&k| (c, k)))
        .collect();
    let next = AtomicUsize::new(0);
    let out: Mutex<Vec<Slot>> = Mutex::new((0..jobs.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..threads.clamp(1, jobs.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(c, kind)) = jobs.get(j) else {
                        break;
                    };
                    let r = run_cycles(&cases[c].setup, kind, cycles, jacobian, |_, _| {});
                    if let Ok(rs) = &r {
                        done(rs.iter().map(|r| r.simulated_s).sum());
                    }
                    if let Ok(mut slots) = out.lock() {
                        slots[j] = Some(r);
                    }
                }
            });
        }
    });
    let slots = out
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let mut rows = Vec::new();
    for ((c, _), slot) in jobs.iter().zip(slots) {
        let Some(results) = slot else {
            continue;
        };
        for r in results? {
            rows.push(SetRow {
                trajectory: cases[*c].trajectory.clone(),
                plant: cases[*c].plant.clone(),
                row: ResultRow::of(&r),
            });
        }
    }
    Ok(rows)
}

/// The median and the worst (largest) of some figure over the runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    pub median: f64,
    pub worst: f64,
}

impl Spread {
    /// Of the finite values (NaN when there are none).
    #[must_use]
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Self {
                median: f64::NAN,
                worst: f64::NAN,
            };
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        };
        Self {
            median,
            worst: v[n - 1],
        }
    }
}

/// The worst held pose's steady-state error of a row (NaN if it held none).
#[must_use]
pub fn worst_hold(values: &[f64]) -> f64 {
    values
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(f64::NAN, f64::max)
}

/// One controller's figures in one cycle over the set; the spreads are over the runs that
/// stayed within the safety bound.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Distribution {
    pub controller: ControllerKind,
    pub cycle: u32,
    pub runs: usize,
    /// Runs stopped at the safety bound.
    pub left_bound: usize,
    pub mean_error_rad: Spread,
    pub max_error_rad: Spread,
    /// The worst held pose of each run.
    pub steady_state_error_rad: Spread,
    pub elbow_steady_state_error_rad: Spread,
    /// This cycle's mean error over the first cycle's, run by run (NaN in the first cycle).
    pub over_first_cycle: Spread,
}

/// The key of a run in the set, without its cycle.
fn key(r: &SetRow) -> (&str, &str, ControllerKind) {
    (&r.trajectory, &r.plant, r.row.controller)
}

/// Each stable first cycle's mean error, by its run.
fn first_cycle_means(rows: &[SetRow]) -> BTreeMap<(&str, &str, ControllerKind), f64> {
    rows.iter()
        .filter(|r| r.row.cycle == 1 && r.row.stable)
        .map(|r| (key(r), r.row.mean_error_rad))
        .collect()
}

/// The controllers of the rows, in the order they first appear.
#[must_use]
pub fn controllers_of(rows: &[SetRow]) -> Vec<ControllerKind> {
    let mut kinds: Vec<ControllerKind> = Vec::new();
    for r in rows {
        if !kinds.contains(&r.row.controller) {
            kinds.push(r.row.controller);
        }
    }
    kinds
}

/// The last cycle `kind` ran in the rows.
#[must_use]
pub fn last_cycle(rows: &[SetRow], kind: ControllerKind) -> Option<u32> {
    rows.iter()
        .filter(|r| r.row.controller == kind)
        .map(|r| r.row.cycle)
        .max()
}

/// The distributions, per controller (in the order they first appear) and cycle.
#[must_use]
pub fn distributions(rows: &[SetRow]) -> Vec<Distribution> {
    let first = first_cycle_means(rows);
    let mut order: Vec<(ControllerKind, u32)> = Vec::new();
    for k in controllers_of(rows) {
        let mut cycles: Vec<u32> = rows
            .iter()
            .filter(|r| r.row.controller == k)
            .map(|r| r.row.cycle)
            .collect();
        cycles.sort_unstable();
        cycles.dedup();
        order.extend(cycles.into_iter().map(|c| (k, c)));
    }
    order
        .into_iter()
        .map(|(controller, cycle)| {
            let all: Vec<&SetRow> = rows
                .iter()
                .filter(|r| r.row.controller == controller && r.row.cycle == cycle)
                .collect();
            let ok: Vec<&&SetRow> = all.iter().filter(|r| r.row.stable).collect();
            Distribution {
                controller,
                cycle,
                runs: all.len(),
                left_bound: all.len() - ok.len(),
                mean_error_rad: Spread::of(ok.iter().map(|r| r.row.mean_error_rad)),
                max_error_rad: Spread::of(ok.iter().map(|r| r.row.max_error_rad)),
                steady_state_error_rad: Spread::of(
                    ok.iter().map(|r| worst_hold(&r.row.steady_state_error_rad)),
                ),
                elbow_steady_state_error_rad: Spread::of(
                    ok.iter()
                        .map(|r| worst_hold(&r.row.elbow_steady_state_error_rad)),
                ),
                over_first_cycle: Spread::of(ok.iter().filter(|_| cycle > 1).map(|r| {
                    first
                        .get(&key(r))
                        .map_or(f64::NAN, |f| r.row.mean_error_rad / f)
                })),
            }
        })
        .collect()
}

/// The bounds every run of the set is held to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Targets {
    /// The controller held to the error bounds, in its last cycle.
    pub controller: ControllerKind,
    pub mean_error_rad: f64,
    pub max_error_rad: f64,
    /// At every held pose.
    pub steady_state_error_rad: f64,
    pub elbow_steady_state_error_rad: f64,
    /// Every adaptive controller's later cycle over its first (mean error).
    pub later_over_first_cycle: f64,
}

impl Default for Targets {
    /// Adaptive JF+MF in its second cycle: mean 0.02 rad, max 0.08 rad, steady state 0.03 rad
    /// at every held pose and 0.01 rad at the elbow; no adaptive controller leaving the safety
    /// bound; no adaptive controller more than 10 % worse in its second cycle than its first.
    fn default() -> Self {
        Self {
            controller: ControllerKind::AdJfmf,
            mean_error_rad: 0.02,
            max_error_rad: 0.08,
            steady_state_error_rad: 0.03,
            elbow_steady_state_error_rad: 0.01,
            later_over_first_cycle: 1.10,
        }
    }
}

/// Which target a run missed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub enum Target {
    LeftBound,
    Mean,
    Max,
    SteadyState,
    ElbowSteadyState,
    LaterCycleWorse,
}

impl Target {
    #[must_use]
    pub fn describe(self, t: &Targets) -> String {
        match self {
            Self::LeftBound => "an adaptive controller left the safety bound".into(),
            Self::Mean => format!("mean error above {} rad", t.mean_error_rad),
            Self::Max => format!("max error above {} rad", t.max_error_rad),
            Self::SteadyState => format!(
                "steady state above {} rad at a held pose",
                t.steady_state_error_rad
            ),
            Self::ElbowSteadyState => format!(
                "elbow steady state above {} rad at a held pose",
                t.elbow_steady_state_error_rad
            ),
            Self::LaterCycleWorse => format!(
                "a later cycle more than {:.0} % worse than the first",
                (t.later_over_first_cycle - 1.0) * 100.0
            ),
        }
    }
}

/// One missed target: the run, the target, the value against its bound (for a run that left
/// the safety bound: its largest error, and no bound).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Miss {
    pub trajectory: String,
    pub plant: String,
    pub controller: ControllerKind,
    pub cycle: u32,
    pub target: Target,
    pub value: f64,
    pub bound: f64,
}

/// Every target every run missed.
#[must_use]
pub fn misses(rows: &[SetRow], t: &Targets) -> Vec<Miss> {
    let mut out = Vec::new();
    let last_cycle = last_cycle(rows, t.controller);
    let first = first_cycle_means(rows);
    for r in rows {
        let mut miss = |target, value: f64, bound: f64| {
            // a missing value or bound (NaN) is a miss too
            if value
                .partial_cmp(&bound)
                .is_none_or(std::cmp::Ordering::is_gt)
            {
                out.push(Miss {
                    trajectory: r.trajectory.clone(),
                    plant: r.plant.clone(),
                    controller: r.row.controller,
                    cycle: r.row.cycle,
                    target,
                    value,
                    bound,
                });
            }
        };
        if !r.row.controller.is_adaptive() {
            continue;
        }
        if !r.row.stable {
            miss(Target::LeftBound, r.row.max_error_rad, f64::NAN);
            continue;
        }
        if r.row.cycle > 1
            && let Some(f) = first.get(&key(r))
        {
            miss(
                Target::LaterCycleWorse,
                r.row.mean_error_rad / f,
                t.later_over_first_cycle,
            );
        }
        if r.row.controller == t.controller && Some(r.row.cycle) == last_cycle {
            miss(Target::Mean, r.row.mean_error_rad, t.mean_error_rad);
            miss(Target::Max, r.row.max_error_rad, t.max_error_rad);
            for &s in &r.row.steady_state_error_rad {
                miss(Target::SteadyState, s, t.steady_state_error_rad);
            }
            for &s in &r.row.elbow_steady_state_error_rad {
                miss(Target::ElbowSteadyState, s, t.elbow_steady_state_error_rad);
            }
        }
    }
    out
}
