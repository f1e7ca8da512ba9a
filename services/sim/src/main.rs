//! `anthrob-sim`: the simulated Anthrob as a process. Its driver boards sit on the CAN bus (the
//! emulated bus over iceoryx2 by default); its camera system publishes the shoulder's motion
//! capture frames over iceoryx2.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use can_bus::{AnyBus, BusChoice, CanTransport};
use can_codec::{Frame, MAX_SENSOR_FRAMES};
use clap::Parser;
use plant::Plant;
use robot_description::Robot;
use runtime::{Beacon, Doorbell, Inbox, Runtime};
use shared_types::{MocapFrame, WAKE_GATEWAY, WAKE_SIM, spec};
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
    /// Write the true joint trajectory here on exit: one line per cycle, shoulder w x y z, elbow
    /// angle and the largest true muscle force, as f64 bit patterns in hex.
    #[arg(long)]
    trace: Option<PathBuf>,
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

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let description = Robot::from_file(&args.robot)?;
    let robot = description.true_plant();
    let mut plant = Plant::new(&robot).with_context(|| args.robot.display().to_string())?;
    let m = plant.muscle_count();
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
    let mut trace: Vec<[f64; 6]> = Vec::new();
    // the drivers outlive a failing bus (an interface taken down): reported once per outage
    let mut bus_failing = false;
    while rt.keep_running() {
        wake.wait(Duration::from_millis(1));
        let woke = runtime::monotonic_ns();
        beacon.tick();
        loop {
            let frame = match bus.receive() {
                Ok(Some(f)) => f,
                Ok(None) => break,
                Err(e) => {
                    report_bus_error(&mut bus_failing, &e);
                    break;
                }
            };
            if std::mem::take(&mut bus_failing) {
                eprintln!("sim: CAN bus back");
            }
            match boards.on_frame(&frame) {
                Some(DriverEvent::Sync(cycle)) => {
                    let s = *plant.sensors();
                    if let Some(f) = s.mocap {
                        let q = f.shoulder.quaternion();
                        mocap.send_copy(MocapFrame {
                            cycle: u64::from(cycle),
                            capture_time_s: f.capture_time_s,
                            shoulder_wxyz: [q.w, q.i, q.j, q.k],
                        })?;
                    }
                    let n = boards.sensor_frames(cycle, &s, &mut frames);
                    for f in &frames[..n] {
                        if let Err(e) = bus.send(f) {
                            report_bus_error(&mut bus_failing, &e);
                        }
                    }
                    ring_gateway.ring();
                    beacon.record_latency(runtime::monotonic_ns() - woke);
                    beacon.set(u64::from(cycle), trace.len() as u64 + 1);
                }
                Some(DriverEvent::Commands { voltage_v, .. }) => {
                    let t = plant.true_state();
                    let q = t.alpha.shoulder.quaternion();
                    let max_force = t.sensor_force_n[..m]
                        .iter()
                        .fold(f64::NEG_INFINITY, |a, &b| a.max(b));
                    trace.push([q.w, q.i, q.j, q.k, t.alpha.elbow_rad, max_force]);
                    plant.step(&voltage_v[..m])?;
                }
                None => {}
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
