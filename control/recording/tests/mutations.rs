//! Recordings are what users mail to each other: reading one from elsewhere never crashes.
//!
//! A recording made by the system's own writer (many messages of every kind the recorder
//! takes, zstd chunks, an attachment, the metadata) is damaged in thousands of seeded ways:
//! bits flipped, record and chunk lengths made huge, negative (as two's complement) or off by
//! a little, string lengths made huge, the file cut short, records swapped out of order. Each
//! is opened, streamed, decoded and read for replay as `anthrob replay` and `anthrob report`
//! read it; every case must end in a value or an error, never a panic or an abort (an
//! allocation the file cannot back would abort this test process).
//!
//! `ANTHROB_MUTATE_RECORDING=path/to/run.mcap` mutates that recording instead (a real run's,
//! as `deploy/launch.sh` writes it); `ANTHROB_MUTATIONS=N` sets the number of cases (default
//! 2000).

use std::collections::BTreeMap;
use std::io::Cursor;

use cores::journal::Journal;
use rand::{RngExt as _, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recording::replay::Recorded;
use recording::{Reading, Recording, RunInfo};
use shared_types::{
    MAX_PROCESSES, Message, MuscleCommand, ProcessStart, ProcessStatus, SafetyState,
    SupervisorStatus, text_field,
};

fn run() -> RunInfo {
    RunInfo {
        prefix: "mutations".into(),
        mode: "lockstep".into(),
        cycle_ns: 1_000_000,
        version: "0.1.0".into(),
        extra: BTreeMap::from([("controller".to_owned(), "dsc".to_owned())]),
    }
}

/// A recording of a thousand messages in several chunks, from the writer.
fn made() -> Vec<u8> {
    let mut buf = Cursor::new(Vec::new());
    let mut r = Recording::new(&mut buf, &run()).expect("a recording");
    for i in 0..1000u64 {
        let m = if i % 2 == 0 {
            Message::SupervisorStatus(std::sync::Arc::new(SupervisorStatus {
                cycle: 0,
                time_ns: i * 1_000_000,
                safety_state: SafetyState::Running.code(),
                reason: text_field(&format!("cycle {i}")),
                controller: 4,
                events: 0,
                process_count: 0,
                processes: [ProcessStatus::default(); MAX_PROCESSES],
            }))
        } else {
            Message::MuscleCommand(MuscleCommand {
                cycle: i,
                muscle: (i % 11) as u8,
                voltage_v: 0.01 * i as f64,
            })
        };
        r.record(&m, 1_000 + i * 1_000_000).expect("recorded");
    }
    // a muscle node's start and its journal: what a replay reads
    let start = ProcessStart::new(
        "muscle-node-3",
        77,
        5,
        Some(shared_types::StartedBy {
            status_timeout_ns: 250_000_000,
            supervisor_pid: 70,
            system_cycle: 0,
        }),
        &["--muscle".into(), "3".into()],
    );
    r.record(&Message::ProcessStart(Box::new(start)), 1_000)
        .expect("recorded");
    let mut journal = Journal::new("muscle-node-3", 77);
    for i in 0..300u64 {
        journal.message(
            &Message::MuscleCommand(shared_types::MuscleCommand {
                cycle: i,
                ..shared_types::MuscleCommand::default()
            }),
            cores::Sender::Pid(70),
            i * 1_000_000,
        );
        journal.poll(i % 3 == 0);
        journal.timeout(i * 1_000_000 + 1);
        while let Some(b) = journal.poll_batch() {
            r.record(&Message::Journal(Box::new(b)), 2_000 + i)
                .expect("recorded");
        }
    }
    let files = [("robot.toml".to_owned(), b"[robot]\nname = \"x\"\n".to_vec())];
    r.finish(&files, &BTreeMap::new()).expect("finished");
    buf.into_inner()
}

/// The records of an MCAP file (after its magic): each one's start, and where its length
/// field is.
fn records(bytes: &[u8]) -> Vec<usize> {
    let mut at = 8;
    let mut starts = Vec::new();
    while at + 9 <= bytes.len() {
        starts.push(at);
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap());
        let Some(next) = usize::try_from(len)
            .ok()
            .and_then(|l| (at + 9).checked_add(l))
        else {
            break;
        };
        at = next;
    }
    starts
}

const HUGE: [u64; 7] = [
    u64::MAX,
    u64::MAX - 7,
    u64::MAX - 8,
    1 << 63,
    1 << 40,
    0x19FF_FFFF_FFFF_FFF9,
    u32::MAX as u64 + 1,
];

/// The `case`-th mutation of `original`: what was done, the damaged bytes.
fn mutate(original: &[u8], starts: &[usize], case: u64) -> (String, Vec<u8>) {
    let mut rng = ChaCha8Rng::seed_from_u64(case);
    let mut b = original.to_vec();
    let n = b.len();
    let record = starts[rng.random_range(0..starts.len())];
    let what = match case % 8 {
        0 => {
            let flips = rng.random_range(1..=8);
            for _ in 0..flips {
                let at = rng.random_range(0..n);
                b[at] ^= 1 << rng.random_range(0..8);
            }
            format!("{flips} bits flipped")
        }
        1 => {
            let v = HUGE[rng.random_range(0..HUGE.len())];
            b[record + 1..record + 9].copy_from_slice(&v.to_le_bytes());
            format!("the record at {record} given length {v:#x}")
        }
        2 => {
            let old = u64::from_le_bytes(b[record + 1..record + 9].try_into().unwrap());
            let v = old.wrapping_add_signed(rng.random_range(-16i64..=16));
            b[record + 1..record + 9].copy_from_slice(&v.to_le_bytes());
            format!("the record at {record} given length {v} (was {old})")
        }
        3 => {
            // a u64 inside a record's body (a chunk's sizes, a message's times, an index's
            // offsets): huge
            let body = record + 9;
            let at = (body + 8 * rng.random_range(0..6usize)).min(n.saturating_sub(8));
            let v = HUGE[rng.random_range(0..HUGE.len())];
            b[at..at + 8].copy_from_slice(&v.to_le_bytes());
            format!("the u64 at {at} (record at {record}) made {v:#x}")
        }
        4 => {
            // a u32 (a string's or a map's length) inside a record's body: huge
            let body = record + 9;
            let at = (body + 4 * rng.random_range(0..12usize)).min(n.saturating_sub(4));
            let v = [u32::MAX, u32::MAX - 3, 1 << 31, 1 << 24][rng.random_range(0..4)];
            b[at..at + 4].copy_from_slice(&v.to_le_bytes());
            format!("the u32 at {at} (record at {record}) made {v:#x}")
        }
        5 => {
            let cut = rng.random_range(0..n);
            b.truncate(cut);
            format!("cut at {cut} of {n}")
        }
        6 => {
            // two whole records swapped: out of order
            let i = rng.random_range(0..starts.len());
            let j = rng.random_range(0..starts.len());
            let (i, j) = (i.min(j), i.max(j));
            if i == j || j + 1 >= starts.len() {
                return (format!("unchanged ({case})"), b);
            }
            let end = |k: usize| starts.get(k + 1).copied().unwrap_or(n);
            let (a, a_end, c, c_end) = (starts[i], end(i), starts[j], end(j));
            let mut out = b[..a].to_vec();
            out.extend_from_slice(&b[c..c_end]);
            out.extend_from_slice(&b[a_end..c]);
            out.extend_from_slice(&b[a..a_end]);
            out.extend_from_slice(&b[c_end..]);
            b = out;
            format!("the records at {a} and {c} swapped")
        }
        _ => {
            // a run of random bytes over a record's head
            let len = rng.random_range(1..=32).min(n - record);
            for x in &mut b[record..record + len] {
                *x = rng.random();
            }
            format!("{len} random bytes at {record}")
        }
    };
    (what, b)
}

/// Reads `bytes` as the tools do: every message decoded, the replay's view built.
fn read_all(bytes: &[u8]) -> u64 {
    let Ok(reading) = Reading::open(bytes) else {
        return 0;
    };
    let mut seen = 0;
    for m in reading.stream() {
        let Ok(m) = m else { break };
        let _ = m.message();
        seen += 1;
    }
    let _ = Recorded::read(&reading);
    seen
}

#[test]
fn damaged_recordings_give_an_error_never_a_crash() {
    let original = match std::env::var_os("ANTHROB_MUTATE_RECORDING") {
        Some(path) => std::fs::read(&path).expect("the recording to mutate"),
        None => made(),
    };
    let cases: u64 = std::env::var("ANTHROB_MUTATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000);
    let starts = records(&original);
    assert!(starts.len() > 5, "{} records", starts.len());
    let chunks = starts
        .iter()
        .filter(|&&at| original[at] == mcap::records::op::CHUNK)
        .count();
    assert!(chunks >= 2, "{chunks} chunks");
    // the undamaged one reads whole
    assert!(read_all(&original) >= 1000);
    // no panic message per case on stderr: the failures are listed below
    std::panic::set_hook(Box::new(|_| {}));
    let mut crashed = Vec::new();
    for case in 0..cases {
        let (what, bytes) = mutate(&original, &starts, case);
        if std::panic::catch_unwind(|| read_all(&bytes)).is_err() {
            crashed.push(format!("case {case}: {what}"));
        }
    }
    let _ = std::panic::take_hook();
    assert!(
        crashed.is_empty(),
        "{} of {cases} damaged recordings panicked:\n{}",
        crashed.len(),
        crashed.join("\n")
    );
}
