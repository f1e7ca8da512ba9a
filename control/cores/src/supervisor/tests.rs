use shared_types::realtime::RealtimeSettings;

use super::*;
use crate::testing::drain;

fn spec(name: &str, restart: bool, completes_run: bool) -> ProcessSpec {
    ProcessSpec {
        name: ProcessName::parse(name).unwrap(),
        args: Vec::new(),
        controller: (name == "controller" || name.starts_with("muscle-node"))
            .then_some(ControllerKind::AdJfmf),
        realtime: RealtimeSettings::default(),
        completes_run,
        restart,
    }
}

fn config() -> SupervisorConfig {
    SupervisorConfig {
        processes: vec![
            spec("sim", false, false),
            spec("controller", true, false),
            spec("muscle-node-0", true, false),
            spec("can-gateway", false, true),
        ],
        policy: RestartPolicy {
            backoff_ns: 20 * MS,
            backoff_max_ns: 1_000 * MS,
            budget: 2,
            system_budget: 3,
            window_ns: 60_000 * MS,
        },
        startup_timeout_ns: 1_000 * MS,
        status_timeout_ns: crate::watch::DEFAULT_STATUS_TIMEOUT_NS,
        stop_timeout_ns: 100 * MS,
        stall_after_ns: 500 * MS,
        restart_up_within_ns: 1_000 * MS,
        status_every_ns: 100 * MS,
        start_on_request: false,
        controller: ControllerKind::AdJfmf,
        cycles: 1000,
    }
}

const NAMES: [&str; 4] = ["sim", "controller", "muscle-node-0", "can-gateway"];

fn beat(name: &str, alarm: Alarm) -> Heartbeat {
    let pid = 100 + NAMES.iter().position(|n| *n == name).unwrap() as u32;
    let mut b = Heartbeat::new(name, pid);
    b.alarm = alarm.code();
    b
}

/// Starts the system: every spawn answered, every process's heartbeat in.
fn running() -> SupervisorCore {
    let mut s = SupervisorCore::new(config(), 0);
    let out = drain(&mut s);
    let spawns: Vec<usize> = out
        .iter()
        .filter_map(|o| match o {
            Output::Spawn(i) => Some(*i),
            _ => None,
        })
        .collect();
    assert_eq!(spawns, [0, 1, 2, 3], "in file order");
    for i in spawns {
        s.handle_spawned(i, 100 + i as u32, 0, MS);
    }
    for n in NAMES {
        s.handle_heartbeat(&beat(n, Alarm::None), 2 * MS);
    }
    assert_eq!(s.safety_state(), SafetyState::Running);
    drain(&mut s);
    s
}

fn texts(out: &[Output]) -> Vec<String> {
    out.iter()
        .filter_map(|o| match o {
            Output::Log(l) => Some(l.text.clone()),
            _ => None,
        })
        .collect()
}

fn signals(out: &[Output]) -> Vec<(usize, Signal)> {
    out.iter()
        .filter_map(|o| match o {
            Output::Signal(i, s) => Some((*i, *s)),
            _ => None,
        })
        .collect()
}

#[test]
fn the_run_starts_when_every_process_is_up_and_the_status_goes_out() {
    let mut s = SupervisorCore::new(config(), 0);
    assert_eq!(s.poll_timeout(), Some(0), "the first status at once");
    s.handle_timeout(0);
    let out = drain(&mut s);
    assert!(out.iter().any(
        |o| matches!(o, Output::Publish(Message::SupervisorStatus(st))
        if st.safety_state() == Ok(SafetyState::Init))
    ));
    assert!(out.contains(&Output::StatusPublished));
    for i in 0..4 {
        s.handle_spawned(i, 100 + i as u32, 0, MS);
    }
    // a heartbeat under a name from another pid is not the process's
    s.handle_heartbeat(&Heartbeat::new("sim", 7), MS);
    for n in NAMES {
        s.handle_heartbeat(&beat(n, Alarm::None), 5 * MS);
    }
    let out = drain(&mut s);
    assert_eq!(
        texts(&out),
        ["state running: all 4 processes up after 5 ms"]
    );
}

#[test]
fn a_dead_process_is_restarted_after_its_backoff_until_its_budget_is_spent() {
    let mut s = running();
    s.handle_exit(2, ExitStatus::Signal(9), 10 * MS);
    assert_eq!(
        texts(&drain(&mut s)),
        ["muscle-node-0 died (SIGKILL): restart 1 in 20 ms"]
    );
    assert_eq!(s.poll_timeout(), Some(30 * MS));
    s.handle_timeout(30 * MS);
    assert!(drain(&mut s).contains(&Output::Spawn(2)));
    s.handle_spawned(2, 202, 1, 31 * MS);
    assert_eq!(
        texts(&drain(&mut s)),
        ["muscle-node-0 restarted (pid 202; stale resources of 1 dead node removed)"]
    );
    s.handle_exit(2, ExitStatus::Code(101), 40 * MS);
    assert!(texts(&drain(&mut s))[0].contains("restart 2 in 40 ms"));
    s.handle_timeout(80 * MS);
    drain(&mut s);
    s.handle_spawned(2, 203, 0, 81 * MS);
    s.handle_exit(2, ExitStatus::Signal(11), 90 * MS);
    let out = drain(&mut s);
    assert!(
        texts(&out)
            .iter()
            .any(|t| t.contains("after 2 restarts within 60 s: restart budget spent")),
        "{:?}",
        texts(&out)
    );
    assert_eq!(s.safety_state(), SafetyState::Fault);
    // the stop: all but the first in reverse order (node 2 is dead already), then the first
    assert_eq!(signals(&out), [(3, Signal::Term), (1, Signal::Term)]);
    s.handle_exit(3, ExitStatus::Code(0), 95 * MS);
    s.handle_exit(1, ExitStatus::Code(0), 96 * MS);
    assert_eq!(signals(&drain(&mut s)), [(0, Signal::Term)]);
    s.handle_exit(0, ExitStatus::Code(0), 97 * MS);
    let out = drain(&mut s);
    assert!(matches!(out.last(), Some(Output::Exit(Exit::Failed(why))) if why.contains("budget")));
    assert!(s.is_finished());
}

#[test]
fn the_gateways_completion_ends_the_run_and_a_process_that_does_not_stop_is_killed() {
    let mut s = running();
    s.handle_exit(3, ExitStatus::Code(0), 10 * MS);
    let out = drain(&mut s);
    assert!(texts(&out).contains(&"state done: the run completed (1000 cycles)".to_owned()));
    assert_eq!(signals(&out), [(2, Signal::Term), (1, Signal::Term)]);
    assert_eq!(s.ending(), Some(&Ending::Completed));
    s.handle_exit(2, ExitStatus::Code(0), 11 * MS);
    assert_eq!(s.poll_timeout(), Some(110 * MS), "the stop timeout");
    s.handle_timeout(110 * MS);
    let out = drain(&mut s);
    assert_eq!(signals(&out), [(1, Signal::Kill)]);
    assert_eq!(
        texts(&out),
        ["controller did not stop within 100 ms: killed"]
    );
    s.handle_exit(1, ExitStatus::Signal(9), 111 * MS);
    drain(&mut s);
    s.handle_exit(0, ExitStatus::Code(0), 112 * MS);
    assert_eq!(drain(&mut s).last(), Some(&Output::Exit(Exit::Done)));
}

#[test]
fn the_gateways_heartbeat_with_its_cycles_run_completes_the_run_before_its_exit() {
    let mut s = running();
    let mut last = beat("can-gateway", Alarm::None);
    last.cycles_run = 999;
    s.handle_heartbeat(&last, 10 * MS);
    assert_eq!(s.safety_state(), SafetyState::Running);
    last.cycles_run = 1000;
    s.handle_heartbeat(&last, 11 * MS);
    assert_eq!(s.safety_state(), SafetyState::Done);
    assert_eq!(s.ending(), Some(&Ending::Completed));
    // the nodes' alarm at the silence of the ended cycle is no news of the run
    s.handle_heartbeat(&beat("muscle-node-0", Alarm::InvalidInputs), 30 * MS);
    assert_eq!(s.safety_state(), SafetyState::Done);
    // another process's count is not the run's
    let mut t = running();
    let mut other = beat("muscle-node-0", Alarm::None);
    other.cycles_run = 5000;
    t.handle_heartbeat(&other, 10 * MS);
    assert_eq!(t.safety_state(), SafetyState::Running);
}

#[test]
fn an_alarm_safe_stops_and_a_resume_is_taken_only_when_nothing_stands_in_its_way() {
    let mut s = running();
    s.handle_heartbeat(&beat("muscle-node-0", Alarm::StaleReferences), 10 * MS);
    assert_eq!(s.safety_state(), SafetyState::SafeStop);
    let resume = ControlRequest::new(Command::Resume, None);
    let r = s.handle_request(&resume, 11 * MS);
    assert!(!r.accepted);
    assert_eq!(r.text(), "cannot resume: muscle-node-0: references stale");
    s.handle_heartbeat(&beat("muscle-node-0", Alarm::None), 12 * MS);
    let r = s.handle_request(&resume, 13 * MS);
    assert!(r.accepted, "{}", r.text());
    assert_eq!(r.safety_state(), Ok(SafetyState::Running));
    // a request whose command is no command is refused with the reason
    let r = s.handle_request(
        &ControlRequest {
            command: 42,
            controller: 0,
        },
        14 * MS,
    );
    assert!(!r.accepted && r.text().contains("unknown command code 42"));
}

/// The supervisor's timers up to `until`, as its loop takes them; what they said.
fn run_until(s: &mut SupervisorCore, until: Nanos) -> Vec<String> {
    let mut said = Vec::new();
    while let Some(t) = s.poll_timeout().filter(|&t| t <= until) {
        s.handle_timeout(t);
        said.extend(texts(&drain(s)));
    }
    said
}

#[test]
fn its_own_silence_safe_stops_and_a_resume_waits_for_the_processes_news() {
    let mut s = running();
    let said = run_until(&mut s, 250 * MS);
    assert!(said.is_empty(), "{said:?}");
    assert_eq!(s.safety_state(), SafetyState::Running);
    // then the supervisor is stopped for 300 ms: its first input after is a resume request
    let back = 550 * MS;
    let resume = ControlRequest::new(Command::Resume, None);
    let r = s.handle_request(&resume, back);
    assert_eq!(s.safety_state(), SafetyState::SafeStop);
    assert!(!r.accepted);
    assert!(
        r.text()
            .contains("its processes' news is awaited for 250 ms more"),
        "{}",
        r.text()
    );
    let out = drain(&mut s);
    let said = texts(&out);
    assert!(
        said.contains(
            &"the supervisor's status was silent for 348 ms (its processes wait 250 ms for it)"
                .to_owned()
        ),
        "{said:?}"
    );
    assert!(
        said.iter()
            .any(|t| t.starts_with("state safe-stop: the supervisor was silent")),
        "{said:?}"
    );
    assert!(
        out.contains(&Output::StatusPublished),
        "the safe stop goes out at once"
    );
    // the news comes: the controller exited while it was silent (it is restarted after its
    // backoff), the others are heard
    s.handle_exit(1, ExitStatus::Code(1), back + MS);
    for n in ["sim", "muscle-node-0", "can-gateway"] {
        s.handle_heartbeat(&beat(n, Alarm::None), back + 100 * MS);
    }
    run_until(&mut s, back + 260 * MS);
    let r = s.handle_request(&resume, back + 260 * MS);
    assert!(!r.accepted, "the controller is not back: {}", r.text());
    assert!(r.text().contains("controller is"), "{}", r.text());
    s.handle_spawned(1, 101, 0, back + 261 * MS);
    s.handle_heartbeat(&beat("controller", Alarm::None), back + 262 * MS);
    let r = s.handle_request(&resume, back + 263 * MS);
    assert!(r.accepted, "{}", r.text());
    assert_eq!(s.safety_state(), SafetyState::Running);
}

#[test]
fn processes_that_take_turns_dying_spend_the_systems_budget() {
    // each process within its own budget of 2, the system's 3 spent by the fourth death
    let mut s = running();
    let mut t = 10 * MS;
    let mut said = Vec::new();
    for (i, pid) in [(1, 201), (2, 202), (1, 203)] {
        for n in ["sim", "can-gateway"] {
            s.handle_heartbeat(&beat(n, Alarm::None), t);
        }
        s.handle_exit(i, ExitStatus::Signal(9), t);
        said.extend(run_until(&mut s, t + 100 * MS));
        s.handle_spawned(i, pid, 0, t + 101 * MS);
        t += 200 * MS;
    }
    assert_eq!(s.safety_state(), SafetyState::Running, "{said:?}");
    s.handle_exit(2, ExitStatus::Signal(9), t);
    let said = texts(&drain(&mut s));
    assert_eq!(s.safety_state(), SafetyState::Fault, "{said:?}");
    assert!(
        said.iter().any(|l| l.contains(
            "muscle-node-0 died (SIGKILL) after 3 restarts of the system's processes within 60 s: the system's restart budget spent"
        )),
        "{said:?}"
    );
}

#[test]
fn a_stalled_process_safe_stops_the_system() {
    let mut s = running();
    // every process but the muscle node beats; its last heartbeat was at 2 ms
    for t in (100..=500).step_by(100) {
        for n in ["sim", "controller", "can-gateway"] {
            s.handle_heartbeat(&beat(n, Alarm::None), t * MS);
        }
        run_until(&mut s, t * MS);
    }
    assert_eq!(s.safety_state(), SafetyState::Running);
    let said = run_until(&mut s, 503 * MS);
    assert!(
        said.contains(&"muscle-node-0 stalled: no heartbeat for 500 ms".to_owned()),
        "{said:?}"
    );
    assert_eq!(s.safety_state(), SafetyState::SafeStop);
    assert!(
        said.contains(&"state safe-stop: muscle-node-0: stalled (no heartbeat)".to_owned()),
        "{said:?}"
    );
    let resume = ControlRequest::new(Command::Resume, None);
    let r = s.handle_request(&resume, 504 * MS);
    assert!(
        !r.accepted && r.text().contains("muscle-node-0 is stalled"),
        "{}",
        r.text()
    );
    // it comes back: the operator may resume
    s.handle_heartbeat(&beat("muscle-node-0", Alarm::None), 505 * MS);
    assert!(s.handle_request(&resume, 506 * MS).accepted);
}

#[test]
fn a_stalled_gateway_is_a_fault() {
    let mut s = running();
    for t in (100..=500).step_by(100) {
        for n in ["sim", "controller", "muscle-node-0"] {
            s.handle_heartbeat(&beat(n, Alarm::None), t * MS);
        }
        run_until(&mut s, t * MS);
    }
    let said = run_until(&mut s, 503 * MS);
    assert_eq!(s.safety_state(), SafetyState::Fault, "{said:?}");
    assert!(
        said.contains(
            &"state fault: can-gateway stalled: no heartbeat for 500 ms: the cycle stopped"
                .to_owned()
        ),
        "{said:?}"
    );
}

#[test]
fn a_restarted_process_that_does_not_come_up_safe_stops_the_system() {
    let mut s = running();
    s.handle_exit(2, ExitStatus::Signal(9), 10 * MS);
    run_until(&mut s, 30 * MS);
    s.handle_spawned(2, 202, 0, 31 * MS);
    let mut b = beat("muscle-node-0", Alarm::None);
    b.pid = 202;
    // the others beat on; the restarted node sends nothing for a second
    let mut said = Vec::new();
    for t in (100..=1100).step_by(100) {
        for n in ["sim", "controller", "can-gateway"] {
            s.handle_heartbeat(&beat(n, Alarm::None), t * MS);
        }
        said.extend(run_until(&mut s, t * MS));
        if t <= 1000 {
            assert_eq!(
                s.safety_state(),
                SafetyState::Running,
                "at {t} ms: {said:?}"
            );
        }
    }
    assert!(
        said.contains(
            &"muscle-node-0 stalled: no heartbeat within 1000 ms of its restart".to_owned()
        ),
        "{said:?}"
    );
    assert_eq!(s.safety_state(), SafetyState::SafeStop);
    // it comes up late: a resume is taken
    s.handle_heartbeat(&b, 1101 * MS);
    let resume = ControlRequest::new(Command::Resume, None);
    assert!(s.handle_request(&resume, 1102 * MS).accepted);
}

#[test]
fn a_controller_switch_restarts_the_controller_with_the_new_law() {
    let mut s = running();
    let switch = ControlRequest::new(Command::SwitchController, Some(ControllerKind::Cfc));
    assert!(
        !s.handle_request(&switch, 10 * MS).accepted,
        "a safe stop first"
    );
    s.handle_request(&ControlRequest::new(Command::SafeStop, None), 11 * MS);
    let r = s.handle_request(&switch, 12 * MS);
    assert!(r.accepted, "{}", r.text());
    assert_eq!(signals(&drain(&mut s)), [(1, Signal::Term)]);
    assert_eq!(s.process(1).argv(), ["--controller", "cfc"]);
    assert_eq!(s.process(2).controller, Some(ControllerKind::Cfc));
    s.handle_exit(1, ExitStatus::Code(0), 20 * MS);
    s.handle_timeout(20 * MS);
    assert!(
        drain(&mut s).contains(&Output::Spawn(1)),
        "at once, not a failure"
    );
    assert_eq!(s.controller(), ControllerKind::Cfc);
}

#[test]
fn a_process_that_cannot_be_started_fails_the_start() {
    let mut s = SupervisorCore::new(config(), 0);
    drain(&mut s);
    s.handle_spawned(0, 100, 0, 0);
    s.handle_spawn_failed(1, 2, 0);
    let out = drain(&mut s);
    assert!(
        texts(&out)
            .iter()
            .any(|t| t.contains("cannot start controller"))
    );
    assert_eq!(s.safety_state(), SafetyState::Fault);
}

#[test]
fn a_system_that_does_not_come_up_in_time_is_a_fault() {
    let mut s = SupervisorCore::new(config(), 0);
    drain(&mut s);
    for i in 0..4 {
        s.handle_spawned(i, 100 + i as u32, 0, 0);
    }
    s.handle_heartbeat(&beat("sim", Alarm::None), MS);
    // the shell wakes at every timeout the core asks for (its statuses go out on them), and
    // each one it asks for moves it on
    let said = run_until(&mut s, 1_001 * MS);
    assert!(
        said.iter().any(|t| t
            .contains("no heartbeat within 1000 ms from: controller, muscle-node-0, can-gateway")),
        "{said:?}"
    );
}

#[test]
fn heartbeats_and_weights_are_taken_only_from_the_process_started_under_the_name() {
    let mut s = running();
    let impostor = crate::Sender::Pid(4242);
    let mut told = Vec::new();
    // an impostor beats for the stopped muscle node with its pid: it still stalls
    for t in (100..=500).step_by(100) {
        for n in ["sim", "controller", "can-gateway"] {
            let b = beat(n, Alarm::None);
            s.handle_heartbeat_from(&b, crate::Sender::Pid(b.pid), t * MS);
        }
        s.handle_heartbeat_from(&beat("muscle-node-0", Alarm::None), impostor, t * MS);
        s.handle_heartbeat_from(
            &beat("muscle-node-0", Alarm::None),
            crate::Sender::Unknown,
            t * MS,
        );
        told.extend(run_until(&mut s, t * MS));
    }
    assert_eq!(
        told,
        [
            "a heartbeat for muscle-node-0 from pid 4242, not the process started as muscle-node-0 (pid 102): ignored",
            "a heartbeat for muscle-node-0 from an unknown process, not the process started as muscle-node-0 (pid 102): ignored",
        ]
    );
    let said = run_until(&mut s, 503 * MS);
    assert_eq!(s.safety_state(), SafetyState::SafeStop, "{said:?}");
    assert_eq!(s.impostor_messages(), 10);
    // weights from anyone but the controller it started are not kept
    let mut w = AdaptiveWeights::empty();
    w.cycle = 7;
    s.handle_weights_from(&w, crate::Sender::Pid(77), 504 * MS);
    assert_eq!(
        texts(&drain(&mut s)),
        [
            "adaptive weights for controller from pid 77, not the process started as controller (pid 101): ignored"
        ]
    );
    s.handle_weights_from(&w, impostor, 504 * MS);
    assert!(drain(&mut s).is_empty(), "each sender told once");
    assert_eq!(s.impostor_messages(), 12);
    assert!(s.kept_weights.is_none());
    s.handle_weights_from(&w, crate::Sender::Pid(101), 505 * MS);
    assert_eq!(s.kept_weights.as_ref().map(|w| w.cycle), Some(7));
}

#[test]
fn a_process_not_heard_from_blocks_a_resume_before_it_counts_as_stalled() {
    let mut s = running();
    let stop = ControlRequest::new(Command::SafeStop, None);
    assert!(s.handle_request(&stop, 10 * MS).accepted);
    // every process but the muscle node beats; its last heartbeat was at 2 ms
    for t in (100..=300).step_by(100) {
        for n in ["sim", "controller", "can-gateway"] {
            s.handle_heartbeat(&beat(n, Alarm::None), t * MS);
        }
        run_until(&mut s, t * MS);
    }
    let resume = ControlRequest::new(Command::Resume, None);
    let r = s.handle_request(&resume, 300 * MS);
    assert!(
        !r.accepted
            && r.text()
                .contains("muscle-node-0 is silent (no heartbeat for 298 ms)"),
        "{}",
        r.text()
    );
    s.handle_heartbeat(&beat("muscle-node-0", Alarm::None), 301 * MS);
    assert!(s.handle_request(&resume, 302 * MS).accepted);
}

#[test]
fn a_request_from_a_process_of_the_system_is_refused_and_an_operators_taken() {
    let mut s = running();
    let stop = ControlRequest::new(Command::SafeStop, None);
    // muscle-node-0 was started as pid 102
    let r = s.handle_request_from(&stop, crate::Sender::Pid(102), 10 * MS);
    assert!(!r.accepted);
    assert_eq!(
        r.text(),
        "refused: muscle-node-0 (pid 102) is a process of the system; only an operator commands it"
    );
    assert_eq!(s.safety_state(), SafetyState::Running);
    assert!(
        texts(&drain(&mut s))
            .iter()
            .any(|t| t.starts_with("refused: muscle-node-0"))
    );
    for operator in [crate::Sender::Pid(4242), crate::Sender::Unknown] {
        let r = s.handle_request_from(&stop, operator, 11 * MS);
        assert!(r.accepted || r.text().contains("already"), "{}", r.text());
    }
    assert_eq!(s.safety_state(), SafetyState::SafeStop);
}

#[test]
fn a_safe_stop_by_signal_is_taken_from_an_operator_and_refused_from_the_system() {
    let mut s = running();
    drain(&mut s);
    // muscle-node-0 was started as pid 102
    s.handle_safe_stop_signal(102, 10 * MS);
    assert_eq!(s.safety_state(), SafetyState::Running);
    assert!(
        texts(&drain(&mut s))
            .iter()
            .any(|t| t.starts_with("a safe stop by signal from muscle-node-0 (pid 102) refused")),
    );
    s.handle_safe_stop_signal(4242, 11 * MS);
    assert_eq!(s.safety_state(), SafetyState::SafeStop);
    let said = texts(&drain(&mut s));
    assert!(
        said.iter()
            .any(|t| t == "a safe stop by signal from pid 4242: taken"),
        "{said:?}"
    );
    assert!(
        said.iter().any(|t| t.starts_with("state safe-stop")),
        "{said:?}"
    );
}

#[test]
fn a_run_report_reads_back_as_written_and_another_version_is_refused_with_its_number() {
    let names = vec!["sim".to_owned(), "can-gateway".to_owned()];
    let mut processes = ProcessTable::new(&names, 0).rows().to_vec();
    processes[1].state = ProcessCondition::Exited("exit 130".into());
    let report = RunReport {
        schema: RunReport::SCHEMA,
        deployment: "deploy/anthrob.toml".into(),
        prefix: "anthrob".into(),
        robot: "deploy/robots/anthrob.toml".into(),
        model: "deploy/models/anthrob.json".into(),
        gains: "deploy/gains/paper.toml".into(),
        trajectory: "deploy/trajectories/paper.toml".into(),
        controller: ControllerKind::AdJfmf,
        mode: "realtime".into(),
        bus: "emulated".into(),
        cycles: 3000,
        wall_s: 3.5,
        ending: Some(Ending::Failed("a fault".into())),
        cleaned_after_stop: Vec::new(),
        leftover_files: Vec::new(),
        processes,
    };
    let text = report.to_json().unwrap();
    let back = RunReport::from_json(&text).unwrap();
    assert_eq!(back.to_json().unwrap(), text);
    assert_eq!(back.ending, Some(Ending::Failed("a fault".into())));
    assert_eq!(back.endings(), [("can-gateway", "exit 130")]);
    let newer = text.replacen("\"schema\": 1", "\"schema\": 2", 1);
    let e = RunReport::from_json(&newer).unwrap_err();
    assert_eq!(
        e.to_string(),
        "schema version 2, this build reads version 1"
    );
    let unversioned = text.replacen("\"schema\": 1,", "", 1);
    assert!(matches!(
        RunReport::from_json(&unversioned),
        Err(ReportError::Unversioned)
    ));
    assert!(matches!(
        RunReport::from_json("{\"schema\": 1}"),
        Err(ReportError::Json(_))
    ));
}

#[test]
fn a_restart_is_cleaned_up_first_a_first_start_is_not() {
    let mut s = SupervisorCore::new(config(), 0);
    assert!((0..4).all(|i| !s.cleans_before_spawn(i)), "nothing ran yet");
    drain(&mut s);
    for i in 0..4 {
        s.handle_spawned(i, 100 + i as u32, 0, MS);
    }
    for n in NAMES {
        s.handle_heartbeat(&beat(n, Alarm::None), 2 * MS);
    }
    drain(&mut s);
    s.handle_exit(1, ExitStatus::Signal(9), 10 * MS);
    let at = s.poll_timeout().expect("the restart's backoff");
    s.handle_timeout(at);
    assert!(drain(&mut s).contains(&Output::Spawn(1)));
    assert!(s.cleans_before_spawn(1), "the controller ran before");
    assert!(!s.cleans_before_spawn(7), "no such process");
}

#[test]
fn a_lost_latch_faults_the_system_once_and_snapshots_are_due_once_a_second() {
    let mut s = running();
    assert!(!s.snapshot_due(500 * MS));
    assert!(s.snapshot_due(SNAPSHOT_EVERY_NS));
    assert!(!s.snapshot_due(SNAPSHOT_EVERY_NS + MS), "once per period");
    // a late look is due at once, and the next a period later, not in a burst
    assert!(s.snapshot_due(5 * SNAPSHOT_EVERY_NS));
    assert!(!s.snapshot_due(5 * SNAPSHOT_EVERY_NS + 10 * MS));

    s.handle_latch(true, 5 * SNAPSHOT_EVERY_NS);
    assert_eq!(s.safety_state(), SafetyState::Running);
    s.handle_latch(false, 6 * SNAPSHOT_EVERY_NS);
    let said = texts(&drain(&mut s));
    assert_eq!(
        said.iter()
            .filter(|t| t.contains("cycle latch was removed"))
            .count(),
        1,
        "{said:?}"
    );
    assert!(matches!(s.ending(), Some(Ending::Failed(_))));
    s.handle_latch(false, 7 * SNAPSHOT_EVERY_NS);
    assert!(
        !texts(&drain(&mut s))
            .iter()
            .any(|t| t.contains("cycle latch")),
        "said once"
    );
}

#[test]
fn another_publisher_on_the_status_service_is_said_once_and_changes_nothing() {
    let mut s = running();
    drain(&mut s);
    s.handle_status_publishers(&[Sender::Pid(10)], 10, MS);
    assert!(texts(&drain(&mut s)).is_empty(), "its own publisher");
    for t in 1..=3 {
        s.handle_status_publishers(&[Sender::Pid(10), Sender::Pid(66)], 10, t * MS);
    }
    let said = texts(&drain(&mut s));
    assert_eq!(
        said.iter()
            .filter(|t| *t == "pid 66 publishes on the supervisor's status service: every process refuses its statuses")
            .count(),
        1,
        "once: {said:?}"
    );
    assert_eq!(s.safety_state(), SafetyState::Running);
}

#[test]
fn the_host_looks_once_a_second_and_every_request_gets_its_answer_in_order() {
    let mut s = running();
    // the look is a timeout of its own: the host is told to look when it is due, once
    assert!(s.poll_timeout().is_some_and(|t| t <= SNAPSHOT_EVERY_NS));
    let mut looks = 0;
    let mut t = 2 * MS;
    while t < SNAPSHOT_EVERY_NS + 200 * MS {
        if s.poll_timeout().is_some_and(|d| d <= t) {
            s.handle_timeout(t);
        }
        looks += drain(&mut s).iter().filter(|o| **o == Output::Look).count();
        t += 10 * MS;
    }
    assert_eq!(looks, 1);
    // what the host found comes back as its events
    s.handle_host(&HostEvent::Latch { still_there: false }, t);
    assert!(matches!(s.ending(), Some(Ending::Failed(_))));

    let mut s = running();
    let operator = Sender::Pid(9_999);
    for (command, sender) in [
        (Command::SafeStop, operator),
        (Command::Resume, Sender::Pid(101)),
        (Command::Stop, operator),
    ] {
        s.handle_host(
            &HostEvent::Request {
                request: ControlRequest::new(command, None),
                sender,
            },
            5 * MS,
        );
    }
    let answers: Vec<bool> = drain(&mut s)
        .iter()
        .filter_map(|o| match o {
            Output::Answer(a) => Some(a.accepted),
            _ => None,
        })
        .collect();
    // the second is a process of the system's own (pid 101): refused
    assert_eq!(answers, [true, false, true]);
}

#[test]
fn a_termination_request_stops_the_system_and_the_core_ends_in_its_own_time() {
    let mut s = running();
    assert!(!s.ends_at_terminate());
    s.handle_terminate(5 * MS);
    assert_eq!(s.ending(), Some(&Ending::Interrupted));
    let out = drain(&mut s);
    assert!(!out.iter().any(|o| matches!(o, Output::Exit(_))));
    assert!(!signals(&out).is_empty(), "its processes are stopped first");
}

fn events(out: &[Output]) -> Vec<SupervisorEvent> {
    out.iter()
        .filter_map(|o| match o {
            Output::Publish(Message::SupervisorEvent(e)) => Some(*e),
            _ => None,
        })
        .collect()
}

#[test]
fn an_event_is_its_kind_its_process_and_the_state_after_it() {
    let mut s = running();
    let t = 10 * MS;
    s.handle_exit(2, ExitStatus::Signal(9), t);
    let died = events(&drain(&mut s));
    let node = ProcessName::muscle_node(0);
    let died = died
        .iter()
        .find(|e| e.is(EventKind::Died, node))
        .unwrap_or_else(|| panic!("{died:?}"));
    assert_eq!(died.safety_state(), Ok(SafetyState::Running));
    assert!(
        died.words()
            .starts_with("muscle-node-0 died (SIGKILL): restart 1 in "),
        "{}",
        died.words()
    );
    let mut out = Vec::new();
    let mut now = t;
    while now < t + 100 * MS {
        now += MS;
        s.handle_timeout(now);
        out.extend(drain(&mut s));
    }
    assert!(
        signals(&out).is_empty() && out.contains(&Output::Spawn(2)),
        "{out:?}"
    );
    s.handle_spawned(2, 300, 1, now);
    let back = events(&drain(&mut s));
    let back = back
        .iter()
        .find(|e| e.is(EventKind::Restarted, node))
        .unwrap_or_else(|| panic!("{back:?}"));
    assert_eq!(
        back.words(),
        "muscle-node-0 restarted (pid 300; stale resources of 1 dead node removed)"
    );
    // an operator's request: its answer is its kind
    let stop = ControlRequest::new(Command::SafeStop, None);
    assert!(s.handle_request(&stop, now + MS).accepted);
    let said = events(&drain(&mut s));
    assert!(
        said.iter().any(|e| e.is_state(SafetyState::SafeStop))
            && said
                .iter()
                .any(|e| e.kind() == Ok(EventKind::RequestAccepted)),
        "{said:?}"
    );
}
