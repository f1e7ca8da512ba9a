use can_codec::{Message as Wire, Receiver, Sender};
use shared_types::{FaultKind, FaultRequest};

use super::*;
use crate::testing::{drain, robot};

fn sim(own_clock: bool) -> SimCore {
    SimCore::new(
        &robot("anthrob.toml").true_plant(),
        SimConfig::new(own_clock),
    )
    .unwrap()
}

fn commands(gateway: &mut Sender, cycle: u32, volts: f64) -> Frame {
    gateway.command(cycle, &[Some(volts); 11]).unwrap()
}

#[test]
fn a_sync_is_answered_with_the_camera_frame_first_then_the_sensor_frames() {
    let mut s = sim(false);
    let mut gw = Sender::new();
    // the cameras expose every few cycles: step until a SYNC brings a frame
    let mut seen_mocap = false;
    for k in 0..40u32 {
        s.handle_frame(&gw.sync(k), u64::from(k) * MS);
        let out = drain(&mut s);
        let sends: Vec<usize> = out
            .iter()
            .enumerate()
            .filter(|(_, o)| matches!(o, Output::Send(_)))
            .map(|(i, _)| i)
            .collect();
        assert_eq!(sends.len(), 2, "11 muscles and the elbow in two frames");
        if let Some(i) = out
            .iter()
            .position(|o| matches!(o, Output::Publish(Message::Mocap(_))))
        {
            assert!(i < sends[0], "the camera frame goes out before the sensors");
            seen_mocap = true;
        }
        let mut rx = Receiver::new();
        for i in sends {
            let Output::Send(f) = &out[i] else {
                unreachable!()
            };
            assert!(matches!(
                rx.accept(f, Some(k)),
                Ok(Wire::Sensors { cycle, .. }) if cycle == k
            ));
        }
        s.handle_frame(&commands(&mut gw, k, 0.0), u64::from(k) * MS + 500_000);
        let stepped = drain(&mut s);
        assert!(
            stepped.iter().any(
                |o| matches!(o, Output::Publish(Message::Truth(t)) if t.cycle == u64::from(k))
            ),
            "the ground truth of each step"
        );
    }
    assert!(seen_mocap);
    assert_eq!(s.steps(), 40);
}

#[test]
fn the_drivers_own_clock_steps_without_commands_and_their_watchdogs_cut() {
    let mut s = sim(true);
    let mut gw = Sender::new();
    s.handle_frame(&gw.sync(0), 0);
    s.handle_frame(&commands(&mut gw, 0, 3.0), 100_000);
    drain(&mut s);
    assert_eq!(
        s.poll_timeout(),
        Some(1_600_000),
        "1.5 ms after the last step"
    );
    let mut t = s.poll_timeout().unwrap();
    let mut cut_at = None;
    for _ in 0..6 {
        s.handle_timeout(t);
        for o in drain(&mut s) {
            if let Output::Publish(Message::DriverStatus(d)) = o
                && usize::from(d.cut) == 11
            {
                cut_at.get_or_insert(d.steps_without_commands);
                assert_eq!(
                    d.all_cut_step - d.last_command_step,
                    3,
                    "on the drivers' own clock"
                );
            }
        }
        t = s.poll_timeout().unwrap();
    }
    assert_eq!(s.driver_status().steps_without_commands, 6);
    assert_eq!(
        cut_at,
        Some(3),
        "the watchdog cuts 3 steps after the last command"
    );
    // without its own clock (lockstep) the robot waits for the command frames
    let mut l = sim(false);
    l.handle_frame(&gw.sync(1), 0);
    l.handle_frame(&commands(&mut gw, 1, 3.0), 100_000);
    drain(&mut l);
    assert_eq!(l.poll_timeout(), None);
}

#[test]
fn a_sensor_fault_reaches_the_wire_and_a_bad_request_is_refused_and_said() {
    let mut s = sim(false);
    let mut gw = Sender::new();
    s.handle_fault(
        &FaultRequest {
            kind: FaultKind::SensorNan.code(),
            muscle: 2,
            duration_ms: 100,
            ..FaultRequest::default()
        },
        0,
    );
    s.handle_fault(
        &FaultRequest {
            kind: 99,
            ..FaultRequest::default()
        },
        0,
    );
    let logs: Vec<String> = drain(&mut s)
        .into_iter()
        .filter_map(|o| match o {
            Output::Log(l) => Some(l.text),
            _ => None,
        })
        .collect();
    assert_eq!(logs[0], "fault sensor-nan injected for 100 ms");
    assert!(logs[1].contains("unknown fault code 99"), "{}", logs[1]);
    s.handle_frame(&gw.sync(0), MS);
    let mut rx = Receiver::new();
    let flagged = drain(&mut s).iter().any(|o| match o {
        Output::Send(f) => matches!(
            rx.accept(f, Some(0)),
            Ok(Wire::Sensors { frame: 0, muscles, .. })
                if muscles[2].status & can_codec::STATUS_FORCE_INVALID != 0
        ),
        _ => false,
    });
    assert!(flagged, "the board flags the NaN force");
}

#[test]
fn a_bus_error_is_said_once_until_the_bus_works_again() {
    let mut s = sim(false);
    let f = Sender::new().sync(0);
    s.handle_send_error(&f, "Network is down", 0);
    s.handle_receive_error("Network is down", 1);
    s.handle_frame(&f, 2);
    let logs: Vec<String> = drain(&mut s)
        .into_iter()
        .filter_map(|o| match o {
            Output::Log(l) => Some(l.text),
            _ => None,
        })
        .collect();
    assert_eq!(logs, ["CAN bus error: Network is down", "CAN bus back"]);
}
