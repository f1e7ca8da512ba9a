//! `muscle-node --muscle N`: one muscle's low-level controller. Each cycle it takes its own
//! sensors and the references the high level computed at the last multiple of 5 before the
//! cycle (the logical-execution-time schedule) and publishes its voltage.

use std::time::Duration;

use anyhow::{Context, bail};
use clap::Parser;
use controllers::{
    ControllerKind, Gains, LowLevelKind, MuscleController, MuscleInput, MuscleReference,
};
use muscle_node::{Guard, GuardConfig};
use robot_description::Robot;
use runtime::{Beacon, CycleLatch, CycleQueue, Doorbell, Inbox, Runtime};
use shared_types::{
    MuscleCommand, MuscleReferences, MuscleSensors, SupervisorStatus, WAKE_GATEWAY, WAKE_MUSCLES,
    safety, spec,
};

#[derive(Debug, Parser)]
#[command(name = "muscle-node", about = "One muscle's low-level controller")]
struct Args {
    #[arg(long, default_value = "anthrob")]
    prefix: String,
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: std::path::PathBuf,
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    gains: std::path::PathBuf,
    /// Which muscle (index in the robot file).
    #[arg(long)]
    muscle: usize,
    /// The controller the system runs (CFC uses its force controller, the others DSC's).
    #[arg(long, default_value = "ad-jfmf")]
    controller: String,
    /// lockstep: wait for the references each cycle needs; realtime: use the newest that has
    /// arrived (a late high level is then counted, never waited for).
    #[arg(long, default_value = "lockstep", value_parser = ["lockstep", "realtime"])]
    mode: String,
    /// Real time: references older than this are not tracked; the muscle goes to its
    /// pretension and the node raises an alarm (the supervisor then safe-stops the system).
    /// It covers a restart of the high level (the goal: within 500 ms).
    #[arg(long, default_value_t = 500)]
    reference_timeout_ms: u64,
    /// How this node and the gateway wake each other: futex (the system's cycle latch) or
    /// event (iceoryx2 events); the gateway must use the same.
    #[arg(long, default_value = "futex", value_parser = ["futex", "event"])]
    wake: String,
}

/// Where the node waits for its inputs and says its command is out (the cycle latch is open
/// either way: it also counts the supervisor's statuses).
enum Wake {
    /// The cycle latch: the generation seen last.
    Futex { seen: u32 },
    Event {
        inbox: Box<Inbox>,
        gateway: Box<Doorbell>,
    },
}

impl Wake {
    /// Waits for the next input (at most `timeout`). Returns how many sensor samples at most
    /// to receive now: as many as the latch was rung since the last wait (each ring follows
    /// a publication, so they are there), which saves the receive that would find the queue
    /// empty; all there are after a timeout or an event.
    fn wait(&mut self, latch: &CycleLatch, timeout: Duration) -> u32 {
        match self {
            Self::Futex { seen } => match latch.wait_muscles(seen, timeout) {
                0 => u32::MAX,
                rings => rings,
            },
            Self::Event { inbox, .. } => {
                inbox.wait(timeout);
                u32::MAX
            }
        }
    }

    /// How long an idle node sleeps before it looks again (heartbeat, SIGTERM). The futex's
    /// timeout is a high-resolution timer: a long one is never the next to expire, so it costs
    /// no reprogramming of the timer when the wake-up comes first.
    fn idle(&self) -> Duration {
        match self {
            Self::Futex { .. } => Duration::from_millis(20),
            Self::Event { .. } => Duration::from_millis(1),
        }
    }

    /// Lockstep: this node waits for references (the controller's next publication rings).
    fn want_references(&self, latch: &CycleLatch) {
        if let Self::Futex { .. } = self {
            latch.want_references();
        }
    }

    /// The command of `cycle` of muscle `i` (of `count`) is published.
    fn sent(&self, latch: &CycleLatch, cycle: u64, i: usize, count: usize) {
        match self {
            Self::Futex { .. } => latch.command_in(cycle, i, count),
            Self::Event { gateway, .. } => gateway.ring(),
        }
    }
}

/// The heartbeat's `law`: CFC's force controller 0, DSC's 1 (their indices as controllers).
fn law_index(kind: LowLevelKind) -> u8 {
    match kind {
        LowLevelKind::Cfc => 0,
        LowLevelKind::Dsc => 1,
    }
}

/// CFC uses its own force controller, the DSC family DSC's.
fn low_level_of(kind: ControllerKind) -> LowLevelKind {
    if kind == ControllerKind::Cfc {
        LowLevelKind::Cfc
    } else {
        LowLevelKind::Dsc
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let robot = Robot::from_file(&args.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    if args.muscle >= robot.muscle_count() {
        bail!(
            "--muscle {}: the robot `{}` has muscles 0 to {}",
            args.muscle,
            robot.name,
            robot.muscle_count() - 1
        );
    }
    let kind = ControllerKind::parse(&args.controller).map_err(anyhow::Error::msg)?;
    let mut low_kind = low_level_of(kind);
    let mut controller = MuscleController::new(low_kind, &robot, args.muscle, &gains);
    let muscle = &robot.muscles[args.muscle];
    let cycle_ms = (robot.driver.cycle_s * 1e3).max(1e-3);
    let mut guard = Guard::new(GuardConfig {
        reference_timeout_cycles: (args.reference_timeout_ms as f64 / cycle_ms).ceil() as u64,
        invalid_bound_cycles: 20,
        stuck_bound_cycles: 50,
        force_min_n: -20.0,
        force_max_n: 2.0 * muscle.force_max_n,
        reference_force_max_n: gains.safety.max_force_factor * muscle.force_max_n,
        pretension_n: muscle.pretension_n,
    });
    let i = args.muscle;
    let dt = robot.driver.cycle_s;
    let every = u64::from(gains.schedule.high_level_every_cycles);
    let rt = Runtime::new(&format!("muscle-node-{i}"), &args.prefix)?;
    let count = robot.muscle_count();
    let latch = CycleLatch::open(&args.prefix)?;
    let mut wake = if args.wake == "futex" {
        Wake::Futex {
            seen: latch.muscles_generation(),
        }
    } else {
        Wake::Event {
            inbox: Box::new(Inbox::open(&rt, WAKE_MUSCLES)?),
            gateway: Box::new(Doorbell::open(&rt, WAKE_GATEWAY)?),
        }
    };
    let mut beacon = Beacon::new(&rt, &format!("muscle-node-{i}"), Duration::from_millis(100))?;
    beacon.set_law(law_index(low_kind));
    let sensors = rt.subscriber::<MuscleSensors>(spec("muscle_sensors").context("spec")?)?;
    let references =
        rt.subscriber::<MuscleReferences>(spec("muscle_references").context("spec")?)?;
    let out = rt.publisher::<MuscleCommand>(spec("muscle_commands").context("spec")?)?;
    let supervisor =
        rt.subscriber::<SupervisorStatus>(spec("supervisor_status").context("spec")?)?;
    let mut active = MuscleReference::default();
    let realtime = args.mode == "realtime";
    let mut late_references = 0u64;
    let mut waiting: CycleQueue<MuscleSensors> = CycleQueue::new();
    let mut refs: CycleQueue<MuscleReferences> = CycleQueue::new();
    // lockstep: a node that found no references has said it waits for them and looks once
    // more before it sleeps (see `CycleLatch::want_references`)
    let (mut asked, mut look_again) = (false, false);
    // the supervisor's statuses seen (none yet: the first cycle looks)
    let mut statuses = latch.status_generation().wrapping_sub(1);
    while rt.keep_running() {
        let budget = if std::mem::take(&mut look_again) {
            u32::MAX
        } else {
            wake.wait(&latch, wake.idle())
        };
        let woke = runtime::monotonic_ns();
        beacon.tick();
        for _ in 0..budget {
            let Some(s) = sensors.receive()? else { break };
            waiting.push(*s);
        }
        // the supervisor's statuses are looked for only when it has published one
        let published = latch.status_generation();
        let news = published != statuses;
        statuses = published;
        while let Some(st) = if news { supervisor.receive()? } else { None } {
            guard.on_safety(st.safety_state);
            // a controller switch between CFC and DSC changes this node's law too; taken in a
            // safe stop only (the arm is passive, held at its pretension by whichever law)
            let wanted = ControllerKind::ALL
                .get(usize::from(st.controller))
                .map(|k| low_level_of(*k));
            if st.safety_state == safety::SAFE_STOP
                && let Some(wanted) = wanted
                && wanted != low_kind
            {
                low_kind = wanted;
                controller = MuscleController::new(low_kind, &robot, args.muscle, &gains);
                beacon.set_law(law_index(low_kind));
            }
        }
        while let Some(s) = waiting.front() {
            let k = s.cycle;
            // the references of cycle 5 floor((k - 1) / 5) become active at cycle k
            if k >= 1 && (k - 1) % every == 0 {
                // the references are needed every `every`-th cycle only: taken then
                while let Some(r) = references.receive()? {
                    refs.push(*r);
                }
                let r = if realtime {
                    refs.take_up_to(k - 1)
                } else {
                    refs.take(k - 1)
                };
                match r {
                    Some(r) => {
                        asked = false;
                        let m = &r.muscles[i];
                        let candidate = MuscleReference {
                            force_n: m.force_n,
                            lr_m_s: m.lr_m_s,
                            length_rate_m_s: m.length_rate_m_s,
                            valid: m.valid,
                        };
                        if guard.on_reference(&candidate, r.cycle) {
                            active = candidate;
                        } else {
                            beacon.count_rejected();
                        }
                    }
                    // real time: go on with what is active, and count it
                    None if realtime => {
                        late_references += 1;
                        beacon.count_late();
                    }
                    // lockstep: wait for the references
                    None => {
                        if !asked {
                            wake.want_references(&latch);
                            asked = true;
                            look_again = true;
                        }
                        break;
                    }
                }
            }
            waiting.pop();
            let own = &s.muscles[i];
            let usable = guard.on_sensor(own, k);
            if !usable {
                beacon.count_rejected();
            }
            let input = MuscleInput::from_sensors(own.force_n, own.spindle_velocity_rad_s, usable);
            let tracked = guard.reference(k, realtime, &active);
            let v = controller.step(&input, &tracked, dt);
            beacon.set_alarm(guard.alarm());
            out.send_copy(MuscleCommand {
                cycle: k,
                muscle: i as u8,
                voltage_v: v,
            })?;
            wake.sent(&latch, k, i, count);
            beacon.record_latency(runtime::monotonic_ns() - woke);
            beacon.set(k, k + 1);
        }
    }
    beacon.publish();
    let r = guard.rejections();
    if r.total() > 0 {
        println!(
            "muscle-node-{i}: rejected inputs: {} sensor samples invalid, {} out of range, {} stuck, {} of a cycle again, {} references",
            r.sensor_invalid, r.sensor_range, r.sensor_stuck, r.sensor_cycle, r.reference
        );
    }
    if realtime && late_references > 0 {
        println!(
            "muscle-node-{i}: {late_references} cycles ran on older references (the high level was late)"
        );
    }
    Ok(())
}
