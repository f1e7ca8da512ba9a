//! The model on fixed messages, and every view drawn on a `TestBackend` (snapshots in
//! `src/snapshots/`), with explicit checks of the colours that carry meaning.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::style::Color;
use shared_types::{
    BusStatus, Command, ControlResponse, EventKind, Heartbeat, JointState, MAX_MUSCLES,
    MAX_PROCESSES, MuscleCommand, MuscleReference, MuscleReferences, MuscleSensor, MuscleSensors,
    ProcessName, ProcessState, ProcessStatus, Reference, SafetyState, SupervisorEvent,
    SupervisorStatus, text_field,
};

use crate::model::{DEAD_AFTER_NS, ProcState, STALL_AFTER_NS, Weight};
use crate::{Action, Model, Msg, MuscleInfo, Tab, render};

const S: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;
/// The fixed data's clock: 100 s after boot.
const T0: u64 = 100 * S;

fn beat(name: &str, pid: u32, cycles: u64, cpu_ns: u64) -> Heartbeat {
    Heartbeat {
        cycle: cycles,
        cycles_run: cycles,
        latency_p50_ns: 12_000,
        latency_p99_ns: 48_000,
        latency_max_ns: 310_000,
        latency_p999_ns: 90_000,
        cpu_time_ns: cpu_ns,
        ..Heartbeat::new(name, pid)
    }
}

fn infos() -> Vec<MuscleInfo> {
    [
        "pectoralis",
        "anterior_deltoid",
        "middle_deltoid",
        "posterior_deltoid",
        "latissimus",
        "infraspinatus",
        "teres_major",
        "subscapularis",
    ]
    .iter()
    .map(|n| MuscleInfo {
        name: (*n).to_owned(),
        force_min_n: 5.0,
        force_max_n: 120.0,
        supply_voltage_v: 24.0,
    })
    .collect()
}

const NAMES: [&str; 6] = [
    "sim",
    "planner",
    "observer",
    "controller",
    "muscle-node-0",
    "can-gateway",
];

/// A system of six processes seen for two seconds through their heartbeats, with sensors,
/// commands, references, estimates and bus status.
fn system() -> Model {
    let mut m = Model::new("test", infos());
    m.apply(Msg::Attached, T0);
    for k in 0..=20u64 {
        let t = T0 + k * 100 * MS;
        for (i, n) in NAMES.iter().enumerate() {
            let rate = if *n == "controller" { 200 } else { 1000 };
            let mut b = beat(n, 1000 + i as u32, k * rate / 10, k * 5 * MS);
            if *n == "can-gateway" {
                b.deadline_misses = 3;
                b.latency_p50_ns = 160_000;
            }
            m.apply(Msg::Heartbeat(b), t);
        }
        m.apply(
            Msg::Bus(BusStatus {
                cycle: k * 100,
                time_ns: t,
                frames_sent: k * 200,
                frames_received: k * 300,
                accepted: k * 300,
                rejected_crc: 2,
                bus_load_percent: 47.1,
                ..BusStatus::default()
            }),
            t,
        );
    }
    for c in 0..400u64 {
        let x = c as f64 / 400.0;
        let mut muscles = [MuscleReference::default(); MAX_MUSCLES];
        for (i, r) in muscles.iter_mut().enumerate().take(8) {
            *r = MuscleReference {
                force_n: 20.0 + 10.0 * i as f64,
                lr_m_s: 0.0,
                length_rate_m_s: 0.0,
                valid: true,
            };
        }
        m.apply(
            Msg::References(MuscleReferences {
                cycle: 1000 + c * 5,
                muscle_count: 8,
                controller: 4,
                qp_outcome: 0,
                joint_error: [0.02 * (1.0 - x), -0.01 * x, 0.005, 0.0],
                joint_weight_norm: 1.25,
                muscle_weight_norm: 0.5,
                torque_margin_nm: 0.75,
                muscles,
            }),
            T0 + 2 * S,
        );
    }
    let mut sensors = [MuscleSensor::default(); MAX_MUSCLES];
    for (i, s) in sensors.iter_mut().enumerate().take(8) {
        *s = MuscleSensor {
            spindle_rad: 0.1,
            spindle_velocity_rad_s: 0.25 * i as f64,
            force_n: 22.0 + 10.0 * i as f64,
            status: 0,
            valid: true,
        };
    }
    sensors[3].force_n = 130.0; // above its 120 N limit
    sensors[5].valid = false;
    m.apply(
        Msg::Sensors(MuscleSensors {
            cycle: 3000,
            muscle_count: 8,
            has_elbow: false,
            elbow_rad: 0.0,
            muscles: sensors,
        }),
        T0 + 2 * S,
    );
    for i in 0..8u8 {
        let voltage_v = if i == 2 {
            24.0
        } else {
            1.5 - f64::from(i) * 0.5
        };
        m.apply(
            Msg::Command(MuscleCommand {
                cycle: 3000,
                muscle: i,
                voltage_v,
            }),
            T0 + 2 * S,
        );
    }
    m.apply(
        Msg::Reference(Reference {
            cycle: 3000,
            shoulder_wxyz: [0.9659, 0.2588, 0.0, 0.0],
            ..Reference::default()
        }),
        T0 + 2 * S,
    );
    m.apply(
        Msg::Estimate(JointState {
            cycle: 3000,
            valid: true,
            shoulder_wxyz: [0.9650, 0.2620, 0.0010, -0.0020],
            ..JointState::default()
        }),
        T0 + 2 * S,
    );
    m.tick(T0 + 2 * S);
    m
}

fn draw(m: &Model, w: u16, h: u16) -> Terminal<TestBackend> {
    let mut t = Terminal::new(TestBackend::new(w, h)).expect("test terminal");
    t.draw(|f| render(m, f)).expect("draw");
    t
}

/// The first cell where `text` starts, as (x, y).
fn find(buffer: &Buffer, text: &str) -> Option<(u16, u16)> {
    let area = buffer.area;
    for y in 0..area.height {
        let line: String = (0..area.width)
            .map(|x| buffer[(x, y)].symbol().chars().next().unwrap_or(' '))
            .collect();
        if let Some(i) = line.find(text) {
            let x = line[..i].chars().count() as u16;
            return Some((x, y));
        }
    }
    None
}

/// The colour of `text` in the screen row that holds `row`.
fn fg_in_row(buffer: &Buffer, row: &str, text: &str) -> Color {
    let (_, y) = find(buffer, row).unwrap_or_else(|| panic!("`{row}` not on screen"));
    let line: String = (0..buffer.area.width)
        .map(|x| buffer[(x, y)].symbol().chars().next().unwrap_or(' '))
        .collect();
    let i = line
        .find(text)
        .unwrap_or_else(|| panic!("`{text}` not in `{line}`"));
    buffer[(line[..i].chars().count() as u16, y)].fg
}

fn fg_of(buffer: &Buffer, text: &str) -> Color {
    let (x, y) = find(buffer, text).unwrap_or_else(|| panic!("`{text}` not on screen"));
    buffer[(x, y)].fg
}

/// The screen row that holds `text`.
fn row_of(buffer: &Buffer, text: &str) -> String {
    let (_, y) = find(buffer, text).unwrap_or_else(|| panic!("`{text}` not on screen"));
    (0..buffer.area.width)
        .map(|x| buffer[(x, y)].symbol().to_owned())
        .collect()
}

fn key(c: KeyCode) -> KeyEvent {
    KeyEvent::new(c, KeyModifiers::NONE)
}

// ---- the model

#[test]
fn heartbeats_alone_give_alive_stalled_and_dead() {
    let mut m = system();
    assert!(m.rows().iter().all(|r| r.state == ProcState::Alive));
    let sim = |m: &Model| m.rows().iter().find(|r| r.name == "sim").cloned().unwrap();
    let rate = sim(&m).cycle_rate_hz.expect("measured over 2 s");
    assert!((rate - 1000.0).abs() < 1.0, "{rate}");
    let cpu = sim(&m).cpu_percent.expect("measured");
    assert!((cpu - 5.0).abs() < 0.1, "5 ms CPU per 100 ms: {cpu}");
    m.tick(T0 + 2 * S + STALL_AFTER_NS + MS);
    assert_eq!(sim(&m).state, ProcState::Stalled);
    m.tick(T0 + 2 * S + DEAD_AFTER_NS + MS);
    assert_eq!(sim(&m).state, ProcState::Dead);
    assert!(
        m.events().iter().any(|e| e.text == "sim: stalled -> dead"),
        "{:?}",
        m.events()
    );
}

#[test]
fn a_pid_gone_is_dead_at_once_and_a_new_pid_is_a_restart() {
    let mut m = system();
    m.apply(Msg::PidGone(1004), T0 + 2 * S + MS);
    let node = |m: &Model| {
        m.rows()
            .iter()
            .find(|r| r.name == "muscle-node-0")
            .cloned()
            .unwrap()
    };
    assert_eq!(node(&m).state, ProcState::Dead);
    assert_eq!(
        m.pids().filter(|p| *p == 1004).count(),
        0,
        "not checked again"
    );
    m.apply(
        Msg::Heartbeat(beat("muscle-node-0", 2004, 10, 0)),
        T0 + 3 * S,
    );
    let n = node(&m);
    assert_eq!((n.state, n.pid, n.restarts), (ProcState::Alive, 2004, 1));
    assert!(
        m.events()
            .iter()
            .any(|e| e.text == "muscle-node-0 restarted (pid 1004 -> 2004)")
    );
}

fn status(safety_state: u8, reason: &str, procs: &[(&str, u32, u8, u32, u32)]) -> SupervisorStatus {
    let mut processes = [ProcessStatus::default(); MAX_PROCESSES];
    for (p, (name, pid, state, restarts, age)) in processes.iter_mut().zip(procs) {
        *p = ProcessStatus {
            name: text_field(name),
            pid: *pid,
            state: *state,
            restarts: *restarts,
            heartbeat_age_ms: *age,
        };
    }
    SupervisorStatus {
        cycle: 0,
        time_ns: T0,
        safety_state,
        reason: text_field(reason),
        controller: 1,
        events: 7,
        process_count: procs.len() as u8,
        processes,
    }
}

#[test]
fn the_supervisors_status_is_preferred_while_fresh() {
    let mut m = system();
    let t = T0 + 2 * S + 10 * MS;
    m.apply(
        Msg::Status(status(
            SafetyState::SafeStop.code(),
            "muscle-node-0 restarting",
            &[(
                "muscle-node-0",
                3004,
                ProcessState::Restarting.code(),
                2,
                450,
            )],
        )),
        t,
    );
    let n = m.rows().iter().find(|r| r.name == "muscle-node-0").unwrap();
    assert_eq!(
        (n.state, n.pid, n.restarts, n.heartbeat_age_ms),
        (ProcState::Restarting, 3004, 2, Some(450))
    );
    assert_eq!(m.controller(), Some("dsc"), "the supervisor's word");
    // the status stops coming: heartbeats again (the newest one is 1.5 s old: stalled)
    m.tick(t + 1500 * MS);
    let n = m.rows().iter().find(|r| r.name == "muscle-node-0").unwrap();
    assert_eq!(n.state, ProcState::Stalled);
    assert_eq!(m.controller(), Some("ad-jfmf"), "from the references");
}

#[test]
fn garbage_names_and_nan_forces_render() {
    let mut m = system();
    let mut b = beat("x", 77, 1, 1);
    b.name = [0xff; 32];
    m.apply(Msg::Heartbeat(b), T0 + 2 * S);
    let mut b = beat("bell\u{7}\u{1b}[2J", 78, 1, 1);
    b.latency_p99_ns = u64::MAX;
    m.apply(Msg::Heartbeat(b), T0 + 2 * S);
    let mut s = *m.sensors().unwrap();
    s.muscles[0].force_n = f64::NAN;
    s.muscles[1].force_n = f64::INFINITY;
    s.muscle_count = 200; // more than a message holds
    m.apply(Msg::Sensors(s), T0 + 2 * S);
    m.apply(
        Msg::Command(MuscleCommand {
            cycle: 1,
            muscle: 250,
            voltage_v: f64::NAN,
        }),
        T0 + 2 * S,
    );
    for tab in Tab::ALL {
        m.tab = tab;
        let t = draw(&m, 100, 30);
        assert!(find(t.backend().buffer(), "Anthrob").is_some());
    }
    m.tab = Tab::Processes;
    let t = draw(&m, 100, 30);
    let b = t.backend().buffer();
    assert!(
        find(b, "bell??[2J").is_some(),
        "control characters replaced:\n{}",
        t.backend()
    );
    assert!(find(b, "?  ").is_some(), "a non-UTF-8 name shows as ?");
    m.tab = Tab::Muscles;
    let t = draw(&m, 120, 30);
    assert!(row_of(t.backend().buffer(), "pectoralis").contains("NaN"));
    assert!(row_of(t.backend().buffer(), "anterior_deltoid").contains("inf"));
    // at most MAX_ROWS processes whatever arrives
    for i in 0..500u32 {
        m.apply(
            Msg::Heartbeat(beat(&format!("junk-{i}"), 5000 + i, 0, 0)),
            T0 + 2 * S,
        );
    }
    assert_eq!(m.rows().len(), crate::model::MAX_ROWS);
}

#[test]
fn keys_switch_views_and_send_commands_whose_answers_show() {
    let mut m = system();
    assert_eq!(m.key(key(KeyCode::Tab)), None);
    assert_eq!(m.tab, Tab::Control);
    m.key(key(KeyCode::BackTab));
    m.key(key(KeyCode::BackTab));
    assert_eq!(m.tab, Tab::Supervisor);
    m.key(key(KeyCode::Char('3')));
    assert_eq!(m.tab, Tab::Muscles);
    m.key(key(KeyCode::Char('?')));
    assert!(m.help);
    assert_eq!(m.key(key(KeyCode::Char('x'))), None, "closes the help only");
    assert!(!m.help);
    let Some(Action::Send(r)) = m.key(key(KeyCode::Char('s'))) else {
        panic!("start is sent")
    };
    assert_eq!(r.command, Command::Start.code());
    m.apply(
        Msg::Response(ControlResponse {
            accepted: true,
            safety_state: SafetyState::Running.code(),
            text: text_field("trajectory started"),
        }),
        T0 + 3 * S,
    );
    let a = m.answer().unwrap();
    assert!(a.accepted);
    assert_eq!(a.text, "start: accepted (running): trajectory started");
    m.key(key(KeyCode::Char('c')));
    assert!(m.choosing_controller);
    let Some(Action::Send(r)) = m.key(key(KeyCode::Char('2'))) else {
        panic!("switch is sent")
    };
    assert_eq!(
        (r.command, r.controller),
        (Command::SwitchController.code(), 1)
    );
    assert_eq!(
        m.tab,
        Tab::Muscles,
        "the digit picked the controller, not a view"
    );
    m.tick(T0 + 6 * S);
    let a = m.answer().unwrap();
    assert!(!a.accepted);
    assert_eq!(
        a.text,
        "switch to dsc: no answer from the supervisor within 2 s"
    );
    assert_eq!(
        m.key(key(KeyCode::Char(' '))).map(|a| match a {
            Action::Send(r) => r.command,
            Action::Quit => 99,
        }),
        Some(Command::SafeStop.code())
    );
    assert_eq!(
        m.key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL)),
        Some(Action::Quit)
    );
    assert_eq!(m.key(key(KeyCode::Char('q'))), Some(Action::Quit));
}

#[test]
fn supervisor_events_are_logged_once_and_the_system_leaving_is_seen() {
    let mut m = system();
    let node = Some(ProcessName::muscle_node(0));
    let ev = |seq: u64, kind: EventKind, detail: &str| {
        SupervisorEvent::new(seq, T0 + S, kind, node, SafetyState::Running, detail)
    };
    m.apply(
        Msg::Event(ev(1, EventKind::Died, "(SIGKILL): restart 1 in 20 ms")),
        T0 + 2 * S,
    );
    m.apply(
        Msg::Event(ev(1, EventKind::Died, "(SIGKILL): restart 1 in 20 ms")),
        T0 + 2 * S,
    );
    m.apply(
        Msg::Event(ev(
            2,
            EventKind::Restarted,
            "pid 7; stale resources of no node removed",
        )),
        T0 + 2 * S,
    );
    let from_sup: Vec<&str> = m
        .events()
        .iter()
        .filter(|e| e.from_supervisor)
        .map(|e| e.text.as_str())
        .collect();
    assert_eq!(
        from_sup,
        [
            "muscle-node-0 died (SIGKILL): restart 1 in 20 ms",
            "muscle-node-0 restarted (pid 7; stale resources of no node removed)"
        ]
    );
    // weighed by what they are: a refused request that speaks of a death is no death
    m.apply(
        Msg::Event(ev(3, EventKind::RequestRefused, "died, killed, fault")),
        T0 + 2 * S,
    );
    let weights: Vec<Weight> = m
        .events()
        .iter()
        .filter(|e| e.from_supervisor)
        .map(|e| e.weight)
        .collect();
    assert_eq!(weights, [Weight::Alarm, Weight::Notice, Weight::Notice]);
    m.apply(Msg::Detached, T0 + 3 * S);
    assert!(m.waiting());
    assert!(m.rows().iter().all(|r| r.state == ProcState::Dead));
    // a new system: the table starts afresh
    m.apply(Msg::Attached, T0 + 10 * S);
    assert!(m.rows().is_empty());
    assert!(m.waiting(), "attached, nothing alive yet");
    m.apply(Msg::Heartbeat(beat("sim", 9000, 1, 1)), T0 + 10 * S);
    assert!(!m.waiting());
}

// ---- the views: snapshots and colours

#[test]
fn snapshot_waiting_for_the_system() {
    let m = Model::new("anthrob", infos());
    let t = draw(&m, 100, 14);
    insta::assert_snapshot!("waiting", t.backend());
    assert_eq!(
        fg_of(t.backend().buffer(), "waiting for the system"),
        Color::Yellow
    );
}

#[test]
fn snapshot_processes() {
    let mut m = system();
    m.apply(Msg::PidGone(1004), T0 + 2 * S + MS);
    m.tick(T0 + 2 * S + 2 * MS);
    let t = draw(&m, 120, 14);
    insta::assert_snapshot!("processes", t.backend());
    let b = t.backend().buffer();
    assert_eq!(fg_in_row(b, "sim ", "alive"), Color::Green);
    assert_eq!(fg_in_row(b, "muscle-node-0", "dead"), Color::Red);
    assert_eq!(
        fg_in_row(b, "can-gateway", " 3 "),
        Color::Reset,
        "the cell before the misses"
    );
    assert_eq!(
        fg_in_row(b, "can-gateway", "3  "),
        Color::Yellow,
        "deadline misses"
    );
}

#[test]
fn stalled_and_restarting_have_their_colours() {
    let mut m = system();
    m.apply(
        Msg::Status(status(
            SafetyState::Running.code(),
            "trajectory running",
            &[
                ("sim", 1000, ProcessState::Stalled.code(), 0, 600),
                (
                    "muscle-node-0",
                    1004,
                    ProcessState::Restarting.code(),
                    1,
                    900,
                ),
            ],
        )),
        T0 + 2 * S + MS,
    );
    let t = draw(&m, 120, 14);
    let b = t.backend().buffer();
    assert_eq!(fg_in_row(b, "sim ", "stalled"), Color::Yellow);
    assert_eq!(fg_in_row(b, "muscle-node-0", "restarting"), Color::Magenta);
    assert_eq!(
        fg_of(b, "running"),
        Color::Green,
        "the safety state in the header"
    );
}

#[test]
fn snapshot_control() {
    let mut m = system();
    m.tab = Tab::Control;
    let t = draw(&m, 110, 32);
    insta::assert_snapshot!("control", t.backend());
    let b = t.backend().buffer();
    assert_eq!(fg_of(b, "solved"), Color::Green);
    assert!(find(b, "ad-jfmf").is_some());
}

#[test]
fn snapshot_muscles() {
    let mut m = system();
    m.tab = Tab::Muscles;
    let t = draw(&m, 120, 14);
    insta::assert_snapshot!("muscles", t.backend());
    let b = t.backend().buffer();
    assert_eq!(fg_of(b, "130.0"), Color::Red, "over the 120 N limit");
    assert_eq!(fg_of(b, "invalid"), Color::Red, "sensor data invalid");
    assert_eq!(
        fg_of(b, "24.00"),
        Color::Yellow,
        "voltage at the supply: saturated"
    );
    assert_eq!(fg_of(b, "22.0"), Color::Green, "within limits");
}

#[test]
fn snapshot_bus() {
    let mut m = system();
    m.tab = Tab::Bus;
    let t = draw(&m, 80, 24);
    insta::assert_snapshot!("bus", t.backend());
    let b = t.backend().buffer();
    assert!(
        row_of(b, "frames/s").contains(" 5000 "),
        "500 frames per 100 ms: {}",
        row_of(b, "frames/s")
    );
    let (x, y) = find(b, "rejected: CRC").unwrap();
    let count_x = (x..b.area.width)
        .find(|&cx| b[(cx, y)].symbol() == "2")
        .unwrap();
    assert_eq!(b[(count_x, y)].fg, Color::Yellow, "rejects counted");
}

#[test]
fn snapshot_supervisor() {
    let mut m = system();
    m.apply(
        Msg::Status(status(
            SafetyState::Fault.code(),
            "muscle-node-0 died 3 times",
            &[("muscle-node-0", 1004, ProcessState::Dead.code(), 3, 5000)],
        )),
        T0 + 2 * S + MS,
    );
    m.apply(
        Msg::Event(SupervisorEvent::new(
            1,
            T0 + S,
            EventKind::Died,
            Some(ProcessName::muscle_node(0)),
            SafetyState::Running,
            "(SIGKILL): restart 1 in 20 ms",
        )),
        T0 + 2 * S + MS,
    );
    m.tab = Tab::Supervisor;
    let t = draw(&m, 100, 16);
    insta::assert_snapshot!("supervisor", t.backend());
    let b = t.backend().buffer();
    assert_eq!(fg_of(b, "fault"), Color::Red);
    assert_eq!(fg_of(b, "muscle-node-0 died (SIGKILL)"), Color::Red);
}

#[test]
fn snapshot_help_overlay() {
    let mut m = system();
    m.help = true;
    let t = draw(&m, 100, 20);
    insta::assert_snapshot!("help", t.backend());
    assert!(find(t.backend().buffer(), "safe stop").is_some());
}

#[test]
fn drawing_is_cheap() {
    // a figure, not a bound: the time to draw each view of the fixed data at 160 x 48
    let mut m = system();
    let mut t = Terminal::new(TestBackend::new(160, 48)).expect("test terminal");
    for tab in Tab::ALL {
        m.tab = tab;
        let n = 200;
        let start = std::time::Instant::now();
        for _ in 0..n {
            t.draw(|f| render(&m, f)).expect("draw");
        }
        let us = start.elapsed().as_secs_f64() * 1e6 / f64::from(n);
        eprintln!("draw {:<10} {us:.0} us per frame at 160 x 48", tab.title());
        assert!(find(t.backend().buffer(), tab.title()).is_some());
    }
}

fn link(state: shared_types::LinkState, since_ns: u64, time_ns: u64) -> Msg {
    Msg::Link(shared_types::LinkStatus {
        time_ns,
        state: state.code(),
        since_ns,
        last_heard_ms: 0,
        losses: u32::from(state == shared_types::LinkState::Lost),
        host: text_field("lab"),
        mirrored: 0,
    })
}

#[test]
fn a_remote_dashboard_says_when_the_link_is_lost_and_when_it_is_back() {
    use shared_types::LinkState;
    let mut m = system();
    let t0 = m.now_ns;
    let header = |m: &Model| row_of(draw(m, 140, 30).backend().buffer(), "Anthrob");
    assert!(!header(&m).contains("link"), "no link on the robot's host");
    assert!(
        m.pids().count() > 0,
        "the robot's host checks its processes' pids"
    );
    m.apply(link(LinkState::Up, t0, t0), t0);
    assert_eq!(
        m.pids().count(),
        0,
        "a remote host does not: they are the robot's pids"
    );
    assert!(header(&m).contains("link up (lab)"), "{}", header(&m));
    assert_eq!(
        fg_of(draw(&m, 140, 30).backend().buffer(), "link up"),
        Color::Green
    );
    m.apply(link(LinkState::Lost, t0 + S, t0 + S), t0 + S);
    m.apply(Msg::Heartbeat(beat("planner", 11, 10, 0)), t0 + 3 * S / 2);
    let h = header(&m);
    assert!(
        h.contains("LINK LOST 0.5 s") && h.contains("as last heard"),
        "{h}"
    );
    assert_eq!(
        fg_of(draw(&m, 140, 30).backend().buffer(), "LINK LOST"),
        Color::Red
    );
    m.apply(link(LinkState::Up, t0 + 2 * S, t0 + 2 * S), t0 + 2 * S);
    assert!(header(&m).contains("link up"), "back: {}", header(&m));
    // the tunnel of this host silent: the link's state is not known
    m.apply(Msg::Heartbeat(beat("planner", 11, 20, 0)), t0 + 4 * S);
    assert!(
        header(&m).contains("this host's tunnel is silent"),
        "{}",
        header(&m)
    );
}
