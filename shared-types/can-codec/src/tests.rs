use super::*;
use proptest::prelude::*;

fn arb_sample() -> impl Strategy<Value = MuscleSample> {
    (
        -(1i32 << 23)..(1i32 << 23),
        any::<i16>(),
        any::<i16>(),
        any::<u8>(),
    )
        .prop_map(|(position_counts, velocity, force, status)| MuscleSample {
            position_counts,
            velocity,
            force,
            status,
        })
}

proptest! {
    #[test]
    fn sensors_round_trip(cycle in any::<u32>(), frame in 0u8..4, muscles in prop::collection::vec(arb_sample(), 0..=6), elbow in prop::option::of(any::<i32>())) {
        let mut tx = Sender::new();
        let mut rx = Receiver::new();
        let Ok(f) = tx.sensors(cycle, frame, &muscles, elbow) else {
            // only six muscles with an elbow do not fit, and that is an error, not a panic
            prop_assert!(muscles.len() == 6 && elbow.is_some());
            return Ok(());
        };
        match rx.accept(&f, Some(cycle)).unwrap() {
            Message::Sensors { cycle: c, frame: k, count, muscles: got, elbow: e } => {
                prop_assert_eq!(c, cycle);
                prop_assert_eq!(k, frame);
                prop_assert_eq!(usize::from(count), muscles.len());
                prop_assert_eq!(&got[..muscles.len()], &muscles[..]);
                prop_assert_eq!(e, elbow);
            }
            other => prop_assert!(false, "{:?}", other),
        }
    }

    #[test]
    fn commands_round_trip(cycle in any::<u32>(), volts in prop::collection::vec(prop::option::of(-30.0f64..30.0), 1..=16)) {
        let mut tx = Sender::new();
        let mut rx = Receiver::new();
        let f = tx.command(cycle, &volts).unwrap();
        let Message::Command { cycle: c, count, voltage } = rx.accept(&f, Some(cycle)).unwrap() else {
            return Err(TestCaseError::fail("not a command"));
        };
        prop_assert_eq!(c, cycle);
        prop_assert_eq!(usize::from(count), volts.len());
        for (v, raw) in volts.iter().zip(voltage) {
            match v {
                None => prop_assert_eq!(raw, NO_COMMAND),
                Some(v) => prop_assert!((f64::from(raw) * VOLTAGE_LSB_V - v.clamp(-32.767, 32.767)).abs() <= 0.5e-3 + 1e-12),
            }
        }
    }

    /// Every single-bit corruption of a frame, in its payload or its id, is detected.
    #[test]
    fn every_single_bit_corruption_is_detected(cycle in any::<u32>(), muscles in prop::collection::vec(arb_sample(), 1..=6)) {
        let mut tx = Sender::new();
        let frames = [tx.sync(cycle), tx.command(cycle, &[Some(1.0), None, Some(-3.2)]).unwrap(), tx.sensors(cycle, 1, &muscles[..muscles.len().min(5)], Some(7)).unwrap()];
        for f in frames {
            for bit in 0..usize::from(f.len) * 8 {
                let mut bad = f;
                bad.data[bit / 8] ^= 1 << (bit % 8);
                let mut rx = Receiver::new();
                prop_assert!(rx.accept(&bad, Some(cycle)).is_err(), "bit {} of frame {:#x}", bit, f.id);
            }
            for bit in 0..11 {
                let mut bad = f;
                bad.id ^= 1 << bit;
                let mut rx = Receiver::new();
                let r = rx.accept(&bad, Some(cycle));
                prop_assert!(matches!(r, Err(Reject::Crc | Reject::Unknown)), "id bit {}: {:?}", bit, r);
            }
        }
    }
}

#[test]
fn repeated_stale_unknown_and_lost_frames_are_told_apart() {
    let mut tx = Sender::new();
    let mut rx = Receiver::new();
    let a = tx.command(10, &[Some(1.0)]).unwrap();
    assert!(rx.accept(&a, Some(10)).is_ok());
    // the same frame again: a replay
    assert_eq!(rx.accept(&a, Some(10)), Err(Reject::Repeated));
    // a valid frame for an old cycle
    let old = tx.command(9, &[Some(1.0)]).unwrap();
    assert_eq!(rx.accept(&old, Some(11)), Err(Reject::Stale));
    // one more frame lost, then one arrives
    let _ = tx.command(11, &[Some(1.0)]).unwrap();
    let b = tx.command(13, &[Some(1.0)]).unwrap();
    assert!(rx.accept(&b, Some(13)).is_ok());
    let mut unknown = b;
    unknown.id = 0x555;
    assert_eq!(rx.accept(&unknown, Some(13)), Err(Reject::Unknown));
    let mut short = b;
    short.len = 9;
    assert_eq!(rx.accept(&short, Some(13)), Err(Reject::Length));
    let c = rx.counters();
    assert_eq!(
        (c.accepted, c.repeated, c.stale, c.unknown, c.length),
        (2, 1, 1, 1, 1)
    );
    // the stale frame used counter 1, then 2 went unsent to this receiver: lost 2
    assert_eq!(c.lost, 2);
    assert_eq!(c.rejected(), 4);
}

#[test]
fn counts_beyond_the_frame_are_malformed_even_with_a_good_crc() {
    let mut tx = Sender::new();
    let mut f = tx.command(1, &[Some(1.0)]).unwrap();
    f.data[5] = 40;
    f.seal(&BusKey::public());
    assert_eq!(Receiver::new().accept(&f, Some(1)), Err(Reject::Malformed));
}

/// The layout, MACs included, fits the 1 kHz cycle on one CAN FD bus at 1 / 5 Mbit/s with
/// room to spare.
#[test]
fn bus_load_of_the_anthrob_leaves_two_fifths_free() {
    let rates = BusRates {
        arbitration_bps: 1e6,
        data_bps: 5e6,
    };
    let (t, load) = bus_load(11, true, rates, 1e-3);
    eprintln!(
        "bus load, 11 muscles + elbow at 1 kHz, 1/5 Mbit/s: {:.1} % ({:.0} us per cycle)",
        100.0 * load,
        t * 1e6
    );
    assert!(
        load < 0.6,
        "{:.1} % ({:.0} us per cycle)",
        100.0 * load,
        t * 1e6
    );
    assert!(load > 0.2, "the estimate must count the frames: {load}");
    // classic CAN at 1 Mbit/s (data phase at the same rate) would not fit
    let (_, classic) = bus_load(
        11,
        true,
        BusRates {
            arbitration_bps: 1e6,
            data_bps: 1e6,
        },
        1e-3,
    );
    assert!(classic > 1.0, "{classic}");
}

#[test]
fn the_anthrob_needs_two_sensor_frames() {
    let plan = |m, e| {
        let (p, n) = sensor_frame_plan(m, e);
        p[..n].to_vec()
    };
    assert_eq!(plan(11, true), vec![(6, false), (5, true)]);
    assert_eq!(plan(8, false), vec![(6, false), (2, false)]);
    assert_eq!(plan(6, true), vec![(6, false), (0, true)]);
    assert_eq!(plan(16, true), vec![(6, false), (6, false), (4, true)]);
}

/// A SYNC never takes the drivers back in time: an older one (replayed, or late) is stale, the
/// same cycle again (the gateway's repeat on a lost link) and a newer one are taken.
#[test]
fn an_old_sync_is_stale_and_the_same_cycle_again_is_taken() {
    let mut tx = Sender::new();
    let mut rx = Receiver::new();
    let s5 = tx.sync(5);
    let s6 = tx.sync(6);
    assert!(rx.accept(&s5, None).is_ok());
    assert!(rx.accept(&s6, Some(5)).is_ok());
    // replayed: an old cycle
    assert_eq!(rx.accept(&s5, Some(6)), Err(Reject::Stale));
    // repeated with a new alive counter: the same cycle
    let again = tx.sync(6);
    assert!(rx.accept(&again, Some(6)).is_ok());
    assert_eq!(rx.counters().stale, 1);
}

/// One well-formed frame with a wild cycle or counter poisons no receiver: a SYNC beyond the
/// window is refused and the next genuine one taken; a counter out of sequence is refused;
/// a second data frame of an id in a cycle is a repeat.
#[test]
fn a_forged_cycle_or_counter_is_refused_and_poisons_nothing() {
    let mut gw = Sender::new();
    let mut drivers = Receiver::for_role(Role::Drivers);
    assert!(drivers.accept(&gw.sync(100), None).is_ok());
    let wild = gw
        .sync(101)
        .resealed(&BusKey::public(), 0xFFFF_FF00, 2)
        .unwrap();
    assert_eq!(drivers.accept(&wild, None), Err(Reject::Future));
    assert!(
        drivers.accept(&gw.sync(102), None).is_ok(),
        "the next genuine SYNC"
    );
    // a SYNC within the window after lost ones is taken
    for c in 103..110 {
        let _ = gw.sync(c);
    }
    // seven SYNCs unsent: the counter jumped by 8, beyond the delta; the cycle by 8, within
    let late = gw.sync(110);
    assert_eq!(drivers.accept(&late, None), Err(Reject::Sequence));
    // a command of the synced cycle, then a forged copy with its counter moved on
    let cmd = gw.command(102, &[Some(1.0)]).unwrap();
    assert!(drivers.accept(&cmd, Some(102)).is_ok());
    let (cycle, alive) = cmd.header().unwrap();
    let copy = cmd
        .resealed(&BusKey::public(), cycle, alive.wrapping_add(1))
        .unwrap();
    assert_eq!(
        drivers.accept(&copy, Some(102)),
        Err(Reject::Repeated),
        "one command per cycle"
    );
    let c = drivers.counters();
    assert_eq!((c.future, c.sequence, c.repeated), (1, 1, 1));
}

/// A sender that started anew (another run's gateway at cycle 0, its counters from 0) is
/// followed after a run of consistent rejections; wild frames never make such a run.
#[test]
fn a_receiver_resynchronises_to_a_sender_that_started_anew() {
    let mut old = Sender::new();
    let mut drivers = Receiver::for_role(Role::Drivers);
    for c in 5000..5010 {
        assert!(drivers.accept(&old.sync(c), None).is_ok());
    }
    let mut new = Sender::new();
    let mut taken = None;
    for c in 0..20u32 {
        if drivers.accept(&new.sync(c), None).is_ok() {
            taken = Some(c);
            break;
        }
    }
    assert_eq!(
        taken,
        Some(u32::from(RESYNC_AFTER) - 1),
        "after the run of rejections"
    );
    assert_eq!(drivers.counters().resyncs, 1);
    // forged SYNCs with random cycles make no run
    let mut forger = Sender::new();
    let mut r = Receiver::for_role(Role::Drivers);
    assert!(r.accept(&forger.sync(10), None).is_ok());
    for k in 0..50u32 {
        let f = forger
            .sync(11)
            .resealed(&BusKey::public(), 1_000_000 + k * 7919, k as u8)
            .unwrap();
        assert!(r.accept(&f, None).is_err());
    }
    assert_eq!(r.counters().resyncs, 0);
}

/// A run of old SYNCs played again (a replay, frames held back on the way) follows itself as
/// a restarted gateway's does, but it is not near cycle 0: it never becomes the base.
#[test]
fn a_replayed_run_of_old_syncs_is_no_sender_that_started_anew() {
    let mut gateway = Sender::new();
    let mut drivers = Receiver::for_role(Role::Drivers);
    let sent: Vec<_> = (690..710).map(|c| gateway.sync(c)).collect();
    for f in &sent {
        assert!(drivers.accept(f, None).is_ok());
    }
    // the gateway is held at 709; 15 before it are played again, in order
    for f in &sent[4..sent.len() - 1] {
        assert_eq!(drivers.accept(f, None), Err(Reject::Stale));
    }
    assert_eq!(drivers.counters().resyncs, 0);
    // the gateway goes on
    assert!(drivers.accept(&gateway.sync(710), None).is_ok());
    // a gateway restarted near the run's beginning is still followed
    let mut early = Receiver::for_role(Role::Drivers);
    let mut first = Sender::new();
    for c in 0..30 {
        assert!(early.accept(&first.sync(c), None).is_ok());
    }
    let mut restarted = Sender::new();
    let taken = (0..20u32).find(|&c| early.accept(&restarted.sync(c), None).is_ok());
    assert_eq!(taken, Some(u32::from(RESYNC_AFTER) - 1));
}

/// Each node takes only what is sent to it: the gateway no SYNC or COMMAND (its own, looped
/// back or replayed, or another gateway's), the drivers no SENSORS.
#[test]
fn a_receiver_takes_only_the_frames_meant_for_its_role() {
    let mut tx = Sender::new();
    let sync = tx.sync(1);
    let sensors = tx.sensors(1, 0, &[MuscleSample::default()], None).unwrap();
    let mut gw = Receiver::for_role(Role::Gateway);
    let mut drivers = Receiver::for_role(Role::Drivers);
    assert_eq!(gw.accept(&sync, None), Err(Reject::Unknown));
    assert_eq!(drivers.accept(&sensors, Some(1)), Err(Reject::Unknown));
    assert!(gw.accept(&sensors, Some(1)).is_ok());
    // the gateway's repeated SYNC: the drivers send the cycle's sensors anew
    let again = tx.sensors(1, 0, &[MuscleSample::default()], None).unwrap();
    assert_eq!(gw.accept(&again, Some(1)), Err(Reject::Repeated));
    gw.take_cycle_again();
    let third = tx.sensors(1, 0, &[MuscleSample::default()], None).unwrap();
    assert!(gw.accept(&third, Some(1)).is_ok());
}

/// A sender whose counters start anew (restarted) is followed after a run of consecutive
/// counters out of sequence; forged counters, which jump about, never make one.
#[test]
fn a_counter_run_out_of_sequence_resynchronises_only_when_it_is_consecutive() {
    let mut a = Sender::new();
    let mut rx = Receiver::for_role(Role::Gateway);
    let frame = |tx: &mut Sender, c| tx.sensors(c, 0, &[MuscleSample::default()], None).unwrap();
    for c in 0..100 {
        assert!(rx.accept(&frame(&mut a, c), Some(c)).is_ok());
    }
    // forged: the right cycle, counters far off and scattered
    for (i, c) in (100..140).enumerate() {
        let f = frame(&mut a, c)
            .resealed(&BusKey::public(), c, 150 + (37 * i % 100) as u8)
            .unwrap();
        assert!(rx.accept(&f, Some(c)).is_err(), "cycle {c}");
    }
    assert_eq!(rx.counters().resyncs, 0);
    // a restarted sender: its counters from 0, one after the other
    let mut b = Sender::new();
    let taken: Vec<bool> = (140..150)
        .map(|c| rx.accept(&frame(&mut b, c), Some(c)).is_ok())
        .collect();
    assert_eq!(
        taken.iter().position(|t| *t),
        Some(usize::from(RESYNC_AFTER) - 1)
    );
    assert_eq!(rx.counters().resyncs, 1);
}

/// A receiver out of step with its sender (frames it rejected as stale moved the counter on
/// beyond the delta) takes the sender's run again though forged copies with scattered
/// counters come between its frames: each copy starts a run of its own, which ends there.
#[test]
fn a_senders_run_resynchronises_through_forged_frames_between_its_own() {
    let mut tx = Sender::new();
    let mut rx = Receiver::for_role(Role::Gateway);
    let frame = |tx: &mut Sender, c| tx.sensors(c, 0, &[MuscleSample::default()], None).unwrap();
    for c in 0..10 {
        assert!(rx.accept(&frame(&mut tx, c), Some(c)).is_ok());
    }
    // five frames the receiver never took (they came for another cycle)
    for c in 10..15 {
        let f = frame(&mut tx, c);
        assert!(rx.accept(&f, Some(c + 1)).is_err());
    }
    let mut taken_at = None;
    for (i, c) in (15..40).enumerate() {
        let genuine = frame(&mut tx, c);
        let ok = rx.accept(&genuine, Some(c)).is_ok();
        if ok && taken_at.is_none() {
            taken_at = Some(i);
        }
        let alive = genuine.header().unwrap().1;
        let forged = genuine
            .resealed(
                &BusKey::public(),
                c,
                alive.wrapping_add(40 + (97 * i % 150) as u8),
            )
            .unwrap();
        assert!(
            rx.accept(&forged, Some(c)).is_err(),
            "cycle {c}: a forged one"
        );
    }
    assert_eq!(taken_at, Some(usize::from(RESYNC_AFTER) - 1));
    assert_eq!(rx.counters().resyncs, 1);
}

/// Frames made without the bus's key are rejected before anything in them counts, however
/// well-formed: a forged SYNC inside the window, a forged COMMAND of the synced cycle with the
/// next counter, and a run of them (which would otherwise make a new base); the true frames
/// are taken throughout. Frames under another run's key are forged too.
#[test]
fn frames_without_the_buss_key_are_rejected_and_never_make_a_base() {
    let key = BusKey::from_bytes(&[7; BUS_KEY_BYTES]);
    let mut gateway = Sender::keyed(key.clone());
    let mut drivers = Receiver::keyed(Role::Drivers, key.clone());
    let mut outsider = Sender::new();
    let mut other_run = Sender::keyed(BusKey::from_bytes(&[8; BUS_KEY_BYTES]));
    for c in 0..40u32 {
        let sync = gateway.sync(c);
        // a forger on the bus: its own frames, a true frame's copy moved on, another run's
        let ahead = outsider.sync(c + 10);
        let moved = sync
            .forged(c + 5, sync.header().unwrap().1.wrapping_add(1))
            .unwrap();
        let foreign = other_run.sync(c + 3);
        for f in [ahead, moved, foreign] {
            assert!(f.crc_matches(), "well-formed but for its MAC");
            assert_eq!(drivers.accept(&f, None), Err(Reject::Mac));
        }
        assert_eq!(drivers.accept(&sync, None), Ok(Message::Sync { cycle: c }));
        let forged_command = outsider.command(c, &[Some(24.0); 11]).unwrap();
        assert_eq!(drivers.accept(&forged_command, Some(c)), Err(Reject::Mac));
        let command = gateway.command(c, &[Some(1.0); 11]).unwrap();
        assert!(drivers.accept(&command, Some(c)).is_ok(), "cycle {c}");
    }
    let counters = drivers.counters();
    assert_eq!(
        (counters.mac, counters.resyncs, counters.accepted),
        (160, 0, 80)
    );
    // the key's MAC checks the id too: a true frame under another id fails its CRC first
    let mut moved_id = gateway.sync(40);
    moved_id.id = COMMAND_ID;
    assert_eq!(drivers.accept(&moved_id, Some(40)), Err(Reject::Crc));
    // and the drivers under the public key take none of the run's frames
    let mut public = Receiver::for_role(Role::Drivers);
    assert_eq!(public.accept(&gateway.sync(41), None), Err(Reject::Mac));
}

#[test]
fn a_bus_key_says_nothing_of_itself() {
    assert_eq!(
        format!("{:?}", BusKey::from_bytes(&[9; BUS_KEY_BYTES])),
        "BusKey(..)"
    );
}

#[test]
fn a_bus_secret_goes_to_text_and_back_and_bad_text_is_named() {
    let secret = BusSecret([0xa5; BUS_KEY_BYTES]);
    assert_eq!(
        BusSecret::from_hex(&format!(" {}\n", secret.to_hex())),
        Ok(secret)
    );
    assert_eq!(BusSecret::from_hex("abc"), Err(BusKeyError::Length(3)));
    let mut bad = secret.to_hex();
    bad.replace_range(9..10, "g");
    assert_eq!(BusSecret::from_hex(&bad), Err(BusKeyError::NotHex(10)));
    assert_eq!(format!("{secret:?}"), "BusSecret(..)");
    assert_eq!(format!("{:?}", BusSecret::PUBLIC), "BusSecret(public)");
}
