//! `can-gateway`: owns the 1 kHz cycle. Lockstep mode: each cycle waits for every sensor
//! frame and every muscle command, so a run computes the same numbers whatever the machine's
//! load.

use std::time::Duration;

use anyhow::{Context, bail};
use can_bus::{AnyBus, BusChoice};
use can_gateway::link::Link;
use can_gateway::{GatewayConfig, GatewayCore};
use clap::Parser;
use robot_description::Robot;
use runtime::{Beacon, CycleLatch, Deadlines, Doorbell, Inbox, Runtime};
use shared_types::{
    BusStatus, Heartbeat, MuscleCommand, MuscleSensors, SupervisorStatus, WAKE_GATEWAY,
    WAKE_MUSCLES, WAKE_PLANNER, WAKE_SIM, safety, spec,
};

#[derive(Debug, Parser)]
#[command(
    name = "can-gateway",
    about = "The CAN gateway: SYNC, sensors to MuscleSensors, commands to the bus"
)]
struct Args {
    #[arg(long, default_value = "anthrob")]
    prefix: String,
    /// The CAN bus: `emulated` (over iceoryx2, no kernel CAN needed) or `socketcan:IFACE`
    /// (a kernel CAN FD interface: a real adapter such as can0, or vcan0).
    #[arg(long, default_value = "emulated")]
    bus: BusChoice,
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: std::path::PathBuf,
    /// Cycles to run (then exit).
    #[arg(long)]
    cycles: u64,
    /// lockstep: each cycle waits for every input (reproducible whatever the load); realtime:
    /// the wall clock at 1 kHz, sensors until 0.3 ms and commands until 0.8 ms into the
    /// cycle, then the missing-command rule; misses are counted.
    #[arg(long, default_value = "lockstep", value_parser = ["lockstep", "realtime"])]
    mode: String,
    /// A bus silent this long (ms) is a lost link: reported, commanding stopped (lockstep:
    /// the SYNC repeated) until frames come again.
    #[arg(long, default_value_t = 500)]
    bus_silence_ms: u64,
    /// auto: cycle 0 as soon as every process is up; on-request: when the supervisor's status
    /// says running (it waits in ready for a start request).
    #[arg(long, default_value = "auto", value_parser = ["auto", "on-request"])]
    start: String,
    /// How the muscle nodes and the gateway wake each other: futex (the system's cycle latch,
    /// one wake-up for all nodes, one from the last node) or event (iceoryx2 events, a
    /// notification per listener). The muscle nodes must use the same.
    #[arg(long, default_value = "futex", value_parser = ["futex", "event"])]
    wake: String,
}

/// Waits until `done` or, in real time, until `deadline_ns` (then `done` is called once more,
/// past it). `sleep` blocks until something may have changed: for at most the time left to
/// the deadline (real time) or for an idle period (`None`, lockstep).
fn wait_until(
    rt: &Runtime,
    realtime: bool,
    deadline_ns: u64,
    mut done: impl FnMut() -> anyhow::Result<bool>,
    mut sleep: impl FnMut(Option<Duration>),
) -> anyhow::Result<bool> {
    loop {
        if done()? {
            return Ok(true);
        }
        if !rt.keep_running() {
            return Ok(false);
        }
        if realtime {
            let now = runtime::monotonic_ns();
            if now >= deadline_ns {
                // a last look once past the deadline (`done` may wait for it to take what
                // is there): what came in is still taken
                done()?;
                return Ok(true);
            }
            sleep(Some(Duration::from_nanos(deadline_ns - now)));
        } else {
            sleep(None);
        }
    }
}

/// Sleeping in the inbox: to the deadline on a high-resolution timer (the socket's timeout
/// would end it milliseconds late), idle on the socket's.
fn in_inbox(wake: &Inbox) -> impl FnMut(Option<Duration>) + '_ {
    |left| {
        match left {
            Some(d) => wake.wait_precise(d),
            None => wake.wait(Duration::from_millis(1)),
        };
    }
}

/// Sleeping on the cycle latch until the commands of `cycle` (of `count` muscles) are in.
fn on_latch(latch: &CycleLatch, cycle: u64, count: usize) -> impl FnMut(Option<Duration>) + '_ {
    move |left| {
        let left = left.unwrap_or(Duration::from_millis(1));
        if latch.commands_in(cycle, count) {
            // every node has said so, yet a command is missing (a restarted node's that its
            // subscriber did not see): look again shortly rather than spin
            std::thread::sleep(left.min(Duration::from_micros(50)));
        } else {
            let _ = latch.wait_commands(cycle, count, left);
        }
    }
}

const BUS_ENDPOINT: u32 = 1;

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let robot = Robot::from_file(&args.robot)?;
    let rt = Runtime::new("can-gateway", &args.prefix)?;
    let wake = Inbox::open(&rt, WAKE_GATEWAY)?;
    let futex = args.wake == "futex";
    let latch = CycleLatch::open(&args.prefix)?;
    let ring_sim = Doorbell::open(&rt, WAKE_SIM)?;
    let ring_muscles = Doorbell::open(&rt, WAKE_MUSCLES)?;
    let ring_planner = Doorbell::open(&rt, WAKE_PLANNER)?;
    let mut beacon = Beacon::new(&rt, "can-gateway", Duration::from_millis(100))?;
    let mut bus = Link::new(
        AnyBus::open(&args.bus, &rt, BUS_ENDPOINT)?,
        Duration::from_millis(args.bus_silence_ms),
    );
    let sensors = rt.publisher::<MuscleSensors>(spec("muscle_sensors").context("spec")?)?;
    let commands = rt.subscriber::<MuscleCommand>(spec("muscle_commands").context("spec")?)?;
    // for dashboards, every 100 cycles
    let bus_status = rt.publisher::<BusStatus>(spec("bus_status").context("spec")?)?;
    let (_, bus_load) = can_codec::bus_load(
        robot.muscle_count(),
        robot.elbow.is_some(),
        can_codec::BusRates {
            arbitration_bps: 1e6,
            data_bps: 5e6,
        },
        1e-3,
    );
    let status_of = |bus: &Link<AnyBus>, core: &GatewayCore, cycle: u64| {
        let c = core.bus_counters();
        let t = bus.transport_stats();
        let (sent, received) = bus.frames();
        BusStatus {
            cycle,
            time_ns: runtime::monotonic_ns(),
            frames_sent: sent,
            frames_received: received,
            accepted: c.accepted,
            rejected_length: c.length,
            rejected_crc: c.crc,
            rejected_unknown: c.unknown,
            rejected_repeated: c.repeated,
            rejected_stale: c.stale,
            rejected_malformed: c.malformed,
            lost: c.lost,
            foreign: t.foreign,
            kernel_drops: t.kernel_drops,
            outages: bus.monitor().stats().outages,
            missing_commands: core.stats().missing_commands,
            bus_load_percent: 100.0 * bus_load,
        }
    };
    let mut core = GatewayCore::new(GatewayConfig {
        muscle_count: robot.muscle_count(),
        has_elbow: robot.elbow.is_some(),
        encoder_step_rad: sim::DriverBoards::encoder_step_of(&robot),
        hold_cycles: 3,
    });
    // lockstep: start when every process of the system has its ports up (its first heartbeat)
    let beats = rt.subscriber::<Heartbeat>(spec("heartbeat").context("spec")?)?;
    let mut expected: Vec<String> = ["sim", "planner", "observer", "controller"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    expected.extend((0..robot.muscle_count()).map(|i| format!("muscle-node-{i}")));
    let started = std::time::Instant::now();
    while !expected.is_empty() {
        if !rt.keep_running() {
            return Ok(());
        }
        if started.elapsed() > Duration::from_mins(1) {
            bail!("no heartbeat within 60 s from: {}", expected.join(", "));
        }
        while let Some(b) = beats.receive()? {
            expected.retain(|n| n != b.name());
        }
        beacon.tick();
        std::thread::sleep(Duration::from_millis(5));
    }
    if args.start == "on-request" {
        // ready: every process up, no cycle until the start request
        let supervisor =
            rt.subscriber::<SupervisorStatus>(spec("supervisor_status").context("spec")?)?;
        let mut started = false;
        while !started {
            if !rt.keep_running() {
                return Ok(());
            }
            while let Some(s) = supervisor.receive()? {
                started |= s.safety_state == safety::RUNNING;
            }
            beacon.tick();
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    let realtime = args.mode == "realtime";
    let count = robot.muscle_count();
    let mut deadlines = Deadlines::new(Duration::from_millis(1));
    let mut late_sensors = 0u64;
    for k in 0..args.cycles {
        let start = if realtime {
            beacon.record_jitter(deadlines.wait());
            runtime::monotonic_ns()
        } else {
            runtime::monotonic_ns()
        };
        bus.send_sync(&mut core, k);
        ring_sim.ring();
        let ok = wait_until(
            &rt,
            realtime,
            start + 300_000,
            || {
                bus.pump(&mut core, !realtime);
                Ok(core.sensors_complete())
            },
            in_inbox(&wake),
        )?;
        if !ok {
            return Ok(());
        }
        if !core.sensors_complete() {
            late_sensors += 1;
            beacon.count_late();
        }
        if futex {
            latch.open_commands(k);
        }
        sensors.send_copy(*core.sensors())?;
        let published = runtime::monotonic_ns();
        if futex {
            latch.ring_muscles();
        } else {
            ring_muscles.ring();
        }
        // the observer needs the planner's reference of the cycle too: the planner rings it
        // (a ring from here would only wake it early, at a cost to the muscles' latency)
        ring_planner.ring();
        let deadline = start + 800_000;
        // with the latch, the commands are received when it says they are all in (or at the
        // deadline), and only until they are complete: no receive that finds nothing
        let take = || {
            let said = !futex || latch.commands_in(k, count);
            if !said && (!realtime || runtime::monotonic_ns() < deadline) {
                return Ok(false);
            }
            while !core.commands_complete() {
                let Some(c) = commands.receive()? else { break };
                core.on_command(&c);
            }
            Ok(core.commands_complete())
        };
        let ok = if futex {
            let sleep = on_latch(&latch, k, count);
            wait_until(&rt, realtime, deadline, take, sleep)?
        } else {
            wait_until(&rt, realtime, deadline, take, in_inbox(&wake))?
        };
        if !ok {
            return Ok(());
        }
        if core.commands_complete() {
            let ns = runtime::monotonic_ns() - published;
            beacon.record_latency(ns);
        }
        if !bus.send_command(&mut core, !realtime, || rt.keep_running()) {
            return Ok(());
        }
        ring_sim.ring();
        if k % 100 == 99 {
            bus_status.send_copy(status_of(&bus, &core, k))?;
        }
        beacon.set(k, k + 1);
        beacon.set_deadline_misses(deadlines.misses());
        beacon.tick();
    }
    beacon.publish();
    if realtime {
        let us = |ns: u64| ns as f64 / 1e3;
        let (latency, jitter) = (beacon.latency(), beacon.jitter());
        println!(
            "gateway (realtime): cycle latency sensors -> last command p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us; tick jitter p50 {:.0} us, p99 {:.0} us, max {:.0} us; {} deadlines skipped, {} cycles with late sensors",
            us(latency.quantile_ns(0.5)),
            us(latency.quantile_ns(0.99)),
            us(latency.quantile_ns(0.999)),
            us(latency.max_ns()),
            us(jitter.quantile_ns(0.5)),
            us(jitter.quantile_ns(0.99)),
            us(jitter.max_ns()),
            deadlines.misses(),
            late_sensors
        );
    }
    // the last command frame must reach the sim before the system is stopped
    std::thread::sleep(Duration::from_millis(50));
    let s = core.stats();
    println!(
        "gateway: {} cycles, {} missing commands, {} rejected frames",
        s.cycles,
        s.missing_commands,
        core.bus_counters().rejected()
    );
    println!("{}", bus.report(&core));
    Ok(())
}
