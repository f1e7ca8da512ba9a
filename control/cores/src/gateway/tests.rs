use can_codec::{Message as Wire, MuscleSample, Receiver, SYNC_ID, Sender};
use shared_types::{CYCLE_TIMES_BATCH, ProcessKind, SupervisorStatus};

use super::*;
use crate::MS;
use crate::testing::drain;

fn config(mode: Mode, cycles: u64) -> GatewayConfig {
    let mut c = GatewayConfig::new(
        CodecConfig {
            muscle_count: 2,
            has_elbow: false,
            encoder_step_rad: 1e-4,
            hold_cycles: 3,
            bus_secret: can_codec::BusSecret::PUBLIC,
        },
        mode,
        cycles,
        MS,
        vec![
            ProcessName::of(ProcessKind::Sim),
            ProcessName::muscle_node(0),
        ],
    );
    c.bus_silence_ns = 10 * MS;
    c
}

fn up(g: &mut GatewayCore, now: Nanos) {
    for n in ["sim", "muscle-node-0"] {
        g.handle_heartbeat(&Heartbeat::new(n, 1), now);
    }
}

fn sensors(tx: &mut Sender, cycle: u32) -> Frame {
    tx.sensors(cycle, 0, &[MuscleSample::default(); 2], None)
        .unwrap()
}

fn command(cycle: u64, muscle: u8) -> MuscleCommand {
    MuscleCommand {
        cycle,
        muscle,
        voltage_v: 1.5,
    }
}

/// A supervisor status in `state` with no processes listed.
fn status(state: SafetyState) -> SupervisorStatus {
    SupervisorStatus {
        cycle: 0,
        time_ns: 0,
        safety_state: state.code(),
        reason: [0; 96],
        controller: 0,
        events: 0,
        process_count: 0,
        processes: [shared_types::ProcessStatus::default(); shared_types::MAX_PROCESSES],
    }
}

/// The frames among the outputs, decoded.
fn frames(out: &[Output]) -> Vec<Wire> {
    let mut rx = Receiver::new();
    out.iter()
        .filter_map(|o| match o {
            Output::Send(f) => Some(rx.accept(f, None).unwrap()),
            _ => None,
        })
        .collect()
}

#[test]
fn lockstep_waits_for_the_system_then_runs_each_cycle_on_every_input_and_ends() {
    let mut g = GatewayCore::new(config(Mode::Lockstep, 2), 0);
    assert_eq!(g.phase(), Phase::Gathering);
    g.handle_heartbeat(&Heartbeat::new("sim", 1), MS);
    assert!(drain(&mut g).is_empty(), "muscle-node-0 is not up yet");
    g.handle_heartbeat(&Heartbeat::new("muscle-node-0", 1), 2 * MS);
    let mut drivers = Sender::new();
    for k in 0..2u64 {
        let out = drain(&mut g);
        assert_eq!(frames(&out), [Wire::Sync { cycle: k as u32 }]);
        g.handle_frame(&sensors(&mut drivers, k as u32), 3 * MS);
        let out = drain(&mut g);
        assert!(
            matches!(&out[..], [Output::Publish(Message::MuscleSensors(s))] if s.cycle == k),
            "{out:?}"
        );
        g.handle_command(&command(k, 0), 3 * MS);
        assert!(drain(&mut g).is_empty(), "one command is missing");
        g.handle_command(&command(k, 1), 3 * MS);
        let out = drain(&mut g);
        assert!(matches!(frames(&out)[..], [Wire::Command { count: 2, .. }]));
        assert!(g.commands_were_complete());
        // the next cycle once the shell has sent the frame: a timer of now
        assert_eq!(g.poll_timeout(), Some(3 * MS));
        g.handle_timeout(3 * MS);
    }
    assert_eq!(drain(&mut g), [Output::Exit(Exit::Done)]);
    assert_eq!(g.status().cycles_run, 2);
    g.handle_terminate(4 * MS);
    assert!(drain(&mut g).is_empty(), "it has ended already");
}

/// How `g` ends when it is asked to terminate now (on a copy).
fn terminated(g: &GatewayCore, now: Nanos) -> Exit {
    let mut g = g.clone();
    g.handle_terminate(now);
    let out = drain(&mut g);
    match out.last() {
        Some(Output::Exit(e)) => e.clone(),
        _ => panic!("no end: {out:?}"),
    }
}

#[test]
fn a_termination_before_its_cycles_is_no_completion() {
    let mut g = GatewayCore::new(config(Mode::Lockstep, 100), 0);
    assert!(matches!(terminated(&g, 0), Exit::Failed(why)
        if why == "terminated at cycle 0 of its 100: the run did not complete"));
    up(&mut g, MS);
    drain(&mut g);
    g.handle_frame(&sensors(&mut Sender::new(), 0), 2 * MS);
    g.handle_command(&command(0, 0), 2 * MS);
    g.handle_command(&command(0, 1), 2 * MS);
    drain(&mut g);
    g.handle_timeout(2 * MS);
    drain(&mut g);
    assert_eq!(g.cycle(), 1);
    assert!(
        matches!(terminated(&g, 3 * MS), Exit::Failed(why) if why.starts_with("terminated at cycle 1 of its 100"))
    );
}

/// Carries out `g`'s outputs at `now`, as a driver does: each message and frame told back
/// (`handle_carried_out`); the outputs.
fn carry_out(g: &mut GatewayCore, now: Nanos) -> Vec<Output> {
    let mut out = Vec::new();
    while let Some(o) = g.poll_output() {
        if matches!(o, Output::Publish(_) | Output::Send(_)) {
            g.handle_carried_out(now);
        }
        out.push(o);
    }
    out
}

fn cycle_times(out: &[Output]) -> Vec<CycleTimes> {
    out.iter()
        .filter_map(|o| match o {
            Output::Publish(Message::CycleTimes(t)) => Some(**t),
            _ => None,
        })
        .collect()
}

#[test]
fn each_command_frame_carried_out_is_timed_from_its_sensors_and_the_times_go_out_in_batches() {
    let cycles = CYCLE_TIMES_BATCH as u64 + 2;
    let mut c = config(Mode::Realtime, cycles);
    c.pid = 77;
    let mut g = GatewayCore::new(c, 0);
    up(&mut g, 0);
    let mut drivers = Sender::new();
    let (mut latencies, mut ticks, mut batches) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..cycles {
        let start = (k + 1) * MS;
        // the deadline's wake-up 7 us late
        g.handle_timeout(start + 7_000);
        let out = carry_out(&mut g, start + 8_000);
        ticks.extend(out.iter().filter_map(|o| match o {
            Output::Measured(Measured::TickLate(t)) => Some(*t),
            _ => None,
        }));
        g.handle_frame(&sensors(&mut drivers, k as u32), start + 100_000);
        carry_out(&mut g, start + 110_000);
        g.handle_command(&command(k, 0), start + 200_000);
        if k == 3 {
            // one command missing: the deadline's frame (0.8 ms after the SYNC), its latency
            // not counted
            g.handle_timeout(start + 807_000);
        } else {
            g.handle_command(&command(k, 1), start + 200_000);
        }
        let sent = if k == 3 { 810_000 } else { 250_000 };
        let out = carry_out(&mut g, start + sent);
        latencies.extend(out.iter().filter_map(|o| match o {
            Output::Measured(Measured::Latency(l)) => Some(*l),
            _ => None,
        }));
        batches.extend(cycle_times(&out));
    }
    assert_eq!(ticks, vec![7_000; cycles as usize]);
    assert_eq!(
        latencies.len(),
        cycles as usize - 1,
        "the incomplete cycle is not counted"
    );
    assert!(latencies.iter().all(|&l| l == 140_000), "{latencies:?}");
    let [first] = &batches[..] else {
        panic!("one full batch: {batches:?}")
    };
    assert_eq!(
        (first.pid, first.seq, first.count),
        (77, 0, CYCLE_TIMES_BATCH as u16)
    );
    let t3 = first.cycles[3];
    assert_eq!(
        (t3.cycle, t3.tick_late_ns, t3.latency_ns, t3.complete),
        (3, 7_000, 700_000, false)
    );
    assert!(first.cycles[4].complete);
    // the rest at its end, before its exit
    g.handle_timeout((cycles + 1) * MS);
    let out = carry_out(&mut g, (cycles + 1) * MS);
    let rest = cycle_times(&out);
    assert_eq!(rest.len(), 1, "{out:?}");
    assert_eq!((rest[0].seq, rest[0].count), (1, 2));
    assert_eq!(out.last(), Some(&Output::Exit(Exit::Done)));
}

#[test]
fn the_bus_status_carries_the_transports_counts() {
    let mut g = GatewayCore::new(config(Mode::Lockstep, 200), 0);
    up(&mut g, 0);
    drain(&mut g);
    g.handle_transport_counts(
        &TransportCounts {
            foreign: 4,
            kernel_drops: 9,
            receive_buffer_bytes: 1 << 20,
        },
        MS,
    );
    let mut drivers = Sender::new();
    let mut statuses = Vec::new();
    for _ in 0..100 {
        let k = g.cycle();
        g.handle_frame(&sensors(&mut drivers, k as u32), MS);
        g.handle_command(&command(k, 0), MS);
        g.handle_command(&command(k, 1), MS);
        statuses.extend(drain(&mut g).into_iter().filter_map(|o| match o {
            Output::Publish(Message::BusStatus(b)) => Some(b),
            _ => None,
        }));
        g.handle_timeout(MS);
        drain(&mut g);
    }
    let [b] = &statuses[..] else {
        panic!("{statuses:?}")
    };
    assert_eq!((b.foreign, b.kernel_drops), (4, 9));
    assert!(Core::summary(&g)[1].contains("foreign=4 kernel_drops=9 receive_buffer_bytes=1048576"));
}

#[test]
fn real_time_runs_on_deadlines_and_applies_the_missing_command_rule() {
    let mut g = GatewayCore::new(config(Mode::Realtime, 10), 0);
    up(&mut g, 0);
    assert_eq!(
        g.poll_timeout(),
        Some(MS),
        "the first deadline one period on"
    );
    g.handle_timeout(MS);
    let mut drivers = Sender::new();
    assert_eq!(frames(&drain(&mut g)), [Wire::Sync { cycle: 0 }]);
    assert_eq!(g.poll_timeout(), Some(MS + 300_000), "the sensor deadline");
    // no sensors by the deadline: published incomplete, counted late
    g.handle_timeout(MS + 300_000);
    let out = drain(&mut g);
    let Output::Publish(Message::MuscleSensors(s)) = &out[0] else {
        panic!("{out:?}")
    };
    assert!(!s.muscles[0].valid && !s.muscles[1].valid);
    assert_eq!(g.late_sensors(), 1);
    g.handle_command(&command(0, 0), MS + 400_000);
    assert_eq!(g.poll_timeout(), Some(MS + 800_000), "the command deadline");
    g.handle_timeout(MS + 800_000);
    let out = drain(&mut g);
    let Wire::Command { voltage, .. } = frames(&out)[0] else {
        panic!("{out:?}")
    };
    assert_eq!(voltage[0], 1500);
    assert_eq!(
        voltage[1],
        can_codec::NO_COMMAND,
        "muscle 1 never had a valid command: none to hold"
    );
    assert!(!g.commands_were_complete());
    assert_eq!(g.codec().stats().missing_commands, 1);
    // cycle 1 on time; its sensors complete before the deadline
    assert_eq!(g.poll_timeout(), Some(2 * MS));
    g.handle_timeout(2 * MS + 20_000);
    drain(&mut g);
    g.handle_frame(&sensors(&mut drivers, 1), 2 * MS + 100_000);
    assert!(matches!(
        drain(&mut g)[..],
        [Output::Publish(Message::MuscleSensors(_))]
    ));
    // a wake-up 3.5 periods late skips the deadlines it missed
    assert_eq!(g.status().deadline_misses, 0);
    g.handle_timeout(2 * MS + 820_000);
    drain(&mut g);
    g.handle_timeout(6 * MS + 500_000);
    assert_eq!(g.status().deadline_misses, 3);
    assert_eq!(g.cycle(), 2);
    g.handle_timeout(6 * MS + 800_000);
    drain(&mut g);
    g.handle_timeout(7 * MS + 300_000);
    drain(&mut g);
    assert_eq!(
        g.poll_timeout(),
        Some(7 * MS),
        "the schedule moved on, no burst"
    );
}

#[test]
fn real_time_withholds_commands_while_the_link_is_lost_and_resumes_on_frames() {
    let mut g = GatewayCore::new(config(Mode::Realtime, 100), 0);
    up(&mut g, 0);
    g.handle_timeout(MS);
    let out = drain(&mut g);
    let Output::Send(sync) = out[0] else { panic!() };
    g.handle_send_error(&sync, "Network is down", MS);
    let lost = drain(&mut g);
    assert!(matches!(&lost[0], Output::Log(l) if l.level == Level::Warn
        && l.text == "gateway: CAN bus lost at cycle 0 (send failed: Network is down): commanding stopped"));
    g.handle_timeout(MS + 300_000);
    g.handle_command(&command(0, 0), MS + 400_000);
    g.handle_command(&command(0, 1), MS + 400_000);
    let out = drain(&mut g);
    assert!(frames(&out).is_empty(), "no command while the link is lost");
    assert_eq!(g.link().stats().withheld_commands, 1);
    // the next cycle's sensors bring the link back
    g.handle_timeout(2 * MS);
    drain(&mut g);
    g.handle_frame(&sensors(&mut Sender::new(), 1), 2 * MS + 50_000);
    let out = drain(&mut g);
    // reported on the error stream, like the loss (the operator reads both together)
    assert!(matches!(&out[0], Output::Log(l)
        if l.level == Level::Warn && l.text.contains("CAN bus back at cycle 1")));
    g.handle_command(&command(1, 0), 2 * MS + 60_000);
    g.handle_command(&command(1, 1), 2 * MS + 60_000);
    assert!(matches!(frames(&drain(&mut g))[..], [Wire::Command { .. }]));
    let [_, line] = g.summary_with(TransportCounts::default());
    assert!(
        line.contains(" send_errors=1 ") && line.contains(" outages=1 "),
        "{line}"
    );
    assert!(line.contains(" withheld_commands=1"), "{line}");
}

#[test]
fn lockstep_retries_a_command_frame_it_could_not_send_before_the_next_cycle() {
    let mut g = GatewayCore::new(config(Mode::Lockstep, 10), 0);
    up(&mut g, 0);
    drain(&mut g);
    g.handle_frame(&sensors(&mut Sender::new(), 0), MS);
    g.handle_command(&command(0, 0), MS);
    g.handle_command(&command(0, 1), MS);
    let out = drain(&mut g);
    let Some(Output::Send(cmd)) = out.last() else {
        panic!("{out:?}")
    };
    for attempt in 0..3 {
        g.handle_send_error(cmd, "No buffer space available", MS + attempt);
        drain(&mut g);
        let at = g.poll_timeout().unwrap();
        assert!(at > MS + attempt, "a retry later, not a new cycle");
        g.handle_timeout(at);
        let again = drain(&mut g);
        assert!(matches!(
            frames(&again)[..],
            [Wire::Command { cycle: 0, .. }]
        ));
    }
    assert_eq!(g.link().stats().send_errors, 3);
    let at = g.poll_timeout().unwrap();
    g.handle_timeout(at);
    assert_eq!(frames(&drain(&mut g)), [Wire::Sync { cycle: 1 }]);
}

#[test]
fn lockstep_repeats_the_sync_of_a_cycle_whose_sensors_do_not_come() {
    let mut g = GatewayCore::new(config(Mode::Lockstep, 10), 0);
    up(&mut g, 0);
    drain(&mut g);
    assert_eq!(
        g.poll_timeout(),
        Some(10 * MS),
        "the silence timeout after the SYNC"
    );
    g.handle_timeout(10 * MS);
    let out = drain(&mut g);
    assert!(matches!(&out[0], Output::Log(l) if l.text.contains("lost at cycle 0")));
    assert_eq!(frames(&out), [Wire::Sync { cycle: 0 }]);
    assert_eq!(g.link().stats().sync_repeats, 1);
    g.handle_frame(&sensors(&mut Sender::new(), 0), 11 * MS);
    let out = drain(&mut g);
    assert!(
        out.iter()
            .any(|o| matches!(o, Output::Publish(Message::MuscleSensors(_))))
    );
    assert!(g.link().commanding());
    assert_eq!(
        g.codec().stats().cycles,
        1,
        "a repeated SYNC is no new cycle"
    );
}

#[test]
fn a_system_that_does_not_come_up_ends_the_gateway_with_the_names_missing() {
    let mut g = GatewayCore::new(config(Mode::Lockstep, 10), 0);
    g.handle_heartbeat(&Heartbeat::new("sim", 1), MS);
    let at = g.poll_timeout().unwrap();
    assert_eq!(at, 60_000 * MS);
    g.handle_timeout(at);
    assert_eq!(
        drain(&mut g),
        [Output::Exit(Exit::Failed(
            "no heartbeat within 60 s from: muscle-node-0".into()
        ))]
    );
}

#[test]
fn on_request_cycle_zero_waits_for_the_supervisors_running() {
    let mut c = config(Mode::Lockstep, 10);
    c.start = Start::OnRequest;
    let mut g = GatewayCore::new(c, 0);
    assert!(
        g.takes(shared_types::Topic::SupervisorStatus),
        "from the start: a shell that closed it while gathering would never see the start"
    );
    up(&mut g, 0);
    assert_eq!(g.phase(), Phase::WaitingForStart);
    assert!(!g.takes(shared_types::Topic::Heartbeat));
    let mut st = status(SafetyState::Ready);
    g.handle_supervisor_status(&st, MS);
    assert!(drain(&mut g).is_empty());
    st.safety_state = SafetyState::Running.code();
    g.handle_supervisor_status(&st, 2 * MS);
    let out = drain(&mut g);
    assert!(matches!(&out[..], [Output::Send(f)] if f.id == SYNC_ID));
    assert!(!g.takes(shared_types::Topic::SupervisorStatus));
}

/// Real time: runs cycle `k` (started at (k + 1) ms), with or without its sensor frames and
/// its commands.
fn cycle(g: &mut GatewayCore, drivers: &mut Sender, k: u64, sensors_in: bool, commands_in: bool) {
    let t = (k + 1) * MS;
    g.handle_timeout(t);
    if sensors_in {
        g.handle_frame(&sensors(drivers, k as u32), t + 100_000);
    } else {
        g.handle_timeout(t + 300_000);
    }
    g.handle_command(&command(k, 0), t + 400_000);
    if commands_in {
        g.handle_command(&command(k, 1), t + 500_000);
    } else {
        g.handle_timeout(t + 800_000);
    }
    drain(g);
    assert_eq!(g.cycle(), k + 1);
}

#[test]
fn real_time_raises_an_alarm_when_the_bus_loses_half_its_sensor_cycles_and_ends_it_when_clean() {
    let mut g = GatewayCore::new(config(Mode::Realtime, 1000), 0);
    up(&mut g, 0);
    let mut drivers = Sender::new();
    // one cycle in twenty without its sensors: ridden through
    for k in 0..200 {
        cycle(&mut g, &mut drivers, k, k % 20 != 7, true);
        assert_eq!(g.status().alarm, Alarm::None, "cycle {k}");
    }
    // every other one: never two in a row, and yet the alarm
    let mut alarm_at = None;
    for k in 200..260 {
        cycle(&mut g, &mut drivers, k, k % 2 == 0, true);
        if g.status().alarm != Alarm::None && alarm_at.is_none() {
            alarm_at = Some(k);
        }
    }
    assert!(alarm_at.is_some_and(|k| k < 230), "{alarm_at:?}");
    assert_eq!(g.status().alarm, Alarm::SensorFramesMissing);
    // clean again: the alarm stands until the window holds at most 2 errors
    for k in 260..300 {
        cycle(&mut g, &mut drivers, k, true, true);
        assert_eq!(g.status().alarm, Alarm::SensorFramesMissing, "cycle {k}");
    }
    for k in 300..400 {
        cycle(&mut g, &mut drivers, k, true, true);
    }
    assert_eq!(g.status().alarm, Alarm::None);
}

#[test]
fn real_time_raises_an_alarm_when_commands_miss_their_deadline_beyond_the_bound() {
    let mut c = config(Mode::Realtime, 1000);
    c.command_stream = E2eConfig {
        window_cycles: 50,
        max_errors: 20,
        recover_max_errors: 5,
    };
    let mut g = GatewayCore::new(c, 0);
    up(&mut g, 0);
    let mut drivers = Sender::new();
    // a node down for 20 cycles (restarted): within the bound
    for k in 0..100 {
        cycle(&mut g, &mut drivers, k, true, !(30..50).contains(&k));
        assert_eq!(g.status().alarm, Alarm::None, "cycle {k}");
    }
    // late on most cycles
    for k in 100..140 {
        cycle(&mut g, &mut drivers, k, true, k % 3 == 0);
    }
    assert_eq!(g.status().alarm, Alarm::CommandsMissing);
    let (sensors, commands) = g.streams();
    assert_eq!(sensors.errors(), 0);
    assert!(commands.errors() > 20);
    // lockstep judges nothing (it waits for every input)
    let mut l = GatewayCore::new(config(Mode::Lockstep, 5), 0);
    up(&mut l, 0);
    drain(&mut l);
    assert_eq!(l.streams().0.state(), E2eState::NoData);
}

#[test]
fn supervised_a_muscles_command_is_taken_only_from_its_node_as_the_supervisor_started_it() {
    let mut c = config(Mode::Lockstep, 10);
    c.supervision = Some(crate::Supervision::by(5));
    let mut g = GatewayCore::new(c, 0);
    let mut st = status(SafetyState::Running);
    st.process_count = 2;
    for (i, (name, pid)) in [("muscle-node-0", 70), ("muscle-node-1", 71)]
        .into_iter()
        .enumerate()
    {
        st.processes[i].name = Heartbeat::name_field(name);
        st.processes[i].pid = pid;
    }
    g.handle_supervisor_status(&st, 0);
    up(&mut g, 0);
    let mut drivers = Sender::new();
    drain(&mut g);
    g.handle_frame(&sensors(&mut drivers, 0), MS / 10);
    drain(&mut g);
    assert!(matches!(g.phase(), Phase::Commands { .. }));
    // an impostor's commands for both muscles, one of them with the payload of the right node
    for sender in [crate::Sender::Pid(99), crate::Sender::Unknown] {
        g.handle_command_from(&command(0, 0), sender, MS / 5);
        g.handle_command_from(&command(0, 1), crate::Sender::Pid(70), MS / 5);
    }
    assert!(
        matches!(g.phase(), Phase::Commands { .. }),
        "none of them taken"
    );
    assert_eq!(g.foreign_commands(), 4);
    assert_eq!(g.status().rejected_inputs, 4);
    let said: Vec<String> = drain(&mut g)
        .into_iter()
        .filter_map(|o| match o {
            Output::Log(l) if l.level == Level::Warn => Some(l.text),
            _ => None,
        })
        .collect();
    assert_eq!(
        said,
        [
            "a command for muscle 0 from pid 99, not its node (pid 70): dropped",
            "a command for muscle 1 from pid 70, not its node (pid 71): dropped",
            "a command for muscle 0 from an unknown process, not its node (pid 70): dropped",
            "a command for muscle 1 from pid 70, not its node (pid 71): dropped",
        ],
        "told when the sender changes"
    );
    // each node's own: the cycle completes
    g.handle_command_from(&command(0, 0), crate::Sender::Pid(70), MS / 4);
    g.handle_command_from(&command(0, 1), crate::Sender::Pid(71), MS / 4);
    let out = drain(&mut g);
    assert!(
        out.iter()
            .any(|o| matches!(o, Output::Send(f) if f.id == COMMAND_ID)),
        "{out:?}"
    );
    // a restarted node: its new pid comes with the next status
    st.processes[0].pid = 80;
    g.handle_supervisor_status(&st, MS);
    g.handle_command_from(&command(1, 0), crate::Sender::Pid(70), MS);
    assert_eq!(g.foreign_commands(), 5, "the old pid is nobody's now");
    // a status that names the impostor as muscle 0's node, published by the impostor (its
    // payload as newer as the supervisor's): refused, so the impostor's commands stay dropped
    let mut forged = st;
    forged.processes[0].pid = 99;
    forged.time_ns = 2 * MS;
    g.handle_supervisor_status_from(&forged, crate::Sender::Pid(99), 2 * MS);
    g.handle_command_from(&command(1, 0), crate::Sender::Pid(99), 2 * MS);
    assert_eq!(g.foreign_commands(), 6, "the forged status named nobody");
    // the supervisor's own (from its pid, 5) is taken
    g.handle_supervisor_status_from(&forged, crate::Sender::Pid(5), 2 * MS);
    g.handle_command_from(&command(1, 0), crate::Sender::Pid(99), 2 * MS);
    assert_eq!(g.foreign_commands(), 6);
}

#[test]
fn unsupervised_any_sender_is_taken() {
    let mut g = GatewayCore::new(config(Mode::Lockstep, 10), 0);
    up(&mut g, 0);
    let mut drivers = Sender::new();
    drain(&mut g);
    g.handle_frame(&sensors(&mut drivers, 0), MS / 10);
    drain(&mut g);
    g.handle_command_from(&command(0, 0), crate::Sender::Unknown, MS / 5);
    g.handle_command_from(&command(0, 1), crate::Sender::Pid(5), MS / 5);
    assert_eq!(g.foreign_commands(), 0);
    assert!(!matches!(g.phase(), Phase::Commands { .. }));
}

/// Lockstep: one whole cycle of `g` at `now` (its SYNC is out).
fn lockstep_cycle(g: &mut GatewayCore, drivers: &mut Sender, now: Nanos) {
    let k = g.cycle();
    g.handle_frame(&sensors(drivers, k as u32), now);
    g.handle_command(&command(k, 0), now);
    g.handle_command(&command(k, 1), now);
    drain(g);
    g.handle_timeout(now);
}

#[test]
fn lockstep_does_not_run_ahead_of_a_recorder_it_hears_and_goes_on_when_it_is_silent() {
    let mut g = GatewayCore::new(config(Mode::Lockstep, 100), 0);
    assert!(g.takes(Topic::RecorderProgress));
    let progress = |cycle| RecorderProgress { cycle, pid: 9 };
    g.handle_recorder_progress(&progress(0), 0);
    up(&mut g, MS);
    let mut drivers = Sender::new();
    drain(&mut g);
    for _ in 0..=RECORDER_LAG_CYCLES {
        lockstep_cycle(&mut g, &mut drivers, 2 * MS);
    }
    let waiting = g.cycle();
    assert_eq!(waiting, RECORDER_LAG_CYCLES + 1);
    assert_eq!(g.phase(), Phase::WaitingForRecorder { since: 2 * MS });
    assert!(
        drain(&mut g).is_empty(),
        "no SYNC while the recorder is behind"
    );
    // the recorder catches up by one: the next cycle begins
    g.handle_recorder_progress(&progress(1), 3 * MS);
    assert_eq!(
        frames(&drain(&mut g)),
        [Wire::Sync {
            cycle: waiting as u32
        }]
    );
    lockstep_cycle(&mut g, &mut drivers, 3 * MS);
    assert!(matches!(g.phase(), Phase::WaitingForRecorder { .. }));
    // silent for a second: the run goes on, said once
    assert_eq!(g.poll_timeout(), Some(3 * MS + RECORDER_SILENT_NS));
    g.handle_timeout(3 * MS + RECORDER_SILENT_NS);
    let out = drain(&mut g);
    assert!(
        matches!(&out[0], Output::Log(l) if l.text.contains("recorder has been silent")),
        "{out:?}"
    );
    assert_eq!(frames(&out).len(), 1, "the SYNC");
    for _ in 0..5 {
        lockstep_cycle(&mut g, &mut drivers, 2 * RECORDER_SILENT_NS);
    }
    assert!(matches!(g.phase(), Phase::Sensors { .. }), "not waited for");
    // a progress of a cycle not yet begun (forged, or far ahead) is rejected: a recorder
    // heard again is waited for as before, and nothing wraps
    let mut g = GatewayCore::new(config(Mode::Lockstep, 100), 0);
    g.handle_recorder_progress(&progress(0), 0);
    up(&mut g, MS);
    drain(&mut g);
    for forged in [u64::MAX, u64::MAX - RECORDER_LAG_CYCLES / 2, 50] {
        g.handle_recorder_progress(&progress(forged), MS);
    }
    assert_eq!(g.status().rejected_inputs, 3);
    for _ in 0..=RECORDER_LAG_CYCLES {
        lockstep_cycle(&mut g, &mut drivers, 2 * MS);
    }
    assert!(matches!(g.phase(), Phase::WaitingForRecorder { .. }));
    // real time never waits
    let mut rt = GatewayCore::new(config(Mode::Realtime, 100), 0);
    assert!(!rt.takes(Topic::RecorderProgress));
    rt.handle_recorder_progress(&progress(0), 0);
    assert!(!rt.behind_recorder(0));
}

#[test]
fn real_time_commands_no_muscle_in_a_cycle_finished_beyond_the_hold_after_its_own_stall() {
    // a cycle stalled after its sensors and muscle 0's command: its deadline handled `late` on
    let finish_late = |late: Nanos| {
        let mut g = GatewayCore::new(config(Mode::Realtime, 10), 0);
        up(&mut g, 0);
        let mut drivers = Sender::new();
        cycle(&mut g, &mut drivers, 0, true, true);
        g.handle_timeout(2 * MS);
        g.handle_frame(&sensors(&mut drivers, 1), 2 * MS + 100_000);
        g.handle_command(&command(1, 0), 2 * MS + 400_000);
        drain(&mut g);
        g.handle_timeout(2 * MS + late);
        let out = drain(&mut g);
        assert_eq!(g.cycle(), 2, "the cycle is over either way");
        let commands: Vec<[i16; 2]> = frames(&out)
            .into_iter()
            .filter_map(|f| match f {
                Wire::Command {
                    cycle: 1, voltage, ..
                } => Some([voltage[0], voltage[1]]),
                _ => None,
            })
            .collect();
        commands
    };
    // within the hold (3 cycles): the frame goes late, muscle 0's command and 1's hold in it
    let within = finish_late(2 * MS + 800_000);
    assert_eq!(within.len(), 1);
    assert!(
        within[0].iter().all(|&v| v != can_codec::NO_COMMAND),
        "{within:?}"
    );
    // 300 ms on: its commands and holds were made before what came meanwhile; the frame of
    // the cycle commands no muscle (the drivers hold or cut as their watchdog says)
    assert_eq!(
        finish_late(300 * MS),
        vec![[can_codec::NO_COMMAND, can_codec::NO_COMMAND]]
    );
}

/// Frames on the bus made without the run's key: one alone is said (a corruption that passes
/// the CRC fails the MAC too), two within the window are the alarm, which ends once the window
/// passes without one. The true frames go on being taken throughout.
#[test]
fn forged_frames_on_the_bus_are_said_and_two_within_the_window_are_the_alarm() {
    let secret = can_codec::BusSecret([1; can_codec::BUS_KEY_BYTES]);
    let mut c = config(Mode::Realtime, 5000);
    c.codec.bus_secret = secret;
    let mut g = GatewayCore::new(c, 0);
    up(&mut g, 0);
    let mut drivers = Sender::keyed(secret.key());
    let mut forger = Sender::new();
    let mut said = Vec::new();
    let mut alarms = Vec::new();
    for k in 0..2200u64 {
        let t = (k + 1) * MS;
        g.handle_timeout(t);
        // the forger's sensor frames of the cycle, before the drivers'
        if k == 10 || k == 400 || k == 900 {
            g.handle_frame(&sensors(&mut forger, k as u32), t + 50_000);
        }
        g.handle_frame(&sensors(&mut drivers, k as u32), t + 100_000);
        g.handle_command(&command(k, 0), t + 400_000);
        g.handle_command(&command(k, 1), t + 400_000);
        for o in drain(&mut g) {
            if let Output::Log(l) = o {
                said.push((k, l.text.clone()));
            }
        }
        alarms.push(g.status().alarm);
    }
    assert_eq!(g.bus_counters().map(|c| c.mac), Some(3));
    assert!(
        g.late_sensors() == 0,
        "the true sensors were taken every cycle"
    );
    // one alone: said, no alarm
    assert!(alarms[10..400].iter().all(|&a| a == Alarm::None));
    assert!(
        said.iter()
            .any(|(k, t)| *k == 10 && t.contains("frames forged on the bus at cycle 10"))
    );
    // the second within the window: the alarm, standing while the last is within it
    assert!(alarms[400..1900].iter().all(|&a| a == Alarm::ForgedFrames));
    // (the third is within the window of the second: said no more)
    assert!(!said.iter().any(|(k, _)| *k == 400 || *k == 900));
    // the window after the last passed: clear
    assert!(alarms[1900..].iter().all(|&a| a == Alarm::None));
}
