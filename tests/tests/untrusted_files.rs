//! Files from elsewhere never crash a tool: the shipped robot, trajectory, gains, deployment and
//! muscle-model files, and a run's `results.json` and `processes.json`, damaged in thousands of
//! seeded ways (bytes flipped, numbers made huge, negative, zero or not numbers, spans cut or
//! doubled, lines swapped, the file cut short), are read as the tools read them and then used
//! as they use them (the robot simulated for a few milliseconds, the trajectory sampled over its
//! length, the model's lengths and Jacobian evaluated). Every case ends in a value or an error,
//! never a panic or an abort; a few of them also go through `anthrob validate`, which must
//! exit 0 or 2.
//!
//! The recordings have their own (`control/recording/tests/mutations.rs`). `ANTHROB_MUTATIONS=N`
//! sets the number of cases per file (default 400).

use std::path::{Path, PathBuf};
use std::process::Command;

use controllers::Gains;
use cores::supervisor::RunReport;
use cores::supervisor::deployment::{Deployment, Overrides};
use experiment::results::ResultsFile;
use muscle_model::MuscleModel;
use nalgebra::{Quaternion, UnitQuaternion};
use rand::{RngExt as _, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot_description::Robot;
use skeleton::Configuration;
use system_tests::{binary, root};
use trajectory::Trajectory;

/// Numbers a damaged file may hold instead of the one it had.
const ODD_NUMBERS: [&str; 12] = [
    "0",
    "-1",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "18446744073709551616",
    "-9223372036854775809",
    "4294967296",
    "255",
    "65536",
];

/// One seeded damage of `text` (kept valid UTF-8, as every reader takes text).
fn damaged(text: &str, rng: &mut ChaCha8Rng) -> String {
    let mut bytes = text.as_bytes().to_vec();
    let n = bytes.len().max(1);
    match rng.random_range(0..6) {
        // a byte flipped
        0 => {
            let i = rng.random_range(0..n);
            if let Some(b) = bytes.get_mut(i) {
                *b ^= 1 << rng.random_range(0..7);
            }
        }
        // a number replaced by an odd one
        1 => {
            let starts: Vec<usize> = (0..bytes.len())
                .filter(|&i| {
                    bytes[i].is_ascii_digit() && (i == 0 || !bytes[i - 1].is_ascii_alphanumeric())
                })
                .collect();
            if !starts.is_empty() {
                let s = starts[rng.random_range(0..starts.len())];
                let mut e = s;
                while e < bytes.len() && (bytes[e].is_ascii_digit() || b".eE-+".contains(&bytes[e]))
                {
                    e += 1;
                }
                let odd = ODD_NUMBERS[rng.random_range(0..ODD_NUMBERS.len())];
                bytes.splice(s..e, odd.bytes());
            }
        }
        // a span cut out
        2 => {
            let s = rng.random_range(0..n);
            let e = (s + rng.random_range(1..200)).min(bytes.len());
            bytes.drain(s.min(e)..e);
        }
        // a span doubled
        3 => {
            let s = rng.random_range(0..n);
            let e = (s + rng.random_range(1..200)).min(bytes.len());
            let span = bytes[s.min(e)..e].to_vec();
            bytes.splice(e..e, span);
        }
        // two lines swapped
        4 => {
            let mut lines: Vec<&str> = text.lines().collect();
            if lines.len() > 1 {
                let a = rng.random_range(0..lines.len());
                let b = rng.random_range(0..lines.len());
                lines.swap(a, b);
            }
            bytes = lines.join("\n").into_bytes();
        }
        // cut short
        _ => bytes.truncate(rng.random_range(0..n)),
    }
    String::from_utf8_lossy(&bytes).into_owned()
}

fn configuration(i: u32) -> Configuration {
    let a = f64::from(i) * 0.37;
    Configuration {
        shoulder: UnitQuaternion::from_quaternion(Quaternion::new(
            a.cos(),
            0.3 * a.sin(),
            0.2,
            0.1,
        )),
        elbow_rad: 0.5 * a.sin(),
    }
}

/// Reads `text` as the tools read a file of `kind`, and uses what it reads; whether it read
/// to a value.
fn read_and_use(kind: &str, text: &str, path: &Path) -> bool {
    match kind {
        "robot" => {
            let read = Robot::from_toml_str(text, path);
            if let Ok(robot) = &read {
                let plant = robot.true_plant();
                if let Ok(mut sim) =
                    cores::sim::SimCore::new(&plant, cores::sim::SimConfig::new(false))
                {
                    for ms in 1..=5 {
                        cores::Core::handle_timeout(&mut sim, ms * cores::MS);
                        while cores::Core::poll_output(&mut sim).is_some() {}
                    }
                }
            }
            read.is_ok()
        }
        "trajectory" => {
            let read = Trajectory::from_toml_str(text, path);
            if let Ok(t) = &read {
                let d = t.duration_s();
                for i in 0..=20 {
                    let _ = t.sample(d * f64::from(i) / 20.0);
                }
                let _ = t.sample(-1.0);
                let _ = t.sample(d + 1.0);
            }
            read.is_ok()
        }
        "gains" => Gains::from_toml_str(text, path).is_ok(),
        "deployment" => Deployment::from_text(
            text,
            path,
            &Overrides::default(),
            &std::env::temp_dir().join("anthrob-untrusted-files"),
        )
        .is_ok(),
        "model" => {
            let read = MuscleModel::from_json_str(text, path);
            if let Ok(m) = &read {
                let n = m.muscle_count();
                let mut lengths = vec![0.0; n];
                let mut rows = vec![skeleton::VecQ::zeros(); n];
                for i in 0..4 {
                    m.lengths(&configuration(i), &mut lengths);
                    m.jacobian(&configuration(i), &mut rows);
                    m.jacobian_exact(&configuration(i), &mut rows);
                }
            }
            read.is_ok()
        }
        "results" => ResultsFile::from_json(text).map(|r| r.to_json()).is_ok(),
        "processes" => RunReport::from_json(text).map(|r| r.to_json()).is_ok(),
        _ => unreachable!("{kind}"),
    }
}

fn files() -> Vec<(&'static str, PathBuf)> {
    let r = root();
    let fixtures = r.join("tests/fixtures");
    vec![
        ("robot", r.join("deploy/robots/anthrob.toml")),
        ("trajectory", r.join("deploy/trajectories/paper.toml")),
        ("gains", r.join("deploy/gains/paper.toml")),
        ("deployment", r.join("deploy/anthrob.toml")),
        ("model", r.join("deploy/models/anthrob-shoulder.json")),
        ("results", fixtures.join("results.json")),
        ("processes", fixtures.join("processes.json")),
    ]
}

#[test]
fn damaged_files_are_read_to_a_value_or_an_error_never_a_crash() {
    // the deployment names its files relative to the checkout, as the tools are run
    std::env::set_current_dir(root()).unwrap();
    let cases: u64 = std::env::var("ANTHROB_MUTATIONS")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(400);
    let dir = std::env::temp_dir().join(format!("anthrob-untrusted-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut through_validate = 0;
    for (kind, path) in files() {
        let text = std::fs::read_to_string(&path).unwrap();
        // the undamaged file reads (or the test would damage nothing worth reading)
        assert!(read_and_use(kind, &text, &path), "{}", path.display());
        let mut read = 0;
        for seed in 0..cases {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ ((kind.len() as u64) << 32));
            let mut t = damaged(&text, &mut rng);
            if rng.random_range(0..4) == 0 {
                t = damaged(&t, &mut rng);
            }
            read += u64::from(read_and_use(kind, &t, &path));
            // every fortieth case of the files `anthrob validate` takes, end to end
            if seed % 40 == 0 && !matches!(kind, "results" | "processes") {
                let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("toml");
                let file = dir.join(format!("{kind}-{seed}.{ext}"));
                std::fs::write(&file, &t).unwrap();
                let o = Command::new(binary("anthrob"))
                    .arg("validate")
                    .arg(&file)
                    .output()
                    .unwrap();
                let code = o.status.code();
                assert!(
                    matches!(code, Some(0 | 2)),
                    "{}: exit {code:?}: {}",
                    file.display(),
                    String::from_utf8_lossy(&o.stderr)
                );
                through_validate += 1;
            }
        }
        // damages that leave a file readable carry odd values into the code that uses them
        println!("{kind}: {read} of {cases} damaged files read to a value");
        assert!(
            read >= cases / 20,
            "{kind}: only {read} of {cases} read: the damages reach no use"
        );
    }
    assert!(through_validate >= 5 * cases / 40, "{through_validate}");
    let _ = std::fs::remove_dir_all(&dir);
}
