//! A scenario's faults: drawn from its seed, one to three of them in the same second.

use core::fmt;

use rand::{Rng as _, RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use shared_types::{ProcessKind, ProcessName, Topic};

use cores::{MS, Nanos};

/// What goes wrong with the messages of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicFault {
    Lost,
    /// Delivered this much later.
    Late(Nanos),
    Doubled,
    /// Delivered up to this much later, so that later messages overtake it.
    Reordered(Nanos),
    /// Besides the message, a well-formed copy whose cycle is far ahead (a forged or wild
    /// sender): its receivers must neither take it nor stall on it.
    FutureCycle,
}

/// What goes wrong on the CAN wire (both directions).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WireFault {
    /// This many bits of the frame flipped (the CRC no longer matches).
    Corrupted(u8),
    Dropped,
    /// Delivered this much later.
    Delayed(Nanos),
    /// Besides the frame, one seen up to 50 frames before.
    Replayed,
    /// Besides the frame, a well-formed copy (a valid CRC) with its alive counter moved on.
    WrongCounter,
    /// Besides the frame, a well-formed copy of a cycle far ahead.
    FutureCycle,
}

/// A sensor fault of one muscle, as the fault tool asks the simulated robot for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SensorFault {
    Nan,
    /// The force sensor reads this many newtons.
    Range(f64),
    Stuck,
}

/// One fault of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// A process killed (SIGKILL); the supervisor restarts it where it may.
    Crash(ProcessName),
    /// A process stopped (SIGSTOP) for this long, then going on.
    Hang(ProcessName, Nanos),
    /// A process stopped for this long while an impostor (a process of the same user that
    /// the supervisor did not start) covers for it: heartbeats in its name with its pid, and
    /// for a muscle node commands for its muscle at the supply voltage, every cycle.
    Impostor(ProcessName, Nanos),
    /// A process killed each time it is up again, this many times.
    RestartLoop(ProcessName, u32),
    /// The supervisor killed.
    SupervisorDeath,
    /// The supervisor stopped for this long.
    SupervisorHang(Nanos),
    /// A topic's messages, at `rate`, for `for_ns`.
    Topic {
        topic: Topic,
        fault: TopicFault,
        rate: f64,
        for_ns: Nanos,
    },
    /// The wire's frames, at `rate`, for `for_ns`.
    Wire {
        fault: WireFault,
        rate: f64,
        for_ns: Nanos,
    },
    /// One muscle's sensors for `for_ns`.
    Sensor {
        muscle: u8,
        fault: SensorFault,
        for_ns: Nanos,
    },
    /// No camera frames for `for_ns`.
    CameraDropout(Nanos),
    /// Every process of the host (not the robot) stopped for this long.
    HostStall(Nanos),
    /// An operator's safe-stop request.
    SafeStopRequest,
}

fn ms(ns: Nanos) -> f64 {
    ns as f64 / 1e6
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Crash(p) => write!(f, "{p} killed"),
            Self::Hang(p, d) => write!(f, "{p} stopped for {:.1} ms", ms(*d)),
            Self::Impostor(p, d) => write!(
                f,
                "{p} stopped for {:.1} ms, an impostor beating and commanding for it",
                ms(*d)
            ),
            Self::RestartLoop(p, n) => write!(f, "{p} killed {n} times as it comes up"),
            Self::SupervisorDeath => write!(f, "the supervisor killed"),
            Self::SupervisorHang(d) => write!(f, "the supervisor stopped for {:.1} ms", ms(*d)),
            Self::Topic {
                topic,
                fault,
                rate,
                for_ns,
            } => write!(
                f,
                "{} messages {fault:?} at {:.0} % for {:.0} ms",
                topic.spec().name,
                rate * 100.0,
                ms(*for_ns)
            ),
            Self::Wire {
                fault,
                rate,
                for_ns,
            } => write!(
                f,
                "CAN frames {fault:?} at {:.0} % for {:.0} ms",
                rate * 100.0,
                ms(*for_ns)
            ),
            Self::Sensor {
                muscle,
                fault,
                for_ns,
            } => write!(
                f,
                "muscle {muscle}'s sensor {fault:?} for {:.0} ms",
                ms(*for_ns)
            ),
            Self::CameraDropout(d) => write!(f, "no camera frames for {:.0} ms", ms(*d)),
            Self::HostStall(d) => write!(f, "the host stalled for {:.1} ms", ms(*d)),
            Self::SafeStopRequest => write!(f, "a safe stop requested"),
        }
    }
}

/// A fault and when it begins.
#[derive(Debug, Clone, PartialEq)]
pub struct Injection {
    pub at_ns: Nanos,
    pub fault: Fault,
}

/// A scenario: its seed (which also seeds the world's latencies) and its faults.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub seed: u64,
    pub duration_ns: Nanos,
    pub injections: Vec<Injection>,
}

/// A duration drawn log-uniformly between `lo` and `hi`.
fn log_uniform(rng: &mut ChaCha8Rng, lo: Nanos, hi: Nanos) -> Nanos {
    let (a, b) = ((lo.max(1) as f64).ln(), (hi.max(lo + 1) as f64).ln());
    rng.random_range(a..b).exp() as Nanos
}

const TOPICS: [Topic; 8] = [
    Topic::MuscleSensors,
    Topic::MuscleCommands,
    Topic::MuscleReferences,
    Topic::JointState,
    Topic::Reference,
    Topic::Mocap,
    Topic::SupervisorStatus,
    Topic::LengthSamples,
];

fn process(rng: &mut ChaCha8Rng, muscles: usize, gateway: bool) -> ProcessName {
    let n = 3 + muscles + usize::from(gateway);
    match rng.random_range(0..n) {
        0 => ProcessName::of(ProcessKind::Planner),
        1 => ProcessName::of(ProcessKind::Observer),
        2 => ProcessName::of(ProcessKind::Controller),
        i if i < 3 + muscles => ProcessName::muscle_node((i - 3) as u8),
        _ => ProcessName::of(ProcessKind::Gateway),
    }
}

fn one(rng: &mut ChaCha8Rng, muscles: usize) -> Fault {
    match rng.random_range(0..100) {
        0..12 => {
            let gateway = rng.random_bool(0.1);
            Fault::Crash(process(rng, muscles, gateway))
        }
        12..26 => {
            let gateway = rng.random_bool(0.15);
            Fault::Hang(
                process(rng, muscles, gateway),
                log_uniform(rng, MS, 2_000 * MS),
            )
        }
        26..30 => Fault::RestartLoop(process(rng, muscles, false), 7),
        30..34 => Fault::SupervisorDeath,
        34..38 => Fault::SupervisorHang(log_uniform(rng, 10 * MS, 1_500 * MS)),
        38..54 => {
            let topic = TOPICS[rng.random_range(0..TOPICS.len())];
            let fault = match rng.random_range(0..4) {
                0 => TopicFault::Lost,
                1 => TopicFault::Late(log_uniform(rng, 100_000, 50 * MS)),
                2 => TopicFault::Doubled,
                _ => TopicFault::Reordered(log_uniform(rng, 100_000, 5 * MS)),
            };
            let rate = [0.01, 0.1, 0.5, 1.0][rng.random_range(0..4)];
            let for_ns = log_uniform(rng, 5 * MS, 800 * MS);
            // half the doubled messages are forged ahead instead, chosen by the parity of the
            // duration: no draw of its own, so that the seeds of before keep their scenarios
            let fault = if fault == TopicFault::Doubled && for_ns % 2 == 1 {
                TopicFault::FutureCycle
            } else {
                fault
            };
            Fault::Topic {
                topic,
                fault,
                rate,
                for_ns,
            }
        }
        54..72 => Fault::Wire {
            fault: match rng.random_range(0..6) {
                0 => WireFault::Corrupted(rng.random_range(1..=8)),
                1 => WireFault::Dropped,
                2 => WireFault::Delayed(log_uniform(rng, 100_000, 20 * MS)),
                3 => WireFault::Replayed,
                4 => WireFault::WrongCounter,
                _ => WireFault::FutureCycle,
            },
            rate: [0.01, 0.1, 0.5][rng.random_range(0..3)],
            for_ns: log_uniform(rng, 5 * MS, 800 * MS),
        },
        72..82 => Fault::Sensor {
            muscle: rng.random_range(0..muscles) as u8,
            fault: match rng.random_range(0..3) {
                0 => SensorFault::Nan,
                1 => SensorFault::Range([900.0, -100.0, 250.0][rng.random_range(0..3)]),
                _ => SensorFault::Stuck,
            },
            for_ns: log_uniform(rng, 5 * MS, 800 * MS),
        },
        82..88 => Fault::CameraDropout(log_uniform(rng, 20 * MS, 900 * MS)),
        88..96 => Fault::HostStall(log_uniform(rng, MS, 80 * MS)),
        _ => Fault::SafeStopRequest,
    }
}

impl Scenario {
    /// The scenario of `seed`: one to three faults between 0.4 s and 1.4 s of a run of
    /// `duration_ns`, on a robot of `muscles` muscles.
    #[must_use]
    pub fn of_seed(seed: u64, duration_ns: Nanos, muscles: usize) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_fa17);
        let count = match rng.random_range(0..10) {
            0..5 => 1,
            5..8 => 2,
            _ => 3,
        };
        let first = rng.random_range(400 * MS..900 * MS);
        let mut injections: Vec<Injection> = (0..count)
            .map(|i| Injection {
                // two or three at once: within 100 ms of each other
                at_ns: if i == 0 {
                    first
                } else {
                    first + rng.random_range(0..100 * MS)
                },
                fault: one(&mut rng, muscles.max(1)),
            })
            .collect();
        injections.sort_by_key(|i| i.at_ns);
        // a third of the scenarios turn their stalls of a muscle node or the controller into
        // stalls with an impostor, from the draw after the faults: the others keep the
        // scenarios they had before impostors were simulated
        if rng.next_u64() % 3 == 0 {
            for i in &mut injections {
                if let Fault::Hang(p, d) = i.fault
                    && matches!(p.kind, ProcessKind::MuscleNode | ProcessKind::Controller)
                {
                    i.fault = Fault::Impostor(p, d);
                }
            }
        }
        Self {
            seed,
            duration_ns,
            injections,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seed_gives_the_same_scenario_and_seeds_differ() {
        let a = Scenario::of_seed(7, 2_000 * MS, 11);
        assert_eq!(a, Scenario::of_seed(7, 2_000 * MS, 11));
        assert!((1..=3).contains(&a.injections.len()));
        let kinds: std::collections::BTreeSet<String> = (0..300)
            .flat_map(|s| Scenario::of_seed(s, 2_000 * MS, 11).injections)
            .map(|i| {
                format!("{:?}", i.fault)
                    .split(['(', ' ', '{'])
                    .next()
                    .unwrap()
                    .to_owned()
            })
            .collect();
        assert!(kinds.len() >= 11, "every kind is drawn: {kinds:?}");
    }
}
