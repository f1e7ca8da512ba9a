use super::*;
use muscle_geometry::{MuscleGeometry, MuscleKinematics};
use nalgebra::{Unit, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};

fn robot(file: &str) -> Robot {
    Robot::from_file(format!(
        "{}/../../deploy/robots/{file}",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

#[test]
fn mlp_fits_a_known_function() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let n = 2000;
    let mut x = Vec::new();
    let mut y = Vec::new();
    for _ in 0..n {
        let a: f64 = rng.random_range(-1.5..1.5);
        let b: f64 = rng.random_range(-1.5..1.5);
        x.extend([a, b]);
        y.extend([a.sin() * b.cos(), 0.3 * a * b + 0.1]);
    }
    let net = mlp::train(&x, &y, 2, 2, 20, 7, 400, |_| {});
    let (rmse, _) = mlp::rmse(&net, &x, &y);
    assert!(rmse < 2e-3, "rmse {rmse}");
    // and it generalises between the samples
    let mut out = [0.0; mlp::MAX_IO];
    net.forward(&[0.3, -0.7], &mut out);
    assert!(
        (out[0] - 0.3f64.sin() * 0.7f64.cos()).abs() < 1e-2,
        "{}",
        out[0]
    );
}

fn working_pose(rng: &mut impl rand::Rng) -> Configuration {
    let dir: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let swing: f64 = rng.random_range(0.0..1.1);
    let twist: f64 = rng.random_range(-0.6..0.6);
    let q = UnitQuaternion::from_axis_angle(
        &Unit::new_normalize(Vector3::new(dir.cos(), dir.sin(), 0.0)),
        swing,
    ) * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), twist);
    Configuration {
        shoulder: q,
        elbow_rad: rng.random_range(0.0..2.4),
    }
}

/// Trained on exact lengths of the true geometry, the model's eq. 5 Jacobian approaches the
/// analytic one: checks the difference quotient, the quaternion input and the A(alpha) factor.
#[test]
fn learned_jacobian_approaches_the_geometric_one() {
    let r = robot("anthrob.toml");
    let g = MuscleGeometry::new(&r).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let samples: Vec<Sample> = (0..4000)
        .map(|_| {
            let alpha = working_pose(&mut rng);
            let mut lengths_m = [0.0; MAX_MUSCLES];
            for (i, l) in lengths_m.iter_mut().enumerate().take(r.muscle_count()) {
                *l = g.length_m(&alpha, i) + 0.1 * i as f64; // an arbitrary offset per muscle
            }
            Sample { alpha, lengths_m }
        })
        .collect();
    let model = MuscleModel::fit(&r, &samples, 30, 0.2, 600, 11, |_, _| {});
    assert_eq!(model.groups.len(), 3);
    for grp in &model.groups {
        assert!(
            grp.validation_rmse_m < 1.5e-3,
            "{}: {}",
            grp.name,
            grp.validation_rmse_m
        );
    }
    let mut worst: f64 = 0.0;
    let mut scale: f64 = 0.0;
    let mut learned = vec![VecQ::zeros(); r.muscle_count()];
    let mut truth = vec![MuscleKinematics::default(); r.muscle_count()];
    for _ in 0..200 {
        let mut alpha = working_pose(&mut rng);
        alpha.shoulder = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.0) * alpha.shoulder;
        model.jacobian(&alpha, &mut learned);
        g.evaluate(&alpha, &mut truth);
        for (l, t) in learned.iter().zip(&truth) {
            worst = worst.max((l - t.jacobian).norm());
            scale = scale.max(t.jacobian.norm());
        }
    }
    assert!(
        worst < 0.25 * scale,
        "worst Jacobian error {worst} of {scale}"
    );
}

#[test]
fn model_files_round_trip_and_bad_ones_are_rejected() {
    let r = robot("anthrob-shoulder.toml");
    let g = MuscleGeometry::new(&r).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let samples: Vec<Sample> = (0..200)
        .map(|_| {
            let alpha = working_pose(&mut rng);
            let mut lengths_m = [0.0; MAX_MUSCLES];
            for (i, l) in lengths_m.iter_mut().enumerate().take(8) {
                *l = g.length_m(&alpha, i);
            }
            Sample { alpha, lengths_m }
        })
        .collect();
    let model = MuscleModel::fit(&r, &samples, 8, 0.2, 20, 1, |_, _| {});
    let dir = std::env::temp_dir().join(format!("muscle-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("m.json");
    model.save(&path).unwrap();
    assert_eq!(MuscleModel::load(&path).unwrap(), model);
    assert!(model.matches(&r).is_ok());
    assert!(model.matches(&robot("anthrob.toml")).is_err());
    // a truncated or tampered file is an error naming the file
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, &text[..text.len() / 2]).unwrap();
    assert!(
        MuscleModel::load(&path)
            .unwrap_err()
            .to_string()
            .contains("m.json")
    );
    std::fs::write(&path, text.replacen("\"hidden\": 8", "\"hidden\": 9", 1)).unwrap();
    assert!(matches!(
        MuscleModel::load(&path),
        Err(ModelError::Invalid { .. })
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The network's exact derivative is the limit of its difference quotients.
#[test]
fn the_exact_derivative_is_the_limit_of_the_difference_quotients() {
    let model = MuscleModel::load(format!(
        "{}/../../deploy/models/anthrob.json",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let m = model.muscle_count();
    let (mut exact, mut quotient) = (vec![VecQ::zeros(); m], vec![VecQ::zeros(); m]);
    let mut fine = model.clone();
    fine.difference_step = 1e-6;
    let (mut worst_fine, mut worst_model_step, mut scale) = (0.0f64, 0.0f64, 0.0f64);
    for _ in 0..200 {
        let alpha = working_pose(&mut rng);
        model.jacobian_exact(&alpha, &mut exact);
        fine.jacobian(&alpha, &mut quotient);
        for (e, q) in exact.iter().zip(&quotient) {
            worst_fine = worst_fine.max((e - q).norm());
            scale = scale.max(e.norm());
        }
        model.jacobian(&alpha, &mut quotient);
        for (e, q) in exact.iter().zip(&quotient) {
            worst_model_step = worst_model_step.max((e - q).norm());
        }
    }
    assert!(worst_fine < 1e-6 * scale, "{worst_fine} of {scale}");
    // the paper's step (1e-3) is close, and not closer than the fine one
    assert!(
        worst_model_step < 1e-3 * scale,
        "{worst_model_step} of {scale}"
    );
    assert!(worst_fine <= worst_model_step);
}

#[test]
fn a_gradient_step_on_a_sample_lowers_its_error_and_the_trust_region_holds() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for _ in 0..500 {
        let a: f64 = rng.random_range(-1.0..1.0);
        x.push(a);
        y.push(a.sin());
    }
    let net = mlp::train(&x, &y, 1, 1, 8, 1, 200, |_| {});
    let mut learning = net.clone();
    assert_eq!(learning.weight_distance(&net), 0.0);
    // a target the network does not fit: each step brings it nearer
    let mut last = f64::INFINITY;
    for _ in 0..20 {
        let e = learning.learn_sample(&[0.3], &[0.3f64.sin() + 0.05], 0.05);
        assert!(e < last, "{e} after {last}");
        last = e;
    }
    assert!(last < 0.05);
    let d = learning.weight_distance(&net);
    assert!(d > 0.0);
    assert!(learning.clamp_to(&net, d / 2.0));
    assert!((learning.weight_distance(&net) - d / 2.0).abs() < 1e-12);
    assert!(!learning.clamp_to(&net, d));
}

#[test]
fn the_online_learner_sets_offsets_refuses_what_it_cannot_explain_and_stops_when_frozen() {
    let r = robot("anthrob.toml");
    let model = MuscleModel::load(format!(
        "{}/../../deploy/models/anthrob.json",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    assert!(
        online::OnlineLearner::new(
            model.clone(),
            online::OnlineSettings {
                rate: -1.0,
                ..online::OnlineSettings::default()
            }
        )
        .is_err()
    );
    let mut learner =
        online::OnlineLearner::new(model.clone(), online::OnlineSettings::default()).unwrap();
    let m = r.muscle_count();
    let alpha = Configuration {
        shoulder: r.initial_pose.shoulder,
        elbow_rad: r.initial_pose.elbow_rad,
    };
    // the model's lengths at a pose moved by `swing_rad`, plus the spindles' zero (any
    // constant per muscle)
    let at = |swing_rad: f64| {
        let alpha = Configuration {
            shoulder: alpha.shoulder
                * nalgebra::UnitQuaternion::from_axis_angle(
                    &nalgebra::Vector3::x_axis(),
                    swing_rad,
                ),
            elbow_rad: alpha.elbow_rad,
        };
        let mut lengths = [0.0; MAX_MUSCLES];
        model.lengths(&alpha, &mut lengths[..m]);
        for (i, l) in lengths[..m].iter_mut().enumerate() {
            *l += 0.1 * i as f64;
        }
        (alpha, lengths)
    };
    let (alpha, lengths) = at(0.0);
    assert_eq!(
        learner.handle_sample(&alpha, &lengths[..m]),
        online::Learned::Offsets
    );
    // the arm has not moved: a held pose is not fitted again and again
    assert_eq!(
        learner.handle_sample(&alpha, &lengths[..m]),
        online::Learned::Still
    );
    let (moved, moved_lengths) = at(0.1);
    // the model's own lengths elsewhere: nothing left to learn
    match learner.handle_sample(&moved, &moved_lengths[..m]) {
        online::Learned::Step { residual_m, .. } => assert!(residual_m < 1e-12, "{residual_m}"),
        other => panic!("{other:?}"),
    }
    let (alpha, lengths) = at(0.2);
    // a tendon 8 cm off is not the model's to learn
    let mut slipped = lengths;
    slipped[2] += 0.08;
    assert!(matches!(
        learner.handle_sample(&alpha, &slipped[..m]),
        online::Learned::Refused { residual_m } if residual_m > 0.07
    ));
    let mut bad = lengths;
    bad[0] = f64::NAN;
    assert!(matches!(
        learner.handle_sample(&alpha, &bad[..m]),
        online::Learned::Refused { .. }
    ));
    let before = learner.model().clone();
    learner.set_frozen(true);
    let mut off = lengths;
    off[1] += 0.005;
    assert_eq!(
        learner.handle_sample(&alpha, &off[..m]),
        online::Learned::Frozen
    );
    assert_eq!(learner.model(), &before);
    learner.set_frozen(false);
    assert!(matches!(
        learner.handle_sample(&alpha, &off[..m]),
        online::Learned::Step { .. }
    ));
    assert_ne!(learner.model(), &before);
}

#[test]
fn rehearsing_the_offline_model_keeps_what_the_samples_do_not_reach() {
    let model = MuscleModel::load(format!(
        "{}/../../deploy/models/anthrob.json",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let m = model.muscle_count();
    let pose = |swing_rad: f64, about: nalgebra::Unit<nalgebra::Vector3<f64>>| Configuration {
        shoulder: nalgebra::UnitQuaternion::from_axis_angle(&about, swing_rad),
        elbow_rad: 1.0,
    };
    let x = nalgebra::Vector3::x_axis();
    // far from where the samples are
    let elsewhere = [
        pose(0.8, nalgebra::Vector3::y_axis()),
        pose(-0.7, nalgebra::Vector3::y_axis()),
    ];
    let drift = |rehearsal_poses: usize| {
        let settings = online::OnlineSettings {
            rehearsal_poses,
            ..online::OnlineSettings::default()
        };
        let mut learner = online::OnlineLearner::new(model.clone(), settings).unwrap();
        // a region the lengths are 3 mm further from, back and forth
        for k in 0..600 {
            let alpha = pose(0.1 * f64::from(k % 2), x);
            let mut lengths = [0.0; MAX_MUSCLES];
            model.lengths(&alpha, &mut lengths[..m]);
            for l in &mut lengths[..m] {
                *l += 0.003 * f64::from(k % 2);
            }
            learner.handle_sample(&alpha, &lengths[..m]);
        }
        let (mut a, mut b) = ([0.0; MAX_MUSCLES], [0.0; MAX_MUSCLES]);
        elsewhere
            .iter()
            .map(|p| {
                model.lengths(p, &mut a[..m]);
                learner.model().lengths(p, &mut b[..m]);
                (0..m).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max)
            })
            .fold(0.0, f64::max)
    };
    let (with, without) = (drift(256), drift(0));
    assert!(
        with < 0.5 * without,
        "the lengths elsewhere moved {with:.2e} m with rehearsal, {without:.2e} m without"
    );
}
