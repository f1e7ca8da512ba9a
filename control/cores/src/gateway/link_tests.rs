use super::*;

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
