use muscle_model::MuscleModel;
use shared_types::JointState;

use super::*;
use crate::testing::{deploy, drain, gains, robot};

fn core(kind: ControllerKind, pid: u32) -> ControllerCore {
    let r = robot("anthrob.toml");
    let g = gains();
    let model = MuscleModel::load(deploy().join("models/anthrob.json")).unwrap();
    let high = HighLevel::new(kind, &r, model, &g).unwrap();
    ControllerCore::new(
        high,
        ControllerConfig::new(r.muscle_count(), 5, 1e-3, pid),
        0,
    )
}

fn state(cycle: u64, valid: bool) -> JointState {
    JointState {
        cycle,
        valid,
        shoulder_wxyz: [1.0, 0.0, 0.0, 0.0],
        elbow_rad: 0.3,
        q_dot: [0.0; 4],
        frame_age_s: 0.0,
    }
}

fn reference(cycle: u64) -> Reference {
    Reference {
        cycle,
        shoulder_wxyz: [(0.95f64).sqrt(), (0.05f64).sqrt(), 0.0, 0.0],
        elbow_rad: 0.5,
        ..Reference::default()
    }
}

fn published(c: &mut ControllerCore) -> (Vec<MuscleReferences>, Vec<Box<AdaptiveWeights>>) {
    let mut refs = Vec::new();
    let mut weights = Vec::new();
    for o in drain(c) {
        match o {
            Output::Publish(Message::MuscleReferences(r)) => refs.push(*r),
            Output::Publish(Message::AdaptiveWeights(w)) => weights.push(w),
            _ => {}
        }
    }
    (refs, weights)
}

#[test]
fn every_fifth_estimate_with_its_reference_gives_the_muscle_references() {
    let mut c = core(ControllerKind::AdJfmf, 1);
    for k in 0..11 {
        c.handle_joint_state(&state(k, k != 5), 0);
        c.handle_reference(&reference(k), 0);
    }
    let (refs, _) = published(&mut c);
    assert_eq!(refs.iter().map(|r| r.cycle).collect::<Vec<_>>(), [0, 5, 10]);
    assert!(
        refs[0].muscles[..11]
            .iter()
            .all(|m| m.valid && m.force_n >= 0.0)
    );
    assert!(
        refs[1].muscles[..11].iter().all(|m| !m.valid),
        "no valid estimate: the muscles keep what they have"
    );
    assert_eq!(c.qp_counts().solves, 2);
}

#[test]
fn a_fresh_controller_takes_over_another_processs_weights_and_only_then_publishes_its_own() {
    // a controller that has learnt for a while
    let mut old = core(ControllerKind::AdJfmf, 1);
    old.handle_timeout(1_000 * MS);
    for k in (0..400).step_by(5) {
        old.handle_joint_state(&state(k, true), 0);
        old.handle_reference(&reference(k), 0);
    }
    let (_, weights) = published(&mut old);
    let w = weights.last().expect("published every 100 ms");
    assert!(old.weight_norms().1 > 0.0);

    let mut new = core(ControllerKind::AdJfmf, 2);
    assert!(new.takes_checkpoints());
    // its own, a CFC controller's: refused
    let mut own = w.clone();
    own.pid = 2;
    new.handle_checkpoint(&own, 10);
    let mut cfc = w.clone();
    cfc.controller = ControllerKind::Cfc.code();
    new.handle_checkpoint(&cfc, 20);
    assert!(new.takes_checkpoints());
    new.handle_checkpoint(w, 30);
    assert!(!new.takes_checkpoints());
    let logs: Vec<String> = drain(&mut new)
        .into_iter()
        .filter_map(|o| match o {
            Output::Log(l) => Some(l.text),
            _ => None,
        })
        .collect();
    assert_eq!(logs.len(), 2, "{logs:?}");
    assert!(
        logs[0].contains("another controller's (cfc)"),
        "{}",
        logs[0]
    );
    assert!(
        logs[1].starts_with("took over the adaptive weights"),
        "{}",
        logs[1]
    );
    let n = usize::from(w.muscle_neurons);
    for (taken, sent) in new.high_level().weights().1.zip(&w.muscle) {
        assert_eq!(taken, &sent[..n], "the checkpoint's weights, exactly");
    }
}

#[test]
fn without_a_checkpoint_the_window_closes_and_the_controller_publishes_its_own() {
    let mut c = core(ControllerKind::AdJf, 1);
    c.handle_joint_state(&state(0, true), 0);
    c.handle_reference(&reference(0), 0);
    assert!(
        published(&mut c).1.is_empty(),
        "not while it may still take over"
    );
    assert_eq!(c.poll_timeout(), Some(1_000 * MS));
    c.handle_timeout(1_000 * MS);
    assert!(!c.takes_checkpoints());
    c.handle_joint_state(&state(100, true), 0);
    c.handle_reference(&reference(100), 0);
    assert_eq!(published(&mut c).1.len(), 1);
    // a non-adaptive controller has nothing to take over
    assert!(!core(ControllerKind::Dsc, 1).takes_checkpoints());
}

#[test]
fn a_joint_error_beyond_the_safety_bound_while_running_raises_the_alarm() {
    let r = robot("anthrob.toml");
    let g = gains();
    let model = MuscleModel::load(deploy().join("models/anthrob.json")).unwrap();
    let high = HighLevel::new(ControllerKind::Cfc, &r, model, &g).unwrap();
    let mut config = ControllerConfig::new(r.muscle_count(), 5, 1e-3, 1);
    config.max_joint_error_rad = 0.6;
    let mut c = ControllerCore::new(high, config, 0);
    // an estimate within the bound (0.45 rad of shoulder) arms it, then one a rad of elbow
    // further
    let mut k = 0;
    let mut step = |c: &mut ControllerCore, elbow_rad: f64| {
        let mut s = state(k, true);
        s.elbow_rad = elbow_rad;
        c.handle_joint_state(&s, 0);
        c.handle_reference(&reference(k), 0);
        published(c);
        k += 5;
    };
    for _ in 0..crate::tracking::ARM_STEPS {
        step(&mut c, 0.5);
    }
    for _ in 0..9 {
        step(&mut c, 1.5);
    }
    assert_eq!(c.status().alarm, Alarm::None, "nine steps ridden through");
    step(&mut c, 1.5);
    assert_eq!(c.status().alarm, Alarm::TrackingError);
    // the safe stop it brings clears it
    let st = shared_types::SupervisorStatus {
        cycle: 0,
        time_ns: 0,
        safety_state: shared_types::SafetyState::SafeStop.code(),
        reason: [0; 96],
        controller: ControllerKind::Cfc.code(),
        events: 0,
        process_count: 0,
        processes: [shared_types::ProcessStatus::default(); shared_types::MAX_PROCESSES],
    };
    c.handle_message(&Message::SupervisorStatus(std::sync::Arc::new(st)), 0);
    assert_eq!(c.status().alarm, Alarm::None);
}

fn status(state: shared_types::SafetyState) -> Message {
    Message::SupervisorStatus(std::sync::Arc::new(shared_types::SupervisorStatus {
        cycle: 0,
        time_ns: 0,
        safety_state: state.code(),
        reason: [0; 96],
        controller: ControllerKind::Cfc.code(),
        events: 0,
        process_count: 0,
        processes: [shared_types::ProcessStatus::default(); shared_types::MAX_PROCESSES],
    }))
}

/// The joint errors of the steps on a sagged arm (the estimate 0.2 rad of elbow and 0.45 of
/// shoulder from the reference: an error of 0.3), after the given supervisor states.
fn errors_on_a_sagged_arm(states: &[shared_types::SafetyState], steps: u64) -> Vec<f64> {
    let mut c = core(ControllerKind::Cfc, 1);
    for &s in states {
        c.handle_message(&status(s), 0);
    }
    (0..steps)
        .map(|i| {
            c.handle_joint_state(&state(5 * i, true), 0);
            c.handle_reference(&reference(5 * i), 0);
            let (refs, _) = published(&mut c);
            let e = refs[0].joint_error;
            (e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + e[3] * e[3]).sqrt()
        })
        .collect()
}

#[test]
fn a_resume_rejoins_the_trajectory_from_the_arm_and_a_start_does_not() {
    use shared_types::SafetyState::{Fault, Ready, Running, SafeStop};
    let full = errors_on_a_sagged_arm(&[Ready, Running], 1);
    assert!(
        (full[0] - 0.3).abs() < 1e-9,
        "a start runs on the trajectory: {}",
        full[0]
    );
    for stop in [SafeStop, Fault] {
        let e = errors_on_a_sagged_arm(&[Running, stop, Running], 200);
        assert!(
            e[0] < 1e-9,
            "the first step after the resume starts from the arm: {}",
            e[0]
        );
        // the quintic: still within a tenth of the offset after 5 % of the way (0.5 s min.)
        assert!(e[5] < 0.1 * full[0], "{}", e[5]);
        assert!(
            e.windows(2).all(|w| w[1] >= w[0] - 1e-12),
            "the offset grows back"
        );
        assert!(
            (e[199] - full[0]).abs() < 1e-9,
            "then the trajectory itself"
        );
    }
    // a safe stop that is not resumed leaves nothing pending for a later start
    let e = errors_on_a_sagged_arm(&[SafeStop, Ready, Running], 1);
    assert!((e[0] - full[0]).abs() < 1e-12);
}

#[test]
fn the_adaptive_weights_are_frozen_while_the_muscles_are_passive() {
    use shared_types::SafetyState::{Running, SafeStop};
    let mut c = core(ControllerKind::AdJfmf, 1);
    let mut k = 0;
    let mut steps = |c: &mut ControllerCore, n: u64| {
        for _ in 0..n {
            let mut s = state(k, true);
            s.q_dot = [0.3, -0.2, 0.1, 0.4];
            c.handle_joint_state(&s, 0);
            c.handle_reference(&reference(k), 0);
            published(c);
            k += 5;
        }
        c.weight_norms()
    };
    c.handle_message(&status(Running), 0);
    let running = steps(&mut c, 20);
    assert!(
        running.0 > 0.0 && running.1 > 0.0,
        "they adapt while running: {running:?}"
    );
    c.handle_message(&status(SafeStop), 0);
    let stopped = steps(&mut c, 20);
    assert_eq!(stopped, running, "not while the arm sags");
    c.handle_message(&status(Running), 0);
    let resumed = steps(&mut c, 20);
    assert_ne!(resumed, stopped, "again after the resume");
}

/// A JF+MF controller learning the muscle lengths on, and its offline model.
fn learning_core() -> (ControllerCore, MuscleModel) {
    let r = robot("anthrob.toml");
    let mut g = gains();
    g.online_learning = Some(muscle_model::online::OnlineSettings::default());
    let model = MuscleModel::load(deploy().join("models/anthrob.json")).unwrap();
    let high = HighLevel::new(ControllerKind::AdJfmf, &r, model.clone(), &g).unwrap();
    let core = ControllerCore::new(high, ControllerConfig::new(r.muscle_count(), 5, 1e-3, 1), 0);
    (core, model)
}

/// A sample at a shoulder swung by `swing_rad` about x, its lengths the model's own plus 1 mm.
fn length_sample(cycle: u64, swing_rad: f64, model: &MuscleModel) -> Message {
    let q = UnitQuaternion::from_axis_angle(&nalgebra::Vector3::x_axis(), swing_rad);
    let alpha = Configuration {
        shoulder: q,
        elbow_rad: 0.5,
    };
    let mut lengths_m = [0.0; MAX_MUSCLES];
    model.lengths(&alpha, &mut lengths_m[..11]);
    for l in &mut lengths_m[..11] {
        *l += 1e-3 * swing_rad;
    }
    let q = q.quaternion();
    Message::LengthSample(std::sync::Arc::new(LengthSample {
        cycle,
        reading_cycle: cycle.saturating_sub(20),
        shoulder_wxyz: [q.w, q.i, q.j, q.k],
        elbow_rad: 0.5,
        muscle_count: 11,
        lengths_m,
    }))
}

#[test]
fn a_step_learns_from_the_samples_up_to_its_cycle_whenever_they_were_handed_in() {
    let (mut c, model) = learning_core();
    assert!(c.takes(Topic::LengthSamples));
    c.handle_message(&length_sample(1, 0.0, &model), 0);
    c.handle_joint_state(&state(0, true), 0);
    c.handle_reference(&reference(0), 0);
    published(&mut c);
    assert_eq!(
        c.learning_counts().steps,
        0,
        "the sample of cycle 1 is after the step of 0"
    );
    // an estimate, then the samples before it (the shell hands the estimates in first)
    c.handle_joint_state(&state(5, true), 0);
    c.handle_reference(&reference(5), 0);
    c.handle_message(&length_sample(3, 0.1, &model), 0);
    c.handle_message(&length_sample(4, 0.11, &model), 0);
    c.handle_message(&length_sample(7, 0.2, &model), 0);
    published(&mut c);
    let l = c.learning_counts();
    // the first sets the offsets, the second is a step, the third too near the second
    assert_eq!((l.steps, l.still), (1, 1), "{l:?}");
    assert!(l.distance > 0.0);
    c.handle_joint_state(&state(10, true), 0);
    c.handle_reference(&reference(10), 0);
    published(&mut c);
    assert_eq!(
        c.learning_counts().steps,
        2,
        "the sample of cycle 7 at the step of 10"
    );
}

#[test]
fn learning_is_frozen_without_a_valid_estimate_and_a_sample_that_is_no_pose_is_refused() {
    let (mut c, model) = learning_core();
    c.handle_message(&length_sample(1, 0.0, &model), 0);
    c.handle_message(&length_sample(2, 0.2, &model), 0);
    c.handle_joint_state(&state(5, false), 0);
    c.handle_reference(&reference(5), 0);
    published(&mut c);
    let l = c.learning_counts();
    assert_eq!((l.steps, l.frozen), (0, 2), "{l:?}");
    let Message::LengthSample(s) = length_sample(6, 0.4, &model) else {
        unreachable!()
    };
    let mut bad = *s;
    bad.shoulder_wxyz = [2.0, 0.0, 0.0, 0.0];
    c.handle_message(&Message::LengthSample(std::sync::Arc::new(bad)), 0);
    c.handle_joint_state(&state(10, true), 0);
    c.handle_reference(&reference(10), 0);
    published(&mut c);
    assert_eq!(c.learning_counts().refused, 1);
}

#[test]
fn without_online_learning_the_samples_are_not_taken() {
    let c = core(ControllerKind::AdJfmf, 1);
    assert!(!c.takes(Topic::LengthSamples));
    assert!(!c.high_level().learns_online());
    assert_eq!(c.learning_counts(), LearningCounts::default());
}
