//! What authenticating a frame costs: a full sensor frame (64 bytes) sealed and checked under
//! the bus's key, beside its CRC-16 alone (the check every frame had before the MAC) and a
//! whole receiver's accept, in the same process and interleaved (five rounds, each figure
//! also as a ratio to the CRC's in its round). `cargo bench -p cores --bench mac` (here, beside
//! the gateway's codec and the drivers' boards that seal and check every frame).

use std::hint::black_box;

use bench_stats::measure;
use can_codec::{BusSecret, MuscleSample, Receiver, Role, Sender};
use criterion::{Criterion, criterion_group, criterion_main};

fn full_frame(tx: &mut Sender, cycle: u32) -> can_codec::Frame {
    let s = MuscleSample {
        position_counts: 12_345,
        velocity: -321,
        force: 1500,
        status: 0,
    };
    tx.sensors(cycle, 0, &[s; can_codec::MUSCLES_PER_SENSOR_FRAME], None)
        .expect("six muscles fit")
}

fn bench(c: &mut Criterion) {
    let secret = BusSecret([0x5a; can_codec::BUS_KEY_BYTES]);
    let key = secret.key();
    let mut tx = Sender::keyed(key.clone());
    let frame = full_frame(&mut tx, 7);
    c.bench_function("crc16_check_64_bytes", |b| {
        b.iter(|| black_box(black_box(&frame).crc_matches()));
    });
    c.bench_function("mac_check_64_bytes", |b| {
        b.iter(|| black_box(black_box(&frame).mac_matches(&key)));
    });
    c.bench_function("sensor_frame_sealed", |b| {
        let mut k = 0u32;
        b.iter(|| {
            k = k.wrapping_add(1);
            black_box(full_frame(&mut tx, k));
        });
    });

    println!("\nper-call distribution, 5 interleaved rounds of 100000 calls each:");
    for round in 1..=5 {
        let crc = measure(100_000, || {
            black_box(black_box(&frame).crc_matches());
        });
        let mac = measure(100_000, || {
            black_box(black_box(&frame).mac_matches(&key));
        });
        let mut k = 0u32;
        let mut sender = Sender::keyed(key.clone());
        let seal = measure(100_000, || {
            k = k.wrapping_add(1);
            black_box(full_frame(&mut sender, k));
        });
        // a receiver's whole check of the next frame of a run of them
        let frames: Vec<_> = (0..100_000u32).map(|c| full_frame(&mut tx, c)).collect();
        let mut rx = Receiver::keyed(Role::Gateway, key.clone());
        let mut next = frames.iter().enumerate();
        let accept = measure(100_000, || {
            if let Some((c, f)) = next.next() {
                black_box(rx.accept(f, Some(c as u32)).is_ok());
            }
        });
        println!("round {round}");
        println!("{}", crc.line("crc16_check_64_bytes"));
        for (name, d) in [
            ("mac_check_64_bytes", mac),
            ("sensor_frame_sealed", seal),
            ("receiver_accept_with_mac", accept),
        ] {
            println!("{}", d.line(name));
            println!("{}", d.ratio_line(name, &crc));
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
