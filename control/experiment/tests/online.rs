//! Learning the muscle lengths online on a plant whose routing is not the one the model was
//! learned on: the model's Jacobian moves towards the true plant's, within its trust region.

use controllers::{ControllerKind, Gains};
use experiment::learn::{SweepConfig, collect_samples};
use experiment::run;
use muscle_geometry::{MuscleGeometry, MuscleKinematics};
use muscle_model::MuscleModel;
use muscle_model::online::{Learned, OnlineLearner, OnlineSettings};
use robot_description::Robot;
use skeleton::VecQ;
use trajectory::Trajectory;

fn root(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

/// RMS over the poses and muscles of |L_model - L_true|.
fn jacobian_error(
    model: &MuscleModel,
    truth: &MuscleGeometry,
    poses: &[skeleton::Configuration],
) -> f64 {
    let m = model.muscle_count();
    let mut t = vec![MuscleKinematics::default(); m];
    let mut l = vec![VecQ::zeros(); m];
    let mut sq = 0.0;
    for alpha in poses {
        truth.evaluate(alpha, &mut t);
        model.jacobian_exact(alpha, &mut l);
        sq += (0..m)
            .map(|i| (l[i] - t[i].jacobian).norm_squared())
            .sum::<f64>();
    }
    (sq / (poses.len() * m) as f64).sqrt()
}

#[test]
fn online_learning_moves_the_model_towards_a_rerouted_plant_within_its_trust_region() {
    let description = Robot::from_file(root("deploy/robots/anthrob-rerouted.toml")).unwrap();
    let plant = description.true_plant();
    let gains = Gains::from_file(root("deploy/gains/paper.toml")).unwrap();
    let model = MuscleModel::load(root("deploy/models/anthrob.json")).unwrap();
    let config = SweepConfig {
        samples: 8000,
        ..SweepConfig::default()
    };
    let (samples, _) = collect_samples(&description, &plant, &gains, &config, |_| {}).unwrap();
    let (learn, check) = samples.split_at(samples.len() - 2000);
    let poses: Vec<_> = check.iter().step_by(4).map(|s| s.alpha).collect();
    let truth = MuscleGeometry::new(&plant).unwrap();
    let before = jacobian_error(&model, &truth, &poses);
    let settings = OnlineSettings::default();
    let mut learner = OnlineLearner::new(model, settings).unwrap();
    let m = description.muscle_count();
    let (mut steps, mut still) = (0, 0);
    for s in learn {
        match learner.handle_sample(&s.alpha, &s.lengths_m[..m]) {
            Learned::Step { .. } => steps += 1,
            Learned::Still => still += 1,
            _ => {}
        }
    }
    let after = jacobian_error(learner.model(), &truth, &poses);
    println!(
        "Jacobian RMSE against the rerouted plant: {before:.3e} before, {after:.3e} after {steps} steps ({still} samples too near the last); distance {:.3}",
        learner.distance()
    );
    // the sweep moves slowly: one sample in about 17 is 0.05 rad from the last one learnt
    assert!(steps > 300, "{steps} of {} samples taken", learn.len());
    assert_eq!(
        steps + still + 1,
        learn.len(),
        "every sample but the first is one or the other"
    );
    // 4.77e-3 -> 4.14e-3 m/rad with the rehearsal of the offline model at every step (without
    // it and without the minimum move, 3.8e-3: what the sweep does not reach is then spoilt)
    assert!(after < 0.9 * before, "{after} against {before}");
    assert!(learner.distance() <= settings.trust_radius + 1e-9);
}

/// What `kind` did over `cycles` trajectory cycles on `robot`'s true plant, with the nominal
/// arm's model learning on or not: the runs' (mean, max) errors, and the model's Jacobian error
/// against the true plant's geometry along the trajectory, before and after.
struct InControl {
    runs: Vec<(f64, f64)>,
    stable: bool,
    along_before: f64,
    along_after: f64,
}

fn in_control(robot: &str, kind: ControllerKind, cycles: u32, learn: bool) -> InControl {
    let description = Robot::from_file(root(robot)).unwrap();
    let plant = description.true_plant();
    let mut gains = Gains::from_file(root("deploy/gains/paper.toml")).unwrap();
    gains.online_learning = learn.then(OnlineSettings::default);
    let model = MuscleModel::load(root("deploy/models/anthrob.json")).unwrap();
    let setup = experiment::Setup {
        description,
        plant: plant.clone(),
        gains,
        trajectory: Trajectory::from_file(root("deploy/trajectories/paper.toml")).unwrap(),
    };
    let along: Vec<_> = (0..300)
        .map(|k| setup.trajectory.sample(f64::from(k) * 0.05).alpha)
        .collect();
    let truth = MuscleGeometry::new(&plant).unwrap();
    let along_before = jacobian_error(&model, &truth, &along);
    let mut carry: Option<controllers::HighLevel> = None;
    let (mut runs, mut stable) = (Vec::new(), true);
    for c in 1..=cycles {
        let source = controllers::muscle_source(model.clone(), &setup.gains).unwrap();
        let (r, high) = run::run(&setup, kind, source, carry.as_ref(), c, |_| {}).unwrap();
        runs.push((r.mean_error_rad, r.max_error_rad));
        stable &= r.stable;
        if learn {
            let l = r.online_learning.expect("learning on");
            // 74 steps a cycle: the paper's trajectory holds most of the time
            assert!(l.steps > 50 && l.still > l.steps, "{l:?}");
        } else {
            assert!(r.online_learning.is_none());
        }
        carry = Some(high);
    }
    let high = carry.unwrap();
    let along_after = high
        .learner()
        .map_or(along_before, |l| jacobian_error(l.model(), &truth, &along));
    InControl {
        runs,
        stable,
        along_before,
        along_after,
    }
}

/// During control, from the observer's samples through the controller's core: on the
/// rerouted plant the model's Jacobian along the trajectory moves towards the truth and the
/// tracking is no worse; on the plant the model was learned on it stays where it was.
#[test]
fn learning_in_control_follows_a_rerouted_plant_and_keeps_a_right_model() {
    let rerouted = "deploy/robots/anthrob-rerouted.toml";
    let on = in_control(rerouted, ControllerKind::AdJfmf, 2, true);
    let off = in_control(rerouted, ControllerKind::AdJfmf, 2, false);
    println!(
        "rerouted, ad-jfmf: Jacobian along the trajectory {:.3e} -> {:.3e}; runs {:?} against {:?} without",
        on.along_before, on.along_after, on.runs, off.runs
    );
    assert!(on.stable && off.stable);
    // 3.59e-3 -> 3.38e-3 m/rad in two cycles
    assert!(
        on.along_after < 0.97 * on.along_before,
        "{} against {}",
        on.along_after,
        on.along_before
    );
    // second cycle: mean 0.0144 against 0.0143, max 0.054 against 0.061
    let (with, without) = (on.runs[1], off.runs[1]);
    assert!(
        with.0 < 1.05 * without.0,
        "mean {with:?} against {without:?}"
    );
    assert!(
        with.1 < 1.05 * without.1,
        "max {with:?} against {without:?}"
    );
    let nominal = in_control(
        "deploy/robots/anthrob.toml",
        ControllerKind::AdJfmf,
        2,
        true,
    );
    println!(
        "nominal, ad-jfmf: Jacobian along the trajectory {:.3e} -> {:.3e}; runs {:?}",
        nominal.along_before, nominal.along_after, nominal.runs
    );
    assert!(nominal.stable);
    // 1.254e-3 -> 1.256e-3: the rehearsal holds what was right
    assert!(
        nominal.along_after < 1.01 * nominal.along_before,
        "{} against {}",
        nominal.along_after,
        nominal.along_before
    );
}
