//! The socketcan transport against a real kernel CAN stack: vcan with CAN FD.
//!
//! Every test here needs a kernel with vcan, can-raw and CAN FD and an interface that is up
//! (`$CAN_TEST_IFACE`, default `vcan0`), and root for `ip link`. `tests/vcan/run-in-qemu.sh`
//! boots a stock Debian kernel under qemu with all of that, builds this file and the process
//! binaries statically and runs them in the guest with `--ignored`. On any other machine they
//! are ignored: a plain `cargo test` neither fails on them nor passes them untested.

use std::collections::HashMap;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use can_bus::{CanTransport, SocketCanBus, to_kernel};
use can_codec::{COMMAND_ID, Frame, SENSOR_ID_BASE, SYNC_ID, Sender};
use socketcan::{CanAnyFrame, CanFdSocket, EmbeddedFrame, Socket};
use system_tests::System;

/// Long enough for the paper trajectory's first move (it starts at 1 s), short enough for
/// three runs and a reference under software emulation.
const CYCLES: u64 = 1500;

fn iface() -> String {
    std::env::var("CAN_TEST_IFACE").unwrap_or_else(|_| "vcan0".into())
}

/// The outcome of one lockstep run of the shoulder system.
#[derive(Debug)]
struct Run {
    trace: Vec<[f64; 5]>,
    /// The gateway's machine-readable `gateway-bus:` line, by key.
    counts: HashMap<String, u64>,
    stdout: String,
    stderr: String,
}

/// Runs the shoulder system in lockstep on `bus` for `cycles`; `during` runs beside it (given
/// a flag that turns true when the gateway has exited).
fn run_shoulder(bus: &str, cycles: u64, during: impl FnOnce(&AtomicBool) + Send) -> Run {
    run_shoulder_on(System::new(&format!("v{}", bus.len())), bus, cycles, during)
}

/// [`run_shoulder`] of `sys` (a keyed one: [`System::keyed`]).
fn run_shoulder_on(
    mut sys: System,
    bus: &str,
    cycles: u64,
    during: impl FnOnce(&AtomicBool) + Send,
) -> Run {
    let (trace_file, output) = sys.start_shoulder_on("lockstep", cycles, bus);
    let finished = AtomicBool::new(false);
    let status = std::thread::scope(|s| {
        s.spawn(|| during(&finished));
        let status = sys.wait_for("gateway", Duration::from_mins(10));
        finished.store(true, Ordering::SeqCst);
        status
    });
    // every step the robot took (a step lost with a bus that went down is the test's to judge)
    let trace: Vec<[f64; 5]> = trace_file.steps().into_iter().map(|(_, r)| r).collect();
    sys.stop();
    sys.remove_management_file();
    let (stdout, stderr) = output.take();
    let Some(status) = status else {
        panic!("the gateway on {bus} did not finish within 600 s; its stderr:\n{stderr}");
    };
    assert!(
        status.success(),
        "gateway on {bus}: {status}; stderr:\n{stderr}"
    );
    Run {
        trace,
        counts: parse_counts(&stdout),
        stdout,
        stderr,
    }
}

fn parse_counts(stdout: &str) -> HashMap<String, u64> {
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("gateway-bus: "))
        .unwrap_or_else(|| panic!("no `gateway-bus:` line in the gateway's output:\n{stdout}"));
    line.split(' ')
        .filter_map(|kv| {
            let (k, v) = kv.split_once('=')?;
            Some((k.to_owned(), v.parse().ok()?))
        })
        .collect()
}

/// The same run over the emulated bus, once per test binary.
fn reference() -> &'static Run {
    static REFERENCE: OnceLock<Run> = OnceLock::new();
    REFERENCE.get_or_init(|| {
        let run = run_shoulder("emulated", CYCLES, |_| {});
        assert_eq!(
            run.trace.len() as u64,
            CYCLES,
            "the sim stepped once per cycle"
        );
        run
    })
}

fn assert_bit_for_bit(run: &Run, what: &str) {
    let reference = reference();
    assert_eq!(
        run.trace.len(),
        reference.trace.len(),
        "{what}: the sim stepped once per cycle"
    );
    for (k, (a, b)) in run.trace.iter().zip(&reference.trace).enumerate() {
        assert_eq!(
            a.map(f64::to_bits),
            b.map(f64::to_bits),
            "{what}, cycle {k}: {a:?} over the kernel bus, {b:?} over the emulated bus\n\
             kernel bus: {}{}\nemulated bus: {}{}",
            run.stdout,
            run.stderr,
            reference.stdout,
            reference.stderr
        );
    }
    // the arm moved: the trajectory's first move starts at 1 s
    let moved = run.trace.last().map_or(0.0, |q| q[1].abs());
    assert!(
        moved > 1e-3,
        "{what}: abduction quaternion component {moved}"
    );
}

fn count(run: &Run, key: &str) -> u64 {
    *run.counts
        .get(key)
        .unwrap_or_else(|| panic!("no `{key}` in the gateway's counts: {}", run.stdout))
}

#[test]
#[ignore = "needs a kernel with vcan: run tests/vcan/run-in-qemu.sh"]
fn lockstep_over_vcan_matches_the_emulated_bus_bit_for_bit() {
    let run = run_shoulder(&format!("socketcan:{}", iface()), CYCLES, |_| {});
    assert_bit_for_bit(&run, "vcan");
    for key in [
        "length",
        "crc",
        "unknown",
        "repeated",
        "stale",
        "malformed",
        "lost",
        "foreign",
        "kernel_drops",
        "send_errors",
        "outages",
    ] {
        assert_eq!(count(&run, key), 0, "{key}: {}", run.stdout);
    }
    // two sensor frames per cycle for 8 muscles, all of them accepted
    assert_eq!(count(&run, "accepted"), 2 * CYCLES, "{}", run.stdout);
    assert!(count(&run, "receive_buffer_bytes") > 0);
    println!("vcan lockstep: {}", run.stdout.trim());
}

/// What the injector put on the bus.
#[derive(Debug, Default, Clone, Copy)]
struct Injected {
    corrupted: u64,
    replayed: u64,
    unknown: u64,
    classic: u64,
    extended: u64,
}

const EACH: u64 = 25;

/// Listens on the bus from a second socket and injects, in turn, for every 3rd frame it
/// hears: the same frame again (a replay; sensor frames only, the gateway's inputs), a copy
/// with one bit flipped (corrupted), a frame under an id nobody sends, a classic CAN frame and
/// a CAN FD frame with an extended id; `EACH` of the first three, a few of the last two.
fn inject(iface: &str, finished: &AtomicBool, out: &Mutex<Injected>) {
    let socket = CanFdSocket::open(iface).expect("a second socket on the interface");
    socket
        .set_read_timeout(Duration::from_millis(50))
        .expect("read timeout");
    let mut unknown_tx = Sender::new();
    let mut heard = 0u64;
    let mut n = Injected::default();
    while !finished.load(Ordering::SeqCst)
        && (n.replayed < EACH || n.corrupted < EACH || n.unknown < EACH)
    {
        let Ok(CanAnyFrame::Fd(fd)) = socket.read_frame() else {
            continue;
        };
        let Some(frame) = can_bus::from_kernel(&CanAnyFrame::Fd(fd)) else {
            continue;
        };
        heard += 1;
        // every 3rd frame: 3 and the 4 frames of a cycle are coprime, so the turns meet every
        // kind of frame
        if !heard.is_multiple_of(3) {
            continue;
        }
        let turn = (heard / 3) % 5;
        let sent = match turn {
            0 if frame.id >= SENSOR_ID_BASE && n.replayed < EACH => {
                n.replayed += 1;
                socket.write_frame(&fd)
            }
            1 if n.corrupted < EACH => {
                let mut bad = frame;
                let bit = (heard as usize * 7) % (8 * usize::from(bad.len));
                bad.data[bit / 8] ^= 1 << (bit % 8);
                n.corrupted += 1;
                socket.write_frame(&to_kernel(&bad).expect("a CAN FD frame"))
            }
            2 if n.unknown < EACH => {
                // well formed and sealed, but under an id of no node
                let mut f: Frame = unknown_tx.sync(heard as u32);
                f.id = 0x3a5;
                n.unknown += 1;
                socket.write_frame(&to_kernel(&f).expect("a CAN FD frame"))
            }
            3 if n.classic < 5 => {
                let id = socketcan::StandardId::new(0x123).expect("an 11-bit id");
                let f = socketcan::CanDataFrame::new(id, &[1, 2, 3]).expect("a classic frame");
                n.classic += 1;
                socket.write_frame(&f)
            }
            4 if n.extended < 5 => {
                let id = socketcan::ExtendedId::new(0x0123_4567).expect("a 29-bit id");
                let f = socketcan::CanFdFrame::new(id, &[0; 8]).expect("a CAN FD frame");
                n.extended += 1;
                socket.write_frame(&f)
            }
            _ => Ok(()),
        };
        sent.expect("the injector's send");
    }
    *out.lock().expect("injector counts") = n;
}

#[test]
#[ignore = "needs a kernel with vcan: run tests/vcan/run-in-qemu.sh"]
fn frames_injected_by_a_second_socket_are_rejected_and_counted() {
    let iface = iface();
    let injected = Arc::new(Mutex::new(Injected::default()));
    let run = run_shoulder(&format!("socketcan:{iface}"), CYCLES, |finished| {
        inject(&iface, finished, &injected);
    });
    let n = *injected.lock().expect("injector counts");
    println!("injected: {n:?}; gateway: {}", run.stdout.trim());
    assert_eq!(
        (n.replayed, n.corrupted, n.unknown),
        (EACH, EACH, EACH),
        "the injector finished during the run"
    );
    assert_eq!(count(&run, "crc"), n.corrupted, "{}", run.stdout);
    assert_eq!(count(&run, "unknown"), n.unknown, "{}", run.stdout);
    assert_eq!(
        count(&run, "repeated") + count(&run, "stale"),
        n.replayed,
        "{}",
        run.stdout
    );
    assert_eq!(
        count(&run, "foreign"),
        n.classic + n.extended,
        "{}",
        run.stdout
    );
    assert_eq!(count(&run, "length") + count(&run, "malformed"), 0);
    assert_eq!(count(&run, "kernel_drops"), 0);
    assert_eq!(count(&run, "accepted"), 2 * CYCLES, "{}", run.stdout);
    // and nothing injected reached the robot: the run is the emulated one, bit for bit
    assert_bit_for_bit(&run, "with injected frames");
}

fn ip_link(iface: &str, state: &str) {
    let status = Command::new("ip")
        .args(["link", "set", iface, state])
        .status()
        .expect("`ip` runs");
    assert!(status.success(), "ip link set {iface} {state}: {status}");
}

#[test]
#[ignore = "needs a kernel with vcan: run tests/vcan/run-in-qemu.sh"]
fn the_interface_taken_down_and_up_mid_run_is_survived() {
    let iface = iface();
    let down_at = CYCLES / 3;
    let run = run_shoulder(&format!("socketcan:{iface}"), CYCLES, |finished| {
        // watch the SYNCs; take the interface down at cycle `down_at` for 3 silence timeouts
        let socket = CanFdSocket::open(&iface).expect("a watching socket");
        socket
            .set_read_timeout(Duration::from_millis(50))
            .expect("read timeout");
        let mut rx = can_codec::Receiver::new();
        while !finished.load(Ordering::SeqCst) {
            let Ok(CanAnyFrame::Fd(fd)) = socket.read_frame() else {
                continue;
            };
            let Some(f) = can_bus::from_kernel(&CanAnyFrame::Fd(fd)) else {
                continue;
            };
            if let Ok(can_codec::Message::Sync { cycle }) = rx.accept(&f, None)
                && u64::from(cycle) >= down_at
            {
                ip_link(&iface, "down");
                std::thread::sleep(Duration::from_millis(1500));
                ip_link(&iface, "up");
                break;
            }
        }
    });
    println!(
        "down/up: {}\ngateway stderr:\n{}",
        run.stdout.trim(),
        run.stderr.trim()
    );
    assert!(count(&run, "outages") >= 1, "{}", run.stdout);
    // whatever the gateway was sending when the interface went down failed: a SYNC (then
    // repeated every silence timeout) or a command frame (then retried)
    assert!(
        count(&run, "send_errors") + count(&run, "receive_errors") >= 1,
        "{}",
        run.stdout
    );
    assert!(
        run.stderr.contains("CAN bus lost at cycle") && run.stderr.contains("commanding stopped"),
        "the gateway reports the outage: {}",
        run.stderr
    );
    assert!(
        run.stderr.contains("CAN bus back at cycle") && run.stderr.contains("commanding resumed"),
        "the gateway reports the bus's return: {}",
        run.stderr
    );
    assert_eq!(count(&run, "kernel_drops"), 0);
    // lockstep waits the outage out: every cycle runs. A frame the kernel accepted just before
    // the interface went down can still be dropped with it (taking an interface down drops
    // what is in flight); when that frame is the command frame of the cycle in flight, the
    // plant misses that one step and the run goes on one step behind (the protocol has no
    // acknowledgement of applied commands yet: ARCHITECTURE.md). So: identical up to the
    // outage, at most one step lost, the arm still where the trajectory takes it.
    let reference = reference();
    let lost = reference.trace.len() - run.trace.len();
    println!(
        "down/up: the sim stepped {} times of {CYCLES}",
        run.trace.len()
    );
    assert!(lost <= 1, "{lost} steps lost in one outage");
    let outage_start = usize::try_from(down_at).unwrap().saturating_sub(2);
    for k in 0..outage_start {
        assert_eq!(
            run.trace[k].map(f64::to_bits),
            reference.trace[k].map(f64::to_bits),
            "cycle {k}, before the outage"
        );
    }
    if lost == 0 {
        assert_bit_for_bit(&run, "with the interface down and up");
    } else {
        let (a, b) = (run.trace.last().unwrap(), reference.trace.last().unwrap());
        let gap: f64 = (0..5).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max);
        assert!(
            gap < 0.01,
            "one step behind, the arm is {gap} from the emulated run's pose"
        );
    }
}

#[test]
#[ignore = "needs a kernel with vcan: run tests/vcan/run-in-qemu.sh"]
fn a_full_receive_queue_is_counted_not_silent() {
    let iface = iface();
    let mut reader = SocketCanBus::open(&iface).expect("the reader");
    let mut writer = SocketCanBus::open(&iface).expect("the writer");
    let sent = 4 * can_bus::RECEIVE_BUFFER_FRAMES as u64;
    let mut tx = Sender::new();
    for k in 0..sent {
        writer.send(&tx.sync(k as u32)).expect("a send on vcan");
    }
    let mut received = 0u64;
    while reader.receive().expect("a read").is_some() {
        received += 1;
    }
    // the kernel stamps its drop count on each frame it queues: the frames queued before the
    // overflow say nothing of it, the next frame after it does
    assert_eq!(reader.stats().kernel_drops, 0, "{:?}", reader.stats());
    writer.send(&tx.sync(0)).expect("a send on vcan");
    let sent = sent + 1;
    while reader.receive().expect("a read").is_some() {
        received += 1;
    }
    let stats = reader.stats();
    println!(
        "receive queue: {received} of {sent} frames held, {} dropped by the kernel, buffer {} bytes",
        stats.kernel_drops, stats.receive_buffer_bytes
    );
    assert!(stats.kernel_drops > 0, "the queue overflowed: {stats:?}");
    assert_eq!(received + stats.kernel_drops, sent, "{stats:?}");
    assert!(
        received >= can_bus::RECEIVE_BUFFER_FRAMES as u64,
        "the queue holds what it is sized for: {received} frames"
    );
}

/// How many forged COMMANDs (and as many forged SYNCs) the forger sends.
const FORGED_EACH: u64 = 40;

/// The forger's counts, as it prints them (`forged: commands=N syncs=M`).
fn forged_counts(stdout: &str) -> Option<(u64, u64)> {
    let line = stdout.lines().find_map(|l| l.strip_prefix("forged: "))?;
    let mut it = line
        .split(' ')
        .filter_map(|kv| kv.split_once('=').and_then(|(_, v)| v.parse().ok()));
    Some((it.next()?, it.next()?))
}

/// Another user's process on the bus (uid 65534, which a raw CAN socket needs no right for),
/// without the run's key: after each SYNC it hears, a COMMAND of that cycle with the next
/// alive counter and the supply voltage on every muscle, and a SYNC two cycles ahead (inside
/// the window a receiver takes), each sealed with the public key and a valid CRC. Nothing of
/// it may reach the robot: the run is the emulated one, bit for bit; every forged frame the
/// gateway hears fails its MAC, is counted, and is said as forged.
#[test]
#[ignore = "needs a kernel with vcan: run tests/vcan/run-in-qemu.sh"]
fn forged_syncs_and_commands_from_another_user_move_nothing_and_are_said() {
    let iface = iface();
    let sys = System::new("vkey").keyed();
    let forger_out = Arc::new(Mutex::new(String::new()));
    let run = run_shoulder_on(sys, &format!("socketcan:{iface}"), CYCLES, |finished| {
        use std::os::unix::process::CommandExt as _;
        let mut child = Command::new(std::env::current_exe().expect("the test binary"))
            .args(["--ignored", "--exact", "forger", "--nocapture"])
            .env("ANTHROB_FORGE_IFACE", &iface)
            .uid(65534)
            .gid(65534)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("the forger starts as another user");
        while !finished.load(Ordering::SeqCst) {
            if child.try_wait().ok().flatten().is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = child.kill();
        let out = child.wait_with_output().expect("the forger's output");
        *forger_out.lock().expect("forger output") = String::from_utf8_lossy(&out.stdout).into();
    });
    let said = forger_out.lock().expect("forger output").clone();
    let (commands, syncs) =
        forged_counts(&said).unwrap_or_else(|| panic!("the forger said no counts:\n{said}"));
    println!(
        "forged as uid 65534: {commands} COMMANDs, {syncs} SYNCs; gateway: {}",
        run.stdout.trim()
    );
    assert_eq!((commands, syncs), (FORGED_EACH, FORGED_EACH), "{said}");
    assert_eq!(count(&run, "mac"), commands + syncs, "{}", run.stdout);
    assert_eq!(count(&run, "accepted"), 2 * CYCLES, "{}", run.stdout);
    let said_forged = format!("{}{}", run.stdout, run.stderr);
    assert!(
        said_forged.contains("forged"),
        "the gateway says the forgeries:\n{said_forged}"
    );
    assert_bit_for_bit(&run, "with forged SYNCs and COMMANDs");
}

/// The forger's process (started by the test above as another user; on its own it does
/// nothing).
#[test]
#[ignore = "the forger of the test above, run by it as another user"]
fn forger() {
    let Ok(iface) = std::env::var("ANTHROB_FORGE_IFACE") else {
        return;
    };
    let socket = CanFdSocket::open(&iface).expect("a socket on the interface, as any user");
    socket
        .set_read_timeout(Duration::from_millis(50))
        .expect("read timeout");
    // the public key: all a forger without the run's key has
    let mut tx = Sender::new();
    let (mut commands, mut syncs) = (0u64, 0u64);
    let mut heard = 0u64;
    while commands < FORGED_EACH || syncs < FORGED_EACH {
        let Ok(CanAnyFrame::Fd(fd)) = socket.read_frame() else {
            continue;
        };
        let Some(frame) = can_bus::from_kernel(&CanAnyFrame::Fd(fd)) else {
            continue;
        };
        if frame.id != SYNC_ID {
            continue;
        }
        heard += 1;
        // from the 50th cycle on, every other SYNC: the run is well under way
        if heard < 50 || !heard.is_multiple_of(2) {
            continue;
        }
        let Some((cycle, alive)) = frame.header() else {
            continue;
        };
        let mut command = tx
            .command(cycle, &[Some(24.0); 8])
            .expect("a command frame");
        if let Some(resealed) = command.forged(cycle, alive.wrapping_add(1)) {
            command = resealed;
        }
        assert_eq!(command.id, COMMAND_ID);
        socket
            .write_frame(&to_kernel(&command).expect("a CAN FD frame"))
            .expect("the forged command");
        commands += 1;
        let ahead = tx.sync(cycle.wrapping_add(2));
        socket
            .write_frame(&to_kernel(&ahead).expect("a CAN FD frame"))
            .expect("the forged SYNC");
        syncs += 1;
    }
    println!("forged: commands={commands} syncs={syncs}");
}
