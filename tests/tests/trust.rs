//! The trust boundary against a process of the same user that works through iceoryx2's own
//! API (docs/SAFETY.md): what it publishes in the system's services is not taken as the
//! system's. Run alone: `cargo test -p system-tests --test trust`.

use std::io::Read as _;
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

/// A process of the same user makes the supervisor's status service before the supervisor
/// does, with room for a second publisher (iceoryx2 opens a service whose limits are larger
/// than asked, so the supervisor's start goes on), and for the whole run publishes the
/// supervisor's newest status turned to a safe stop, newer than the real one, every
/// millisecond. Every process takes only the supervisor's own (the transport says who
/// published a sample): the run completes as a clean one does, the refusals are said, and the
/// supervisor names the other publisher on its service.
#[test]
fn statuses_forged_on_a_squatted_status_service_are_refused_and_the_run_completes() {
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
    let statuses = service.subscriber_builder().create().unwrap();
    let mut run = shoulder_run(&prefix, &out, 3000);
    let (mut forged, mut real_seen) = (0u64, 0u64);
    let mut newest: Option<SupervisorStatus> = None;
    let t0 = Instant::now();
    let ended = loop {
        if let Some(status) = run.try_wait().unwrap() {
            break status;
        }
        assert!(t0.elapsed() < Duration::from_mins(2), "the run did not end");
        while let Some(s) = statuses.receive().unwrap() {
            if s.header().publisher_id() != forger.id() {
                real_seen += 1;
                newest = Some(*s);
            }
        }
        if let Some(real) = newest
            && real.safety_state() == Ok(SafetyState::Running)
        {
            let mut fake = real;
            fake.safety_state = SafetyState::SafeStop.code();
            fake.time_ns = real.time_ns + 1;
            forger.send_copy(fake).unwrap();
            forged += 1;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let mut said = String::new();
    run.stdout
        .take()
        .unwrap()
        .read_to_string(&mut said)
        .unwrap();
    run.stderr
        .take()
        .unwrap()
        .read_to_string(&mut said)
        .unwrap();
    assert!(
        real_seen > 50 && forged > 1000,
        "{real_seen} real statuses seen, {forged} forged"
    );
    assert!(ended.success(), "the run did not complete: {said}");
    // a forged safe stop taken holds the muscles at their pretension until the next real
    // status, after which the controller rejoins the trajectory: it never has to
    assert!(
        !said.contains("rejoining the trajectory")
            && !said.contains("safe-stop")
            && !said.contains("safe stop"),
        "the forged safe stops were taken: {said}"
    );
    let refusal = format!(
        "a supervisor status from pid {}, not the supervisor",
        std::process::id()
    );
    // and the supervisor, which lists its service's publishers, says who is beside it
    assert!(
        said.contains(&format!(
            "pid {} publishes on the supervisor's status service",
            std::process::id()
        )),
        "the supervisor did not say: {said}"
    );
    for who in [
        "can-gateway",
        "sim",
        "observer",
        "controller",
        "muscle-node-0",
    ] {
        assert!(
            said.lines()
                .any(|l| l.contains(who) && l.contains(&refusal)),
            "{who} did not say it refused: {said}"
        );
    }
    drop((forger, statuses, service, rt));
    let _ = std::fs::remove_dir_all(&out);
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
