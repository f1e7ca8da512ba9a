use super::*;
use can_codec::{MuscleSample, NO_COMMAND};

fn config() -> CodecConfig {
    CodecConfig {
        muscle_count: 11,
        has_elbow: true,
        encoder_step_rad: 1e-4,
        hold_cycles: 3,
        bus_secret: can_codec::BusSecret::PUBLIC,
    }
}

fn sensor_frames(tx: &mut Sender, cycle: u32, force: i16) -> Vec<Frame> {
    let s = MuscleSample {
        position_counts: 100,
        velocity: -50,
        force,
        status: 0,
    };
    vec![
        tx.sensors(cycle, 0, &[s; 6], None).unwrap(),
        tx.sensors(cycle, 1, &[s; 5], Some(200_000)).unwrap(),
    ]
}

fn voltages(f: &Frame) -> Vec<i16> {
    match Receiver::new().accept(f, None).unwrap() {
        Message::Command { count, voltage, .. } => voltage[..usize::from(count)].to_vec(),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_cycle_decodes_sensors_and_encodes_commands() {
    let mut g = CycleCodec::new(config());
    let mut drivers = Sender::new();
    let sync = g.begin_cycle(5);
    assert_eq!(
        Receiver::new().accept(&sync, None).unwrap(),
        Message::Sync { cycle: 5 }
    );
    assert!(!g.sensors_complete());
    for f in sensor_frames(&mut drivers, 5, 1234) {
        g.on_bus_frame(&f);
    }
    assert!(g.sensors_complete());
    let s = g.sensors();
    assert_eq!(s.cycle, 5);
    assert!(s.muscles[..11].iter().all(|m| m.valid
        && (m.force_n - 12.34).abs() < 1e-9
        && (m.spindle_rad - 0.01).abs() < 1e-12));
    assert!((s.muscles[10].spindle_velocity_rad_s + 0.1).abs() < 1e-12);
    assert!((s.elbow_rad - 0.2).abs() < 1e-12);
    for i in 0..11u8 {
        g.on_command(&MuscleCommand {
            cycle: 5,
            muscle: i,
            voltage_v: f64::from(i),
        });
    }
    assert!(g.commands_complete());
    let v = voltages(&g.command_frame());
    assert_eq!(v, (0..11).map(|i| i * 1000).collect::<Vec<i16>>());
}

/// The stated rule: a missing command repeats the last valid one for `hold_cycles` cycles, then
/// the frame says "no command" (the driver's watchdog then cuts the voltage).
#[test]
fn missing_commands_hold_then_release() {
    let mut g = CycleCodec::new(config());
    g.begin_cycle(1);
    for i in 0..11u8 {
        g.on_command(&MuscleCommand {
            cycle: 1,
            muscle: i,
            voltage_v: 2.0,
        });
    }
    g.command_frame();
    for k in 2..=6u64 {
        g.begin_cycle(k);
        for i in 1..11u8 {
            g.on_command(&MuscleCommand {
                cycle: k,
                muscle: i,
                voltage_v: 2.0,
            });
        }
        assert!(!g.commands_complete());
        let v = voltages(&g.command_frame());
        let expected = if k <= 4 { 2000 } else { NO_COMMAND };
        assert_eq!(v[0], expected, "cycle {k}");
        assert_eq!(v[1], 2000);
    }
    assert_eq!(g.stats().missing_commands, 5);
    // a muscle that never commanded gets "no command" at once
    let mut fresh = CycleCodec::new(config());
    fresh.begin_cycle(0);
    assert!(
        voltages(&fresh.command_frame())
            .iter()
            .all(|&v| v == NO_COMMAND)
    );
}

/// A hold is of time: after the gateway ran late by the hold's cycles (its own stall), the last
/// command of a node that has not spoken since is not repeated; one that speaks again is taken
/// as ever, and one late by less than the hold is still covered for what is left of it.
#[test]
fn a_command_is_not_held_across_the_gateways_own_stall() {
    let command = |k: u64, muscle: u8| MuscleCommand {
        cycle: k,
        muscle,
        voltage_v: 2.0,
    };
    let mut g = CycleCodec::new(config());
    g.begin_cycle(1);
    for i in 0..11u8 {
        g.on_command(&command(1, i));
    }
    g.command_frame();
    // stalled for 50 cycles: muscle 0's node died meanwhile, the others speak on
    g.missed_cycles(50);
    g.begin_cycle(2);
    for i in 1..11u8 {
        g.on_command(&command(2, i));
    }
    let v = voltages(&g.command_frame());
    assert_eq!(v[0], NO_COMMAND);
    assert!(v[1..].iter().all(|&x| x == 2000));
    // late by 2 cycles of a hold of 3: the third is the hold's last
    let mut h = CycleCodec::new(config());
    h.begin_cycle(1);
    h.on_command(&command(1, 0));
    h.command_frame();
    h.missed_cycles(2);
    h.begin_cycle(2);
    assert_eq!(voltages(&h.command_frame())[0], 2000);
    h.begin_cycle(3);
    assert_eq!(voltages(&h.command_frame())[0], NO_COMMAND);
}

#[test]
fn stale_and_bad_inputs_are_rejected_and_counted() {
    let mut g = CycleCodec::new(config());
    let mut drivers = Sender::new();
    g.begin_cycle(7);
    // sensors of the previous cycle are stale
    for f in sensor_frames(&mut drivers, 6, 100) {
        g.on_bus_frame(&f);
    }
    assert!(!g.sensors_complete());
    assert_eq!(g.bus_counters().stale, 2);
    assert!(g.sensors().muscles[..11].iter().all(|m| !m.valid));
    assert!(
        g.sensors().elbow_rad.is_nan(),
        "an elbow that did not arrive is unknown"
    );
    g.on_command(&MuscleCommand {
        cycle: 6,
        muscle: 0,
        voltage_v: 1.0,
    });
    g.on_command(&MuscleCommand {
        cycle: 7,
        muscle: 40,
        voltage_v: 1.0,
    });
    g.on_command(&MuscleCommand {
        cycle: 7,
        muscle: 1,
        voltage_v: f64::NAN,
    });
    assert_eq!(g.stats().rejected_commands, 3);
    g.begin_cycle(8);
    assert_eq!(g.stats().incomplete_sensor_cycles, 1);
}

/// Under a run's key the gateway's codec seals what it sends with it and takes only sensor
/// frames sealed with it: the drivers' of another key (or none) are rejected as forged.
#[test]
fn under_a_runs_key_only_frames_sealed_with_it_are_taken() {
    let secret = can_codec::BusSecret([3; can_codec::BUS_KEY_BYTES]);
    let mut g = CycleCodec::new(CodecConfig {
        bus_secret: secret,
        ..config()
    });
    let sync = g.begin_cycle(5);
    assert_eq!(
        Receiver::new().accept(&sync, None),
        Err(can_codec::Reject::Mac),
        "not under the public key"
    );
    assert!(
        Receiver::keyed(Role::Drivers, secret.key())
            .accept(&sync, None)
            .is_ok()
    );
    for f in sensor_frames(&mut Sender::new(), 5, 1234) {
        g.on_bus_frame(&f);
    }
    assert!(!g.sensors_complete());
    assert_eq!(g.bus_counters().mac, 2);
    for f in sensor_frames(&mut Sender::keyed(secret.key()), 5, 1234) {
        g.on_bus_frame(&f);
    }
    assert!(g.sensors_complete());
}
