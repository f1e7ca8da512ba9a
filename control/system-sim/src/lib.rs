//! A deterministic simulation of the whole system under faults: the cores of all sixteen
//! processes and the supervisor's (the very cores the processes run, no second
//! implementation), each under the processes' own driver (`cores::driver`, its IO simulated),
//! in one thread on simulated time, their messages through simulated shared
//! memory (per-topic buffers and limits as configured), their frames through the codec on a
//! simulated CAN wire. A seed draws a scenario ([`schedule::Scenario`]: one to three faults
//! at once: crashes, hangs, restart loops, the supervisor's death or stall, messages lost,
//! late, doubled or reordered, frames corrupted, dropped, delayed, replayed or forged, sensor
//! faults, camera dropout, the host stalling) and the world's latencies; after every simulated
//! millisecond the invariants ([`world::bounds`]) are checked. The same seed gives the same
//! run, so a failing seed is a replayable test.

pub mod schedule;
pub mod start;
pub mod world;

use std::path::Path;

use controllers::Gains;
use cores::supervisor::deployment::SupervisionSection;
use cores::supervisor::{Deployment, Overrides, SupervisorConfig};
use cores::{Core, MS, Nanos};
use muscle_model::MuscleModel;
use robot_description::Robot;
use shared_types::{ProcessName, SafetyState};
use trajectory::Trajectory;

pub use schedule::{Fault, Scenario};

/// What every scenario runs: the robot (nominal and true), gains, trajectory, model and the
/// deployment's processes and supervisor policy, loaded once.
#[derive(Debug, Clone)]
pub struct Blueprint {
    pub robot: Robot,
    pub plant: Robot,
    pub gains: Gains,
    pub trajectory: Trajectory,
    pub model: MuscleModel,
    pub supervisor: SupervisorConfig,
    /// The deployment's supervision of the 1 kHz streams.
    pub streams: SupervisionSection,
    /// The supervisor's feasibility check ([`start`]) of the deployment's trajectory and of
    /// one the robot cannot follow (`tests/trajectories/rushed-abduction.toml`), made once.
    pub trajectory_checks: [TrajectoryCheck; 2],
}

/// A trajectory's feasibility check, as the supervisor says it at its start.
#[derive(Debug, Clone)]
pub struct TrajectoryCheck {
    pub summary: String,
    pub feasible: bool,
}

impl TrajectoryCheck {
    fn of(robot: &Robot, trajectory: &Trajectory, model: &MuscleModel) -> Result<Self, LoadError> {
        let check = feasibility::check(robot, trajectory, model, feasibility::Settings::default())?;
        Ok(Self {
            summary: check.summary(trajectory),
            feasible: check.feasible(),
        })
    }
}

/// Why a blueprint could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(transparent)]
    File(#[from] config_file::FileError),
    #[error(transparent)]
    Model(#[from] muscle_model::ModelError),
    #[error("the robot's muscle geometry: {0}")]
    Geometry(#[from] muscle_geometry::GeometryError),
}

impl Blueprint {
    /// The shipped deployment (`deploy/anthrob.toml` under `root`) in real time, with the
    /// files it names.
    ///
    /// # Errors
    /// A file that does not load.
    pub fn load(root: &Path) -> Result<Self, LoadError> {
        let deploy = root.join("deploy");
        let file = deploy.join("anthrob.toml");
        // the file's paths are relative to the root
        let text =
            config_file::read(&file)?.replace("\"deploy/", &format!("\"{}/", deploy.display()));
        let overrides = Overrides {
            mode: Some("realtime".into()),
            ..Overrides::default()
        };
        let dep = Deployment::from_text(&text, &file, &overrides, Path::new("out"))?;
        let robot = Robot::from_file(&dep.system.robot)?;
        let trajectory = Trajectory::from_file(&dep.system.trajectory)?;
        let model = MuscleModel::load(&dep.system.model)?;
        let rushed = Trajectory::from_file(root.join("tests/trajectories/rushed-abduction.toml"))?;
        Ok(Self {
            trajectory_checks: [
                TrajectoryCheck::of(&robot, &trajectory, &model)?,
                TrajectoryCheck::of(&robot, &rushed, &model)?,
            ],
            plant: robot.true_plant(),
            gains: Gains::from_file(&dep.system.gains)?,
            trajectory,
            model,
            supervisor: SupervisorConfig::of(&dep),
            streams: dep.supervision,
            robot,
        })
    }
}

/// A core's replacement, for tests that hand the simulation a broken one.
pub type Wrap = fn(ProcessName, Box<dyn Core>) -> Box<dyn Core>;

/// How a scenario is run.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Keep a trace of what happened.
    pub trace: bool,
    /// Every core (but the robot's) through this.
    pub wrap: Option<Wrap>,
    /// Messages handed to the cores without who sent them (as if no core checked senders):
    /// for the test that impostors are stopped by those checks.
    pub ignore_senders: bool,
}

/// An invariant that did not hold.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Violation {
    pub at_ns: Nanos,
    pub invariant: &'static str,
    pub detail: String,
}

/// What a scenario came to.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub seed: u64,
    pub faults: Vec<String>,
    pub violations: Vec<Violation>,
    pub simulated_ns: Nanos,
    /// Frames the faults made that reached a receiver, and how many it rejected.
    pub frames_injected: u64,
    pub frames_rejected: u64,
    /// Samples lost to a full subscriber buffer.
    pub overflows: u64,
    /// Messages forged with a cycle far ahead that reached a receiver.
    pub forged_messages: u64,
    /// Messages an impostor sent in a stopped process's name.
    pub impostor_messages: u64,
    pub resumes_tried: u64,
    pub max_force_n: f64,
    /// The safety state the supervisor last published.
    pub last_state: Option<SafetyState>,
    pub trace: Vec<String>,
}

impl Outcome {
    fn new(s: &Scenario) -> Self {
        Self {
            seed: s.seed,
            faults: s
                .injections
                .iter()
                .map(|i| format!("{} at {:.0} ms", i.fault, i.at_ns as f64 / 1e6))
                .collect(),
            violations: Vec::new(),
            simulated_ns: 0,
            frames_injected: 0,
            impostor_messages: 0,
            frames_rejected: 0,
            overflows: 0,
            forged_messages: 0,
            resumes_tried: 0,
            max_force_n: 0.0,
            last_state: None,
            trace: Vec::new(),
        }
    }

    #[must_use]
    pub fn passed(&self) -> bool {
        self.violations.is_empty()
    }
}

/// How long a scenario runs.
pub const SCENARIO_NS: Nanos = 2_000 * MS;

/// Runs the scenario of `seed`. A core that panics is a violation of its own (with the
/// panic's message), never a crash of the caller.
#[must_use]
pub fn run_seed(bp: &Blueprint, seed: u64, options: &Options) -> Outcome {
    let scenario = Scenario::of_seed(seed, SCENARIO_NS, bp.robot.muscle_count());
    run(bp, &scenario, options)
}

/// Runs a scenario.
#[must_use]
pub fn run(bp: &Blueprint, scenario: &Scenario, options: &Options) -> Outcome {
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        // the start first (what it found under the prefix, the trajectory asked for); the
        // world is the system after a start that was ready (a refused one is started again
        // once the operator has cleared what was in its way)
        let started = start::run(bp, &start::StartScene::of_seed(scenario.seed));
        let mut o = world::World::new(bp, scenario, options).run();
        o.violations.splice(0..0, started.violations);
        if options.trace {
            o.trace.splice(
                0..0,
                started.said.into_iter().map(|l| format!("start: {l}")),
            );
        }
        o
    }));
    match result {
        Ok(o) => o,
        Err(panic) => {
            let text = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                .unwrap_or_else(|| "a panic".to_owned());
            let mut o = Outcome::new(scenario);
            o.violations.push(Violation {
                at_ns: 0,
                invariant: "no core panics",
                detail: text,
            });
            o
        }
    }
}

/// The command that replays a seed and writes its trace.
#[must_use]
pub fn replay_command(seed: u64) -> String {
    format!("cargo run --release -p anthrob -- dst --seed {seed} --trace dst-{seed}.txt")
}
