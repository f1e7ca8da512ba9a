use super::*;

fn config() -> GuardConfig {
    GuardConfig {
        reference_timeout_cycles: 100,
        sensors: crate::e2e::E2eConfig::SENSORS,
        stuck_bound_cycles: 50,
        force_min_n: -20.0,
        force_max_n: 240.0,
        reference_force_max_n: 180.0,
        pretension_n: 10.0,
        stall_bound_cycles: 100,
    }
}

fn reference(force_n: f64) -> MuscleReference {
    MuscleReference {
        force_n,
        lr_m_s: 0.1,
        length_rate_m_s: 0.01,
        valid: true,
    }
}

/// A sensor sample with noise-like variation per cycle.
fn sample(k: u64) -> MuscleSensor {
    MuscleSensor {
        spindle_rad: 0.0,
        spindle_velocity_rad_s: 0.0,
        force_n: 20.0 + (k % 7) as f64 * 0.01,
        status: 0,
        valid: true,
    }
}

#[test]
fn fresh_references_are_tracked_and_stale_ones_end_in_the_pretension_with_an_alarm() {
    let mut g = Guard::new(config());
    let r = reference(30.0);
    assert!(g.on_reference(&r, 0));
    for k in 1..=100 {
        assert!(g.on_sensor(&sample(k), k));
        assert_eq!(g.reference(k, true, &r), r, "cycle {k}: within the bound");
    }
    assert!(g.on_sensor(&sample(101), 101));
    let p = g.reference(101, true, &r);
    assert_eq!(p.force_n, 10.0);
    assert_eq!((p.lr_m_s, p.length_rate_m_s), (0.0, 0.0));
    assert_eq!(g.mode(), Mode::StaleReferences);
    assert_eq!(g.alarm(), Alarm::StaleReferences);
    // lockstep never goes stale: it waits for its references
    let mut l = Guard::new(config());
    l.on_reference(&r, 0);
    assert_eq!(l.reference(10_000, false, &r), r);
}

#[test]
fn without_a_supervisor_fresh_references_resume_and_with_one_only_a_resume_does() {
    let r = reference(30.0);
    let mut alone = Guard::new(config());
    alone.on_reference(&r, 0);
    alone.reference(200, true, &r);
    assert_eq!(alone.mode(), Mode::StaleReferences);
    alone.on_reference(&r, 200);
    assert_eq!(alone.reference(201, true, &r), r);
    assert_eq!(alone.alarm(), Alarm::None);

    let mut g = Guard::new(config());
    g.on_safety(SafetyState::Running);
    g.on_reference(&r, 0);
    g.reference(200, true, &r);
    assert_eq!(g.alarm(), Alarm::StaleReferences);
    g.on_safety(SafetyState::SafeStop);
    g.on_reference(&r, 200);
    assert_eq!(
        g.reference(201, true, &r).force_n,
        10.0,
        "waits for the resume"
    );
    assert_eq!(g.mode(), Mode::SafeStop);
    assert_eq!(
        g.alarm(),
        Alarm::None,
        "fresh again: nothing blocks the resume"
    );
    // without the supervisor's resume (its status still says running) the latch holds
    let mut h = Guard::new(config());
    h.on_safety(SafetyState::Running);
    h.on_reference(&r, 0);
    h.reference(200, true, &r);
    h.on_reference(&r, 200);
    assert_eq!(
        h.reference(201, true, &r).force_n,
        10.0,
        "latched until a resume"
    );
    g.on_safety(SafetyState::Running);
    assert_eq!(g.reference(202, true, &r), r);
    assert_eq!(g.alarm(), Alarm::None);
}

#[test]
fn a_safe_stop_or_fault_of_the_supervisor_makes_the_muscle_passive_at_once() {
    let r = reference(30.0);
    for state in [SafetyState::SafeStop, SafetyState::Fault] {
        let mut g = Guard::new(config());
        g.on_reference(&r, 0);
        g.on_safety(state);
        assert_eq!(g.reference(1, true, &r).force_n, 10.0);
        assert_eq!(g.reference(1, false, &r).force_n, 10.0, "lockstep too");
        assert_eq!(g.alarm(), Alarm::None, "not the node's own alarm");
    }
}

#[test]
fn bad_references_are_rejected_and_counted() {
    let mut g = Guard::new(config());
    let bad = [
        reference(f64::NAN),
        reference(-1.0),
        reference(181.0),
        MuscleReference {
            lr_m_s: f64::INFINITY,
            ..reference(30.0)
        },
    ];
    for r in &bad {
        assert!(!g.on_reference(r, 0), "{r:?}");
    }
    assert_eq!(g.rejections().reference, 4);
    // a reference flagged not valid (the high level has none yet) is not used, not counted
    let none = MuscleReference {
        valid: false,
        ..reference(30.0)
    };
    assert!(!g.on_reference(&none, 0));
    assert_eq!(g.rejections().reference, 4);
    // they do not make the references fresh
    assert!(g.on_sensor(&sample(1), 1));
    g.reference(102, true, &reference(30.0));
    assert_eq!(g.mode(), Mode::StaleReferences);
}

#[test]
fn bad_sensor_samples_are_rejected_by_reason_and_an_alarm_follows_beyond_the_bound() {
    let mut g = Guard::new(config());
    assert!(g.on_sensor(&sample(1), 1));
    assert!(!g.on_sensor(&sample(1), 1), "a cycle again");
    let nan = MuscleSensor {
        force_n: f64::NAN,
        ..sample(2)
    };
    assert!(!g.on_sensor(&nan, 2));
    let flagged = MuscleSensor {
        valid: false,
        ..sample(3)
    };
    assert!(!g.on_sensor(&flagged, 3));
    let huge = MuscleSensor {
        force_n: 900.0,
        ..sample(4)
    };
    assert!(!g.on_sensor(&huge, 4));
    let r = g.rejections();
    assert_eq!(
        (r.sensor_cycle, r.sensor_invalid, r.sensor_range),
        (1, 2, 1)
    );
    assert_eq!(
        g.alarm(),
        Alarm::None,
        "4 errors in the window are within the bound"
    );
    for k in 5..=11 {
        g.on_sensor(&huge, k);
    }
    assert_eq!(g.alarm(), Alarm::InvalidInputs, "11 errors in the window");
    assert!(g.on_sensor(&sample(12), 12));
    assert_eq!(
        g.alarm(),
        Alarm::InvalidInputs,
        "one good sample does not end it: the window holds the errors"
    );
    // the stream is valid again once the window (100) holds at most 2 errors
    // (cycle 1 came twice: cycle k is the window's reception k + 1)
    for k in 13..=108 {
        assert!(g.on_sensor(&sample(k), k));
        assert_eq!(g.alarm(), Alarm::InvalidInputs, "cycle {k}");
    }
    assert!(g.on_sensor(&sample(109), 109));
    assert_eq!(g.stream().errors(), 2);
    assert_eq!(
        g.alarm(),
        Alarm::None,
        "the node itself recovers; the supervisor decides"
    );
}

#[test]
fn half_the_samples_lost_or_rejected_raise_the_alarm_though_never_two_in_a_row() {
    // rejected: every other sample invalid
    let mut g = Guard::new(config());
    let flagged = |k| MuscleSensor {
        valid: false,
        ..sample(k)
    };
    let mut alarm_at = None;
    for k in 1..=200 {
        let s = if k % 2 == 0 { flagged(k) } else { sample(k) };
        g.on_sensor(&s, k);
        if g.alarm() == Alarm::InvalidInputs && alarm_at.is_none() {
            alarm_at = Some(k);
        }
    }
    assert_eq!(alarm_at, Some(22), "the 11th rejection");
    // lost: every other cycle missing (the cycle jumps by two)
    let mut l = Guard::new(config());
    for k in (1..=200).step_by(2) {
        assert!(l.on_sensor(&sample(k), k), "each sample that comes is good");
    }
    assert_eq!(l.alarm(), Alarm::InvalidInputs);
    assert!(l.stream().counts().0 > 10);
    // one lost now and then is ridden through
    let mut ok = Guard::new(config());
    for k in (1..=1000).filter(|k| k % 20 != 0) {
        ok.on_sensor(&sample(k), k);
        assert_eq!(ok.alarm(), Alarm::None, "cycle {k}");
    }
}

#[test]
fn a_stall_is_no_loss_of_the_stream() {
    let mut g = Guard::new(config());
    for k in 1..=100 {
        g.on_sensor(&sample(k), k);
    }
    g.on_own_stall();
    assert!(g.on_sensor(&sample(2000), 2000));
    assert_eq!(
        g.stream().errors(),
        0,
        "the cycles slept through are not lost samples"
    );
    assert_eq!(g.alarm(), Alarm::Stalled);
}

#[test]
fn a_force_reading_that_stops_moving_is_a_stuck_sensor() {
    let mut g = Guard::new(config());
    let frozen = sample(0);
    for k in 1..=50 {
        assert!(g.on_sensor(&frozen, k), "cycle {k}: could be noise");
    }
    assert!(!g.on_sensor(&frozen, 51));
    assert_eq!(g.rejections().sensor_stuck, 1);
    assert!(g.on_sensor(&sample(52), 52), "moving again");
}
