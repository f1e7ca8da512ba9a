//! A set of runs: the plant variants are what they say, the figures over the set are the
//! runs' figures, and a set run gives the same rows on any number of threads.

use controllers::{ControllerKind, Gains};
use experiment::Setup;
use experiment::results::ResultRow;
use experiment::set::{
    Case, PlantVariant, SetRow, Spread, Target, Targets, distributions, misses, run_set,
};
use muscle_model::MuscleModel;
use robot_description::Robot;
use trajectory::family::{Workspace, generate};

fn root(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn a_variant_changes_the_true_plant_by_its_factors_and_nothing_the_controllers_read() {
    let path = root("deploy/robots/anthrob.toml");
    let base_text = std::fs::read_to_string(&path).unwrap();
    let base = Robot::from_toml_str(&base_text, &path).unwrap();
    let v = &PlantVariant::corners()[1];
    let text = v.apply(&base_text, "anthrob.toml").unwrap();
    let variant = Robot::from_toml_str(&text, "variant.toml").unwrap();
    // the nominal description (the controllers' view) is the base file's
    assert_eq!(variant.humerus.mass_kg, base.humerus.mass_kg);
    assert_eq!(variant.shoulder_friction.mu, base.shoulder_friction.mu);
    assert_eq!(
        variant.muscles[3].spring.k1_n_per_m,
        base.muscles[3].spring.k1_n_per_m
    );
    // the true plant is the base's true plant times the factors
    let (tb, tv) = (base.true_plant(), variant.true_plant());
    // each value of the variant's true plant is the base's times its factor
    let scaled = |variant: f64, base: f64, factor: f64| {
        assert!(
            (variant / base - factor).abs() < 1e-12,
            "{variant} / {base} is not {factor}"
        );
    };
    scaled(tv.humerus.mass_kg, tb.humerus.mass_kg, v.mass_scale);
    let (fb, fv) = (tb.forearm.unwrap(), tv.forearm.unwrap());
    scaled(fv.mass_kg, fb.mass_kg, v.mass_scale);
    scaled(
        tv.shoulder_friction.mu,
        tb.shoulder_friction.mu,
        v.joint_friction_scale,
    );
    scaled(
        tv.routing_friction.coefficient,
        tb.routing_friction.coefficient,
        v.routing_friction_scale,
    );
    scaled(
        tv.muscles[3].spring.k1_n_per_m,
        tb.muscles[3].spring.k1_n_per_m,
        v.spring_stiffness_scale,
    );
    scaled(
        tv.muscles[3].motor.resistance_ohm,
        tb.muscles[3].motor.resistance_ohm,
        v.motor_resistance_scale,
    );
    assert!(v.apply("not = [toml", "x").is_err());
}

#[test]
fn the_corners_cover_each_end_of_each_factor_twice() {
    let c = PlantVariant::corners();
    assert_eq!(c.len(), 4);
    let ends = |f: &dyn Fn(&PlantVariant) -> f64, lo: f64, hi: f64| {
        assert_eq!(c.iter().filter(|v| f(v) == lo).count(), 2);
        assert_eq!(c.iter().filter(|v| f(v) == hi).count(), 2);
    };
    ends(&|v| v.mass_scale, 0.8, 1.2);
    ends(&|v| v.joint_friction_scale, 0.5, 2.0);
    ends(&|v| v.spring_stiffness_scale, 0.9, 1.1);
    ends(&|v| v.motor_resistance_scale, 1.0, 1.1);
}

fn row(traj: &str, kind: ControllerKind, cycle: u32, mean: f64, max: f64, stable: bool) -> SetRow {
    SetRow {
        trajectory: traj.into(),
        plant: "p".into(),
        row: ResultRow {
            robot: "r".into(),
            controller: kind,
            cycle,
            mean_error_rad: mean,
            max_error_rad: max,
            steady_state_error_rad: vec![0.01, mean],
            elbow_steady_state_error_rad: vec![0.001, 0.002],
            held_poses: vec!["a".into(), "b".into()],
            stable,
            reason: None,
            max_force_n: 50.0,
            qp_solves: 1,
            qp_unreachable: 0,
            qp_first_unreachable_s: None,
            qp_failed: 0,
            joint_weight_norm: 0.0,
            muscle_weight_norm: 0.0,
            online_learning: None,
        },
    }
}

#[test]
fn the_figures_over_a_set_are_its_runs_figures_and_its_misses_are_named() {
    use ControllerKind::{AdJfmf, AdMf, Dsc};
    let rows = vec![
        row("t1", Dsc, 1, 0.2, 0.5, true),
        row("t1", AdJfmf, 1, 0.02, 0.05, true),
        row("t1", AdJfmf, 2, 0.01, 0.04, true),
        row("t2", AdJfmf, 1, 0.03, 0.06, true),
        row("t2", AdJfmf, 2, 0.04, 0.09, true),
        row("t3", AdJfmf, 1, 0.5, 0.9, false),
        row("t1", AdMf, 1, 0.05, 0.1, true),
        row("t1", AdMf, 2, 0.06, 0.1, true),
    ];
    let d = distributions(&rows);
    let keys: Vec<(ControllerKind, u32)> = d.iter().map(|d| (d.controller, d.cycle)).collect();
    assert_eq!(
        keys,
        vec![(Dsc, 1), (AdJfmf, 1), (AdJfmf, 2), (AdMf, 1), (AdMf, 2)]
    );
    let first = &d[1];
    assert_eq!((first.runs, first.left_bound), (3, 1));
    // over the runs within the bound: median of 0.02 and 0.03, the worst 0.03
    assert_eq!(
        first.mean_error_rad,
        Spread {
            median: 0.025,
            worst: 0.03
        }
    );
    assert!(first.over_first_cycle.median.is_nan());
    let second = &d[2];
    assert_eq!(second.max_error_rad.worst, 0.09);
    // run by run against its first cycle: 0.5 and 4/3
    assert!((second.over_first_cycle.median - f64::midpoint(0.5, 4.0 / 3.0)).abs() < 1e-12);
    assert_eq!(second.steady_state_error_rad.worst, 0.04);

    let m = misses(&rows, &Targets::default());
    let named: Vec<(&str, ControllerKind, u32, Target)> = m
        .iter()
        .map(|m| (m.trajectory.as_str(), m.controller, m.cycle, m.target))
        .collect();
    assert_eq!(
        named,
        vec![
            ("t2", AdJfmf, 2, Target::LaterCycleWorse),
            ("t2", AdJfmf, 2, Target::Mean),
            ("t2", AdJfmf, 2, Target::Max),
            ("t2", AdJfmf, 2, Target::SteadyState),
            ("t3", AdJfmf, 1, Target::LeftBound),
            ("t1", AdMf, 2, Target::LaterCycleWorse),
        ]
    );
}

/// A set's rows do not depend on how many threads ran it.
#[test]
fn a_set_run_is_the_same_on_one_thread_and_on_three() {
    let path = root("deploy/robots/anthrob.toml");
    let description = Robot::from_file(&path).unwrap();
    let model = MuscleModel::load(root("deploy/models/anthrob.json")).unwrap();
    let gains = Gains::from_file(root("deploy/gains/paper.toml")).unwrap();
    let short = Workspace {
        move_s: (0.8, 1.0),
        hold_s: (0.5, 0.6),
        poses: (1, 1),
        swing_max_rad: 0.5,
        twist_max_rad: 0.1,
        ..Workspace::default()
    };
    let cases: Vec<Case> = (0..2)
        .map(|i| {
            let t = generate(&short, "test", 1, i, 0)
                .unwrap()
                .trajectory()
                .unwrap();
            Case {
                trajectory: t.name.clone(),
                plant: "nominal".into(),
                setup: Setup {
                    plant: description.true_plant(),
                    description: description.clone(),
                    gains,
                    trajectory: t,
                },
            }
        })
        .collect();
    let kinds = [ControllerKind::Dsc, ControllerKind::AdJfmf];
    let run = |threads| {
        run_set(
            &cases,
            &kinds,
            2,
            threads,
            &|| Box::new(model.clone()),
            &|_| {},
        )
        .unwrap()
    };
    let one = run(1);
    assert_eq!(one.len(), 2 * (1 + 2));
    let order: Vec<(&str, ControllerKind, u32)> = one
        .iter()
        .map(|r| (r.trajectory.as_str(), r.row.controller, r.row.cycle))
        .collect();
    assert_eq!(
        order,
        vec![
            ("test-00", ControllerKind::Dsc, 1),
            ("test-00", ControllerKind::AdJfmf, 1),
            ("test-00", ControllerKind::AdJfmf, 2),
            ("test-01", ControllerKind::Dsc, 1),
            ("test-01", ControllerKind::AdJfmf, 1),
            ("test-01", ControllerKind::AdJfmf, 2),
        ]
    );
    assert!(
        one.iter()
            .all(|r| r.row.stable && r.row.mean_error_rad > 0.0)
    );
    assert_eq!(one, run(3), "the rows differ with the number of threads");
}

/// The shipped set is what `anthrob generate` writes: each trajectory the draw its header
/// names, each robot the base file with its variant.
#[test]
fn the_shipped_set_is_what_its_generator_writes() {
    let dir = root("deploy/sets/full-arm");
    let set: experiment::set::SetFile =
        toml::from_str(&std::fs::read_to_string(format!("{dir}/set.toml")).unwrap()).unwrap();
    assert_eq!(set.trajectories.len(), 20);
    for (index, file) in set.trajectories.iter().enumerate() {
        let text = std::fs::read_to_string(format!("{dir}/{file}")).unwrap();
        let draw: u32 = text
            .split("draw ")
            .nth(1)
            .and_then(|s| s.split('.').next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("{file}: no draw in its header"));
        let again = generate(&Workspace::default(), "full-arm", 2026, index as u32, draw).unwrap();
        assert_eq!(text, again.text, "{file}");
    }
    let base_path = root("deploy/robots/anthrob.toml");
    let base = std::fs::read_to_string(&base_path).unwrap();
    let corners = PlantVariant::corners();
    assert_eq!(set.robots.len(), corners.len());
    for (file, v) in set.robots.iter().zip(&corners) {
        assert_eq!(file, &format!("robots/{}.toml", v.name));
        let text = std::fs::read_to_string(format!("{dir}/{file}")).unwrap();
        assert_eq!(
            text,
            v.apply(&base, "deploy/robots/anthrob.toml").unwrap(),
            "{file}"
        );
    }
}
