//! Will the arm do this? Along a trajectory's reference (pose, velocity, acceleration) the
//! joint torque the nominal model needs, `tau = H qdd + C qd + tau_G`, against the torques the
//! muscles can make within their force bounds.
//!
//! The torques the muscles can make at a pose are `-L^T f` for `f_min <= f <= f_max`: a
//! zonotope in joint space (the force distribution's constraint, eq. 10), the centre
//! `-L^T (f_min + f_max) / 2` plus the muscles' generators `-L_i` scaled by half their force
//! range. A zonotope is the intersection of the half-spaces of its facets, and a facet's
//! normal is orthogonal to `dof - 1` of the generators: so the **margin** of a torque,
//! the least over the facets of how far it is inside, is exactly its distance to the boundary
//! when it is inside (how much the torque may grow in the worst direction before a bound
//! binds) and how far out it is along the worst facet when it is not (negative). The muscles
//! that bind in that direction are the ones at their upper bound there.
//!
//! Pure: the robot, the trajectory and a Jacobian (the learned model's, or the true
//! geometry's) in, the margins out.

use muscle_geometry::{GeometryError, MuscleGeometry, MuscleKinematics};
use muscle_model::MuscleModel;
use robot_description::Robot;
use skeleton::{Configuration, Skeleton, VecQ};
use trajectory::{Phase, Trajectory};

/// Most muscles (`shared_types::MAX_MUSCLES`).
pub use robot_description::MAX_MUSCLES;

/// The torques the muscles can make at one pose.
#[derive(Debug, Clone)]
pub struct ReachableTorques {
    dof: usize,
    muscles: usize,
    centre: VecQ,
    /// `-L_i`, and half of muscle `i`'s force range.
    generators: [VecQ; MAX_MUSCLES],
    half_range_n: [f64; MAX_MUSCLES],
    /// The longest generator (what "parallel" and "pulls that way" are judged against).
    scale: f64,
    /// Unit facet normals (each also stands for its opposite), the first `normal_count`.
    normals: Box<[VecQ; MAX_NORMALS]>,
    normal_count: usize,
}

/// Most facet normals: every 3 of [`MAX_MUSCLES`] generators.
pub const MAX_NORMALS: usize = MAX_MUSCLES * (MAX_MUSCLES - 1) * (MAX_MUSCLES - 2) / 6;

/// How far a torque is inside what the muscles can make.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Margin {
    /// Distance to the boundary when inside (N m); how far out along the worst facet when
    /// not (negative). Zero at best when the muscles cannot make torque in every direction;
    /// `-inf` when too few of them span no facet at all.
    pub margin_nm: f64,
    /// The worst direction (unit, joint space; zero without one).
    pub direction: VecQ,
    /// The muscles at their upper bound in that direction (bit `i`: muscle `i`).
    pub binding: u16,
}

impl Margin {
    /// Whether the torque can be made.
    #[must_use]
    pub fn reachable(&self) -> bool {
        self.margin_nm >= 0.0
    }

    /// The joint the worst direction points along most (0-2 the shoulder's x, y, z, 3 the
    /// elbow).
    #[must_use]
    pub fn joint(&self) -> usize {
        (0..4)
            .max_by(|&a, &b| self.direction[a].abs().total_cmp(&self.direction[b].abs()))
            .unwrap_or(0)
    }

    /// The binding muscles' indices.
    pub fn binding_muscles(&self) -> impl Iterator<Item = usize> {
        muscles_in(self.binding)
    }
}

/// The muscles whose bits are set in `bits` (bit `i`: muscle `i`).
fn muscles_in(bits: u16) -> impl Iterator<Item = usize> {
    (0..MAX_MUSCLES).filter(move |i| bits & (1 << i) != 0)
}

/// The vector orthogonal to `dof - 1` vectors of the first `dof` coordinates (the cross
/// product for 3, its generalisation by cofactors for 4).
fn orthogonal(dof: usize, v: &[VecQ]) -> VecQ {
    let mut u = VecQ::zeros();
    if dof == 3 {
        let (a, b) = (v[0], v[1]);
        u[0] = a[1] * b[2] - a[2] * b[1];
        u[1] = a[2] * b[0] - a[0] * b[2];
        u[2] = a[0] * b[1] - a[1] * b[0];
    } else {
        // u_k = (-1)^k det of the 3x3 minor without column k
        let det3 = |c: [usize; 3]| {
            let m = |r: usize, k: usize| v[r][c[k]];
            m(0, 0) * (m(1, 1) * m(2, 2) - m(1, 2) * m(2, 1))
                - m(0, 1) * (m(1, 0) * m(2, 2) - m(1, 2) * m(2, 0))
                + m(0, 2) * (m(1, 0) * m(2, 1) - m(1, 1) * m(2, 0))
        };
        u[0] = det3([1, 2, 3]);
        u[1] = -det3([0, 2, 3]);
        u[2] = det3([0, 1, 3]);
        u[3] = -det3([0, 1, 2]);
    }
    u
}

impl ReachableTorques {
    /// What muscles with Jacobian rows `jacobian` (`L_i = dl_i/dq`) and these force bounds
    /// can make, on the first `dof` joints (3 or 4).
    ///
    /// # Panics
    /// Never for the system's robots (at most [`MAX_MUSCLES`] muscles, `dof` 3 or 4); more
    /// muscles are cut, another `dof` is taken as 4.
    #[must_use]
    pub fn new(jacobian: &[VecQ], f_min_n: &[f64], f_max_n: &[f64], dof: usize) -> Self {
        let mut r = Self {
            dof: if dof == 3 { 3 } else { 4 },
            muscles: 0,
            centre: VecQ::zeros(),
            generators: [VecQ::zeros(); MAX_MUSCLES],
            half_range_n: [0.0; MAX_MUSCLES],
            scale: 0.0,
            normals: vec![VecQ::zeros(); MAX_NORMALS]
                .into_boxed_slice()
                .try_into()
                .expect("MAX_NORMALS normals"),
            normal_count: 0,
        };
        r.rebuild(jacobian, f_min_n, f_max_n);
        r
    }

    /// The same for another pose (its Jacobian rows), in place: no allocation.
    pub fn rebuild(&mut self, jacobian: &[VecQ], f_min_n: &[f64], f_max_n: &[f64]) {
        let dof = self.dof;
        let m = jacobian
            .len()
            .min(f_min_n.len())
            .min(f_max_n.len())
            .min(MAX_MUSCLES);
        let mask = |mut v: VecQ| {
            if dof == 3 {
                v[3] = 0.0;
            }
            v
        };
        self.muscles = m;
        self.centre = VecQ::zeros();
        for i in 0..m {
            self.generators[i] = mask(-jacobian[i]);
            self.half_range_n[i] = 0.5 * (f_max_n[i] - f_min_n[i]);
            self.centre += self.generators[i] * (0.5 * (f_max_n[i] + f_min_n[i]));
        }
        // every (dof - 1)-subset of the generators: a facet normal unless they are dependent
        self.scale = self.generators[..m]
            .iter()
            .map(nalgebra::Matrix::norm)
            .fold(0.0, f64::max);
        let scale = self.scale.max(f64::MIN_POSITIVE);
        let threshold = 1e-9 * scale.powi(i32::try_from(dof - 1).unwrap_or(3));
        let generators = &self.generators;
        let normals = &mut self.normals;
        let mut count = 0;
        let mut keep = |v: &[VecQ]| {
            let u = orthogonal(dof, v);
            let n = u.norm();
            if n > threshold && count < MAX_NORMALS {
                normals[count] = u / n;
                count += 1;
            }
        };
        for a in 0..m {
            for b in a + 1..m {
                if dof == 3 {
                    keep(&[generators[a], generators[b]]);
                    continue;
                }
                for c in b + 1..m {
                    keep(&[generators[a], generators[b], generators[c]]);
                }
            }
        }
        self.normal_count = count;
    }

    /// How far `tau` (the first `dof` entries) is inside.
    #[must_use]
    pub fn margin(&self, tau: &VecQ) -> Margin {
        let mut tau = *tau;
        if self.dof == 3 {
            tau[3] = 0.0;
        }
        let mut worst = Margin {
            margin_nm: f64::NEG_INFINITY,
            direction: VecQ::zeros(),
            binding: 0,
        };
        let mut best_slack = f64::INFINITY;
        for n in &self.normals[..self.normal_count] {
            let spread: f64 = (0..self.muscles)
                .map(|i| self.half_range_n[i] * n.dot(&self.generators[i]).abs())
                .sum();
            let offset = n.dot(&(tau - self.centre));
            // the facet on each side: u and -u
            for (u, slack) in [(*n, spread - offset), (-*n, spread + offset)] {
                if slack < best_slack {
                    best_slack = slack;
                    worst.direction = u;
                }
            }
        }
        if best_slack.is_finite() {
            worst.margin_nm = best_slack;
            // in that direction, a muscle whose generator points along it is at its upper bound
            let u = worst.direction;
            let tol = 1e-9 * self.scale;
            for i in 0..self.muscles {
                if u.dot(&self.generators[i]) > tol {
                    worst.binding |= 1 << i;
                }
            }
        }
        worst
    }
}

/// What the analysis assumes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Between samples (the high level's period: 5 ms).
    pub step_s: f64,
    /// Torque kept back for what the nominal model leaves out (friction in the joints and the
    /// routing, the controllers' feedback): a sample is feasible when its margin is at least
    /// this.
    pub allowance_nm: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            step_s: 0.005,
            allowance_nm: 0.1,
        }
    }
}

/// One sample of the trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t_s: f64,
    pub phase: Phase,
    /// The torque the nominal model needs.
    pub tau_nm: VecQ,
    pub margin: Margin,
}

/// A stretch of samples below the allowance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stretch {
    pub start_s: f64,
    pub end_s: f64,
    /// Where it begins.
    pub phase: Phase,
    /// The deepest sample: its time and phase, its margin, and the joint its worst direction
    /// points along.
    pub deepest_s: f64,
    pub deepest_phase: Phase,
    pub margin_nm: f64,
    pub joint: usize,
    /// The muscles at their upper bound there ([`Margin::binding`]).
    pub binding: u16,
}

/// A trajectory's margins for one robot.
#[derive(Debug, Clone)]
pub struct Analysis {
    pub settings: Settings,
    pub samples: Vec<Sample>,
}

impl Analysis {
    /// The sample with the smallest margin.
    #[must_use]
    pub fn smallest(&self) -> Option<&Sample> {
        self.samples
            .iter()
            .min_by(|a, b| a.margin.margin_nm.total_cmp(&b.margin.margin_nm))
    }

    /// Whether every sample keeps the allowance.
    #[must_use]
    pub fn feasible(&self) -> bool {
        self.stretches().is_empty()
    }

    /// The stretches below the allowance, in order.
    #[must_use]
    pub fn stretches(&self) -> Vec<Stretch> {
        let below = |s: &Sample| s.margin.margin_nm < self.settings.allowance_nm;
        let mut out: Vec<Stretch> = Vec::new();
        let mut open = false;
        for s in &self.samples {
            if !below(s) {
                open = false;
                continue;
            }
            match out.last_mut() {
                Some(st) if open => {
                    st.end_s = s.t_s;
                    if s.margin.margin_nm < st.margin_nm {
                        st.margin_nm = s.margin.margin_nm;
                        st.joint = s.margin.joint();
                        st.deepest_s = s.t_s;
                        st.deepest_phase = s.phase;
                        st.binding = s.margin.binding;
                    }
                }
                _ => out.push(Stretch {
                    start_s: s.t_s,
                    end_s: s.t_s,
                    phase: s.phase,
                    deepest_s: s.t_s,
                    deepest_phase: s.phase,
                    margin_nm: s.margin.margin_nm,
                    joint: s.margin.joint(),
                    binding: s.margin.binding,
                }),
            }
            open = true;
        }
        out
    }
}

/// The margins along `trajectory` for `robot` (its nominal model), with the muscle Jacobian
/// `jacobian` gives at a pose (the learned model's or the true geometry's).
#[must_use]
pub fn analyse(
    robot: &Robot,
    trajectory: &Trajectory,
    mut jacobian: impl FnMut(&Configuration, &mut [VecQ]),
    settings: Settings,
) -> Analysis {
    let skeleton = Skeleton::new(robot);
    let has_elbow = skeleton.has_elbow();
    let dof = skeleton.dof();
    let m = robot.muscle_count().min(MAX_MUSCLES);
    let f_min: Vec<f64> = robot.muscles.iter().map(|x| x.force_min_n).collect();
    let f_max: Vec<f64> = robot.muscles.iter().map(|x| x.force_max_n).collect();
    let step = if settings.step_s > 0.0 && settings.step_s.is_finite() {
        settings.step_s
    } else {
        Settings::default().step_s
    };
    let n = (trajectory.duration_s() / step).floor() as usize + 1;
    let mut rows = [VecQ::zeros(); MAX_MUSCLES];
    let mut reach = ReachableTorques::new(&[], &[], &[], dof);
    let mut samples = Vec::with_capacity(n);
    for k in 0..n {
        let t_s = k as f64 * step;
        let r = trajectory.sample(t_s).restricted(has_elbow);
        let d = skeleton.dynamics(&r.alpha, &r.q_dot);
        let mut tau_nm = d.mass_matrix * r.q_ddot + d.coriolis * r.q_dot + d.gravity;
        if dof == 3 {
            tau_nm[3] = 0.0;
        }
        jacobian(&r.alpha, &mut rows[..m]);
        reach.rebuild(&rows[..m], &f_min[..m], &f_max[..m]);
        samples.push(Sample {
            t_s,
            phase: r.phase,
            tau_nm,
            margin: reach.margin(&tau_nm),
        });
    }
    Analysis { settings, samples }
}

/// The margin of holding the arm still at `alpha` (gravity alone) with the muscle Jacobian
/// rows `jacobian`: where in its workspace a robot is strong and where it is not.
#[must_use]
pub fn hold_margin(robot: &Robot, alpha: &Configuration, jacobian: &[VecQ]) -> Margin {
    let skeleton = Skeleton::new(robot);
    let dof = skeleton.dof();
    let mut tau = skeleton.dynamics(alpha, &VecQ::zeros()).gravity;
    if dof == 3 {
        tau[3] = 0.0;
    }
    let f_min: Vec<f64> = robot.muscles.iter().map(|x| x.force_min_n).collect();
    let f_max: Vec<f64> = robot.muscles.iter().map(|x| x.force_max_n).collect();
    ReachableTorques::new(jacobian, &f_min, &f_max, dof).margin(&tau)
}

/// The name of a joint direction.
#[must_use]
pub fn joint_name(joint: usize) -> &'static str {
    ["shoulder x", "shoulder y", "shoulder z", "elbow"]
        .get(joint)
        .copied()
        .unwrap_or("?")
}

/// Where in the trajectory a phase is, in words.
#[must_use]
pub fn phase_text(phase: Phase, trajectory: &Trajectory) -> String {
    let name = |i: usize| {
        trajectory
            .poses
            .get(i)
            .map_or_else(|| format!("pose {i}"), |p| format!("`{}`", p.name))
    };
    match phase {
        Phase::Moving { to } => format!("moving to {}", name(to)),
        Phase::Holding { pose } => format!("holding {}", name(pose)),
        Phase::Done => "after the end".to_owned(),
    }
}

/// A trajectory checked for a robot with the learned model's Jacobian (what the controllers
/// distribute forces with) and the robot file's own muscle geometry (what the muscles do).
#[derive(Debug, Clone)]
pub struct Check {
    pub model: Analysis,
    pub geometry: Analysis,
    /// The robot's muscles, by index.
    pub muscle_names: Vec<String>,
}

/// Checks `trajectory` for `robot` (its nominal description) and the learned `model`.
///
/// # Errors
/// The robot's muscle geometry cannot be built (a path point inside an obstacle it wraps).
pub fn check(
    robot: &Robot,
    trajectory: &Trajectory,
    model: &MuscleModel,
    settings: Settings,
) -> Result<Check, GeometryError> {
    let geometry = MuscleGeometry::new(robot)?;
    let mut kin = vec![MuscleKinematics::default(); robot.muscle_count()];
    let by_model = analyse(robot, trajectory, |a, out| model.jacobian(a, out), settings);
    let by_geometry = analyse(
        robot,
        trajectory,
        |a, out| {
            geometry.evaluate(a, &mut kin);
            for (o, k) in out.iter_mut().zip(&kin) {
                *o = k.jacobian;
            }
        },
        settings,
    );
    Ok(Check {
        model: by_model,
        geometry: by_geometry,
        muscle_names: robot.muscles.iter().map(|m| m.name.clone()).collect(),
    })
}

impl Check {
    /// Whether the trajectory keeps the allowance by both Jacobians.
    #[must_use]
    pub fn feasible(&self) -> bool {
        self.model.feasible() && self.geometry.feasible()
    }

    /// The first stretch below the allowance by either Jacobian, and whose it is.
    #[must_use]
    pub fn first_stretch(&self) -> Option<(Stretch, &'static str)> {
        let a = self
            .model
            .stretches()
            .first()
            .map(|s| (*s, "learned model"));
        let b = self
            .geometry
            .stretches()
            .first()
            .map(|s| (*s, "muscle geometry"));
        match (a, b) {
            (Some(a), Some(b)) => Some(if b.0.start_s < a.0.start_s { b } else { a }),
            (a, b) => a.or(b),
        }
    }

    /// What it found, in a line: the first stretch that cannot be followed (its time, pose,
    /// joint and how far out), else the smallest margin.
    #[must_use]
    pub fn summary(&self, trajectory: &Trajectory) -> String {
        let allowance = self.model.settings.allowance_nm;
        if let Some((s, whose)) = self.first_stretch() {
            let stretches = self
                .model
                .stretches()
                .len()
                .max(self.geometry.stretches().len());
            let binding: Vec<&str> = muscles_in(s.binding)
                .filter_map(|i| self.muscle_names.get(i).map(String::as_str))
                .collect();
            return format!(
                "cannot be followed: from {:.3} s ({}) to {:.3} s; at {:.3} s ({}) {} needs \
                 {:.3} N m more than the muscles can make within their force bounds, {} \
                 ({whose}; {} kept for what the model leaves out; {stretches} such stretch{})",
                s.start_s,
                phase_text(s.phase, trajectory),
                s.end_s,
                s.deepest_s,
                phase_text(s.deepest_phase, trajectory),
                joint_name(s.joint),
                allowance - s.margin_nm,
                if binding.is_empty() {
                    "no muscle pulls that way (each at its lower bound pulls against it)".to_owned()
                } else {
                    format!("{} at their upper bound", binding.join(", "))
                },
                format_nm(allowance),
                if stretches == 1 { "" } else { "es" },
            );
        }
        let smallest = |a: &Analysis| {
            a.smallest().map_or_else(
                || "no samples".to_owned(),
                |s| {
                    format!(
                        "{:.3} N m at {:.3} s ({}, {})",
                        s.margin.margin_nm,
                        s.t_s,
                        phase_text(s.phase, trajectory),
                        joint_name(s.margin.joint())
                    )
                },
            )
        };
        format!(
            "feasible: smallest margin {} by the learned model, {} by the muscle geometry \
             ({} kept for what the model leaves out)",
            smallest(&self.model),
            smallest(&self.geometry),
            format_nm(allowance)
        )
    }
}

fn format_nm(v: f64) -> String {
    format!("{v} N m")
}

#[cfg(test)]
mod tests;
