//! The experiment with the learned muscle models, as `anthrob experiment` runs it.

use controllers::{ControllerKind, Gains};
use experiment::{Setup, run_cycles};
use muscle_model::MuscleModel;
use robot_description::Robot;
use trajectory::Trajectory;

fn root(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

fn setup(file: &str) -> (Setup, MuscleModel) {
    let description = Robot::from_file(root(&format!("deploy/robots/{file}.toml"))).unwrap();
    let model = MuscleModel::load(root(&format!("deploy/models/{file}.json"))).unwrap();
    (
        Setup {
            plant: description.true_plant(),
            description,
            gains: Gains::from_file(root("deploy/gains/paper.toml")).unwrap(),
            trajectory: Trajectory::from_file(root("deploy/trajectories/paper.toml")).unwrap(),
        },
        model,
    )
}

/// Same files, same seed: the same numbers, bit for bit.
#[test]
fn runs_are_deterministic() {
    let (s, model) = setup("anthrob-shoulder");
    let run = || {
        let r = run_cycles(
            &s,
            ControllerKind::AdJfmf,
            1,
            || Box::new(model.clone()),
            |_, _| {},
        )
        .unwrap();
        (
            r[0].mean_error_rad.to_bits(),
            r[0].max_error_rad.to_bits(),
            r[0].trace
                .error
                .iter()
                .map(|e| e[2].to_bits())
                .collect::<Vec<_>>(),
        )
    };
    assert_eq!(run(), run());
}

/// DSC stays bounded on the paper trajectory, on both robots, with the learned kinematics.
#[test]
fn dsc_stays_bounded_on_the_paper_trajectory() {
    for file in ["anthrob-shoulder", "anthrob"] {
        let (s, model) = setup(file);
        let r = &run_cycles(
            &s,
            ControllerKind::Dsc,
            1,
            || Box::new(model.clone()),
            |_, _| {},
        )
        .unwrap()[0];
        assert!(r.stable, "{file}: {:?}", r.reason);
        assert!(
            r.max_error_rad < 0.4,
            "{file}: max error {}",
            r.max_error_rad
        );
        assert!(
            r.max_force_n < 1.2 * 120.0,
            "{file}: max force {}",
            r.max_force_n
        );
        assert_eq!(r.qp.failed, 0);
    }
}

/// The ordering the paper found, where this simulation agrees with it (README has the whole
/// table): on the full arm CFC swings out to the safety bound (0.8 rad; whether it crosses it by
/// a fraction of a milliradian is not robust) while DSC stays far inside it, and adaptive DSC
/// with both compensators tracks better than plain DSC.
#[test]
fn full_arm_ordering_matches_the_paper() {
    let (s, model) = setup("anthrob");
    let cfc = &run_cycles(
        &s,
        ControllerKind::Cfc,
        1,
        || Box::new(model.clone()),
        |_, _| {},
    )
    .unwrap()[0];
    let dsc = &run_cycles(
        &s,
        ControllerKind::Dsc,
        1,
        || Box::new(model.clone()),
        |_, _| {},
    )
    .unwrap()[0];
    let ad = run_cycles(
        &s,
        ControllerKind::AdJfmf,
        2,
        || Box::new(model.clone()),
        |_, _| {},
    )
    .unwrap();
    assert!(
        !cfc.stable || cfc.max_error_rad > 0.95 * s.gains.safety.max_joint_error_rad,
        "CFC with the elbow attached: max error {}",
        cfc.max_error_rad
    );
    assert!(dsc.stable);
    assert!(
        dsc.max_error_rad < cfc.max_error_rad / 3.0,
        "DSC {} vs CFC {}",
        dsc.max_error_rad,
        cfc.max_error_rad
    );
    assert_eq!(ad.len(), 2);
    assert!(
        ad[1].mean_error_rad < 0.5 * dsc.mean_error_rad,
        "{} vs {}",
        ad[1].mean_error_rad,
        dsc.mean_error_rad
    );
    // the elbow settles at every held pose
    assert!(
        ad[1].elbow_steady_state_error_rad.iter().all(|e| *e < 0.01),
        "{:?}",
        ad[1].elbow_steady_state_error_rad
    );
}

/// The targets of the simulation (README): adaptive DSC with both compensators, second cycle,
/// on both robots: mean at most 0.02 rad, max at most 0.06 rad, at most 0.03 rad at every held
/// pose, the elbow at most 0.01 rad.
#[test]
fn jfmf_meets_the_targets_in_the_second_cycle() {
    for file in ["anthrob-shoulder", "anthrob"] {
        let (s, model) = setup(file);
        let r = run_cycles(
            &s,
            ControllerKind::AdJfmf,
            2,
            || Box::new(model.clone()),
            |_, _| {},
        )
        .unwrap();
        let second = &r[1];
        assert!(second.stable, "{file}: {:?}", second.reason);
        assert!(
            second.mean_error_rad <= 0.02,
            "{file}: mean {}",
            second.mean_error_rad
        );
        assert!(
            second.max_error_rad <= 0.06,
            "{file}: max {}",
            second.max_error_rad
        );
        assert!(
            second.steady_state_error_rad.iter().all(|e| *e <= 0.03),
            "{file}: {:?}",
            second.steady_state_error_rad
        );
        assert!(
            second
                .elbow_steady_state_error_rad
                .iter()
                .all(|e| *e <= 0.01),
            "{file}: {:?}",
            second.elbow_steady_state_error_rad
        );
    }
}
