//! A seeded family of reference trajectories inside a workspace: from the rest pose through
//! four to six random poses and back, each move and hold of a random length. Written as
//! ordinary trajectory files ([`Generated::text`]), so a generated trajectory is run, checked
//! and plotted like any other.
//!
//! Pure and reproducible: the same workspace, seed, index and attempt give the same file on
//! every machine (ChaCha8, whose stream is fixed by its specification).

use nalgebra::{Unit, UnitQuaternion, Vector3};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use crate::{Header, PoseFile, Trajectory, TrajectoryError, TrajectoryFile};

/// Where and how fast the generated trajectories go.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    /// The largest swing of the humerus away from hanging, in any direction.
    pub swing_max_rad: f64,
    /// The largest twist about the humerus's own axis, either way.
    pub twist_max_rad: f64,
    pub elbow_min_rad: f64,
    pub elbow_max_rad: f64,
    /// The shortest and longest move into a pose.
    pub move_s: (f64, f64),
    /// The shortest and longest hold of a pose.
    pub hold_s: (f64, f64),
    /// The fewest and most random poses between the rest poses.
    pub poses: (u32, u32),
    /// The rest pose's elbow angle (the robot's starting pose).
    pub rest_elbow_rad: f64,
}

impl Default for Workspace {
    /// The range the muscle model is learned over (the sweep's: swing up to about 1 rad, twist
    /// within ±0.5 rad, elbow 0.2 to 2.2 rad), moves of 1 to 2.5 s, holds of 1 to 3 s, four to
    /// six poses.
    fn default() -> Self {
        Self {
            swing_max_rad: 1.0,
            twist_max_rad: 0.5,
            elbow_min_rad: 0.2,
            elbow_max_rad: 2.2,
            move_s: (1.0, 2.5),
            hold_s: (1.0, 3.0),
            poses: (4, 6),
            rest_elbow_rad: 0.2,
        }
    }
}

/// One generated trajectory: its name and its file's text.
#[derive(Debug, Clone, PartialEq)]
pub struct Generated {
    pub name: String,
    pub text: String,
}

impl Generated {
    /// The trajectory the text describes.
    ///
    /// # Errors
    /// Never for a generated text (its values are in range by construction); kept as an error
    /// because it is the file loader.
    pub fn trajectory(&self) -> Result<Trajectory, TrajectoryError> {
        Trajectory::from_toml_str(&self.text, format!("{}.toml", self.name))
    }
}

/// The trajectory `index` of the family `family` with seed `seed`; `attempt` draws another one
/// for the same index (for a caller that screens the draws, e.g. by feasibility).
///
/// # Errors
/// The file cannot be written as TOML (not for finite values).
pub fn generate(
    workspace: &Workspace,
    family: &str,
    seed: u64,
    index: u32,
    attempt: u32,
) -> Result<Generated, toml::ser::Error> {
    // one stream per (seed, index, attempt): a trajectory does not change when others are
    // added or screened out
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream((u64::from(index) << 32) | u64::from(attempt));
    let w = workspace;
    let mut draw = |(lo, hi): (f64, f64)| {
        if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        }
    };
    // what the file says is what is run: durations to the millisecond, angles to 0.1 mrad, the
    // axis to 1e-7 (its norm stays within the loader's 1e-6 of one)
    let round = |x: f64, step: f64| (x / step).round() * step;
    let rest = |name: &str, move_s: f64, hold_s: f64| PoseFile {
        name: name.to_owned(),
        shoulder_axis: [1.0, 0.0, 0.0],
        shoulder_angle_rad: 0.0,
        elbow_rad: Some(w.rest_elbow_rad),
        move_s,
        hold_s,
    };
    let first_hold = round(draw(w.hold_s), 1e-3);
    let mut poses = vec![rest("rest", 0.0, first_hold)];
    let count = draw((f64::from(w.poses.0), f64::from(w.poses.1 + 1) - 1e-9)).floor() as u32;
    for k in 1..=count {
        let direction = draw((0.0, std::f64::consts::TAU));
        // uniform over the disc of swings, not crowded at its centre
        let swing = w.swing_max_rad * draw((0.0, 1.0)).sqrt();
        let twist = draw((-w.twist_max_rad, w.twist_max_rad));
        let elbow = draw((w.elbow_min_rad, w.elbow_max_rad));
        let move_s = round(draw(w.move_s), 1e-3);
        let hold_s = round(draw(w.hold_s), 1e-3);
        let axis = Unit::new_normalize(Vector3::new(direction.cos(), direction.sin(), 0.0));
        let shoulder = UnitQuaternion::from_axis_angle(&axis, swing)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), twist);
        let (axis, angle) = shoulder
            .axis_angle()
            .map_or(([1.0, 0.0, 0.0], 0.0), |(a, angle)| {
                ([a.x, a.y, a.z], angle)
            });
        poses.push(PoseFile {
            name: format!(
                "pose {k}: swing {swing:.2} rad towards {:.0} deg, twist {twist:+.2} rad",
                direction.to_degrees()
            ),
            shoulder_axis: axis.map(|c| round(c, 1e-7)),
            shoulder_angle_rad: round(angle, 1e-4),
            elbow_rad: Some(round(elbow, 1e-4)),
            move_s,
            hold_s,
        });
    }
    let (move_s, hold_s) = (round(draw(w.move_s), 1e-3), round(draw(w.hold_s), 1e-3));
    poses.push(rest("rest (return)", move_s, hold_s));
    let name = format!("{family}-{index:02}");
    let file = TrajectoryFile {
        trajectory: Header {
            name: name.clone(),
            description: format!(
                "family {family}, seed {seed}, index {index}, draw {attempt}: {count} poses \
                 between rest and rest, swing up to {} rad, twist within ±{} rad, elbow {} to {} rad",
                w.swing_max_rad, w.twist_max_rad, w.elbow_min_rad, w.elbow_max_rad
            ),
        },
        poses,
    };
    let body = toml::to_string(&file)?;
    let text = format!(
        "# Generated: `anthrob generate` family {family}, seed {seed}, trajectory {index}, \
         draw {attempt}.\n# Each pose: the shoulder orientation (axis in the scapula frame, \
         angle), the elbow angle,\n# the quintic move into it and the hold.\n\n{body}"
    );
    Ok(Generated { name, text })
}
