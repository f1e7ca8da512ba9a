use super::*;
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

fn jac(rows: &[[f64; 4]]) -> Vec<VecQ> {
    rows.iter().map(|r| VecQ::from(*r)).collect()
}

/// An antagonistic shoulder-like set: 8 muscles, 3 joints, every direction pullable.
fn ring(dof: usize) -> Vec<VecQ> {
    (0..8)
        .map(|k| {
            let a = f64::from(k) * std::f64::consts::FRAC_PI_4;
            let twist = if k % 2 == 1 {
                0.008 * if k % 4 == 1 { 1.0 } else { -1.0 }
            } else {
                0.0
            };
            let mut v = VecQ::new(
                0.04 * a.sin(),
                -0.04 * a.cos(),
                twist + 0.002 * a.cos(),
                0.0,
            );
            if dof == 4 {
                v[3] = 0.02 * a.cos();
            }
            v
        })
        .collect()
}

fn torque(l: &[VecQ], f: &[f64]) -> VecQ {
    l.iter()
        .zip(f)
        .fold(VecQ::zeros(), |acc, (li, fi)| acc - li * *fi)
}

/// With no bound active the QP is the minimum-norm solution f = -L (L^T L)^-1 tau.
#[test]
fn matches_the_pseudo_inverse_when_no_bound_is_active() {
    // four muscles that all help abduct (+x), with different side effects
    let l = jac(&[
        [-0.020, -0.010, -0.005, 0.0],
        [-0.030, 0.010, 0.004, 0.0],
        [-0.025, 0.002, -0.006, 0.0],
        [-0.015, -0.004, 0.008, 0.0],
    ]);
    let tau = VecQ::new(0.6, 0.0, 0.0, 0.0);
    let lm = DMatrix::from_fn(4, 3, |r, c| l[r][c]);
    let f_star = -&lm
        * (lm.transpose() * &lm).try_inverse().unwrap()
        * DVector::from_vec(vec![0.6, 0.0, 0.0]);
    assert!(
        f_star.iter().all(|&x| x > 1.0),
        "the closed form must not need a bound: {f_star}"
    );
    let mut qp = ForceDistribution::new(3, &[0.0; 4], &[1e4; 4]).unwrap();
    let mut f = [0.0; 4];
    assert_eq!(qp.solve(&l, &tau, &[], &mut f), Outcome::Solved);
    for (a, b) in f.iter().zip(f_star.iter()) {
        assert!((a - b).abs() < 1e-4, "{f:?} vs {f_star}");
    }
    // a one-joint closed form: two antagonists r1 = +0.02, r2 = -0.03 with f >= 0: the torque
    // tau = -L^T f = -0.02 f1 + 0.03 f2; for tau = 0.6 the cheapest is f2 = 20, f1 = 0
    let l2 = jac(&[
        [0.02, 0.0, 0.0, 0.0],
        [-0.03, 0.0, 0.0, 0.0],
        [0.0, 0.01, 0.0, 0.0],
        [0.0, -0.01, 0.0, 0.0],
        [0.0, 0.0, 0.01, 0.0],
        [0.0, 0.0, -0.01, 0.0],
    ]);
    let mut qp2 = ForceDistribution::new(3, &[0.0; 6], &[100.0; 6]).unwrap();
    let mut f = [0.0; 6];
    assert_eq!(
        qp2.solve(&l2, &VecQ::new(0.6, 0.0, 0.0, 0.0), &[], &mut f),
        Outcome::Solved
    );
    assert!(f[0].abs() < 1e-4 && (f[1] - 20.0).abs() < 1e-3, "{f:?}");
    // with a lower bound of 5 N on every muscle, the antagonist must be paid for:
    // -0.02*5 + 0.03 f2 = 0.6 -> f2 = 23.333
    let mut qp3 = ForceDistribution::new(3, &[5.0; 6], &[100.0; 6]).unwrap();
    assert_eq!(
        qp3.solve(&l2, &VecQ::new(0.6, 0.0, 0.0, 0.0), &[], &mut f),
        Outcome::Solved
    );
    assert!(
        (f[0] - 5.0).abs() < 1e-4 && (f[1] - 70.0 / 3.0).abs() < 1e-3,
        "{f:?}"
    );
}

proptest! {
    /// Reachable torques are met exactly and the bounds hold.
    #[test]
    fn meets_constraints(fs in prop::collection::vec(6.0f64..100.0, 8), dof in 3usize..=4) {
        let l = ring(dof);
        let tau = torque(&l, &fs);
        let mut qp = ForceDistribution::new(dof, &[5.0; 8], &[120.0; 8]).unwrap();
        let mut f = [0.0; 8];
        let out = qp.solve(&l, &tau, &[], &mut f);
        prop_assert_eq!(out, Outcome::Solved);
        let err = (torque(&l, &f) - tau).rows(0, dof).norm();
        prop_assert!(err < 2e-4, "torque error {}", err);
        prop_assert!(f.iter().all(|&x| (5.0..=120.0).contains(&x)));
        // minimum norm: never more force than the forces that made the torque
        let norm: f64 = f.iter().map(|x| x * x).sum();
        let norm0: f64 = fs.iter().map(|x| x * x).sum();
        prop_assert!(norm <= norm0 + 1e-3);
    }
}

#[test]
fn unreachable_torque_is_reported_and_bounded() {
    let l = ring(3);
    let mut qp = ForceDistribution::new(3, &[5.0; 8], &[120.0; 8]).unwrap();
    let mut f = [0.0; 8];
    match qp.solve(&l, &VecQ::new(50.0, 0.0, 0.0, 0.0), &[], &mut f) {
        Outcome::Unreachable { missing_nm } => assert!(missing_nm > 30.0, "{missing_nm}"),
        other => panic!("{other:?}"),
    }
    assert!(f.iter().all(|&x| (5.0..=120.0).contains(&x)));
    // it does what it can: the torque produced points the right way
    assert!(torque(&l, &f)[0] > 1.0);
}

#[test]
fn non_finite_input_fails_to_the_fallback() {
    let l = ring(3);
    let mut qp = ForceDistribution::new(3, &[5.0; 8], &[120.0; 8]).unwrap();
    let mut f = [0.0; 8];
    let fallback = [10.0, 200.0, f64::NAN, 7.0, 7.0, 7.0, 7.0, 7.0];
    assert_eq!(
        qp.solve(&l, &VecQ::new(f64::NAN, 0.0, 0.0, 0.0), &fallback, &mut f),
        Outcome::Failed
    );
    assert_eq!(f, [10.0, 120.0, 5.0, 7.0, 7.0, 7.0, 7.0, 7.0]);
    assert_eq!(qp.counts(), (1, 1));
    // and it recovers on the next good input
    assert_eq!(
        qp.solve(&l, &VecQ::new(0.1, 0.0, 0.0, 0.0), &fallback, &mut f),
        Outcome::Solved
    );
}

#[test]
fn bad_setup_is_an_error() {
    assert!(matches!(
        ForceDistribution::new(3, &[], &[]),
        Err(SetupError::MuscleCount(0))
    ));
    assert!(matches!(
        ForceDistribution::new(2, &[1.0], &[2.0]),
        Err(SetupError::Dof(2))
    ));
    assert!(matches!(
        ForceDistribution::new(3, &[5.0, 5.0], &[120.0, 4.0]),
        Err(SetupError::Bounds(1))
    ));
}

proptest! {
    /// The dual Newton method and the interior-point solver give the same forces and outcome,
    /// reachable or not, cold or warm started, without falling back.
    #[test]
    fn dual_method_matches_the_interior_point_solver(
        tweak in prop::collection::vec(-0.01f64..0.01, 32),
        taus in prop::collection::vec(prop::collection::vec(-6.0f64..6.0, 4), 1..6),
        dof in 3usize..=4,
    ) {
        let mut l = ring(dof);
        for (k, li) in l.iter_mut().enumerate() {
            for r in 0..dof {
                li[r] += tweak[4 * k + r];
            }
        }
        let mut fast = ForceDistribution::new(dof, &[5.0; 8], &[120.0; 8]).unwrap();
        let mut reference = ForceDistribution::new(dof, &[5.0; 8], &[120.0; 8]).unwrap();
        for t in &taus {
            let mut tau = VecQ::new(t[0], t[1], 0.1 * t[2], t[3]);
            if dof == 3 {
                tau[3] = 0.0;
            }
            let mut f = [0.0; 8];
            let mut g = [0.0; 8];
            let a = fast.solve(&l, &tau, &[], &mut f);
            let b = reference.solve_interior_point(&l, &tau, &[], &mut g);
            if b == Outcome::Failed {
                // nothing to compare with (the interior-point solver gives up on a few of the
                // far-out unreachable torques; the dual method is what solves them)
                continue;
            }
            prop_assert_eq!(fast.interior_point_solves(), 0);
            prop_assert!(f.iter().all(|&x| (5.0..=120.0).contains(&x)));
            // the same optimum: the interior-point solver's relative gap (1e-7) leaves its
            // forces loose where the multipliers are large (near and beyond the reachable
            // torques), so the objectives are compared, to that tolerance
            let objective = |f: &[f64]| {
                let s = (torque(&l, f) - tau).rows(0, dof).into_owned();
                f.iter().map(|x| x * x).sum::<f64>()
                    + s.iter()
                        .map(|x| SLACK_WEIGHT * x.abs() + 0.5 * SLACK_QUADRATIC_WEIGHT * x * x)
                        .sum::<f64>()
            };
            let (of, og) = (objective(&f), objective(&g));
            // (and the dual's own stationarity tolerance, priced by the penalty)
            let slack = og * 1e-7 + SLACK_WEIGHT * 4.0 * DUAL_TOLERANCE_NM;
            prop_assert!(of <= og + slack, "{} vs {}: {:?} vs {:?}", of, og, f, g);
            match (a, b) {
                (Outcome::Solved, Outcome::Solved) => {
                    let err = (torque(&l, &f) - tau).rows(0, dof).norm();
                    prop_assert!(err < 1e-8, "torque error {}", err);
                }
                (Outcome::Unreachable { missing_nm: x }, Outcome::Unreachable { missing_nm: y }) => {
                    prop_assert!((x - y).abs() < 1e-3 * (1.0 + y), "{} vs {}", x, y);
                }
                other => prop_assert!(false, "{:?}", other),
            }
        }
    }
}
