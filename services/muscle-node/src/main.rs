//! `muscle-node --muscle N`: one muscle's low-level controller
//! ([`cores::muscle_node::MuscleNodeCore`]). Each cycle it takes its own sensors and the
//! references the schedule makes active and publishes its voltage. Its loop is the 1 kHz
//! path's: woken by the cycle latch, it receives only what the latch says is there.

use std::time::Duration;

use cores::{Core as _, Output};
use exit_status::OrBadInput as _;
use runtime::args::WakeArg;
use runtime::{CycleLatch, Doorbell, Inbox, Shell, monotonic_ns};
use shared_types::{
    MUSCLE_COMMANDS, MUSCLE_REFERENCES, MUSCLE_SENSORS, Message, SUPERVISOR_STATUS, Topic,
    WAKE_GATEWAY, WAKE_MUSCLES,
};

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

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: muscle_node::Args = exit_status::parse();
    let i = args.muscle;
    let name = muscle_node::name(i);
    let mut shell =
        Shell::start(&name, &args.system.prefix).map_err(runtime::shell::StartError::into_exit)?;
    let started = shell.started();
    let (mut core, count) = muscle_node::build(&args, &started).bad_input()?;
    let latch = CycleLatch::for_process(&args.system.prefix, started.supervision.is_some())?;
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
            shell.journal.supervisor_gone(woke);
            cores::Core::handle_supervisor_gone(&mut core, woke);
        }
        // every call of the core goes into the journal first, by the key `Message::key` gives
        // (a cycled message's cycle, a status's own)
        for _ in 0..budget {
            let Some(s) = sensors.receive()? else { break };
            shell.journal.input(Topic::MuscleSensors, s.cycle, woke);
            core.handle_sensors(&s, woke);
        }
        // the supervisor's statuses are looked for only when it has published one
        let published = latch.status_generation();
        if published != statuses {
            statuses = published;
            while let Some(st) = supervisor.receive()? {
                shell
                    .journal
                    .input(Topic::SupervisorStatus, st.time_ns, woke);
                core.handle_supervisor_status(&st, woke);
            }
        }
        if core.poll_timeout().is_some_and(|t| t <= woke) {
            shell.journal.timeout(woke);
            core.handle_timeout(woke);
        }
        let mut exit = None;
        loop {
            // the references are received on the cycles that use them only (every fifth)
            if core.needs_references() {
                while let Some(r) = references.receive()? {
                    shell.journal.input(Topic::MuscleReferences, r.cycle, woke);
                    core.handle_references(&r, woke);
                }
            }
            let o = core.poll_output();
            shell.journal.poll(o.is_some());
            let Some(o) = o else { break };
            match o {
                Output::Publish(Message::MuscleCommand(c)) => {
                    out.send_copy(c)?;
                    wake.sent(&latch, c.cycle, i, count);
                    let now = monotonic_ns();
                    shell.journal.published(now);
                    shell.beacon.record_latency(now - woke);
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
        shell.publish_journal();
        shell.beacon.tick(&core.status());
    }
    shell.finish(&core.status(), &core.summary());
    Ok(std::process::ExitCode::SUCCESS)
}

fn main() -> std::process::ExitCode {
    exit_status::exit("muscle-node", run())
}
