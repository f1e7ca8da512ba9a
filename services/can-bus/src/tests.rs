use super::*;
use can_codec::{Message, MuscleSample, Receiver, Sender};

fn prefix(tag: &str) -> String {
    format!("b{}{tag}", std::process::id())
}

fn cleanup(prefix: &str) {
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name()
                .to_string_lossy()
                .starts_with(&format!("anthrob_{prefix}_"))
            {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// Frames go from one endpoint to the others over shared memory, in order, and nobody hears
/// its own.
#[test]
fn emulated_bus_carries_frames_between_endpoints() {
    let p = prefix("emu");
    {
        let gw = Runtime::new("can-gateway", &p).unwrap();
        let sim = Runtime::new("sim", &p).unwrap();
        let mut gateway = EmulatedBus::join(&gw, 1).unwrap();
        let mut drivers = EmulatedBus::join(&sim, 2).unwrap();
        let mut tx = Sender::new();
        let mut drivers_tx = Sender::new();
        gateway.send(&tx.sync(7)).unwrap();
        gateway
            .send(&tx.command(7, &[Some(1.5), None]).unwrap())
            .unwrap();
        assert_eq!(gateway.receive().unwrap(), None, "own frames are not heard");
        let mut rx = Receiver::new();
        assert_eq!(
            rx.accept(&drivers.receive().unwrap().unwrap(), None)
                .unwrap(),
            Message::Sync { cycle: 7 }
        );
        assert!(matches!(
            rx.accept(&drivers.receive().unwrap().unwrap(), Some(7))
                .unwrap(),
            Message::Command {
                cycle: 7,
                count: 2,
                ..
            }
        ));
        assert_eq!(drivers.receive().unwrap(), None);
        let sample = MuscleSample {
            position_counts: -5,
            velocity: 3,
            force: 1000,
            status: 2,
        };
        drivers
            .send(&drivers_tx.sensors(7, 0, &[sample], Some(200_000)).unwrap())
            .unwrap();
        let mut gw_rx = Receiver::new();
        let Message::Sensors { muscles, elbow, .. } = gw_rx
            .accept(&gateway.receive().unwrap().unwrap(), Some(7))
            .unwrap()
        else {
            panic!()
        };
        assert_eq!((muscles[0], elbow), (sample, Some(200_000)));
    }
    cleanup(&p);
}

#[test]
fn kernel_frame_conversion_round_trips() {
    use socketcan::EmbeddedFrame;
    let mut tx = Sender::new();
    for f in [
        tx.sync(1),
        tx.command(1, &[Some(2.0); 11]).unwrap(),
        tx.sensors(1, 1, &[MuscleSample::default(); 4], Some(5))
            .unwrap(),
    ] {
        let k = to_kernel(&f).unwrap();
        let back = from_kernel(&socketcan::CanAnyFrame::Fd(k)).unwrap();
        assert_eq!(back, f);
    }
    // extended ids and classic frames are not ours
    let classic =
        socketcan::CanDataFrame::new(socketcan::StandardId::new(0x80).unwrap(), &[1, 2]).unwrap();
    assert_eq!(from_kernel(&socketcan::CanAnyFrame::Normal(classic)), None);
}

/// The kernel's frame layout: standard-id CAN FD data frames decode, everything else (classic
/// frames, extended ids, remote and error frames, lengths CAN FD does not have) is foreign.
#[test]
fn kernel_bytes_decode_only_standard_fd_data_frames() {
    let mut tx = Sender::new();
    let f = tx
        .sensors(3, 1, &[MuscleSample::default(); 2], None)
        .unwrap();
    let mut bytes = [0u8; 72];
    bytes[..4].copy_from_slice(&u32::from(f.id).to_ne_bytes());
    bytes[4] = f.len;
    bytes[5] = 0x01; // bit-rate switch: not part of the codec frame
    bytes[8..8 + usize::from(f.len)].copy_from_slice(f.payload());
    assert_eq!(from_kernel_bytes(&bytes), Some(f));
    assert_eq!(from_kernel_bytes(&bytes[..16]), None, "classic CAN frame");
    for flag in [0x8000_0000u32, 0x4000_0000, 0x2000_0000] {
        let mut b = bytes;
        b[..4].copy_from_slice(&(u32::from(f.id) | flag).to_ne_bytes());
        assert_eq!(from_kernel_bytes(&b), None, "can_id flag {flag:#x}");
    }
    let mut b = bytes;
    b[4] = 13;
    assert_eq!(from_kernel_bytes(&b), None, "13 bytes is no CAN FD length");
}

/// Without kernel CAN (this machine), opening a socket is an error that names the interface.
#[test]
fn missing_interface_is_a_clear_error() {
    let e = SocketCanBus::open("nocan7").unwrap_err();
    assert!(e.to_string().starts_with("CAN interface `nocan7`"), "{e}");
}

#[test]
fn bus_choices_parse_or_say_what_is_accepted() {
    assert_eq!("emulated".parse::<BusChoice>(), Ok(BusChoice::Emulated));
    assert_eq!(
        "socketcan:vcan0".parse::<BusChoice>(),
        Ok(BusChoice::SocketCan("vcan0".into()))
    );
    for bad in [
        "",
        "can0",
        "socketcan:",
        "socketcan:a/b",
        "socketcan:waytoolonginterface",
    ] {
        let e = bad.parse::<BusChoice>().unwrap_err();
        assert!(e.contains('`'), "{bad}: {e}");
    }
}
