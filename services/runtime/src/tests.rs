use super::*;
use shared_types::{JOINT_STATE, MAX_MUSCLES, MUSCLE_SENSORS, MuscleSensor, MuscleSensors};

fn prefix(tag: &str) -> String {
    format!("t{}{tag}", std::process::id())
}

fn leftovers(prefix: &str) -> Vec<String> {
    let mut out = Vec::new();
    for dir in ["/dev/shm".into(), crate::user::iceoryx2_root()] {
        if let Ok(entries) = std::fs::read_dir(&dir) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                // iceoryx2 keeps one management file per prefix by design; anything else is stale
                if name.contains(&format!("anthrob_{prefix}_")) && !name.ends_with(".global_mgmt") {
                    out.push(format!("{}/{name}", dir.display()));
                }
            }
        }
    }
    out
}

#[test]
fn stats_quantiles_by_bin() {
    let mut s = LoopStats::new();
    assert_eq!(s.quantile_ns(0.5), 0);
    for us in 1..=100u64 {
        s.record(us * 1_000 - 500);
    }
    s.record(50_000_000); // one 50 ms stall, beyond the histogram
    assert_eq!(s.count(), 101);
    assert_eq!(s.quantile_ns(0.5), 51_000);
    assert_eq!(s.quantile_ns(0.99), 100_000);
    assert_eq!(s.quantile_ns(1.0), 50_000_000);
    assert_eq!(s.max_ns(), 50_000_000);
}

/// An absolute-deadline sleep never wakes before its deadline, and a late loop skips deadlines
/// instead of bursting through them.
#[test]
fn deadlines_are_absolute() {
    let mut d = Deadlines::new(Duration::from_millis(1));
    let start = monotonic_ns();
    for k in 1..=50u64 {
        d.wait();
        assert!(
            monotonic_ns() >= start + k * 1_000_000 - 1_000_000,
            "woke early at period {k}"
        );
    }
    // a 5 ms stall: the next wait returns at once and counts the skipped deadlines
    std::thread::sleep(Duration::from_millis(5));
    let before = d.misses();
    d.wait();
    assert!(d.misses() > before);
}

#[test]
fn publishers_and_subscribers_meet_over_shared_memory_with_the_system_limits() {
    let p = prefix("ps");
    {
        let a = Runtime::new("gateway", &p).unwrap();
        let publisher = a.publisher(MUSCLE_SENSORS).unwrap();
        // more subscribers than iceoryx2's default of 8, each on its own node
        let nodes: Vec<Runtime> = (0..12)
            .map(|i| Runtime::new(&format!("muscle-node-{i}"), &p).unwrap())
            .collect();
        let subs: Vec<_> = nodes
            .iter()
            .map(|n| n.subscriber(MUSCLE_SENSORS).unwrap())
            .collect();
        let mut msg = MuscleSensors {
            cycle: 42,
            muscle_count: 11,
            has_elbow: true,
            elbow_rad: 0.2,
            muscles: [MuscleSensor::default(); MAX_MUSCLES],
        };
        msg.muscles[3].force_n = 12.5;
        publisher.send_copy(msg).unwrap();
        for s in &subs {
            let got = s.receive().unwrap().expect("a sample");
            assert_eq!(*got, msg);
        }
    }
    assert!(leftovers(&p).is_empty(), "left behind: {:?}", leftovers(&p));
    remove_management_file(&p);
}

/// The test's own management file, once no node of its prefix is left.
fn remove_management_file(prefix: &str) {
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(&format!("anthrob_{prefix}_")) && name.ends_with(".global_mgmt") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

#[test]
fn bad_names_and_patterns_are_errors() {
    assert!(matches!(
        Runtime::new("x", "bad/prefix"),
        Err(RuntimeError::Prefix(_))
    ));
    assert!(matches!(
        Runtime::new("x", ""),
        Err(RuntimeError::Prefix(_))
    ));
    let r = Runtime::new("x", &prefix("pat")).unwrap();
    // the typed constants make a port of the wrong pattern or type not compile; underneath,
    // a spec of another pattern is refused
    assert!(matches!(
        r.event(MUSCLE_SENSORS.spec()),
        Err(RuntimeError::Pattern(..))
    ));
    assert!(matches!(
        r.pub_sub::<u64>(&shared_types::WAKE_GATEWAY.spec),
        Err(RuntimeError::Pattern(..))
    ));
    // the same service with another payload type (another build of the messages) is
    // refused, not misread
    let held = r.publisher(JOINT_STATE).unwrap();
    assert!(r.pub_sub::<u64>(JOINT_STATE.spec()).is_err());
    drop(held);
    drop(r);
    remove_management_file(&prefix("pat"));
}

#[test]
fn many_processes_can_wake_each_other() {
    let p = prefix("wake");
    {
        let nodes: Vec<Runtime> = (0..20)
            .map(|i| Runtime::new(&format!("n{i}"), &p).unwrap())
            .collect();
        // 16 muscle-node-like listeners, all woken by one ring
        let inboxes: Vec<Inbox> = nodes[4..]
            .iter()
            .map(|n| Inbox::open(n, shared_types::WAKE_MUSCLES).unwrap())
            .collect();
        let bell = Doorbell::open(&nodes[0], shared_types::WAKE_MUSCLES).unwrap();
        bell.ring();
        for inbox in &inboxes {
            assert!(
                inbox.wait(Duration::from_secs(5)),
                "every listener is woken"
            );
            assert!(!inbox.wait(Duration::ZERO), "one ring wakes once");
        }
        // a ring of another service wakes none of them
        Doorbell::open(&nodes[1], shared_types::WAKE_GATEWAY)
            .unwrap()
            .ring();
        assert!(!inboxes[0].wait(Duration::from_millis(20)));
    }
    remove_management_file(&p);
}

#[test]
fn requests_reach_the_server_and_answers_come_back() {
    use shared_types::{Command, ControlRequest, ControlResponse, SafetyState, text_field};
    let p = prefix("rr");
    {
        let a = Runtime::new("server", &p).unwrap();
        let b = Runtime::new("client", &p).unwrap();
        let server = a.server(shared_types::SUPERVISOR_CONTROL).unwrap();
        let client = b.client(shared_types::SUPERVISOR_CONTROL).unwrap();
        let pending = client
            .send_copy(ControlRequest::new(Command::SafeStop, None))
            .unwrap();
        let mut served = false;
        for _ in 0..100 {
            if let Some(active) = server.receive().unwrap() {
                assert_eq!(active.payload().command(), Ok(Command::SafeStop));
                active
                    .send_copy(ControlResponse {
                        accepted: true,
                        safety_state: SafetyState::SafeStop.code(),
                        text: text_field("safe stop"),
                    })
                    .unwrap();
                served = true;
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        assert!(served, "the request arrived");
        let mut answer = None;
        for _ in 0..100 {
            if let Some(r) = pending.receive().unwrap() {
                answer = Some(*r.payload());
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let answer = answer.expect("an answer");
        assert!(answer.accepted);
        assert_eq!(shared_types::field_text(&answer.text), "safe stop");
    }
    remove_management_file(&p);
}

/// Shared memory, sockets and files of a system are created for their owner only.
#[test]
fn resources_are_owner_only() {
    use std::os::unix::fs::PermissionsExt as _;
    let p = prefix("perm");
    let rt = Runtime::new("perm", &p).expect("runtime");
    let publisher = rt.publisher(MUSCLE_SENSORS).expect("publisher");
    let bell = Doorbell::open(&rt, shared_types::WAKE_SIM).expect("doorbell");
    let mut files = Vec::new();
    for dir in ["/dev/shm".into(), crate::user::iceoryx2_root()] {
        for entry in walk(&dir) {
            if entry.to_string_lossy().contains(&format!("anthrob_{p}_")) {
                files.push(entry);
            }
        }
    }
    assert!(files.len() >= 3, "the system's files: {files:?}");
    for f in &files {
        let mode = std::fs::symlink_metadata(f)
            .expect("stat")
            .permissions()
            .mode();
        assert_eq!(
            mode & 0o077,
            0,
            "{} has mode {:o}",
            f.display(),
            mode & 0o777
        );
    }
    drop((publisher, bell, rt));
    remove_management_file_if_alone(&p);
}

/// Every file below `dir` (and `dir`'s entries themselves).
fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let path = e.path();
            if path.is_dir() {
                out.extend(walk(&path));
            }
            out.push(path);
        }
    }
    out
}

/// The precise wait sees a ring that came before it and one from another node in another
/// thread, consumes each once, and times out when nobody rings.
#[test]
fn a_precise_wait_is_woken_by_a_ring_and_times_out_without_one() {
    let p = prefix("precise");
    {
        let listener = Runtime::new("listener", &p).unwrap();
        let inbox = Inbox::open(&listener, shared_types::WAKE_GATEWAY).unwrap();
        // the ringer is another node in another thread (a doorbell stays in its thread)
        let (ring, rung) = std::sync::mpsc::channel::<()>();
        let (done, finished) = std::sync::mpsc::channel::<()>();
        let q = p.clone();
        let ringer = std::thread::spawn(move || {
            let rt = Runtime::new("ringer", &q).unwrap();
            let bell = Doorbell::open(&rt, shared_types::WAKE_GATEWAY).unwrap();
            while rung.recv().is_ok() {
                bell.ring();
                let _ = done.send(());
            }
        });
        ring.send(()).unwrap();
        finished.recv().unwrap();
        assert!(
            inbox.wait_precise(Duration::from_secs(5)),
            "a ring before the wait"
        );
        assert!(!inbox.wait_precise(Duration::ZERO), "one ring wakes once");
        assert!(!inbox.wait_precise(Duration::from_millis(2)), "nobody rang");
        ring.send(()).unwrap();
        assert!(
            inbox.wait_precise(Duration::from_secs(5)),
            "a ring from the other thread, before or during the wait"
        );
        drop(ring);
        ringer.join().unwrap();
    }
    remove_management_file(&p);
}

/// A timeout below the socket's microsecond resolution still times out (iceoryx2 would block
/// without end on it): the wait returns without any notification.
#[test]
fn an_inbox_wait_shorter_than_a_microsecond_returns() {
    let p = prefix("inbox");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let rt = Runtime::new("inbox", &p).expect("runtime");
        let inbox = Inbox::open(&rt, shared_types::WAKE_SIM).expect("inbox");
        let woken = inbox.wait(Duration::from_nanos(300));
        drop((inbox, rt));
        remove_management_file_if_alone(&p);
        let _ = tx.send(woken);
    });
    let woken = rx
        .recv_timeout(Duration::from_secs(10))
        .expect("the wait returned instead of blocking");
    assert!(!woken, "nobody rang");
}

/// The cycle latch of a test system, removed when dropped.
struct TestLatch(String);

impl Drop for TestLatch {
    fn drop(&mut self) {
        CycleLatch::remove(&self.0);
    }
}

/// The gateway's wait to a deadline: false only once the deadline has passed with a command
/// missing, true as soon as the last one is in (set from another thread while it waits).
#[test]
fn the_latch_waits_for_commands_until_the_deadline() {
    let p = prefix("latchuntil");
    let _cleanup = TestLatch(p.clone());
    let gateway = CycleLatch::open(&p).unwrap();
    gateway.open_commands(3);
    gateway.command_in(3, 0, 2);
    let deadline = crate::monotonic_ns() + 2_000_000;
    assert!(!gateway.wait_commands_until(3, 2, deadline));
    assert!(crate::monotonic_ns() >= deadline, "not before the deadline");
    assert!(!gateway.wait_commands_until(3, 2, 0), "a deadline passed");
    let node_prefix = p.clone();
    let late = std::thread::spawn(move || {
        let node = CycleLatch::open(&node_prefix).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        node.command_in(3, 1, 2);
    });
    let far = crate::monotonic_ns() + 60_000_000_000;
    assert!(gateway.wait_commands_until(3, 2, far));
    late.join().unwrap();
}

/// The commands word: the set of one cycle completes only with every node's bit, a command
/// of another cycle (or the same node again) changes nothing, and a new cycle starts empty.
#[test]
fn the_latch_collects_one_cycles_commands() {
    let p = prefix("latchcmd");
    let _cleanup = TestLatch(p.clone());
    let gateway = CycleLatch::open(&p).unwrap();
    let node = CycleLatch::open(&p).unwrap();
    gateway.open_commands(7);
    node.command_in(7, 0, 3);
    node.command_in(7, 0, 3);
    node.command_in(6, 1, 3);
    node.command_in(7, 5, 3); // no such node of 3: ignored
    assert!(!gateway.commands_in(7, 3));
    node.command_in(7, 1, 3);
    assert!(!gateway.commands_in(7, 3));
    assert_eq!(gateway.commands_of(7), 0b011, "which are in");
    assert_eq!(gateway.commands_of(6), 0, "none of a cycle not collected");
    assert!(!gateway.wait_commands(7, 3, Duration::from_millis(2)));
    node.command_in(7, 2, 3);
    assert!(gateway.commands_in(7, 3));
    assert!(gateway.wait_commands(7, 3, Duration::from_secs(5)));
    assert!(!gateway.commands_in(8, 3), "another cycle's set");
    gateway.open_commands(8);
    assert!(!gateway.commands_in(8, 3), "a new cycle starts empty");
    // 16 bits of the cycle: 65536 cycles later is the same tag, and the set is per tag
    node.command_in(8 + 65536, 0, 1);
    assert!(gateway.commands_in(8, 1));
}

/// Waits across mappings and threads: a node's wait ends with the gateway's ring and times
/// out without one; the gateway's wait ends when the last command comes in, not before.
#[test]
fn the_latch_wakes_across_mappings() {
    let p = prefix("latchwake");
    let _cleanup = TestLatch(p.clone());
    let gateway = CycleLatch::open(&p).unwrap();
    let node = CycleLatch::open(&p).unwrap();
    let mut seen = node.muscles_generation();
    assert_eq!(
        node.wait_muscles(&mut seen, Duration::from_millis(2)),
        0,
        "nobody rang"
    );
    gateway.ring_muscles();
    assert_eq!(
        node.wait_muscles(&mut seen, Duration::ZERO),
        1,
        "a ring before the wait"
    );
    assert_eq!(
        node.wait_muscles(&mut seen, Duration::from_millis(1)),
        0,
        "one ring, one wake"
    );
    // rings the node slept through are counted: that many publications to receive
    gateway.ring_muscles();
    gateway.ring_muscles();
    gateway.ring_muscles();
    assert_eq!(node.wait_muscles(&mut seen, Duration::ZERO), 3);

    // three nodes, each its own mapping in its own thread, wait for one ring and answer
    gateway.open_commands(1);
    let (ready, readied) = std::sync::mpsc::channel::<()>();
    let nodes: Vec<_> = (0..3)
        .map(|i| {
            let (q, ready) = (p.clone(), ready.clone());
            std::thread::spawn(move || {
                let latch = CycleLatch::open(&q).unwrap();
                let mut seen = latch.muscles_generation();
                ready.send(()).unwrap();
                // a ring that woke only one of them would leave the others here for 30 s
                let woken = latch.wait_muscles(&mut seen, Duration::from_secs(30));
                latch.command_in(1, i, 3);
                woken == 1
            })
        })
        .collect();
    for _ in 0..3 {
        readied.recv().unwrap();
    }
    gateway.ring_muscles();
    let started = std::time::Instant::now();
    let mut all = false;
    while !all && started.elapsed() < Duration::from_secs(10) {
        all = gateway.wait_commands(1, 3, Duration::from_secs(1));
    }
    assert!(all, "all three commands of cycle 1 within 10 s of one ring");
    for n in nodes {
        assert!(n.join().unwrap(), "each node was woken by the ring");
    }
}

/// The controller's ring is for nodes that said they wait for references: none said so, no
/// ring; one said so, one ring (and the wish is used up).
#[test]
fn the_latch_rings_for_references_only_when_wanted() {
    let p = prefix("latchrefs");
    let _cleanup = TestLatch(p.clone());
    let controller = CycleLatch::open(&p).unwrap();
    let node = CycleLatch::open(&p).unwrap();
    let mut seen = node.muscles_generation();
    assert!(!controller.ring_muscles_if_wanted());
    assert_eq!(
        node.wait_muscles(&mut seen, Duration::ZERO),
        0,
        "no ring without a wish"
    );
    node.want_references();
    node.want_references();
    assert!(controller.ring_muscles_if_wanted());
    assert_eq!(
        node.wait_muscles(&mut seen, Duration::ZERO),
        1,
        "the wish's ring"
    );
    assert!(!controller.ring_muscles_if_wanted(), "a wish rings once");
}

/// A file of the latch's name that is not a latch is refused with its name, as are a short
/// one and an invalid prefix; after `remove` the next open starts from zero.
#[test]
fn the_latch_refuses_what_is_not_one() {
    let p = prefix("latchbad");
    let _cleanup = TestLatch(p.clone());
    let path = format!("/dev/shm/anthrob_{p}_cycle_latch");
    let private = |path: &str| {
        std::fs::set_permissions(path, std::os::unix::fs::PermissionsExt::from_mode(0o600))
            .unwrap();
    };
    std::fs::write(&path, vec![0xa5u8; 4096]).unwrap();
    private(&path);
    let e = CycleLatch::open(&p).unwrap_err();
    assert!(matches!(e, LatchError::Foreign(_)), "{e}");
    assert!(e.to_string().contains("cycle_latch"), "{e}");
    std::fs::write(&path, [0u8; 8]).unwrap();
    assert!(matches!(
        CycleLatch::open(&p).unwrap_err(),
        LatchError::Foreign(_)
    ));
    assert!(CycleLatch::remove(&p));
    assert!(!CycleLatch::remove(&p), "nothing left to remove");
    let fresh = CycleLatch::open(&p).unwrap();
    assert_eq!(fresh.muscles_generation(), 0);
    assert_eq!(fresh.status_generation(), 0);
    fresh.ring_muscles();
    assert_eq!(fresh.muscles_generation(), 1);
    // the supervisor's status count, seen through another mapping
    let other = CycleLatch::open(&p).unwrap();
    fresh.status_published();
    fresh.status_published();
    assert_eq!(other.status_generation(), 2);
    assert_eq!(other.muscles_generation(), 1, "the words are separate");
    assert!(matches!(
        CycleLatch::open("no/slash").unwrap_err(),
        LatchError::Prefix(_)
    ));
}

/// Under a supervisor the latch is the supervisor's: made exclusively and marked, attached to
/// only when it is there, the user's own, private and marked; its removal or replacement is
/// seen by the one that made it.
#[test]
fn a_supervised_process_attaches_only_to_the_supervisors_latch() {
    use std::os::unix::fs::PermissionsExt as _;
    let p = prefix("latchsup");
    let _cleanup = TestLatch(p.clone());
    assert!(matches!(
        CycleLatch::attach(&p).unwrap_err(),
        LatchError::Missing(_)
    ));
    let path = format!("/dev/shm/anthrob_{p}_cycle_latch");
    // a page of zeros, the user's own and private: not one the supervisor made
    std::fs::write(&path, vec![0u8; 4096]).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    assert!(matches!(
        CycleLatch::attach(&p).unwrap_err(),
        LatchError::Foreign(_)
    ));
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666)).unwrap();
    let e = CycleLatch::attach(&p).unwrap_err();
    assert!(matches!(e, LatchError::Exposed { .. }), "{e}");
    assert!(matches!(
        CycleLatch::create(&p).unwrap_err(),
        LatchError::Exists(_)
    ));
    // another user's
    if nix::unistd::geteuid().is_root() {
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        nix::unistd::chown(path.as_str(), Some(nix::unistd::Uid::from_raw(65534)), None).unwrap();
        let e = CycleLatch::attach(&p).unwrap_err();
        assert!(matches!(e, LatchError::Owner { uid: 65534, .. }), "{e}");
        // made first by another user: refused naming them, not taken for a system starting
        let e = CycleLatch::create(&p).unwrap_err();
        assert!(matches!(e, LatchError::Owner { uid: 65534, .. }), "{e}");
        assert!(e.to_string().contains("nobody (uid 65534)"), "{e}");
    }
    assert!(CycleLatch::remove(&p));
    let supervisor = CycleLatch::create(&p).unwrap();
    let node = CycleLatch::attach(&p).unwrap();
    supervisor.status_published();
    assert_eq!(node.status_generation(), 1);
    assert!(supervisor.still_there());
    // removed, then another of its name: neither is the system's
    assert!(CycleLatch::remove(&p));
    assert!(!supervisor.still_there());
    let _other = CycleLatch::open(&p).unwrap();
    assert!(
        !supervisor.still_there(),
        "another file of the name is not it"
    );
}

/// What a process says reaches the `log` topic (a recorder's) with its name, level and time.
#[test]
fn a_shells_log_lines_are_published_with_name_level_and_time() {
    let p = prefix("log");
    let shell = Shell::start("observer", &p).unwrap();
    let watcher = Runtime::new("tool-log-test", &p).unwrap();
    let lines = watcher.subscriber(shared_types::LOG).unwrap();
    let before = monotonic_ns();
    shell.say(&cores::Log {
        level: cores::Level::Warn,
        text: "motion capture lost: ü".repeat(20),
    });
    let l = lines.receive().unwrap().expect("the line");
    assert_eq!(l.name(), "observer");
    assert_eq!(l.level(), Ok(cores::Level::Warn));
    assert!(
        l.text().starts_with("motion capture lost: ü"),
        "{}",
        l.text()
    );
    assert!(l.text().len() <= 159, "cut on a character boundary");
    assert!(l.time_ns >= before && l.time_ns <= monotonic_ns());
    drop(l);
    drop(shell);
    drop(lines);
    drop(watcher);
    assert!(leftovers(&p).is_empty(), "{:?}", leftovers(&p));
}

#[test]
fn an_unfinished_service_is_abandoned_only_when_nobody_can_be_creating_it() {
    use std::time::Duration;
    let young = Duration::from_millis(10);
    let old = Duration::from_secs(5);
    // owner read-write: unfinished; owner read-only: set up
    assert!(crate::abandoned_service(0o100_600, young, false));
    assert!(
        !crate::abandoned_service(0o100_600, young, true),
        "a live node may be creating it"
    );
    assert!(crate::abandoned_service(0o100_600, old, true));
    assert!(
        !crate::abandoned_service(0o100_400, old, false),
        "a finished service stays"
    );
    assert!(!crate::abandoned_service(0o100_644, old, false));
}

/// The modes of the management files of `prefix` (one, when iceoryx2 took the one made for
/// it).
fn management_modes(prefix: &str) -> Vec<u32> {
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    name.starts_with(&format!("anthrob_{prefix}_"))
                        && name.ends_with(".global_mgmt")
                })
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.permissions().mode() & 0o777)
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn the_management_segment_is_the_owners_only_from_its_first_moment() {
    // iceoryx2 alone makes it for everyone (what this module no longer lets it do)
    let theirs = prefix("mg0");
    let config = system_config(&theirs).unwrap();
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .unwrap();
    assert_eq!(management_modes(&theirs), [0o666], "iceoryx2 changed");
    drop(node);
    remove_management_file(&theirs);
    // made here first: the owner's only, and iceoryx2 takes it as its own
    let ours = prefix("mg1");
    make_management_segment(&system_config(&ours).unwrap()).unwrap();
    assert_eq!(management_modes(&ours), [0o600]);
    {
        let a = Runtime::new("gateway", &ours).unwrap();
        let b = Runtime::new("observer", &ours).unwrap();
        let publisher = a.publisher(JOINT_STATE).unwrap();
        let subscriber = b.subscriber(JOINT_STATE).unwrap();
        publisher
            .send_copy(shared_types::JointState::default())
            .unwrap();
        assert!(subscriber.receive().unwrap().is_some());
        // iceoryx2 opened the one made for it: no other, none 666 even for a moment
        assert_eq!(management_modes(&ours), [0o600]);
        // made again (every process makes it): opened, unchanged
        make_management_segment(&system_config(&ours).unwrap()).unwrap();
    }
    assert_eq!(management_modes(&ours), [0o600]);
    remove_management_file(&ours);
}

#[test]
fn a_service_made_first_with_other_limits_is_refused_naming_the_limit() {
    let p = prefix("lim");
    let squatter = Runtime::new("tool-squatter", &p).unwrap();
    let status = shared_types::SUPERVISOR_STATUS.spec();
    let control = &shared_types::SUPERVISOR_CONTROL.spec;
    let wake = &shared_types::WAKE_GATEWAY.spec;
    let name = |s: &ServiceSpec| squatter.service_name(s).unwrap();
    // each pattern's service made first with room for one more sender than the spec's
    let held_status = squatter
        .node()
        .service_builder(&name(status))
        .publish_subscribe::<shared_types::SupervisorStatus>()
        .max_publishers(status.max_publishers + 1)
        .max_subscribers(status.max_subscribers)
        .max_nodes(status.max_nodes)
        .subscriber_max_buffer_size(status.recorder_buffer.max(status.buffer))
        .history_size(0)
        .enable_safe_overflow(true)
        .create()
        .unwrap();
    let held_control = squatter
        .node()
        .service_builder(&name(control))
        .request_response::<shared_types::ControlRequest, shared_types::ControlResponse>()
        .max_clients(control.max_publishers + 1)
        .max_servers(control.max_subscribers)
        .max_nodes(control.max_nodes)
        .max_active_requests_per_client(control.buffer)
        .max_response_buffer_size(control.buffer)
        .create()
        .unwrap();
    let held_wake = squatter
        .node()
        .service_builder(&name(wake))
        .event()
        .max_notifiers(wake.max_publishers + 1)
        .max_listeners(wake.max_subscribers)
        .max_nodes(wake.max_nodes)
        .create()
        .unwrap();
    let system = Runtime::new("supervisor", &p).unwrap();
    let refused = |r: Result<(), RuntimeError>, limit: &str, asked: usize| {
        let e = r.expect_err("a service with other limits is not the system's");
        assert!(
            matches!(&e, RuntimeError::Limits { limit: l, found, asked: a, .. }
                if *l == limit && *found == asked + 1 && *a == asked),
            "{e:?}"
        );
        let text = e.to_string();
        assert!(
            text.contains("made by another process") && text.contains(limit),
            "{text}"
        );
    };
    refused(
        system.publisher(shared_types::SUPERVISOR_STATUS).map(drop),
        "max_publishers",
        status.max_publishers,
    );
    refused(
        system.server(shared_types::SUPERVISOR_CONTROL).map(drop),
        "max_clients",
        control.max_publishers,
    );
    refused(
        system.listener(shared_types::WAKE_GATEWAY).map(drop),
        "max_notifiers",
        wake.max_publishers,
    );
    // the same service made as its spec says is the system's
    drop((held_status, held_control, held_wake));
    let status_publisher = squatter.publisher(shared_types::SUPERVISOR_STATUS).unwrap();
    assert!(system.subscriber(shared_types::SUPERVISOR_STATUS).is_ok());
    drop((status_publisher, system, squatter));
    remove_management_file(&p);
}

#[test]
fn the_limits_check_names_the_first_limit_that_differs() {
    let spec = shared_types::SUPERVISOR_STATUS.spec();
    assert!(check_limits(spec, &[("max_publishers", 1, 1), ("max_nodes", 4, 4)]).is_ok());
    let e = check_limits(
        spec,
        &[("max_publishers", 1, 1), ("max_nodes", 8, 4), ("x", 0, 1)],
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "service `{}` exists with max_nodes 8, not the system's 4: made by another process (refused)",
            spec.name
        )
    );
}
