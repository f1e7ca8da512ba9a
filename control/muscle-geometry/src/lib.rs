//! Muscle paths of the true plant (paper section II-B): straight segments through via points,
//! wrapping over spheres and cylinders, the lengths l(alpha) and the muscle Jacobian
//! L(alpha) = dl/dalpha A(alpha) = dl/dq (eq. 4, 5).
//!
//! The Jacobian is analytic: the derivative of a wrapped path with respect to an end point is
//! the unit tangent leaving the path at that point (the path is locally shortest), and each
//! point's velocity comes from its body's Jacobian. The tests compare it with central
//! differences of the lengths.
//!
//! Only the simulation uses this model; the controllers learn the lengths instead (the MLP).
//! Everything is computed in the scapula frame. No IO, no allocation after construction.

use nalgebra::{Matrix3, SMatrix, Vector3};
use robot_description::{Body, MusclePath, Obstacle, ObstacleShape, Robot};
use skeleton::{Configuration, Skeleton, VecQ, skew};

/// Lengths, Jacobian row and body loads of one muscle at one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MuscleKinematics {
    pub length_m: f64,
    /// Row of L: dl/dq over (shoulder x, y, z in the humerus frame, elbow).
    pub jacobian: VecQ,
    /// Force on the humerus per newton of tendon tension, scapula frame.
    pub pull_on_humerus: Vector3<f64>,
    /// Force on the forearm per newton of tendon tension, scapula frame.
    pub pull_on_forearm: Vector3<f64>,
    /// Whether any obstacle is wrapped at this configuration.
    pub wrapping: bool,
    /// Whether a path point sits inside an obstacle it should wrap (treated as a straight path).
    pub inside_obstacle: bool,
}

impl Default for MuscleKinematics {
    fn default() -> Self {
        Self {
            length_m: 0.0,
            jacobian: VecQ::zeros(),
            pull_on_humerus: Vector3::zeros(),
            pull_on_forearm: Vector3::zeros(),
            wrapping: false,
            inside_obstacle: false,
        }
    }
}

/// A path that cannot be evaluated at the initial pose.
#[derive(Debug, Clone, thiserror::Error)]
#[error(
    "muscle `{muscle}`: path point {point} lies inside obstacle `{obstacle}` at the initial pose"
)]
pub struct GeometryError {
    pub muscle: String,
    pub point: usize,
    pub obstacle: String,
}

/// World placement of the bodies at one configuration.
#[derive(Debug, Clone, Copy)]
struct Placement {
    r_humerus: Matrix3<f64>,
    /// Forearm to scapula.
    r_forearm: Matrix3<f64>,
    elbow_w: Vector3<f64>,
    elbow_axis_w: Vector3<f64>,
}

impl Placement {
    fn new(skeleton: &Skeleton, elbow_axis: Vector3<f64>, alpha: &Configuration) -> Self {
        let p = skeleton.pose(alpha);
        Self {
            r_humerus: p.r_humerus,
            r_forearm: p.r_humerus * p.r_elbow,
            elbow_w: p.r_humerus * p.elbow_m,
            elbow_axis_w: p.r_humerus * elbow_axis,
        }
    }

    fn to_world(self, body: Body, local: &Vector3<f64>) -> Vector3<f64> {
        match body {
            Body::Scapula => *local,
            Body::Humerus => self.r_humerus * local,
            Body::Forearm => self.elbow_w + self.r_forearm * local,
        }
    }

    fn direction_to_world(self, body: Body, local: &Vector3<f64>) -> Vector3<f64> {
        match body {
            Body::Scapula => *local,
            Body::Humerus => self.r_humerus * local,
            Body::Forearm => self.r_forearm * local,
        }
    }

    /// Velocity Jacobian (3 x 4, scapula frame) of the material point of `body` at `x`.
    fn point_jacobian(self, body: Body, x: &Vector3<f64>) -> SMatrix<f64, 3, 4> {
        let mut j = SMatrix::<f64, 3, 4>::zeros();
        match body {
            Body::Scapula => {}
            Body::Humerus => {
                j.fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(&(-skew(x) * self.r_humerus));
            }
            Body::Forearm => {
                j.fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(&(-skew(x) * self.r_humerus));
                j.set_column(3, &self.elbow_axis_w.cross(&(x - self.elbow_w)));
            }
        }
        j
    }
}

/// Result of wrapping one segment over an obstacle (or not).
#[derive(Debug, Clone, Copy)]
struct Segment {
    length_m: f64,
    /// dl/dP and dl/dS with the obstacle held still (unit tangents leaving the path).
    grad_p: Vector3<f64>,
    grad_s: Vector3<f64>,
    wrapped: bool,
    inside: bool,
}

fn straight(p: &Vector3<f64>, s: &Vector3<f64>) -> Segment {
    let d = s - p;
    let l = d.norm();
    let u = if l > 0.0 { d / l } else { Vector3::zeros() };
    Segment {
        length_m: l,
        grad_p: -u,
        grad_s: u,
        wrapped: false,
        inside: false,
    }
}

fn unit_or(v: Vector3<f64>, fallback: Vector3<f64>) -> Vector3<f64> {
    let n = v.norm();
    if n > 1e-12 { v / n } else { fallback }
}

/// Any unit vector perpendicular to `v` (deterministic).
fn perpendicular(v: &Vector3<f64>) -> Vector3<f64> {
    let other = if v.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    unit_or(v.cross(&other), Vector3::z())
}

/// Great-circle wrap over a sphere in the plane through its centre and both points, on the
/// side the straight segment passes (OpenSim WrapSphere / Roboy construction).
fn wrap_sphere(p: &Vector3<f64>, s: &Vector3<f64>, c: &Vector3<f64>, r: f64) -> Segment {
    let rp = p - c;
    let rs = s - c;
    let (lp, ls) = (rp.norm(), rs.norm());
    if lp <= r || ls <= r {
        return Segment {
            inside: true,
            ..straight(p, s)
        };
    }
    let j1 = rp / lp;
    let j2 = rs / ls;
    let psi = j1.dot(&j2).clamp(-1.0, 1.0).acos();
    let beta1 = (r / lp).acos();
    let beta2 = (r / ls).acos();
    if psi <= beta1 + beta2 {
        return straight(p, s);
    }
    let n = unit_or(j1.cross(&j2), perpendicular(&j1));
    let k1 = unit_or(n.cross(&j1), perpendicular(&j1)); // from j1 towards S
    let k2 = unit_or(j2.cross(&n), perpendicular(&j2)); // from j2 towards P
    let t1 = c + r * (beta1.cos() * j1 + beta1.sin() * k1);
    let t2 = c + r * (beta2.cos() * j2 + beta2.sin() * k2);
    let tp = (lp * lp - r * r).sqrt();
    let ts = (ls * ls - r * r).sqrt();
    Segment {
        length_m: tp + r * (psi - beta1 - beta2) + ts,
        grad_p: (p - t1) / tp,
        grad_s: (s - t2) / ts,
        wrapped: true,
        inside: false,
    }
}

/// Wrap over a cylinder: the planar wrap in the plane normal to the axis, counter-clockwise
/// about the axis from P to S, lifted to a helix (a straight line on the developed surface).
fn wrap_cylinder(
    p: &Vector3<f64>,
    s: &Vector3<f64>,
    c: &Vector3<f64>,
    axis: &Vector3<f64>,
    r: f64,
) -> Segment {
    let rp = p - c;
    let rs = s - c;
    let zp = rp.dot(axis);
    let zs = rs.dot(axis);
    let pp = rp - zp * axis;
    let ps = rs - zs * axis;
    let (lp, ls) = (pp.norm(), ps.norm());
    if lp <= r || ls <= r {
        return Segment {
            inside: true,
            ..straight(p, s)
        };
    }
    let e1 = pp / lp;
    let e2 = axis.cross(&e1);
    let mut psi = ps.dot(&e2).atan2(ps.dot(&e1));
    if psi < 0.0 {
        psi += std::f64::consts::TAU;
    }
    let beta1 = (r / lp).acos();
    let beta2 = (r / ls).acos();
    if psi <= beta1 + beta2 {
        return straight(p, s);
    }
    let t1p = r * (beta1.cos() * e1 + beta1.sin() * e2);
    let a2 = psi - beta2;
    let t2p = r * (a2.cos() * e1 + a2.sin() * e2);
    let tp = (lp * lp - r * r).sqrt();
    let ts = (ls * ls - r * r).sqrt();
    let planar = tp + r * (psi - beta1 - beta2) + ts;
    let h = zs - zp;
    let length = (planar * planar + h * h).sqrt();
    let gp_planar = (pp - t1p) / tp;
    let gs_planar = (ps - t2p) / ts;
    Segment {
        length_m: length,
        grad_p: (planar * gp_planar - h * axis) / length,
        grad_s: (planar * gs_planar + h * axis) / length,
        wrapped: true,
        inside: false,
    }
}

/// The muscle geometry of a robot: evaluates every muscle at a configuration.
#[derive(Debug, Clone)]
pub struct MuscleGeometry {
    skeleton: Skeleton,
    elbow_axis: Vector3<f64>,
    paths: Vec<MusclePath>,
    obstacles: Vec<Obstacle>,
}

impl MuscleGeometry {
    /// Builds the geometry; fails if a path point lies inside an obstacle it wraps at the
    /// initial pose.
    pub fn new(robot: &Robot) -> Result<Self, GeometryError> {
        let g = Self {
            skeleton: Skeleton::new(robot),
            elbow_axis: robot
                .elbow
                .as_ref()
                .map_or(Vector3::zeros(), |e| e.axis.into_inner()),
            paths: robot.muscles.iter().map(|m| m.path.clone()).collect(),
            obstacles: robot.obstacles.clone(),
        };
        let alpha = Configuration {
            shoulder: robot.initial_pose.shoulder,
            elbow_rad: robot.initial_pose.elbow_rad,
        };
        let place = Placement::new(&g.skeleton, g.elbow_axis, &alpha);
        for (m, path) in robot.muscles.iter().zip(&g.paths) {
            for (i, w) in path.wraps.iter().enumerate() {
                let Some(o) = w.map(|o| &g.obstacles[o]) else {
                    continue;
                };
                let c = place.to_world(o.body, &o.center_m);
                for k in [i, i + 1] {
                    let x = place.to_world(path.points[k].body, &path.points[k].point_m);
                    let d = match o.shape {
                        ObstacleShape::Sphere => (x - c).norm(),
                        ObstacleShape::Cylinder { axis } => {
                            let a = place.direction_to_world(o.body, &axis);
                            let rel = x - c;
                            (rel - rel.dot(&a) * a).norm()
                        }
                    };
                    if d <= o.radius_m {
                        return Err(GeometryError {
                            muscle: m.name.clone(),
                            point: k,
                            obstacle: o.name.clone(),
                        });
                    }
                }
            }
        }
        Ok(g)
    }

    #[must_use]
    pub fn muscle_count(&self) -> usize {
        self.paths.len()
    }

    /// Evaluates every muscle at `alpha` into `out` (one entry per muscle; extra entries untouched).
    pub fn evaluate(&self, alpha: &Configuration, out: &mut [MuscleKinematics]) {
        let place = Placement::new(&self.skeleton, self.elbow_axis, alpha);
        for (path, k) in self.paths.iter().zip(out.iter_mut()) {
            *k = self.evaluate_path(&place, path);
        }
    }

    /// Lengths only, for tests and sampling.
    #[must_use]
    pub fn length_m(&self, alpha: &Configuration, muscle: usize) -> f64 {
        let place = Placement::new(&self.skeleton, self.elbow_axis, alpha);
        self.evaluate_path(&place, &self.paths[muscle]).length_m
    }

    fn evaluate_path(&self, place: &Placement, path: &MusclePath) -> MuscleKinematics {
        let mut k = MuscleKinematics::default();
        let mut jac = SMatrix::<f64, 1, 4>::zeros();
        for (i, wrap) in path.wraps.iter().enumerate() {
            let a = path.points[i];
            let b = path.points[i + 1];
            let p = place.to_world(a.body, &a.point_m);
            let s = place.to_world(b.body, &b.point_m);
            let (seg, obstacle_body) = match wrap.map(|o| &self.obstacles[o]) {
                None => (straight(&p, &s), None),
                Some(o) => {
                    let c = place.to_world(o.body, &o.center_m);
                    let seg = match o.shape {
                        ObstacleShape::Sphere => wrap_sphere(&p, &s, &c, o.radius_m),
                        ObstacleShape::Cylinder { axis } => {
                            let axis_w = place.direction_to_world(o.body, &axis);
                            wrap_cylinder(&p, &s, &c, &axis_w, o.radius_m)
                        }
                    };
                    (seg, Some(o.body))
                }
            };
            k.length_m += seg.length_m;
            k.wrapping |= seg.wrapped;
            k.inside_obstacle |= seg.inside;
            // dl = gP . (vP - vO(P)) + gS . (vS - vO(S)), vO the obstacle body's motion (if it wraps)
            let mut jp = place.point_jacobian(a.body, &p);
            let mut js = place.point_jacobian(b.body, &s);
            if let (Some(ob), true) = (obstacle_body, seg.wrapped) {
                jp -= place.point_jacobian(ob, &p);
                js -= place.point_jacobian(ob, &s);
                // the obstacle's body carries the rest of the tension
                add_pull(&mut k, ob, &(seg.grad_p + seg.grad_s));
            }
            jac += seg.grad_p.transpose() * jp + seg.grad_s.transpose() * js;
            // tension pulls each end point along the path: force = -f dl/dx
            add_pull(&mut k, a.body, &(-seg.grad_p));
            add_pull(&mut k, b.body, &(-seg.grad_s));
        }
        k.jacobian = jac.transpose();
        k
    }
}

fn add_pull(k: &mut MuscleKinematics, body: Body, force_per_n: &Vector3<f64>) {
    match body {
        Body::Scapula => {}
        Body::Humerus => k.pull_on_humerus += force_per_n,
        Body::Forearm => k.pull_on_forearm += force_per_n,
    }
}

#[cfg(test)]
mod tests;
