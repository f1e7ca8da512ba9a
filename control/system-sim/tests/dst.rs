//! The deterministic simulation as a test: a budget of seeds (about two minutes on the
//! development machine's two cores), the seeds that once failed, the same seed twice, and a
//! deliberately broken core that the invariants must catch.
//!
//! Replay a seed: `cargo run --release -p anthrob -- dst --seed N --trace dst-N.txt`.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};

use cores::{Core, Nanos, Output, Status};
use shared_types::{Message, ProcessKind, ProcessName, SafetyState, Topic};
use system_sim::{Blueprint, Options, Outcome, replay_command, run_seed};

/// The seeds the budget runs (from 0).
const BUDGET: u64 = 1500;

fn blueprint() -> &'static Blueprint {
    static BP: OnceLock<Blueprint> = OnceLock::new();
    BP.get_or_init(|| {
        Blueprint::load(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.."))
            .expect("the shipped deployment loads")
    })
}

/// Runs `seeds` on every CPU; the failing outcomes, by seed.
fn run_all(seeds: &[u64], options: &Options) -> Vec<Outcome> {
    let next = AtomicU64::new(0);
    let failures = Mutex::new(Vec::new());
    let threads = std::thread::available_parallelism().map_or(2, usize::from);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed) as usize;
                    let Some(&seed) = seeds.get(i) else { break };
                    let o = run_seed(blueprint(), seed, options);
                    if !o.passed() {
                        failures.lock().unwrap().push(o);
                    }
                }
            });
        }
    });
    let mut f = failures.into_inner().unwrap();
    f.sort_by_key(|o| o.seed);
    f
}

fn report(failures: &[Outcome]) -> String {
    failures
        .iter()
        .map(|o| {
            format!(
                "seed {}: {}\n  {:?}\n  replay: {}",
                o.seed,
                o.faults.join("; "),
                o.violations,
                replay_command(o.seed)
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn a_budget_of_seeded_fault_scenarios_holds_every_invariant() {
    let seeds: Vec<u64> = (0..BUDGET).collect();
    let started = std::time::Instant::now();
    let failures = run_all(&seeds, &Options::default());
    let wall = started.elapsed().as_secs_f64();
    eprintln!(
        "{BUDGET} scenarios of 2 s in {wall:.1} s: {:.0} per minute, {:.1} s simulated per s",
        BUDGET as f64 / wall * 60.0,
        BUDGET as f64 * 2.0 / wall
    );
    assert!(failures.is_empty(), "{}", report(&failures));
}

#[test]
fn the_seeds_that_once_failed_hold_now() {
    let text =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("regressions.txt"))
            .unwrap();
    let seeds: Vec<u64> = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| l.split_whitespace().next()?.parse().ok())
        .collect();
    assert!(seeds.len() >= 10, "{seeds:?}");
    let failures = run_all(&seeds, &Options::default());
    assert!(failures.is_empty(), "{}", report(&failures));
}

#[test]
fn a_seed_replays_the_same_run() {
    let options = Options {
        trace: true,
        ..Options::default()
    };
    // a seed with faults of every layer: a node stopped, the supervisor killed
    let a = run_seed(blueprint(), 115, &options);
    let b = run_seed(blueprint(), 115, &options);
    assert!(a.trace.len() > 100, "{} lines", a.trace.len());
    assert_eq!(a.trace, b.trace);
    assert_eq!(a.max_force_n.to_bits(), b.max_force_n.to_bits());
}

/// How a wrapped core is broken.
#[derive(Clone, Copy)]
enum Breakage {
    /// It takes a safe stop for running: it goes on tracking while the system is stopped (as
    /// a guard that let a state through unchecked would).
    IgnoresSafeStops,
    /// It takes a supervisor status from whoever published it (no sender check).
    TakesAnyStatus,
}

struct Broken(Box<dyn Core>, Breakage);

impl Core for Broken {
    fn inputs(&self) -> &'static [Topic] {
        self.0.inputs()
    }
    fn outputs(&self) -> &'static [Topic] {
        self.0.outputs()
    }
    fn takes(&self, topic: Topic) -> bool {
        self.0.takes(topic)
    }
    fn handle_message(&mut self, message: &Message, now: Nanos) {
        if let Message::SupervisorStatus(s) = message
            && s.safety_state() == Ok(SafetyState::SafeStop)
            && matches!(self.1, Breakage::IgnoresSafeStops)
        {
            let mut running = **s;
            running.safety_state = SafetyState::Running.code();
            self.0
                .handle_message(&Message::SupervisorStatus(running.into()), now);
        } else {
            self.0.handle_message(message, now);
        }
    }
    fn handle_message_from(&mut self, message: &Message, sender: cores::Sender, now: Nanos) {
        match (self.1, message) {
            (Breakage::TakesAnyStatus, Message::SupervisorStatus(_)) => {
                self.0.handle_message(message, now);
            }
            (Breakage::TakesAnyStatus, _) => self.0.handle_message_from(message, sender, now),
            (Breakage::IgnoresSafeStops, _) => self.handle_message(message, now),
        }
    }
    fn handle_timeout(&mut self, now: Nanos) {
        self.0.handle_timeout(now);
    }
    fn poll_timeout(&self) -> Option<Nanos> {
        self.0.poll_timeout()
    }
    fn poll_output(&mut self) -> Option<Output> {
        self.0.poll_output()
    }
    fn status(&self) -> Status {
        self.0.status()
    }
    fn holds_passive(&self) -> bool {
        self.0.holds_passive()
    }
}

fn broken_nodes(name: ProcessName, core: Box<dyn Core>) -> Box<dyn Core> {
    if name.kind == ProcessKind::MuscleNode {
        Box::new(Broken(core, Breakage::IgnoresSafeStops))
    } else {
        core
    }
}

fn nodes_taking_any_status(name: ProcessName, core: Box<dyn Core>) -> Box<dyn Core> {
    if name.kind == ProcessKind::MuscleNode {
        Box::new(Broken(core, Breakage::TakesAnyStatus))
    } else {
        core
    }
}

#[test]
fn a_deliberately_broken_core_is_caught_within_the_budget() {
    let options = Options {
        wrap: Some(broken_nodes),
        ..Options::default()
    };
    let seeds: Vec<u64> = (0..200).collect();
    let failures = run_all(&seeds, &options);
    let caught: Vec<&Outcome> = failures
        .iter()
        .filter(|o| {
            o.violations
                .iter()
                .any(|v| v.invariant.contains("every muscle is at its pretension"))
        })
        .collect();
    assert!(
        !caught.is_empty(),
        "a node tracking through safe stops went unseen in 200 seeds"
    );
    eprintln!(
        "the broken node caught by {} of 200 seeds, first {}: {:?}",
        caught.len(),
        caught[0].seed,
        caught[0].violations
    );
}

#[test]
fn impostors_are_stopped_by_the_sender_checks() {
    // the scenarios with an impostor among the budget's first seeds
    let seeds: Vec<u64> = (0..BUDGET)
        .filter(|&s| {
            system_sim::Scenario::of_seed(s, 2_000 * cores::MS, 11)
                .injections
                .iter()
                .any(|i| matches!(i.fault, system_sim::Fault::Impostor(..)))
        })
        .take(40)
        .collect();
    assert!(seeds.len() >= 20, "{} impostor scenarios", seeds.len());
    let checked = run_all(&seeds, &Options::default());
    assert!(checked.is_empty(), "{}", report(&checked));
    let unchecked = run_all(
        &seeds,
        &Options {
            ignore_senders: true,
            ..Options::default()
        },
    );
    eprintln!(
        "without the sender checks {} of {} impostor scenarios fail, first: {}",
        unchecked.len(),
        seeds.len(),
        report(&unchecked[..unchecked.len().min(1)])
    );
    assert!(
        unchecked.len() * 2 >= seeds.len(),
        "without the checks only {} of {} impostor scenarios fail",
        unchecked.len(),
        seeds.len()
    );
    // the impostors forge the supervisor's status too: muscle nodes that take a status from
    // anyone are caught taking them
    let any_status = run_all(
        &seeds,
        &Options {
            wrap: Some(nodes_taking_any_status),
            ..Options::default()
        },
    );
    let caught = any_status
        .iter()
        .filter(|o| {
            o.violations.iter().any(|v| {
                v.invariant
                    .contains("a status the supervisor did not publish")
            })
        })
        .count();
    eprintln!(
        "muscle nodes that take any status: caught in {caught} of {} impostor scenarios",
        seeds.len()
    );
    assert!(
        caught * 2 >= seeds.len(),
        "nodes that take any status caught in only {caught} of {} impostor scenarios",
        seeds.len()
    );
}

/// The budget's starts (`system_sim::start`) reach every way a start goes, and hold their
/// invariants: nothing found, remains waited for, remains killed, a running system refused,
/// an infeasible trajectory refused and one allowed.
#[test]
fn the_budgets_starts_reach_every_way_a_start_goes() {
    use system_sim::start::{Left, StartScene, run};
    let mut ways = std::collections::BTreeMap::<&str, u32>::new();
    for seed in 0..BUDGET {
        let scene = StartScene::of_seed(seed);
        let started = run(blueprint(), &scene);
        assert!(
            started.violations.is_empty(),
            "seed {seed}: {:?}",
            started.violations
        );
        let orphans = scene
            .found
            .iter()
            .any(|f| matches!(f.left, Left::Orphan { .. }));
        let way = if !started.ready && scene.infeasible && !scene.allowed {
            "infeasible, refused"
        } else if !started.ready {
            "a running system, refused"
        } else if !started.killed.is_empty() {
            "remains killed"
        } else if orphans {
            "remains waited for"
        } else if scene.infeasible {
            "infeasible, allowed"
        } else {
            "nothing in the way"
        };
        *ways.entry(way).or_default() += 1;
    }
    eprintln!("the starts of {BUDGET} seeds: {ways:?}");
    assert_eq!(ways.len(), 6, "{ways:?}");
}

/// A start whose rules are broken is caught: remains killed before their bound, and an
/// infeasible trajectory run without the allowance.
#[test]
fn a_broken_start_rule_is_caught() {
    use system_sim::start::{StartRules, StartScene, run_with};
    let caught = |rules: StartRules, invariant: &str| {
        (0..BUDGET).any(|seed| {
            run_with(blueprint(), &StartScene::of_seed(seed), &rules)
                .violations
                .iter()
                .any(|v| v.invariant.contains(invariant))
        })
    };
    let hasty = StartRules {
        orphans_end_within_ns: 500_000_000,
        ..StartRules::default()
    };
    assert!(caught(hasty, "given their bound"));
    let lenient = StartRules {
        judge: |summary, _, _| {
            Ok(cores::Log {
                level: cores::Level::Info,
                text: summary,
            })
        },
        ..StartRules::default()
    };
    assert!(caught(lenient, "refused unless allowed"));
}
