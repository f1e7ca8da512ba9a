use shared_types::{
    Alarm, MAX_MUSCLES, MAX_PROCESSES, MuscleReference as WireReference, ProcessStatus,
};

use super::*;
use crate::MS;
use crate::testing::{drain, gains, robot};

fn node(mode: Mode, controller: ControllerKind) -> MuscleNodeCore {
    let r = robot("anthrob.toml");
    let g = gains();
    MuscleNodeCore::new(
        MuscleNodeConfig::new(&r, &g, 3, mode, 500),
        &r,
        &g,
        controller,
    )
}

fn sensors(cycle: u64, force_n: f64) -> MuscleSensors {
    let mut s = MuscleSensors {
        cycle,
        muscle_count: 11,
        has_elbow: true,
        elbow_rad: 0.5,
        muscles: [MuscleSensor::default(); MAX_MUSCLES],
    };
    for (i, m) in s.muscles.iter_mut().enumerate().take(11) {
        // noise-like: never the same reading twice in a row
        m.force_n = force_n + (cycle % 7) as f64 * 0.01 + i as f64 * 0.001;
        m.valid = true;
    }
    s
}

fn references(cycle: u64, force_n: f64) -> MuscleReferences {
    MuscleReferences {
        cycle,
        muscle_count: 11,
        controller: ControllerKind::AdJfmf.code(),
        qp_outcome: 0,
        joint_error: [0.0; 4],
        joint_weight_norm: 0.0,
        muscle_weight_norm: 0.0,
        torque_margin_nm: 0.75,
        muscles: [WireReference {
            force_n,
            lr_m_s: 0.0,
            length_rate_m_s: 0.0,
            valid: true,
        }; MAX_MUSCLES],
    }
}

fn status(state: SafetyState, controller: ControllerKind) -> SupervisorStatus {
    SupervisorStatus {
        cycle: 0,
        time_ns: 0,
        safety_state: state.code(),
        reason: [0; 96],
        controller: controller.code(),
        events: 0,
        process_count: 0,
        processes: [ProcessStatus::default(); MAX_PROCESSES],
    }
}

fn commands(n: &mut MuscleNodeCore) -> Vec<MuscleCommand> {
    drain(n)
        .into_iter()
        .filter_map(|o| match o {
            Output::Publish(Message::MuscleCommand(c)) => Some(c),
            _ => None,
        })
        .collect()
}

#[test]
fn lockstep_waits_for_the_references_the_schedule_makes_active() {
    let mut n = node(Mode::Lockstep, ControllerKind::AdJfmf);
    n.handle_sensors(&sensors(0, 20.0), 0);
    let c = commands(&mut n);
    assert_eq!(
        (c.len(), c[0].cycle, c[0].muscle),
        (1, 0, 3),
        "cycle 0 needs none"
    );
    // cycle 1 needs the references of cycle 0
    n.handle_sensors(&sensors(1, 20.0), 0);
    assert!(n.needs_references());
    assert!(commands(&mut n).is_empty());
    assert!(n.waits_for_references());
    n.handle_references(&references(0, 40.0), 0);
    for k in 2..=6 {
        n.handle_sensors(&sensors(k, 20.0), 0);
    }
    // cycles 1 to 5 run on them; 6 waits for those of cycle 5
    let c = commands(&mut n);
    assert_eq!(
        c.iter().map(|c| c.cycle).collect::<Vec<_>>(),
        [1, 2, 3, 4, 5]
    );
    assert!(n.waits_for_references());
    assert!(c.iter().all(|c| c.voltage_v > 0.0), "pulling towards 40 N");
    n.handle_references(&references(5, 40.0), 0);
    assert_eq!(commands(&mut n).len(), 1);
    assert!(!n.waits_for_references());
}

#[test]
fn lockstep_goes_on_when_the_references_it_waits_for_can_no_longer_come() {
    let mut n = node(Mode::Lockstep, ControllerKind::AdJfmf);
    // a node started late: the references of cycle 0 went out before it subscribed
    n.handle_references(&references(5, 40.0), 0);
    n.handle_sensors(&sensors(1, 20.0), 0);
    assert_eq!(commands(&mut n).len(), 1);
    assert_eq!(n.status().late_inputs, 1);
}

#[test]
fn real_time_takes_the_newest_references_and_counts_a_late_high_level() {
    let mut n = node(Mode::Realtime, ControllerKind::AdJfmf);
    n.handle_sensors(&sensors(0, 20.0), 0);
    n.handle_sensors(&sensors(1, 20.0), 0);
    assert_eq!(commands(&mut n).len(), 2, "no waiting in real time");
    assert_eq!(n.status().late_inputs, 1);
    n.handle_references(&references(0, 40.0), 0);
    n.handle_references(&references(5, 60.0), 0);
    // at cycle 11 the newest up to 10 (5 here) is taken
    n.handle_sensors(&sensors(11, 20.0), 0);
    assert_eq!(commands(&mut n).len(), 1);
    assert_eq!(n.status().late_inputs, 1);
}

#[test]
fn a_safe_stop_holds_the_pretension_and_switches_the_force_law() {
    let mut n = node(Mode::Realtime, ControllerKind::AdJfmf);
    assert_eq!(n.status().law, 1, "DSC's force law");
    n.handle_references(&references(0, 100.0), 0);
    n.handle_supervisor_status(&status(SafetyState::Running, ControllerKind::AdJfmf), 0);
    n.handle_sensors(&sensors(1, 10.0), 0);
    let tracking = commands(&mut n)[0].voltage_v;
    // a switch to CFC is taken in a safe stop only
    n.handle_supervisor_status(&status(SafetyState::Running, ControllerKind::Cfc), 0);
    assert_eq!(n.law(), LowLevelKind::Dsc);
    n.handle_supervisor_status(&status(SafetyState::SafeStop, ControllerKind::Cfc), 0);
    assert_eq!((n.law(), n.status().law), (LowLevelKind::Cfc, 0));
    n.handle_sensors(&sensors(2, 10.0), 0);
    let passive = commands(&mut n)[0].voltage_v;
    assert_eq!(n.guard().mode(), GuardMode::SafeStop);
    assert!(
        passive.abs() < tracking.abs(),
        "at its pretension ({passive} V), not pulling to 100 N ({tracking} V)"
    );
    // a status whose state is no state is rejected and changes nothing
    let mut bad = status(SafetyState::Running, ControllerKind::Cfc);
    bad.safety_state = 77;
    n.handle_supervisor_status(&bad, 0);
    assert_eq!(n.status().rejected_inputs, 1);
    assert_eq!(n.guard().mode(), GuardMode::SafeStop);
}

#[test]
fn invalid_sensors_beyond_the_bound_raise_the_alarm() {
    let mut n = node(Mode::Realtime, ControllerKind::AdJfmf);
    for k in 0..30 {
        let mut s = sensors(k, 20.0);
        s.muscles[3].force_n = f64::NAN;
        n.handle_sensors(&s, 0);
        let c = commands(&mut n);
        assert_eq!(c[0].voltage_v, 0.0, "an invalid input gets 0 V");
    }
    assert_eq!(n.status().alarm, Alarm::InvalidInputs);
    assert_eq!(n.status().rejected_inputs, 30);
    assert!(n.summary()[0].contains("30 sensor samples invalid"));
}

#[test]
fn a_node_that_slept_through_a_stall_holds_its_muscle_passive_until_a_resume() {
    let mut n = node(Mode::Realtime, ControllerKind::AdJfmf);
    n.handle_supervisor_status(&status(SafetyState::Running, ControllerKind::AdJfmf), 0);
    let mut tracking = 0.0;
    for k in 0..=100 {
        if k % 5 == 0 {
            n.handle_references(&references(k, 100.0), 0);
        }
        n.handle_sensors(&sensors(k, 10.0), 0);
        tracking = commands(&mut n)[0].voltage_v;
    }
    assert_eq!(n.guard().mode(), GuardMode::Tracking);
    // 100 cycles missed are no stall (the node goes on tracking), but samples lost on the
    // way: beyond the window's bound of the stream's supervision, the alarm
    n.handle_references(&references(200, 100.0), 0);
    n.handle_sensors(&sensors(201, 10.0), 0);
    commands(&mut n);
    assert_eq!(n.guard().mode(), GuardMode::Tracking);
    assert_eq!(n.status().alarm, Alarm::InvalidInputs);
    // the window (100): 99 of them, and the sample that came
    assert_eq!(n.guard().stream().counts(), (99, 0));
    // stopped for 2 s: the samples its buffer kept end at cycle 2201, fresh references
    // wait; beyond the window of cycles, the first two are rejected, the third is the
    // stream's new base
    n.handle_references(&references(2200, 100.0), 0);
    for k in 2199..=2201 {
        n.handle_sensors(&sensors(k, 10.0), 0);
    }
    let c = commands(&mut n);
    assert_eq!(c.len(), 1);
    // the two samples, and the references (theirs is a stream of its own, with its own run)
    assert_eq!(n.status().rejected_inputs, 3);
    let after = c[0].voltage_v;
    assert_eq!(n.status().alarm, Alarm::Stalled);
    assert_ne!(n.guard().mode(), GuardMode::Tracking);
    assert!(
        after.abs() < tracking.abs(),
        "at its pretension ({after} V), not pulling to 100 N ({tracking} V)"
    );
    // fresh references do not end it; the safe stop its alarm brings clears the alarm (a
    // resume is then possible), the resume ends it
    for k in 2202..2210 {
        if k % 5 == 0 {
            n.handle_references(&references(k, 100.0), 0);
        }
        n.handle_sensors(&sensors(k, 10.0), 0);
        commands(&mut n);
    }
    assert_eq!(n.status().alarm, Alarm::Stalled);
    assert_ne!(n.guard().mode(), GuardMode::Tracking);
    n.handle_supervisor_status(&status(SafetyState::SafeStop, ControllerKind::AdJfmf), 0);
    assert_eq!(n.status().alarm, Alarm::None);
    n.handle_references(&references(2210, 100.0), 0);
    n.handle_sensors(&sensors(2211, 10.0), 0);
    commands(&mut n);
    assert_eq!(n.guard().mode(), GuardMode::SafeStop);
    n.handle_supervisor_status(&status(SafetyState::Running, ControllerKind::AdJfmf), 0);
    n.handle_sensors(&sensors(2212, 10.0), 0);
    commands(&mut n);
    assert_eq!(n.guard().mode(), GuardMode::Tracking);
}

#[test]
fn in_lockstep_a_jump_of_the_cycle_is_no_stall() {
    let mut n = node(Mode::Lockstep, ControllerKind::AdJfmf);
    n.handle_sensors(&sensors(0, 10.0), 0);
    commands(&mut n);
    n.handle_references(&references(499, 40.0), 0);
    n.handle_sensors(&sensors(500, 10.0), 0);
    assert_eq!(commands(&mut n).len(), 1);
    assert_eq!(n.status().alarm, Alarm::None);
}

#[test]
fn a_node_whose_sensors_stopped_for_longer_than_the_bound_slept_through_a_stall() {
    let running = status(SafetyState::Running, ControllerKind::AdJfmf);
    let mut n = node(Mode::Realtime, ControllerKind::AdJfmf);
    n.handle_supervisor_status(&running, 0);
    n.handle_references(&references(0, 40.0), 0);
    n.handle_sensors(&sensors(1, 10.0), MS);
    commands(&mut n);
    // the next cycle's sensors 150 ms later (the gateway stalled): no cycle skipped, but the
    // muscle went without commands for 150 ms
    n.handle_sensors(&sensors(2, 10.0), 151 * MS);
    commands(&mut n);
    assert_eq!(n.status().alarm, Alarm::Stalled);
    // 100 ms are ridden through
    let mut m = node(Mode::Realtime, ControllerKind::AdJfmf);
    m.handle_supervisor_status(&running, 0);
    m.handle_sensors(&sensors(1, 10.0), MS);
    m.handle_sensors(&sensors(2, 10.0), 101 * MS);
    commands(&mut m);
    assert_eq!(m.status().alarm, Alarm::None);
}

#[test]
fn a_silent_sensor_stream_is_lost_samples_when_the_node_is_awake_and_its_own_stall_when_not() {
    let running = status(SafetyState::Running, ControllerKind::AdJfmf);
    let mut n = node(Mode::Realtime, ControllerKind::AdJfmf);
    n.handle_supervisor_status(&running, 0);
    for k in 0..200 {
        n.handle_sensors(&sensors(k, 10.0), k * MS);
        commands(&mut n);
    }
    assert_eq!(n.status().alarm, Alarm::None);
    // the samples stop; the node's timer comes on time
    let due = n.poll_timeout().unwrap();
    assert_eq!(due, 199 * MS + SENSOR_SILENCE_MS * MS);
    n.handle_timeout(due);
    assert_eq!(n.status().alarm, Alarm::InvalidInputs);
    // the window's 100 of them
    assert_eq!(n.guard().stream().counts().0, 100);
    // they come again, 100 ms on: the muscle went that long without a command, a stall of
    // the node's (passive until a resume), and the stream's supervision starts over
    n.handle_sensors(&sensors(200 + SENSOR_SILENCE_MS, 10.0), due + MS);
    commands(&mut n);
    assert_eq!(n.status().alarm, Alarm::Stalled);
    assert_eq!(n.guard().stream().errors(), 0);

    // the node itself held (its timer fires 30 ms late): no loss of the stream
    let mut h = node(Mode::Realtime, ControllerKind::AdJfmf);
    h.handle_supervisor_status(&running, 0);
    for k in 0..200 {
        h.handle_sensors(&sensors(k, 10.0), k * MS);
        commands(&mut h);
    }
    h.handle_timeout(h.poll_timeout().unwrap() + 30 * MS);
    assert_eq!(h.guard().stream().errors(), 0);
    assert_eq!(h.status().alarm, Alarm::None);
    // lockstep waits: no timer for the sensors
    let l = node(Mode::Lockstep, ControllerKind::AdJfmf);
    assert_eq!(l.poll_timeout(), None);
}
