use super::*;
use crate::GatewayConfig;
use can_codec::{Message, MuscleSample, Receiver, Sender};
use std::collections::VecDeque;

const MS: u64 = 1_000_000;

#[test]
fn a_failed_send_loses_the_link_once_and_a_frame_brings_it_back() {
    let mut m = LinkMonitor::new(Duration::from_millis(100), 0);
    assert!(m.commanding());
    let lost = m.send_failed(7, "Network is down", MS).unwrap();
    assert_eq!(
        lost.to_string(),
        "gateway: CAN bus lost at cycle 7 (send failed: Network is down): commanding stopped"
    );
    assert!(!m.commanding());
    // the same outage is reported once
    assert_eq!(m.send_failed(8, "Network is down", 2 * MS), None);
    assert_eq!(m.receive_failed(8, "Network is down", 2 * MS), None);
    let back = m.frame_received(9, 251 * MS).unwrap();
    assert_eq!(
        back,
        LinkEvent::Back {
            cycle: 9,
            after_ms: 250
        }
    );
    assert!(m.commanding());
    assert_eq!(m.frame_received(10, 252 * MS), None);
    let s = m.stats();
    assert_eq!((s.send_errors, s.receive_errors, s.outages), (2, 1, 1));
}

#[test]
fn real_time_silence_beyond_the_timeout_loses_the_link() {
    let mut m = LinkMonitor::new(Duration::from_millis(100), 0);
    m.frame_received(0, 5 * MS);
    assert_eq!(m.check_silence(50, 104 * MS), None);
    let e = m.check_silence(100, 105 * MS).unwrap();
    assert!(e.to_string().contains("no frame for 100 ms"), "{e}");
    assert!(!m.commanding());
    assert_eq!(m.stats().outages, 1);
}

#[test]
fn silence_counts_from_the_first_sync_not_from_start_up() {
    // the gateway waits for the system's heartbeats (seconds) before its first SYNC
    let mut m = LinkMonitor::new(Duration::from_millis(100), 0);
    m.sync_sent(false, 10_000 * MS);
    assert_eq!(m.check_silence(0, 10_050 * MS), None);
    assert!(m.commanding());
    assert!(m.check_silence(100, 10_100 * MS).is_some());
}

#[test]
fn lockstep_repeats_the_sync_every_timeout_while_nothing_comes() {
    let mut m = LinkMonitor::new(Duration::from_millis(100), 0);
    m.sync_sent(false, 10 * MS);
    assert_eq!(m.sync_overdue(3, 109 * MS), (false, None));
    let (repeat, event) = m.sync_overdue(3, 110 * MS);
    assert!(repeat);
    assert!(matches!(event, Some(LinkEvent::Lost { cycle: 3, .. })));
    m.sync_sent(true, 110 * MS);
    // the next repeat a timeout later, without a second report
    assert_eq!(m.sync_overdue(3, 150 * MS), (false, None));
    assert_eq!(m.sync_overdue(3, 210 * MS), (true, None));
    m.sync_sent(true, 210 * MS);
    assert_eq!(m.stats().sync_repeats, 2);
    assert_eq!(m.stats().outages, 1);
}

/// A bus whose sends fail while it is down; frames to receive are queued by the test.
#[derive(Debug, Default)]
struct FakeBus {
    down_for_sends: u32,
    sent: Vec<Frame>,
    inbox: VecDeque<Frame>,
}

impl CanTransport for FakeBus {
    fn send(&mut self, frame: &Frame) -> Result<(), can_bus::BusError> {
        if self.down_for_sends > 0 {
            self.down_for_sends -= 1;
            return Err(can_bus::BusError::Socket {
                interface: "fake0".into(),
                source: std::io::Error::from_raw_os_error(100), // ENETDOWN
            });
        }
        self.sent.push(*frame);
        Ok(())
    }

    fn receive(&mut self) -> Result<Option<Frame>, can_bus::BusError> {
        Ok(self.inbox.pop_front())
    }
}

fn core() -> GatewayCore {
    GatewayCore::new(GatewayConfig {
        muscle_count: 2,
        has_elbow: false,
        encoder_step_rad: 1e-4,
        hold_cycles: 3,
    })
}

fn sensors(tx: &mut Sender, cycle: u32) -> Frame {
    tx.sensors(cycle, 0, &[MuscleSample::default(); 2], None)
        .unwrap()
}

#[test]
fn real_time_withholds_commands_while_lost_and_resumes_on_frames() {
    let mut link = Link::new(FakeBus::default(), Duration::from_secs(10));
    let mut core = core();
    let mut drivers = Sender::new();
    link.bus.down_for_sends = 1;
    link.send_sync(&mut core, 0);
    assert!(!link.monitor().commanding());
    link.pump(&mut core, false);
    assert!(link.send_command(&mut core, false, || true));
    assert!(
        link.bus.sent.is_empty(),
        "no command while the link is lost"
    );
    assert_eq!(link.monitor().stats().withheld_commands, 1);

    link.send_sync(&mut core, 1);
    link.bus.inbox.push_back(sensors(&mut drivers, 1));
    link.pump(&mut core, false);
    assert!(core.sensors_complete() && link.monitor().commanding());
    assert!(link.send_command(&mut core, false, || true));
    let ids: Vec<u16> = link.bus.sent.iter().map(|f| f.id).collect();
    assert_eq!(ids, [can_codec::SYNC_ID, can_codec::COMMAND_ID]);
    let line = link.report(&core);
    assert!(
        line.contains(" send_errors=1 ") && line.contains(" outages=1 "),
        "{line}"
    );
    assert!(line.contains(" withheld_commands=1"), "{line}");
}

#[test]
fn lockstep_retries_a_command_until_it_is_sent() {
    let mut link = Link::new(FakeBus::default(), Duration::from_millis(10));
    let mut core = core();
    let mut drivers = Sender::new();
    link.send_sync(&mut core, 4);
    link.bus.inbox.push_back(sensors(&mut drivers, 4));
    link.pump(&mut core, true);
    link.bus.down_for_sends = 3;
    assert!(link.send_command(&mut core, true, || true));
    assert_eq!(link.monitor().stats().send_errors, 3);
    let last = link.bus.sent.last().unwrap();
    assert!(matches!(
        Receiver::new().accept(last, Some(4)),
        Ok(Message::Command { cycle: 4, .. })
    ));
    // and gives up when the process is told to stop
    link.bus.down_for_sends = u32::MAX;
    assert!(!link.send_command(&mut core, true, || false));
}

#[test]
fn lockstep_repeats_the_sync_of_a_cycle_whose_sensors_do_not_come() {
    let mut link = Link::new(FakeBus::default(), Duration::ZERO);
    let mut core = core();
    let mut drivers = Sender::new();
    link.send_sync(&mut core, 2);
    link.pump(&mut core, true);
    assert_eq!(link.monitor().stats().sync_repeats, 1);
    let mut rx = Receiver::new();
    let syncs: Vec<Message> = link
        .bus
        .sent
        .iter()
        .map(|f| rx.accept(f, None).unwrap())
        .collect();
    assert_eq!(
        syncs,
        [Message::Sync { cycle: 2 }, Message::Sync { cycle: 2 }]
    );
    link.bus.inbox.push_back(sensors(&mut drivers, 2));
    link.pump(&mut core, true);
    assert!(core.sensors_complete());
    assert!(link.monitor().commanding());
    assert_eq!(core.stats().cycles, 1, "a repeated SYNC is no new cycle");
}
