//! The trust boundary against a process of the same user that works through iceoryx2's own
//! API (docs/SAFETY.md): what it publishes in the system's services is not taken as the
//! system's. Run alone: `cargo test -p system-tests --test trust`.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shared_types::{SUPERVISOR_STATUS, SafetyState, SupervisorStatus};
use system_tests::{binary, root};

/// The shoulder's system in real time for `cycles`, its results in `out`, its output piped.
fn shoulder_run(prefix: &str, out: &std::path::Path, cycles: u64) -> std::process::Child {
    Command::new(binary("supervisor"))
        .current_dir(root())
        .args(["--deployment", "deploy/anthrob.toml"])
        .args(["--robot", "deploy/robots/anthrob-shoulder.toml"])
        .args(["--model", "deploy/models/anthrob-shoulder.json"])
        .args(["--mode", "realtime", "--no-table", "--prefix", prefix])
        .arg("--cycles")
        .arg(cycles.to_string())
        .arg("--bin-dir")
        .arg(binary("sim").parent().unwrap())
        .arg("--out")
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Ends a long run by SIGINT (at a run's own end the supervisor lets go of its ports, which
/// some tests must not see), checks that it ended by itself and left nothing, and removes it.
fn interrupt_and_clean(run: std::process::Child, prefix: &str, out: &std::path::Path) {
    let interrupted = Command::new("kill")
        .args(["-INT", &run.id().to_string()])
        .status()
        .unwrap();
    assert!(interrupted.success());
    let ended = run.wait_with_output().unwrap();
    assert!(
        ended.status.code().is_some(),
        "the supervisor did not end by itself on SIGINT: {:?}",
        ended.status
    );
    assert!(
        runtime::leftovers(prefix).is_empty(),
        "left {:?}",
        runtime::leftovers(prefix)
    );
    system_tests::remove_management_file(prefix);
    let _ = std::fs::remove_dir_all(out);
}

/// A process of the same user makes the supervisor's status service before the supervisor
/// does, with room for a second publisher (iceoryx2 opens a service whose limits are larger
/// than asked, so without the check it could publish beside the supervisor): the
/// supervisor's start refuses the service, naming it and the limit, and the run does not go.
#[test]
fn a_status_service_made_first_with_room_for_another_publisher_refuses_the_start_naming_it() {
    let prefix = format!("q{}", std::process::id());
    let out = std::env::temp_dir().join(format!("anthrob-squat-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    // the squatter: its node named as the tools' are (a start's census passes them by)
    let rt = runtime::Runtime::new("tool-squatter", &prefix).unwrap();
    let spec = SUPERVISOR_STATUS.spec();
    let service = rt
        .node()
        .service_builder(&ServiceName::new(&format!("anthrob/{}", spec.name)).unwrap())
        .publish_subscribe::<SupervisorStatus>()
        .max_publishers(2)
        .max_subscribers(spec.max_subscribers)
        .max_nodes(spec.max_nodes)
        .subscriber_max_buffer_size(spec.recorder_buffer.max(spec.buffer))
        .history_size(0)
        .enable_safe_overflow(true)
        .create()
        .expect("the status service made first");
    let forger = service.publisher_builder().create().unwrap();
    let run = shoulder_run(&prefix, &out, 3000);
    let ended = run.wait_with_output().unwrap();
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&ended.stdout),
        String::from_utf8_lossy(&ended.stderr)
    );
    assert!(!ended.status.success(), "the run went on: {said}");
    assert!(
        said.contains(&format!(
            "service `{}` exists with max_publishers 2, not the system's 1: made by another process (refused)",
            spec.name
        )),
        "the refusal does not name the service and its limit: {said}"
    );
    // nothing of the system was left running: the squatter's node is the only one
    let alive: Vec<String> = runtime::clean_dead_nodes(&prefix)
        .unwrap()
        .alive
        .into_iter()
        .map(|n| n.name)
        .collect();
    assert_eq!(alive, vec!["tool-squatter".to_owned()], "{said}");
    drop((forger, service, rt));
    assert!(
        runtime::leftovers(&prefix).is_empty(),
        "a refused start left {:?}",
        runtime::leftovers(&prefix)
    );
    system_tests::remove_management_file(&prefix);
    let _ = std::fs::remove_dir_all(&out);
}

/// While a system runs its supervisor holds the status service's one publisher: a process of
/// the same user that opens the service as the spec says cannot add another, so no forged
/// status reaches the processes. (The run is long and ended by SIGINT once tried: at a run's
/// own end the supervisor lets go of its publisher.)
#[test]
fn a_running_systems_status_service_takes_no_second_publisher() {
    let prefix = format!("f{}", std::process::id());
    let out = std::env::temp_dir().join(format!("anthrob-forge-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let mut run = shoulder_run(&prefix, &out, 600_000);
    let rt = runtime::Runtime::new("tool-forger", &prefix).unwrap();
    let statuses = rt.subscriber(SUPERVISOR_STATUS).unwrap();
    let t0 = Instant::now();
    let mut tries = 0u32;
    while tries < 20 {
        assert!(run.try_wait().unwrap().is_none(), "the run ended");
        assert!(
            t0.elapsed() < Duration::from_mins(2),
            "the system did not run"
        );
        let mut running = false;
        while let Some(s) = statuses.receive().unwrap() {
            running = s.safety_state() == Ok(SafetyState::Running);
        }
        if running {
            let forger = rt.publisher(SUPERVISOR_STATUS);
            assert!(
                matches!(&forger, Err(e) if e.to_string().contains("ExceedsMaxSupportedPublishers")),
                "a second publisher on the status service: {:?}",
                forger.map(|_| ())
            );
            tries += 1;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    drop((statuses, rt));
    interrupt_and_clean(run, &prefix, &out);
}

fn ctl(prefix: &str, args: &[&str]) -> std::process::Output {
    Command::new(binary("anthrob"))
        .current_dir(root())
        .arg("ctl")
        .args(args)
        .args(["--prefix", prefix])
        .output()
        .unwrap()
}

/// A process of the same user holds every client slot of the supervisor's request port (a
/// watcher gone wild, or one that means it): the operator's `anthrob ctl safe-stop` cannot have
/// a slot, and its safe stop goes to the supervisor by signal, which needs none. The system is
/// safe-stopped, and the supervisor says by whom.
#[test]
fn a_safe_stop_is_taken_while_another_process_holds_every_slot_of_the_request_port() {
    let prefix = format!("h{}", std::process::id());
    let out = std::env::temp_dir().join(format!("anthrob-hog-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = shoulder_run(&prefix, &out, 20_000);
    // running: the status says so
    let t0 = Instant::now();
    loop {
        let s = ctl(&prefix, &["status"]);
        if String::from_utf8_lossy(&s.stdout).contains(": running") {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_mins(1),
            "the system did not come up"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let mut hog = Command::new(binary("anthrob-fault"))
        .args(["--prefix", &prefix, "slot-hog", "--for-ms", "15000"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    {
        use std::io::BufRead as _;
        std::io::BufReader::new(hog.stdout.as_mut().unwrap())
            .read_line(&mut first)
            .unwrap();
    }
    assert!(
        first.starts_with("holding 8 client slots of supervisor_control"),
        "{first}"
    );
    // another request has no slot: refused by the port, not by the supervisor
    let resume = ctl(&prefix, &["resume"]);
    assert!(!resume.status.success());
    let stop = ctl(&prefix, &["safe-stop"]);
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&stop.stdout),
        String::from_utf8_lossy(&stop.stderr)
    );
    assert!(stop.status.success(), "{said}");
    assert!(
        said.contains("accepted: safe stop by signal (system safe-stop)"),
        "{said}"
    );
    assert!(
        said.contains("a safe stop sent by signal to the supervisor (pid"),
        "{said}"
    );
    let _ = hog.kill();
    let _ = hog.wait();
    // the slots free again: the run is ended as an operator ends one
    let end = ctl(&prefix, &["stop"]);
    assert!(
        end.status.success(),
        "{}",
        String::from_utf8_lossy(&end.stdout)
    );
    let run = run.wait_with_output().unwrap();
    let log = format!(
        "{}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        log.lines()
            .any(|l| l.contains("a safe stop by signal from pid") && l.ends_with(": taken")),
        "{log}"
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// A process on the emulated bus, without the run's key, answers every SYNC at once with a
/// COMMAND of that cycle (the next alive counter, a valid CRC, 24 V on every muscle) and
/// every 9th cycle sends a SYNC 5 cycles ahead, for 1 s: the drivers take none of it (their
/// MAC does not hold), the true forces stay within their ceiling, and the gateway's alarm
/// brings a safe stop that the supervisor says.
#[test]
fn frames_forged_on_the_bus_without_the_runs_key_move_nothing_and_are_said() {
    use can_bus::CanTransport as _;
    let prefix = format!("b{}", std::process::id());
    let out = std::env::temp_dir().join(format!("anthrob-forged-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let mut run = shoulder_run(&prefix, &out, 600_000);
    let rt = runtime::Runtime::new("tool-bus-forger", &prefix).unwrap();
    let statuses = rt.subscriber(SUPERVISOR_STATUS).unwrap();
    let events = rt.subscriber(shared_types::SUPERVISOR_EVENTS).unwrap();
    let truth = rt.subscriber(shared_types::TRUTH).unwrap();
    let mut bus = can_bus::EmulatedBus::join(&rt, 77).unwrap();
    let t0 = Instant::now();
    let mut state = None;
    while state != Some(SafetyState::Running) {
        assert!(run.try_wait().unwrap().is_none(), "the run ended");
        assert!(
            t0.elapsed() < Duration::from_mins(2),
            "the system did not run"
        );
        while let Some(s) = statuses.receive().unwrap() {
            state = s.safety_state().ok();
        }
        while bus.receive().unwrap().is_some() {}
        std::thread::sleep(Duration::from_millis(5));
    }
    let robot =
        robot_description::Robot::from_file(root().join("deploy/robots/anthrob-shoulder.toml"))
            .unwrap();
    let ceiling = 1.05
        * robot
            .muscles
            .iter()
            .map(|m| m.force_max_n)
            .fold(0.0, f64::max);
    let mut forger = can_codec::Sender::new();
    let (mut forged, mut largest_n, mut safe_stop) = (0u32, 0.0f64, false);
    let mut said = Vec::new();
    let forging = Instant::now();
    while forging.elapsed() < Duration::from_secs(2) {
        while let Some(f) = bus.receive().unwrap() {
            let Some((cycle, _)) = f.header() else {
                continue;
            };
            if f.id != can_codec::SYNC_ID || forging.elapsed() >= Duration::from_secs(1) {
                continue;
            }
            let command = forger.command(cycle, &[Some(24.0); 8]).unwrap();
            bus.send(&command).unwrap();
            forged += 1;
            if cycle % 9 == 0 {
                bus.send(&forger.sync(cycle + 5)).unwrap();
                forged += 1;
            }
        }
        while let Some(t) = truth.receive().unwrap() {
            largest_n = largest_n.max(t.largest_force_n());
        }
        while let Some(s) = statuses.receive().unwrap() {
            safe_stop |= s.safety_state() == Ok(SafetyState::SafeStop);
        }
        while let Some(e) = events.receive().unwrap() {
            said.push(e.words());
        }
        std::thread::sleep(Duration::from_micros(100));
    }
    assert!(forged > 500, "{forged} frames forged");
    assert!(
        largest_n <= ceiling,
        "a true force of {largest_n} N, beyond the ceiling {ceiling} N"
    );
    assert!(safe_stop, "no safe stop: {said:?}");
    assert!(
        said.iter().any(|w| w.contains("frames forged on the bus")),
        "the supervisor did not say it: {said:?}"
    );
    drop((bus, truth, events, statuses, rt));
    interrupt_and_clean(run, &prefix, &out);
}
