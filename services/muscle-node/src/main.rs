//! `muscle-node --muscle N`: one muscle's low-level controller
//! ([`cores::muscle_node::MuscleNodeCore`]). Each cycle it takes its own sensors and the
//! references the schedule makes active and publishes its voltage. Its loop is the 1 kHz
//! path's: woken by the cycle latch, it receives only what the latch says is there.

use std::time::Duration;

use anyhow::bail;
use clap::Parser;
use controllers::{ControllerKind, Gains};
use cores::e2e::E2eConfig;
use cores::muscle_node::{MuscleNodeConfig, MuscleNodeCore};
use cores::{Core as _, Output};
use robot_description::Robot;
use runtime::args::{ModeArg, SystemArgs, WakeArg};
use runtime::{CycleLatch, Doorbell, Inbox, Shell, monotonic_ns};
use shared_types::{
    MUSCLE_COMMANDS, MUSCLE_REFERENCES, MUSCLE_SENSORS, Message, SUPERVISOR_STATUS, WAKE_GATEWAY,
    WAKE_MUSCLES,
};

#[derive(Debug, Parser)]
#[command(
    name = "muscle-node",
    version,
    about = "One muscle's low-level controller"
)]
struct Args {
    #[command(flatten)]
    system: SystemArgs,
    /// The gains file.
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    gains: std::path::PathBuf,
    /// Which muscle (index in the robot file).
    #[arg(long)]
    muscle: usize,
    /// The controller the system runs (CFC uses its force controller, the others DSC's).
    #[arg(long, default_value = "ad-jfmf", value_parser = runtime::args::controller)]
    controller: ControllerKind,
    /// lockstep: wait for the references each cycle needs; realtime: use the newest that has
    /// arrived (a late high level is then counted, never waited for).
    #[arg(long, value_enum, default_value = "lockstep")]
    mode: ModeArg,
    /// Real time: references older than this are not tracked; the muscle goes to its
    /// pretension and the node raises an alarm (the supervisor then safe-stops the system).
    /// It covers a restart of the high level (the goal: within 500 ms).
    #[arg(long, default_value_t = 500)]
    reference_timeout_ms: u64,
    /// Real time: the supervision of its sensor samples over a window (lost and rejected ones
    /// are errors); beyond `max_errors` an alarm, until the window holds at most
    /// `recover_max_errors` (the deployment's `[supervision] sensors`).
    #[arg(long, default_value_t = E2eConfig::SENSORS)]
    sensor_supervision: E2eConfig,
    /// How this node and the gateway wake each other: futex (the system's cycle latch) or
    /// event (iceoryx2 events); the gateway must use the same.
    #[arg(long, value_enum, default_value = "futex")]
    wake: WakeArg,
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

fn main() -> anyhow::Result<std::process::ExitCode> {
    let args = Args::parse();
    let robot = Robot::from_file(&args.system.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    if args.muscle >= robot.muscle_count() {
        bail!(
            "--muscle {}: the robot `{}` has muscles 0 to {}",
            args.muscle,
            robot.name,
            robot.muscle_count() - 1
        );
    }
    let i = args.muscle;
    let mut config = MuscleNodeConfig::new(
        &robot,
        &gains,
        i,
        args.mode.into(),
        args.reference_timeout_ms,
    );
    config.supervision = runtime::shell::supervision()?;
    config.guard.sensors = args.sensor_supervision;
    let mut core = MuscleNodeCore::new(config, &robot, &gains, args.controller);
    let name = format!("muscle-node-{i}");
    let mut shell = Shell::start(&name, &args.system.prefix)?;
    let count = robot.muscle_count();
    let latch = CycleLatch::for_process(
        &args.system.prefix,
        runtime::shell::supervision()?.is_some(),
    )?;
    let mut wake = match args.wake {
        WakeArg::Futex => Wake::Futex {
            seen: latch.muscles_generation(),
        },
        WakeArg::Event => Wake::Event {
            inbox: Box::new(Inbox::open(&shell.rt, WAKE_MUSCLES)?),
            gateway: Box::new(Doorbell::open(&shell.rt, WAKE_GATEWAY)?),
        },
    };
    let sensors = shell.rt.subscriber(MUSCLE_SENSORS)?;
    let references = shell.rt.subscriber(MUSCLE_REFERENCES)?;
    let out = shell.rt.publisher(MUSCLE_COMMANDS)?;
    let supervisor = shell.rt.subscriber(SUPERVISOR_STATUS)?;
    // lockstep: a node that found no references has said it waits for them and looks once
    // more before it sleeps (see `CycleLatch::want_references`)
    let (mut asked, mut look_again) = (false, false);
    // the supervisor's statuses seen (none yet: the first cycle looks)
    let mut statuses = latch.status_generation().wrapping_sub(1);
    while shell.keep_running() {
        let budget = if std::mem::take(&mut look_again) {
            u32::MAX
        } else {
            // the core's timer (the supervisor's watch) bounds the idle wait
            let idle = core.poll_timeout().map_or(wake.idle(), |t| {
                Duration::from_nanos(t.saturating_sub(monotonic_ns())).min(wake.idle())
            });
            wake.wait(&latch, idle)
        };
        let woke = monotonic_ns();
        if shell.supervisor_died() {
            cores::Core::handle_supervisor_gone(&mut core, woke);
        }
        for _ in 0..budget {
            let Some(s) = sensors.receive()? else { break };
            core.handle_sensors(&s, woke);
        }
        // the supervisor's statuses are looked for only when it has published one
        let published = latch.status_generation();
        if published != statuses {
            statuses = published;
            while let Some(st) = supervisor.receive()? {
                core.handle_supervisor_status(&st, woke);
            }
        }
        if core.poll_timeout().is_some_and(|t| t <= woke) {
            core.handle_timeout(woke);
        }
        let mut exit = None;
        loop {
            // the references are received on the cycles that use them only (every fifth)
            if core.needs_references() {
                while let Some(r) = references.receive()? {
                    core.handle_references(&r, woke);
                }
            }
            let Some(o) = core.poll_output() else { break };
            match o {
                Output::Publish(Message::MuscleCommand(c)) => {
                    out.send_copy(c)?;
                    wake.sent(&latch, c.cycle, i, count);
                    shell.beacon.record_latency(monotonic_ns() - woke);
                }
                Output::Log(l) => shell.say(&l),
                Output::Exit(e) => exit = Some(e),
                _ => {}
            }
        }
        if let Some(e) = exit {
            shell.finish(&core.status(), &core.summary());
            return Ok(runtime::shell::exit_code(&shell, &e));
        }
        if core.waits_for_references() {
            if !asked {
                wake.want_references(&latch);
                asked = true;
                look_again = true;
            }
        } else {
            asked = false;
        }
        shell.beacon.tick(&core.status());
    }
    shell.finish(&core.status(), &core.summary());
    Ok(std::process::ExitCode::SUCCESS)
}
