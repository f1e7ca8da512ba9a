//! `anthrob-sim`: the simulated Anthrob as a process. Its driver boards sit on the CAN bus (the
//! emulated bus over iceoryx2 by default); its camera system publishes the shoulder's motion
//! capture frames over iceoryx2.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use can_bus::{AnyBus, BusChoice, CanTransport};
use can_codec::{Frame, MAX_MUSCLES, MAX_SENSOR_FRAMES};
use clap::Parser;
use plant::Plant;
use robot_description::Robot;
use runtime::{Beacon, Doorbell, Inbox, Runtime};
use shared_types::{DriverStatus, FaultRequest, MocapFrame, WAKE_GATEWAY, WAKE_SIM, spec};
use sim::faults::WorldFaults;
use sim::{DriverBoards, DriverEvent};

#[derive(Debug, Parser)]
#[command(name = "sim", about = "The simulated Anthrob behind the CAN bus")]
struct Args {
    /// System prefix (every process of one system uses the same).
    #[arg(long, default_value = "anthrob")]
    prefix: String,
    /// The CAN bus: `emulated` (over iceoryx2, no kernel CAN needed) or `socketcan:IFACE`
    /// (a kernel CAN FD interface: a real adapter such as can0, or vcan0).
    #[arg(long, default_value = "emulated")]
    bus: BusChoice,
    /// Robot description; the simulation applies its [true_plant] section.
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: PathBuf,
    /// Write the true joint trajectory here on exit: one line per step of the robot (before
    /// it), shoulder w x y z, elbow angle, the largest true muscle force and the cycle of the
    /// drivers' last SYNC, as f64 bit patterns in hex. In real time the drivers' own clock may
    /// step between two cycles: such a row repeats the cycle of the row before it.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// lockstep: the robot advances one step per command frame (reproducible); realtime: also
    /// on the drivers' own clock when command frames stop (1.5 ms after the last step, then
    /// every 1 ms), so that their watchdogs cut the voltage when the gateway is gone.
    #[arg(long, default_value = "lockstep", value_parser = ["lockstep", "realtime"])]
    mode: String,
}

/// Reports a bus error on stderr, once until the bus works again.
fn report_bus_error(failing: &mut bool, e: &can_bus::BusError) {
    if !*failing {
        eprintln!("sim: CAN bus error: {e}");
    }
    *failing = true;
}

/// Endpoint number of the driver boards on the emulated bus.
const BUS_ENDPOINT: u32 = 2;

/// One step of the robot with the drivers' commands (`None`: no command for that muscle), its
/// true state before the step appended to the trace.
fn step(
    plant: &mut Plant,
    voltage_v: &[Option<f64>],
    cycle: u32,
    trace: &mut Vec<[f64; 7]>,
) -> anyhow::Result<()> {
    let m = plant.muscle_count();
    let t = plant.true_state();
    let q = t.alpha.shoulder.quaternion();
    let max_force = t.sensor_force_n[..m]
        .iter()
        .fold(f64::NEG_INFINITY, |a, &b| a.max(b));
    trace.push([
        q.w,
        q.i,
        q.j,
        q.k,
        t.alpha.elbow_rad,
        max_force,
        f64::from(cycle),
    ]);
    plant.step(voltage_v)?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let description = Robot::from_file(&args.robot)?;
    let robot = description.true_plant();
    let mut plant = Plant::new(&robot).with_context(|| args.robot.display().to_string())?;
    let m = plant.muscle_count();
    let dt = robot.driver.cycle_s;
    let rt = Runtime::new("sim", &args.prefix)?;
    let wake = Inbox::open(&rt, WAKE_SIM)?;
    let ring_gateway = Doorbell::open(&rt, WAKE_GATEWAY)?;
    let mut beacon = Beacon::new(&rt, "sim", Duration::from_millis(100))?;
    let mut bus = AnyBus::open(&args.bus, &rt, BUS_ENDPOINT)?;
    let mocap = rt.publisher::<MocapFrame>(spec("mocap").context("mocap spec")?)?;
    let mut boards = DriverBoards::new(
        m,
        robot.elbow.is_some(),
        DriverBoards::encoder_step_of(&robot),
    );
    let mut frames = [Frame {
        id: 0,
        len: 0,
        data: [0; 64],
    }; MAX_SENSOR_FRAMES];
    let mut trace: Vec<[f64; 7]> = Vec::new();
    let mut synced_cycle = 0u32;
    // the drivers outlive a failing bus (an interface taken down): reported once per outage
    let mut bus_failing = false;
    let faults = rt.subscriber::<FaultRequest>(spec("faults").context("faults spec")?)?;
    let driver_status =
        rt.publisher::<DriverStatus>(spec("driver_status").context("driver_status spec")?)?;
    let mut world = WorldFaults::new();
    let mut drivers = DriverStatus {
        muscle_count: m as u8,
        ..DriverStatus::default()
    };
    let mut last_status_ns = 0u64;
    let realtime = args.mode == "realtime";
    // the drivers' own clock (real time): when the next step is due without a command frame
    let mut own_step_due: Option<u64> = None;
    // frames of one wake-up, allocated once
    let mut arrived = vec![
        Frame {
            id: 0,
            len: 0,
            data: [0; 64],
        };
        256
    ];
    while rt.keep_running() {
        // the drivers' own step is a deadline (their watchdog counts it): a precise wait
        match own_step_due {
            Some(due) => wake.wait_precise(Duration::from_nanos(
                due.saturating_sub(runtime::monotonic_ns()).min(1_000_000),
            )),
            None => wake.wait(Duration::from_millis(1)),
        };
        let woke = runtime::monotonic_ns();
        beacon.tick();
        while let Some(r) = faults.receive()? {
            match world.request(&r, m, woke) {
                Ok(()) => eprintln!(
                    "sim: fault {} injected for {} ms",
                    shared_types::fault::name(r.kind),
                    r.duration_ms
                ),
                Err(e) => eprintln!("sim: fault request refused: {e}"),
            }
        }
        // what the wire delivers now: frames held back by a delay fault, then the bus's
        let mut n = 0;
        world.down.release(woke, |f| {
            if n < arrived.len() {
                arrived[n] = *f;
                n += 1;
            }
        });
        while n < arrived.len() - 2 {
            match bus.receive() {
                Ok(Some(f)) => {
                    if std::mem::take(&mut bus_failing) {
                        eprintln!("sim: CAN bus back");
                    }
                    world.down.pass(&f, woke, |f| {
                        if n < arrived.len() {
                            arrived[n] = *f;
                            n += 1;
                        }
                    });
                }
                Ok(None) => break,
                Err(e) => {
                    report_bus_error(&mut bus_failing, &e);
                    break;
                }
            }
        }
        let mut stepped = false;
        for frame in &arrived[..n] {
            match boards.on_frame(frame) {
                Some(DriverEvent::Sync(cycle)) => {
                    synced_cycle = cycle;
                    let mut s = *plant.sensors();
                    world.read(&mut s, woke);
                    if let Some(f) = s.mocap {
                        let q = f.shoulder.quaternion();
                        // the cameras' time stamps on the system's clock (cycle k at k ms):
                        // the robot's time runs ahead of it by the steps its drivers took on
                        // their own clock (real time; none in lockstep)
                        let steps = trace.len() as f64;
                        let ahead_s = if steps == f64::from(cycle) {
                            0.0
                        } else {
                            (steps - f64::from(cycle)) * dt
                        };
                        mocap.send_copy(MocapFrame {
                            cycle: u64::from(cycle),
                            capture_time_s: f.capture_time_s - ahead_s,
                            shoulder_wxyz: [q.w, q.i, q.j, q.k],
                        })?;
                    }
                    let count = boards.sensor_frames(cycle, &s, &mut frames);
                    for f in &frames[..count] {
                        world.up.pass(f, woke, |f| {
                            if let Err(e) = bus.send(f) {
                                report_bus_error(&mut bus_failing, &e);
                            }
                        });
                    }
                    ring_gateway.ring();
                    beacon.record_latency(runtime::monotonic_ns() - woke);
                    beacon.set(u64::from(cycle), trace.len() as u64 + 1);
                }
                Some(DriverEvent::Commands { voltage_v, cycle }) => {
                    drivers.last_command_ns = woke;
                    step(&mut plant, &voltage_v[..m], cycle, &mut trace)?;
                    stepped = true;
                }
                None => {}
            }
        }
        // sensor frames a delay fault held back
        world.up.release(woke, |f| {
            if let Err(e) = bus.send(f) {
                report_bus_error(&mut bus_failing, &e);
            }
        });
        if realtime {
            let now = runtime::monotonic_ns();
            if stepped {
                own_step_due = Some(now + 1_500_000);
            } else if let Some(due) = own_step_due
                && now >= due
            {
                // no command frame: the drivers' clock steps the robot, their watchdogs count
                step(
                    &mut plant,
                    &[None; MAX_MUSCLES][..m],
                    synced_cycle,
                    &mut trace,
                )?;
                drivers.steps_without_commands += 1;
                own_step_due = Some(due + 1_000_000);
                stepped = true;
            }
        }
        if stepped {
            let now = runtime::monotonic_ns();
            let before = drivers.cut;
            drivers.steps = trace.len() as u64;
            drivers.cut = (0..m)
                .filter(|&i| plant.driver_state(i) == actuator::DriverState::Cut)
                .count() as u8;
            drivers.max_abs_voltage_v = plant.true_state().applied_voltage_v[..m]
                .iter()
                .fold(0.0, |a: f64, v| a.max(v.abs()));
            if usize::from(drivers.cut) == m && usize::from(before) < m {
                drivers.all_cut_ns = now;
            } else if usize::from(drivers.cut) < m {
                drivers.all_cut_ns = 0;
            }
            drivers.active_faults = world.active(now);
            drivers.frames_faulted = world.frames_faulted();
            let c = boards.bus_counters();
            drivers.rejected_frames = c.rejected();
            drivers.rejected_corrupt = c.crc + c.length + c.malformed;
            if drivers.cut != before || now.saturating_sub(last_status_ns) >= 100_000_000 {
                last_status_ns = now;
                drivers.time_ns = now;
                driver_status.send_copy(drivers)?;
            }
        }
    }
    let t = bus.stats();
    if t.kernel_drops > 0 || t.foreign > 0 {
        eprintln!(
            "sim: {} frames dropped by the kernel (receive queue full), {} foreign frames skipped",
            t.kernel_drops, t.foreign
        );
    }
    if let Some(path) = &args.trace {
        let mut out = std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| path.display().to_string())?,
        );
        for row in &trace {
            let bits: Vec<String> = row
                .iter()
                .map(|v| format!("{:016x}", v.to_bits()))
                .collect();
            writeln!(out, "{}", bits.join(" "))?;
        }
    }
    beacon.publish();
    Ok(())
}
