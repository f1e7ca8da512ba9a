//! The whole system as separate processes over iceoryx2 shared memory and the emulated CAN
//! bus, in lockstep: it computes the in-process experiment's joint trajectory bit for bit.

use std::time::Duration;

use controllers::{ControllerKind, Gains};
use experiment::{Setup, run_cycles};
use muscle_model::MuscleModel;
use robot_description::Robot;
use system_tests::{System, root};
use trajectory::Trajectory;

const CYCLES: u64 = 2000;

/// The shipped gains, and with them the muscle lengths learnt online (a file of the test's).
fn gains_file(learning: bool) -> std::path::PathBuf {
    let shipped = root().join("deploy/gains/paper.toml");
    if !learning {
        return shipped;
    }
    let path = std::env::temp_dir().join(format!("lockstep-{}-online.toml", std::process::id()));
    let text = std::fs::read_to_string(&shipped).unwrap() + "\n[online_learning]\n";
    std::fs::write(&path, text).unwrap();
    path
}

fn in_process(robot_file: &str, model_file: &str, gains: &std::path::Path) -> Vec<[f64; 5]> {
    let description = Robot::from_file(root().join(robot_file)).unwrap();
    let model = MuscleModel::load(root().join(model_file)).unwrap();
    let gains = Gains::from_file(gains).unwrap();
    let setup = Setup {
        plant: description.true_plant(),
        description,
        gains,
        trajectory: Trajectory::from_file(root().join("deploy/trajectories/paper.toml")).unwrap(),
    };
    let mut runs = run_cycles(
        &setup,
        ControllerKind::AdJfmf,
        1,
        || controllers::muscle_source(model.clone(), &gains).unwrap(),
        |_, _| {},
    )
    .unwrap();
    if gains.online_learning.is_some() {
        let l = runs[0].online_learning.expect("learning");
        assert!(l.steps > 10, "the reference run learnt: {l:?}");
    }
    // the system's run is as long as the test's cycles
    runs.swap_remove(0).trace.alpha
}

/// Starts the shoulder system in lockstep and checks its true joint trajectory against the
/// in-process experiment's, bit for bit; `learning`: the controller learns the muscle lengths
/// online (the observer's samples cross the processes too).
fn lockstep_matches_in_process(tag: &str, learning: bool) {
    let gains = gains_file(learning);
    let mut sys = System::new(tag);
    sys.controller_gains = Some(gains.clone());
    let trace = sys.start_shoulder("lockstep", CYCLES);
    let Some(status) = sys.wait_for("gateway", Duration::from_mins(4)) else {
        let exited = sys.exited();
        panic!(
            "the gateway did not finish its cycles within 240 s; processes that had exited: {exited:?}"
        );
    };
    assert!(status.success());
    let processes = trace.rows();
    sys.stop();
    assert!(
        sys.leftovers().is_empty(),
        "stale shared memory: {:?}",
        sys.leftovers()
    );
    sys.remove_management_file();

    assert_eq!(
        processes.len() as u64,
        CYCLES,
        "the sim stepped once per cycle"
    );
    let reference = in_process(
        "deploy/robots/anthrob-shoulder.toml",
        "deploy/models/anthrob-shoulder.json",
        &gains,
    );
    // the in-process trace keeps every 10th cycle
    let mut compared = 0;
    for (j, expected) in reference.iter().enumerate() {
        let k = j * 10;
        if k >= processes.len() {
            break;
        }
        assert_eq!(
            processes[k].map(f64::to_bits),
            expected.map(f64::to_bits),
            "cycle {k}: {:?} vs {expected:?}",
            processes[k]
        );
        compared += 1;
    }
    assert_eq!(compared, (CYCLES / 10) as usize);
    // and the arm did move: the trajectory's first move starts at 1 s
    let moved = (processes.last().unwrap()[1]).abs();
    assert!(moved > 0.05, "abduction quaternion component {moved}");
}

#[test]
fn lockstep_processes_match_the_in_process_experiment_bit_for_bit_learning_online() {
    lockstep_matches_in_process("lock", true);
}

/// Busy-looping processes, killed when dropped.
struct Hogs(Vec<std::process::Child>);

impl Drop for Hogs {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
fn lockstep_is_bit_identical_while_two_cpu_hogs_run() {
    // the binaries first: hogs during the build would only slow it down
    let _ = system_tests::binary("sim");
    let hogs = Hogs(
        (0..2)
            .map(|_| {
                std::process::Command::new("sh")
                    .args(["-c", "while :; do :; done"])
                    .spawn()
                    .expect("a CPU hog")
            })
            .collect(),
    );
    lockstep_matches_in_process("hog", false);
    drop(hogs);
}
