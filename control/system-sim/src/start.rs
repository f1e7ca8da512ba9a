//! The supervisor's start in a scenario: whether the trajectory may run, and what an earlier
//! run left alive under the prefix, drawn from the seed (a stream of its own: the scenario's
//! faults are the same with it), carried out by the start the supervisor runs
//! (`cores::supervisor::start`) over simulated processes, and its invariants checked. The
//! world ([`crate::world`]) then runs the system as it would after a start that was ready.

use cores::supervisor::start::{
    Census, Found, LOOK_EVERY_NS, Member, ORPHANS_END_WITHIN_NS, REAPED_WITHIN_NS, StartCore,
    StartOutput, judge_feasibility,
};
use cores::{MS, Nanos};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use crate::{Blueprint, Violation};

/// A process found under the prefix at the start.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Left {
    /// A remain of a run whose supervisor died: it ends on its own at this time, or hangs
    /// (None) until killed.
    Orphan { ends_at: Option<Nanos> },
    /// A process of a running system.
    Live,
    /// A process in its exit, gone by the next look.
    Ending,
    /// A dashboard attached (a visitor, never the system).
    Visitor,
}

/// One process found at the start.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Present {
    pub name: String,
    pub pid: u32,
    pub left: Left,
}

/// What a scenario's start finds: the processes under its prefix and the trajectory asked for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StartScene {
    pub found: Vec<Present>,
    /// The trajectory is the one the robot cannot follow (the blueprint's second check).
    pub infeasible: bool,
    /// `--allow-infeasible`.
    pub allowed: bool,
}

/// The remains' pids (a dead run's) count up from here.
const FIRST_PID: u32 = 5001;

impl StartScene {
    /// The start of `seed`: most seeds find nothing; some find the remains of a run whose
    /// supervisor died (ending on their own at their time, or hanging), a running system, a
    /// process in its exit or a dashboard; some ask for a trajectory the robot cannot follow.
    #[must_use]
    pub fn of_seed(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5354_4152_5400_0000);
        let mut found = Vec::new();
        if rng.random_bool(0.25) {
            let names = ["sim", "planner", "muscle-node-4", "can-gateway", "observer"];
            for (i, name) in names.iter().take(rng.random_range(1..=5)).enumerate() {
                let left = match rng.random_range(0..16) {
                    0 => Left::Live,
                    1 => Left::Ending,
                    2 => Left::Visitor,
                    3..=5 => Left::Orphan { ends_at: None },
                    _ => Left::Orphan {
                        ends_at: Some(rng.random_range(0..4_000) * MS),
                    },
                };
                let name = if left == Left::Visitor {
                    "tui-1".to_owned()
                } else {
                    (*name).to_owned()
                };
                found.push(Present {
                    name,
                    pid: FIRST_PID + i as u32,
                    left,
                });
            }
        }
        Self {
            found,
            infeasible: rng.random_bool(1.0 / 16.0),
            allowed: rng.random_bool(0.5),
        }
    }
}

/// How a start went.
#[derive(Debug, Clone, Default)]
pub struct StartRun {
    /// The system may start.
    pub ready: bool,
    /// When it decided (simulated, from the first census).
    pub decided_ns: Nanos,
    pub killed: Vec<u32>,
    pub said: Vec<String>,
    pub violations: Vec<Violation>,
}

/// The longest a start may take to decide: the remains' bound, the kill's reaping, a look.
pub const START_DECIDED_WITHIN_NS: Nanos =
    ORPHANS_END_WITHIN_NS + REAPED_WITHIN_NS + 2 * LOOK_EVERY_NS;

/// The rules a start runs by: the supervisor's, or broken ones for the test that the
/// invariants catch them.
#[derive(Debug, Clone, Copy)]
pub struct StartRules {
    pub orphans_end_within_ns: Nanos,
    pub judge: fn(String, bool, bool) -> Result<cores::Log, String>,
}

impl Default for StartRules {
    fn default() -> Self {
        Self {
            orphans_end_within_ns: ORPHANS_END_WITHIN_NS,
            judge: judge_feasibility,
        }
    }
}

/// Carries out `scene`'s start with the supervisor's start core, on simulated time; the
/// trajectory's feasibility is the blueprint's check of it.
#[must_use]
pub fn run(bp: &Blueprint, scene: &StartScene) -> StartRun {
    run_with(bp, scene, &StartRules::default())
}

/// The same by `rules`.
#[must_use]
pub fn run_with(bp: &Blueprint, scene: &StartScene, rules: &StartRules) -> StartRun {
    let mut run = StartRun::default();
    let mut violation = |at_ns, invariant, detail: String| {
        run.violations.push(Violation {
            at_ns,
            invariant,
            detail,
        });
    };
    let check = &bp.trajectory_checks[usize::from(scene.infeasible)];
    match (rules.judge)(check.summary.clone(), check.feasible, scene.allowed) {
        Ok(said) => run.said.push(said.text),
        Err(why) => {
            run.said.push(why);
            if check.feasible || scene.allowed {
                violation(
                    0,
                    "a trajectory the robot can follow, or one allowed, is run",
                    check.summary.clone(),
                );
            }
            return run;
        }
    }
    if !check.feasible && !scene.allowed {
        violation(
            0,
            "a trajectory the robot cannot follow is refused unless allowed",
            check.summary.clone(),
        );
    }
    let mut killed_at: Vec<(u32, Nanos)> = Vec::new();
    // whether process `f` is alive at `t`
    let alive = |f: &Present, t: Nanos, killed_at: &[(u32, Nanos)]| {
        let killed = killed_at.iter().any(|&(p, k)| p == f.pid && t > k);
        !killed
            && match f.left {
                Left::Orphan { ends_at } => ends_at.is_none_or(|e| t < e),
                Left::Live | Left::Visitor => true,
                Left::Ending => t == 0,
            }
    };
    let census = |t: Nanos, killed_at: &[(u32, Nanos)]| Census {
        alive: scene
            .found
            .iter()
            .filter(|f| alive(f, t, killed_at))
            .map(|f| Member {
                name: f.name.clone(),
                pid: Some(f.pid),
                found: match f.left {
                    Left::Orphan { .. } => Found::Orphan {
                        supervisor_pid: FIRST_PID - 1,
                    },
                    Left::Ending => Found::Ending,
                    Left::Live | Left::Visitor => Found::Live,
                },
            })
            .collect(),
        removed: scene
            .found
            .iter()
            .filter(|f| !alive(f, t, killed_at))
            .map(|f| f.name.clone())
            .collect(),
        failed: Vec::new(),
        removed_services: Vec::new(),
    };
    let mut core = StartCore::with_bound("dst", rules.orphans_end_within_ns);
    let mut now = 0;
    let mut last_census = None;
    loop {
        while let Some(o) = core.poll_output() {
            match o {
                StartOutput::Recount => {
                    let c = census(now, &killed_at);
                    last_census = Some(c.clone());
                    core.handle_census(c, now);
                }
                StartOutput::Look(pids) => {
                    let left: Vec<u32> = pids
                        .into_iter()
                        .filter(|&p| {
                            scene.found.iter().any(|f| {
                                f.pid == p
                                    && matches!(f.left, Left::Orphan { .. } | Left::Ending)
                                    && alive(f, now, &killed_at)
                            })
                        })
                        .collect();
                    core.handle_left(&left, now);
                }
                StartOutput::Kill(pid) => {
                    let Some(f) = scene.found.iter().find(|f| f.pid == pid) else {
                        violation(
                            now,
                            "a start kills only what it found",
                            format!("pid {pid}"),
                        );
                        continue;
                    };
                    if !matches!(f.left, Left::Orphan { .. }) {
                        violation(
                            now,
                            "a start kills only the remains of a run whose supervisor died",
                            format!("{} (pid {pid}, {:?})", f.name, f.left),
                        );
                    }
                    if !alive(f, now, &killed_at) {
                        violation(
                            now,
                            "a start never kills a process that has ended (its pid may be another's)",
                            format!("{} (pid {pid})", f.name),
                        );
                    }
                    if now < ORPHANS_END_WITHIN_NS {
                        violation(
                            now,
                            "the remains are given their bound to end on their own before a kill",
                            format!("{} killed at {:.0} ms", f.name, now as f64 / 1e6),
                        );
                    }
                    run.killed.push(pid);
                    killed_at.push((pid, now));
                }
                StartOutput::Log(l) => run.said.push(l.text),
                StartOutput::Ready | StartOutput::Refused(_) => {
                    let ready = o == StartOutput::Ready;
                    if let StartOutput::Refused(why) = o {
                        run.said.push(why);
                    }
                    let system_alive = last_census.as_ref().is_some_and(|c| {
                        c.alive
                            .iter()
                            .any(|m| !shared_types::processes::is_visitor(&m.name))
                    });
                    if ready == system_alive {
                        violation(
                            now,
                            "a start is ready exactly when nothing of another run is alive",
                            format!(
                                "ready {ready}, census {:?}",
                                last_census.as_ref().map(|c| &c.alive)
                            ),
                        );
                    }
                    if now > START_DECIDED_WITHIN_NS {
                        violation(
                            now,
                            "a start decides within the remains' bound, the reaping and a look",
                            format!("{:.0} ms", now as f64 / 1e6),
                        );
                    }
                    run.ready = ready;
                    run.decided_ns = now;
                    return run;
                }
            }
        }
        let Some(at) = core.poll_timeout() else {
            violation(
                now,
                "a start decides",
                "it waits for nothing and said nothing".into(),
            );
            return run;
        };
        now = at.max(now);
        core.handle_timeout(now);
    }
}
