//! A high level's adaptive weights can be taken over by another (a restarted controller
//! continues where the one before it stopped), and weights of the wrong shape are refused.

use controllers::{ControllerKind, Estimate, Gains, HighLevel, MuscleReference};
use muscle_model::MuscleModel;
use robot_description::{MAX_MUSCLES, Robot};
use skeleton::joint_error;
use trajectory::Trajectory;

fn borrow(v: &[Vec<f64>]) -> Vec<&[f64]> {
    v.iter().map(Vec::as_slice).collect()
}

fn root(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

/// Steps `high` from `from` to `to` (high-level steps of 5 ms) on an estimate that lags the
/// reference, so the compensators learn; returns the outputs of the last step.
fn run(
    high: &mut HighLevel,
    traj: &Trajectory,
    m: usize,
    steps: std::ops::Range<u32>,
) -> [MuscleReference; MAX_MUSCLES] {
    let mut out = [MuscleReference::default(); MAX_MUSCLES];
    for k in steps {
        let t = f64::from(k) * 5e-3;
        let r = traj.sample(t);
        let lagging = traj.sample((t - 0.05).max(0.0));
        let est = Estimate {
            alpha: lagging.alpha,
            q_dot: lagging.q_dot,
            valid: true,
            frame_age_s: 0.0,
        };
        assert!(joint_error(&est.alpha, &r.alpha).norm().is_finite());
        high.step(&est, &r, 5e-3, &mut out[..m]);
    }
    out
}

#[test]
fn a_new_high_level_takes_over_the_weights_and_computes_the_same() {
    let robot = Robot::from_file(root("deploy/robots/anthrob.toml")).unwrap();
    let gains = Gains::from_file(root("deploy/gains/paper.toml")).unwrap();
    let model = MuscleModel::load(root("deploy/models/anthrob.json")).unwrap();
    let traj = Trajectory::from_file(root("deploy/trajectories/paper.toml")).unwrap();
    let m = robot.muscle_count();
    let kind = ControllerKind::AdJfmf;
    let mut first = HighLevel::new(kind, &robot, model.clone(), &gains).unwrap();
    run(&mut first, &traj, m, 0..600);
    let (joint, muscle) = first.weights();
    let (joint, muscle): (Vec<&[f64]>, Vec<&[f64]>) = (joint.collect(), muscle.collect());
    assert_eq!((joint.len(), muscle.len()), (4, m));
    assert!(
        joint
            .iter()
            .chain(&muscle)
            .flat_map(|w| w.iter())
            .any(|w| *w != 0.0),
        "three seconds of lag taught the networks something"
    );
    let (joint, muscle): (Vec<Vec<f64>>, Vec<Vec<f64>>) = (
        joint.iter().map(|w| w.to_vec()).collect(),
        muscle.iter().map(|w| w.to_vec()).collect(),
    );

    let mut second = HighLevel::new(kind, &robot, model.clone(), &gains).unwrap();
    second
        .load_weights(&borrow(&joint), &borrow(&muscle))
        .unwrap();
    let mut fresh = HighLevel::new(kind, &robot, model.clone(), &gains).unwrap();
    let a = run(&mut first, &traj, m, 600..601);
    let b = run(&mut second, &traj, m, 600..601);
    let c = run(&mut fresh, &traj, m, 600..601);
    let forces =
        |o: &[MuscleReference; MAX_MUSCLES]| o[..m].iter().map(|r| r.force_n).collect::<Vec<_>>();
    // the same to the force distribution's tolerance (its warm start is the one state the
    // weights do not carry)
    let gap = |x: &[f64], y: &[f64]| {
        x.iter()
            .zip(y)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max)
    };
    let taken = gap(&forces(&a), &forces(&b));
    let fresh_gap = gap(&forces(&a), &forces(&c));
    assert!(taken < 1e-6, "taken over: {taken} N apart");
    assert!(
        fresh_gap > 1e-2,
        "the weights matter: {fresh_gap} N without them"
    );

    // the wrong shape, or a NaN, is refused and changes nothing
    let mut refusing = HighLevel::new(kind, &robot, model, &gains).unwrap();
    let mut short = borrow(&muscle);
    short.pop();
    assert!(refusing.load_weights(&borrow(&joint), &short).is_err());
    let mut nan = joint.clone();
    nan[1][0] = f64::NAN;
    let e = refusing
        .load_weights(&borrow(&nan), &borrow(&muscle))
        .unwrap_err();
    assert!(e.to_string().contains("finite"), "{e}");
    let (j, mu) = refusing.weights();
    assert!(j.chain(mu).flat_map(|w| w.iter()).all(|w| *w == 0.0));
}
