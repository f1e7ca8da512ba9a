//! The shipped robot files load; bad files fail with the file, the field and the reason.

use proptest::prelude::*;
use robot_description::{LoadError, Robot};

fn path(file: &str) -> String {
    format!("{}/../../deploy/robots/{file}", env!("CARGO_MANIFEST_DIR"))
}

fn text(file: &str) -> String {
    std::fs::read_to_string(path(file)).unwrap()
}

fn load(t: &str) -> Result<Robot, LoadError> {
    Robot::from_toml_str(t, "test.toml")
}

#[test]
fn shipped_files_load() {
    let full = Robot::from_file(path("anthrob.toml")).unwrap();
    assert_eq!(full.muscle_count(), 11);
    assert_eq!(full.dof(), 4);
    assert!(full.forearm.is_some() && full.elbow.is_some());
    assert_eq!(
        full.muscles.iter().filter(|m| m.crosses_shoulder()).count(),
        9
    );
    assert_eq!(full.muscles.iter().filter(|m| m.crosses_elbow()).count(), 3);
    let shoulder = Robot::from_file(path("anthrob-shoulder.toml")).unwrap();
    assert_eq!(shoulder.muscle_count(), 8);
    assert_eq!(shoulder.dof(), 3);
    assert!(shoulder.forearm.is_none());
    // the shoulder-only robot is the full one without forearm: same shoulder muscles
    for (a, b) in shoulder.muscles.iter().zip(&full.muscles) {
        assert_eq!(a.name, b.name);
    }
}

#[test]
fn true_plant_differs_from_the_description_only_where_it_says() {
    let r = Robot::from_file(path("anthrob.toml")).unwrap();
    let t = r.true_plant();
    assert!((t.humerus.mass_kg / r.humerus.mass_kg - 1.04).abs() < 1e-12);
    assert!(
        (t.forearm.as_ref().unwrap().mass_kg / r.forearm.as_ref().unwrap().mass_kg - 0.95).abs()
            < 1e-12
    );
    assert!((t.muscles[0].spring.k1_n_per_m / r.muscles[0].spring.k1_n_per_m - 1.03).abs() < 1e-12);
    assert_eq!(t.muscles[0].spindle_radius_m, r.muscles[0].spindle_radius_m);
    assert_eq!(t.humerus.length_m, r.humerus.length_m);
}

#[test]
fn friction_scales_reach_the_true_plant_only() {
    let base = text("anthrob.toml");
    let start = base.find("\n[true_plant]").unwrap() + 1;
    let t = format!(
        "{}[true_plant]\njoint_friction_scale = 2.0\nrouting_friction_scale = 0.5\n",
        &base[..start]
    );
    let r = load(&t).unwrap();
    let p = r.true_plant();
    assert_eq!(
        r.shoulder_friction.mu,
        load(&base).unwrap().shoulder_friction.mu
    );
    assert!((p.shoulder_friction.mu / r.shoulder_friction.mu - 2.0).abs() < 1e-12);
    assert!((p.shoulder_friction.coulomb_nm / r.shoulder_friction.coulomb_nm - 2.0).abs() < 1e-12);
    let (pe, re) = (p.elbow_friction.unwrap(), r.elbow_friction.unwrap());
    assert!((pe.viscous_nms_per_rad / re.viscous_nms_per_rad - 2.0).abs() < 1e-12);
    assert!((p.routing_friction.coefficient / r.routing_friction.coefficient - 0.5).abs() < 1e-12);
    // the sections left out stay as described
    assert_eq!(p.humerus.mass_kg, r.humerus.mass_kg);
    assert_eq!(
        p.muscles[0].motor.resistance_ohm,
        r.muscles[0].motor.resistance_ohm
    );
    let bad = format!(
        "{}[true_plant]\njoint_friction_scale = -1.0\n",
        &base[..start]
    );
    expect_invalid(&bad, "true_plant.joint_friction_scale", "positive");
}

#[test]
fn a_shifted_path_point_moves_in_the_true_plant_only() {
    let base = text("anthrob.toml");
    let start = base.find("\n[true_plant]").unwrap() + 1;
    let section = |body: &str| format!("{}[true_plant]\n{body}", &base[..start]);
    let r = load(&section(
        "[[true_plant.point_shift]]\nmuscle = \"pectoralis\"\npoint = 1\nshift_m = [0.0, 0.003, 0.0]\n",
    ))
    .unwrap();
    let i = r.muscle_index("pectoralis").unwrap();
    let p = r.true_plant();
    let moved = p.muscles[i].path.points[1].point_m - r.muscles[i].path.points[1].point_m;
    assert!((moved - nalgebra::Vector3::new(0.0, 0.003, 0.0)).norm() < 1e-15);
    assert_eq!(
        p.muscles[i].path.points[0].point_m,
        r.muscles[i].path.points[0].point_m
    );
    assert_eq!(
        p.muscles[i + 1].path.points[1].point_m,
        r.muscles[i + 1].path.points[1].point_m
    );
    expect_invalid(
        &section(
            "[[true_plant.point_shift]]\nmuscle = \"nobody\"\npoint = 0\nshift_m = [0.0, 0.0, 0.0]\n",
        ),
        "true_plant.point_shift[0].muscle",
        "no muscle `nobody`",
    );
    expect_invalid(
        &section(
            "[[true_plant.point_shift]]\nmuscle = \"pectoralis\"\npoint = 2\nshift_m = [0.0, 0.0, 0.0]\n",
        ),
        "true_plant.point_shift[0].point",
        "has 2 path points",
    );
    expect_invalid(
        &section(
            "[[true_plant.point_shift]]\nmuscle = \"pectoralis\"\npoint = 1\nshift_m = [0.1, 0.0, 0.0]\n",
        ),
        "true_plant.point_shift[0].shift_m",
        "at most 0.05 m",
    );
}

fn expect_invalid(t: &str, field: &str, reason_has: &str) {
    match load(t) {
        Err(e @ LoadError::Invalid { .. }) => {
            let msg = e.to_string();
            assert_eq!(e.field(), Some(field), "{msg}");
            assert!(msg.contains(reason_has), "{msg}");
            assert!(msg.starts_with("test.toml: "), "{msg}");
        }
        other => panic!("expected an invalid {field}, got {other:?}"),
    }
}

fn expect_parse(t: &str, message_has: &[&str]) {
    match load(t) {
        Err(e @ LoadError::Parse { .. }) => {
            let msg = e.to_string();
            for m in message_has {
                assert!(msg.contains(m), "{msg} should mention {m}");
            }
            assert!(msg.starts_with("test.toml: "), "{msg}");
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
}

#[test]
fn unknown_key_is_named() {
    let t = text("anthrob.toml").replace("mass_kg = 0.9", "mass_kg = 0.9\nmas_kg = 1.0");
    expect_parse(&t, &["unknown field `mas_kg`", "line"]);
}

#[test]
fn wrong_type_is_named() {
    let t = text("anthrob.toml").replace("mass_kg = 0.9 ", "mass_kg = \"heavy\" ");
    expect_parse(&t, &["mass_kg", "string"]);
}

#[test]
fn missing_key_is_named() {
    let t = text("anthrob.toml").replace("length_m = 0.30 ", "# length_m = 0.30 ");
    expect_parse(&t, &["length_m"]);
}

#[test]
fn negative_mass_is_rejected() {
    let t = text("anthrob.toml").replace("mass_kg = 0.9 ", "mass_kg = -0.9 ");
    expect_invalid(&t, "segments.humerus.mass_kg", "positive");
}

#[test]
fn nan_is_rejected() {
    let t = text("anthrob.toml").replace("mass_kg = 0.35 ", "mass_kg = nan ");
    expect_invalid(&t, "segments.forearm.mass_kg", "finite");
    let t = text("anthrob.toml").replace("k1_n_per_m = 3000.0", "k1_n_per_m = inf");
    expect_invalid(&t, "springs.progressive.k1_n_per_m", "finite");
}

#[test]
fn non_unit_axis_is_rejected() {
    let t = text("anthrob.toml").replace(
        "axis = [0.0, -1.0, 0.0]         # flexion",
        "axis = [0.0, -2.0, 0.0]         # flexion",
    );
    expect_invalid(&t, "joints.elbow.axis", "unit vector");
}

#[test]
fn muscle_on_a_missing_body_is_rejected() {
    // the shoulder-only robot has no forearm
    let t = text("anthrob-shoulder.toml").replacen(
        "body = \"humerus\", point_m",
        "body = \"forearm\", point_m",
        1,
    );
    expect_invalid(&t, "muscles[0].path[1].body", "forearm");
    let t =
        text("anthrob.toml").replacen("body = \"humerus\", point_m", "body = \"hand\", point_m", 1);
    expect_invalid(&t, "muscles[0].path[1].body", "unknown body `hand`");
}

#[test]
fn references_must_resolve() {
    let t = text("anthrob.toml").replacen("spring = \"progressive\"", "spring = \"linear\"", 1);
    expect_invalid(&t, "muscles[0].spring", "no spring named `linear`");
    let t =
        text("anthrob.toml").replacen("{ wrap = \"humeral_head\" }", "{ wrap = \"glenoid\" }", 1);
    expect_invalid(&t, "muscles[4].path[1].wrap", "glenoid");
}

#[test]
fn inconsistent_ranges_are_rejected() {
    let t = text("anthrob.toml").replacen("force_max_n = 120.0", "force_max_n = 2.0", 1);
    expect_invalid(&t, "muscles[0].force_max_n", "force_min_n");
    let t = text("anthrob.toml").replace("upper_limit_rad = 2.4", "upper_limit_rad = -1.0");
    expect_invalid(&t, "joints.elbow.upper_limit_rad", "lower_limit_rad");
    let t = text("anthrob.toml").replace("elbow_rad = 0.2 ", "elbow_rad = 3.0 ");
    expect_invalid(&t, "initial_pose.elbow_rad", "[0, 2.4]");
    let t = text("anthrob.toml").replace(
        "shoulder_wxyz = [1.0, 0.0, 0.0, 0.0]",
        "shoulder_wxyz = [1.0, 1.0, 0.0, 0.0]",
    );
    expect_invalid(&t, "initial_pose.shoulder_wxyz", "unit quaternion");
    let t = text("anthrob.toml").replace(
        "[6.89e-3, 6.89e-3, 2.81e-4, 0.0, 0.0, 0.0]",
        "[6.89e-3, 1.0e-4, 1.0e-4, 0.0, 0.0, 0.0]",
    );
    expect_invalid(&t, "segments.humerus.inertia_kg_m2", "triangle");
    let t = text("anthrob.toml").replace("rate_hz = 60.0 ", "rate_hz = 2000.0 ");
    expect_invalid(&t, "sensors.motion_capture.rate_hz", "at most one frame");
}

#[test]
fn elbow_without_forearm_is_rejected() {
    let full = text("anthrob.toml");
    let start = full.find("[segments.forearm]").unwrap();
    let end = full.find("[joints.shoulder]").unwrap();
    let t = format!("{}{}", &full[..start], &full[end..]);
    expect_invalid(&t, "joints.elbow", "forearm");
}

#[test]
fn truncated_file_is_an_error_not_a_panic() {
    // Cut at every line up to the last required key (what follows it, [true_plant], is
    // optional): every such cut loses something required.
    let t = text("anthrob.toml");
    let last_required = t.find("substeps = ").unwrap();
    let mut cuts = 0;
    for (cut, _) in t[..=last_required].match_indices('\n') {
        let e = load(&t[..cut]).expect_err("a truncated file loaded");
        assert!(e.to_string().starts_with("test.toml: "), "{e}");
        cuts += 1;
    }
    assert!(cuts > 300, "{cuts}");
}

#[test]
fn unreadable_file_names_the_file() {
    let e = Robot::from_file("/nonexistent/robot.toml").unwrap_err();
    assert!(
        e.to_string()
            .starts_with("/nonexistent/robot.toml: cannot read"),
        "{e}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Any single-byte corruption of a valid file gives a robot or an error; never a panic.
    #[test]
    fn corrupted_bytes_never_panic(pos in 0usize..20_000, byte in any::<u8>()) {
        let mut bytes = text("anthrob.toml").into_bytes();
        let pos = pos % bytes.len();
        bytes[pos] = byte;
        if let Ok(t) = String::from_utf8(bytes) {
            let _ = load(&t);
        }
    }

    /// Any number in the file replaced by an arbitrary float: a robot, or an error that names a field.
    #[test]
    fn arbitrary_numbers_never_panic(which in 0usize..400, value in prop::num::f64::ANY) {
        let t = text("anthrob.toml");
        let re_positions: Vec<usize> = t.match_indices("= ").map(|(i, _)| i + 2).collect();
        let at = re_positions[which % re_positions.len()];
        let end = t[at..].find(['\n', ' ']).map_or(t.len(), |e| at + e);
        let v = if value.is_nan() { "nan".to_owned() } else if value.is_infinite() { if value > 0.0 { "inf".into() } else { "-inf".into() } } else { format!("{value:e}") };
        let mutated = format!("{}{}{}", &t[..at], v, &t[end..]);
        if let Err(e) = load(&mutated) {
            prop_assert!(!e.to_string().is_empty());
        }
    }
}
