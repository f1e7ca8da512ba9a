//! Learning the muscle lengths online on a plant whose routing is not the one the model was
//! learned on: the model's Jacobian moves towards the true plant's, within its trust region.

use controllers::Gains;
use experiment::learn::{SweepConfig, collect_samples};
use muscle_geometry::{MuscleGeometry, MuscleKinematics};
use muscle_model::MuscleModel;
use muscle_model::online::{Learned, OnlineLearner, OnlineSettings};
use robot_description::Robot;
use skeleton::VecQ;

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
    let mut steps = 0;
    for s in learn {
        if let Learned::Step { .. } = learner.handle_sample(&s.alpha, &s.lengths_m[..m]) {
            steps += 1;
        }
    }
    let after = jacobian_error(learner.model(), &truth, &poses);
    println!(
        "Jacobian RMSE against the rerouted plant: {before:.3e} before, {after:.3e} after {steps} steps; distance {:.3}",
        learner.distance()
    );
    assert!(steps > 5000, "{steps} of {} samples taken", learn.len());
    // 4.8e-3 -> 3.8e-3 m/rad (with 18,000 samples 5.2e-3 -> 3.7e-3: it levels off)
    assert!(after < 0.85 * before, "{after} against {before}");
    assert!(learner.distance() <= settings.trust_radius + 1e-9);
}
