//! `controller`: the high level (200 Hz: every 5th cycle) on the observer's estimate and the
//! planner's reference; its muscle references are active from the next cycle.

use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use controllers::{ControllerKind, Estimate, Gains, HighLevel, MuscleReference as CoreReference};
use muscle_model::MuscleModel;
use nalgebra::{Quaternion, UnitQuaternion};
use robot_description::Robot;
use runtime::{Beacon, CycleQueue, Doorbell, Inbox, Runtime};
use shared_types::{
    AdaptiveWeights, JointState, MAX_MUSCLES, MuscleReference, MuscleReferences, Reference, spec,
};
use skeleton::{Configuration, VecQ};

#[derive(Debug, Parser)]
#[command(name = "controller", about = "The high-level controller")]
struct Args {
    #[arg(long, default_value = "anthrob")]
    prefix: String,
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: std::path::PathBuf,
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    gains: std::path::PathBuf,
    #[arg(long, default_value = "deploy/models/anthrob.json")]
    model: std::path::PathBuf,
    /// cfc, dsc, ad-jf, ad-mf or ad-jfmf.
    #[arg(long, default_value = "ad-jfmf")]
    controller: String,
}

// every network fits the message
const _: () = assert!(controllers::rbf::MAX_NEURONS <= shared_types::MAX_NEURONS);

/// How long a fresh controller looks for the weights of the one before it (the supervisor
/// hands them out every 100 ms); it publishes its own only after.
const TAKE_OVER_WINDOW: Duration = Duration::from_secs(1);

/// The high level's weights into the message.
fn snapshot(high: &HighLevel, cycle: u64, kind_index: u8, out: &mut AdaptiveWeights) {
    let (joint, muscle) = high.weights();
    out.cycle = cycle;
    out.pid = std::process::id();
    out.controller = kind_index;
    out.muscle_count = muscle.len() as u8;
    for (o, w) in out.joint.iter_mut().zip(joint) {
        o[..w.len()].copy_from_slice(w);
        out.joint_neurons = w.len() as u16;
    }
    for (o, w) in out.muscle.iter_mut().zip(muscle) {
        o[..w.len()].copy_from_slice(w);
        out.muscle_neurons = w.len() as u16;
    }
}

/// Takes over another controller's weights, if they are of this controller and this robot.
fn take_over(high: &mut HighLevel, w: &AdaptiveWeights, kind_index: u8) -> anyhow::Result<()> {
    anyhow::ensure!(
        w.controller == kind_index,
        "they are another controller's ({})",
        ControllerKind::ALL
            .get(usize::from(w.controller))
            .map_or("unknown", |k| k.name())
    );
    let (jn, mn, m) = (
        usize::from(w.joint_neurons),
        usize::from(w.muscle_neurons),
        usize::from(w.muscle_count),
    );
    anyhow::ensure!(
        jn <= shared_types::MAX_NEURONS && mn <= shared_types::MAX_NEURONS && m <= MAX_MUSCLES,
        "{jn} joint neurons, {mn} muscle neurons, {m} muscles: beyond the message"
    );
    let joint: Vec<&[f64]> = w.joint.iter().map(|n| &n[..jn]).collect();
    let muscle: Vec<&[f64]> = w.muscle[..m].iter().map(|n| &n[..mn]).collect();
    high.load_weights(&joint, &muscle)?;
    Ok(())
}

fn quaternion([w, x, y, z]: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z))
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let kind = ControllerKind::parse(&args.controller).map_err(anyhow::Error::msg)?;
    let robot = Robot::from_file(&args.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    let model = MuscleModel::load(&args.model)?;
    let mut high = HighLevel::new(kind, &robot, model, &gains)?;
    let m = robot.muscle_count();
    let every = u64::from(gains.schedule.high_level_every_cycles);
    let high_dt = robot.driver.cycle_s * every as f64;
    let rt = Runtime::new("controller", &args.prefix)?;
    let wake = Inbox::open(&rt, shared_types::WAKE_CONTROLLER)?;
    // the muscle nodes wait on one of the two (their --wake); a ring nobody waits for costs
    // a syscall and wakes nobody
    let ring_muscles = Doorbell::open(&rt, shared_types::WAKE_MUSCLES)?;
    let latch = runtime::CycleLatch::open(&args.prefix)?;
    let mut beacon = Beacon::new(&rt, "controller", Duration::from_millis(100))?;
    let states = rt.subscriber::<JointState>(spec("joint_state").context("spec")?)?;
    let references = rt.subscriber::<Reference>(spec("reference").context("spec")?)?;
    let out = rt.publisher::<MuscleReferences>(spec("muscle_references").context("spec")?)?;
    let kind_index = ControllerKind::ALL
        .iter()
        .position(|k| *k == kind)
        .unwrap_or(0) as u8;
    let weights_out = rt.publisher::<AdaptiveWeights>(spec("adaptive_weights").context("spec")?)?;
    let checkpoint_spec = spec("weights_checkpoint").context("spec")?;
    let mut checkpoints = kind
        .is_adaptive()
        .then(|| rt.subscriber::<AdaptiveWeights>(checkpoint_spec))
        .transpose()?;
    let started = Instant::now();
    let mut weights = Box::new(AdaptiveWeights::empty());
    let publish_every = (0.1 / high_dt).round().max(1.0) as u64;
    beacon.set_law(kind_index);
    let mut waiting: CycleQueue<JointState> = CycleQueue::new();
    let mut refs: CycleQueue<Reference> = CycleQueue::new();
    let mut core_out = [CoreReference::default(); MAX_MUSCLES];
    while rt.keep_running() {
        wake.wait(Duration::from_millis(1));
        let woke = runtime::monotonic_ns();
        beacon.tick();
        while let Some(s) = states.receive()? {
            if s.cycle % every == 0 {
                waiting.push(*s);
            }
        }
        while let Some(r) = references.receive()? {
            if r.cycle % every == 0 {
                refs.push(*r);
            }
        }
        if let Some(c) = &checkpoints {
            let mut taken = false;
            while let Some(w) = c.receive()? {
                if w.pid == std::process::id() || taken {
                    continue;
                }
                match take_over(&mut high, &w, kind_index) {
                    Ok(()) => {
                        taken = true;
                        println!(
                            "controller: took over the adaptive weights of cycle {} (process {})",
                            w.cycle, w.pid
                        );
                    }
                    Err(e) => eprintln!(
                        "controller: not taking over the weights of process {}: {e:#}",
                        w.pid
                    ),
                }
            }
            if taken || started.elapsed() > TAKE_OVER_WINDOW {
                checkpoints = None;
            }
        }
        while let Some(s) = waiting.front() {
            let Some(r) = refs.take(s.cycle) else {
                // the estimate's reference will never come (see `CycleQueue::passed`)
                if refs.passed(s.cycle) {
                    waiting.pop();
                    beacon.count_late();
                    continue;
                }
                break;
            };
            waiting.pop();
            let mut msg = MuscleReferences {
                cycle: s.cycle,
                muscle_count: m as u8,
                controller: kind_index,
                qp_outcome: 0,
                joint_error: [0.0; 4],
                joint_weight_norm: 0.0,
                muscle_weight_norm: 0.0,
                muscles: [MuscleReference::default(); MAX_MUSCLES],
            };
            if s.valid {
                let est = Estimate {
                    alpha: Configuration {
                        shoulder: quaternion(s.shoulder_wxyz),
                        elbow_rad: s.elbow_rad,
                    },
                    q_dot: VecQ::from(s.q_dot),
                    valid: true,
                    frame_age_s: s.frame_age_s,
                };
                let reference = trajectory::Reference {
                    alpha: Configuration {
                        shoulder: quaternion(r.shoulder_wxyz),
                        elbow_rad: r.elbow_rad,
                    },
                    q_dot: VecQ::from(r.q_dot),
                    q_ddot: VecQ::from(r.q_ddot),
                    phase: trajectory::Phase::Done,
                };
                let report = high.step(&est, &reference, high_dt, &mut core_out[..m]);
                msg.qp_outcome = match report.qp {
                    force_outcome::Outcome::Solved => 0,
                    force_outcome::Outcome::Unreachable { .. } => 1,
                    force_outcome::Outcome::Failed => 2,
                };
                msg.joint_error = report.joint_error.into();
                msg.joint_weight_norm = report.joint_weight_norm;
                msg.muscle_weight_norm = report.muscle_weight_norm;
                for (o, c) in msg.muscles.iter_mut().zip(&core_out[..m]) {
                    *o = MuscleReference {
                        force_n: c.force_n,
                        lr_m_s: c.lr_m_s,
                        length_rate_m_s: c.length_rate_m_s,
                        valid: c.valid,
                    };
                }
            }
            out.send_copy(msg)?;
            ring_muscles.ring();
            latch.ring_muscles_if_wanted();
            // the weights for the supervisor to keep (once this controller has its own)
            if checkpoints.is_none() && kind.is_adaptive() && (s.cycle / every) % publish_every == 0
            {
                snapshot(&high, s.cycle, kind_index, &mut weights);
                weights_out.send_copy(*weights)?;
            }
            beacon.record_latency(runtime::monotonic_ns() - woke);
            beacon.set(s.cycle, s.cycle / every + 1);
        }
    }
    beacon.publish();
    Ok(())
}

mod force_outcome {
    pub use force_distribution::Outcome;
}
