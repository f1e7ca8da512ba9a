//! Skeletal dynamics of the arm (paper eq. 1-3 and 13).
//!
//! Configuration `alpha`: the shoulder orientation as a unit quaternion (humerus frame to
//! scapula frame) and the elbow angle. Velocities `q_dot` in R^4: the humerus angular velocity
//! expressed in the humerus frame (the moving body, as the paper defines it), then the elbow
//! rate. For a shoulder-only robot the fourth coordinate is inert: `H` has a one on its
//! diagonal there, and every torque and velocity vector has a zero there.
//!
//! The equations are built from body Jacobians: each body's centre-of-mass velocity and
//! angular velocity are linear in `q_dot`, `H = sum(m Jv^T Jv + Jw^T I Jw)`, and
//! `C = sum(m Jv^T dJv + Jw^T I dJw - Jw^T S(I w) Jw)`. That factorisation makes
//! `H_dot - 2C` skew-symmetric, which the tests check.
//!
//! No IO, no clocks, no allocation.

use nalgebra::{Matrix3, Quaternion, SMatrix, SVector, Unit, UnitQuaternion, Vector3};
use robot_description::Robot;

/// Generalised velocity, torque or acceleration: shoulder (humerus frame) x, y, z, then elbow.
pub type VecQ = SVector<f64, 4>;
/// A 4 x 4 matrix over the generalised coordinates.
pub type MatQ = SMatrix<f64, 4, 4>;

/// The configuration alpha: shoulder orientation and elbow angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Configuration {
    /// Rotation from the humerus frame to the scapula frame.
    pub shoulder: UnitQuaternion<f64>,
    pub elbow_rad: f64,
}

impl Configuration {
    #[must_use]
    pub fn rest() -> Self {
        Self {
            shoulder: UnitQuaternion::identity(),
            elbow_rad: 0.0,
        }
    }

    /// Advances the configuration by the generalised velocity over `dt_s`:
    /// `Q <- Q * exp(w dt / 2)` (exact for a constant body rate), elbow by Euler.
    #[must_use]
    pub fn integrate(&self, q_dot: &VecQ, dt_s: f64) -> Self {
        let w = Vector3::new(q_dot[0], q_dot[1], q_dot[2]);
        let delta = UnitQuaternion::from_scaled_axis(w * dt_s);
        let mut q = self.shoulder * delta;
        q.renormalize();
        Self {
            shoulder: q,
            elbow_rad: self.elbow_rad + q_dot[3] * dt_s,
        }
    }

    /// The same configuration with the sign of the quaternion chosen with a non-negative real part.
    #[must_use]
    pub fn canonical(&self) -> Self {
        let q = self.shoulder.quaternion();
        let shoulder = if q.w < 0.0 {
            UnitQuaternion::new_unchecked(-q)
        } else {
            self.shoulder
        };
        Self {
            shoulder,
            elbow_rad: self.elbow_rad,
        }
    }
}

/// Skew-symmetric matrix S(v) with S(v) x = v x x.
#[must_use]
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Eq. 3: the 4 x 3 map from the body angular velocity to the quaternion rate,
/// `Q_dot = A(Q) w` with `Q = [eta, eps1, eps2, eps3]`.
#[must_use]
pub fn quaternion_rate_matrix(q: &UnitQuaternion<f64>) -> SMatrix<f64, 4, 3> {
    let (eta, e1, e2, e3) = (q.w, q.i, q.j, q.k);
    0.5 * SMatrix::<f64, 4, 3>::new(
        -e1, -e2, -e3, //
        eta, -e3, e2, //
        e3, eta, -e1, //
        -e2, e1, eta,
    )
}

/// Eq. 2: the full A(alpha), 5 x 4 (quaternion rows w, x, y, z, then the elbow), block diagonal.
#[must_use]
pub fn a_matrix(alpha: &Configuration) -> SMatrix<f64, 5, 4> {
    let mut a = SMatrix::<f64, 5, 4>::zeros();
    a.fixed_view_mut::<4, 3>(0, 0)
        .copy_from(&quaternion_rate_matrix(&alpha.shoulder));
    a[(4, 3)] = 1.0;
    a
}

/// Eq. 13 for the shoulder, the difference for the elbow: desired minus actual.
///
/// The shoulder part is `eta e_d - eta_d e + S(e_d) e`, the vector part of `Q^-1 Q_d`: the
/// rotation from the actual to the desired orientation expressed in the humerus frame, the
/// frame eq. 3 expresses the velocities in. The paper prints the last term with a minus sign,
/// which is the same error expressed in the scapula frame (`Q_d Q^-1`); paired with
/// humerus-frame velocities that form mixes the axes as soon as the arm leaves the rest pose
/// (see [`joint_error_scapula_frame`] and the tests). Small errors are half the rotation angle.
#[must_use]
pub fn joint_error(actual: &Configuration, desired: &Configuration) -> VecQ {
    let q = actual.shoulder.quaternion();
    let qd = desired.shoulder.quaternion();
    let e = q.imag();
    let ed = qd.imag();
    let v = q.w * ed - qd.w * e + ed.cross(&e);
    VecQ::new(v.x, v.y, v.z, desired.elbow_rad - actual.elbow_rad)
}

/// Eq. 13 exactly as printed, `eta e_d - eta_d e - S(e_d) e`: the error in the scapula frame.
#[must_use]
pub fn joint_error_scapula_frame(actual: &Configuration, desired: &Configuration) -> VecQ {
    let q = actual.shoulder.quaternion();
    let qd = desired.shoulder.quaternion();
    let e = q.imag();
    let ed = qd.imag();
    let v = q.w * ed - qd.w * e - ed.cross(&e);
    VecQ::new(v.x, v.y, v.z, desired.elbow_rad - actual.elbow_rad)
}

#[derive(Debug, Clone, Copy)]
struct Body {
    mass_kg: f64,
    com_m: Vector3<f64>,
    inertia_kg_m2: Matrix3<f64>,
}

#[derive(Debug, Clone, Copy)]
struct ForearmLink {
    body: Body,
    elbow_m: Vector3<f64>,
    axis: Unit<Vector3<f64>>,
}

/// H, C and tau_G at one state.
#[derive(Debug, Clone, Copy)]
pub struct Dynamics {
    pub mass_matrix: MatQ,
    pub coriolis: MatQ,
    pub gravity: VecQ,
}

/// Positions of the moving bodies at a configuration, for kinematics users.
#[derive(Debug, Clone, Copy)]
pub struct Pose {
    /// Humerus to scapula.
    pub r_humerus: Matrix3<f64>,
    /// Forearm to humerus (identity without an elbow).
    pub r_elbow: Matrix3<f64>,
    /// Elbow centre in the humerus frame.
    pub elbow_m: Vector3<f64>,
}

/// The rigid-body model of a robot: the nominal one for controllers, the true one for the sim.
#[derive(Debug, Clone)]
pub struct Skeleton {
    humerus: Body,
    forearm: Option<ForearmLink>,
    gravity_m_s2: Vector3<f64>,
}

impl Skeleton {
    #[must_use]
    pub fn new(robot: &Robot) -> Self {
        let humerus = Body {
            mass_kg: robot.humerus.mass_kg,
            com_m: robot.humerus.com_m,
            inertia_kg_m2: robot.humerus.inertia_kg_m2,
        };
        let forearm = match (&robot.forearm, &robot.elbow) {
            (Some(f), Some(e)) => Some(ForearmLink {
                body: Body {
                    mass_kg: f.mass_kg,
                    com_m: f.com_m,
                    inertia_kg_m2: f.inertia_kg_m2,
                },
                elbow_m: e.position_m,
                axis: e.axis,
            }),
            _ => None,
        };
        Self {
            humerus,
            forearm,
            gravity_m_s2: robot.gravity_m_s2,
        }
    }

    #[must_use]
    pub fn dof(&self) -> usize {
        if self.forearm.is_some() { 4 } else { 3 }
    }

    #[must_use]
    pub fn has_elbow(&self) -> bool {
        self.forearm.is_some()
    }

    #[must_use]
    pub fn pose(&self, alpha: &Configuration) -> Pose {
        let r_humerus = *alpha.shoulder.to_rotation_matrix().matrix();
        match &self.forearm {
            Some(f) => Pose {
                r_humerus,
                r_elbow: *nalgebra::Rotation3::from_axis_angle(&f.axis, alpha.elbow_rad).matrix(),
                elbow_m: f.elbow_m,
            },
            None => Pose {
                r_humerus,
                r_elbow: Matrix3::identity(),
                elbow_m: Vector3::zeros(),
            },
        }
    }

    /// H(alpha), C(alpha, q_dot) and tau_G(alpha) of eq. 1.
    #[must_use]
    pub fn dynamics(&self, alpha: &Configuration, q_dot: &VecQ) -> Dynamics {
        let w = Vector3::new(q_dot[0], q_dot[1], q_dot[2]);
        let sw = skew(&w);
        let r = alpha.shoulder.to_rotation_matrix();
        let g_h = r.inverse_transform_vector(&self.gravity_m_s2);

        let mut h = MatQ::zeros();
        let mut c = MatQ::zeros();
        let mut g = VecQ::zeros();

        // Humerus: v = w x c1, angular velocity w.
        {
            let b = &self.humerus;
            let sc = skew(&b.com_m);
            let jv = -sc; // 3 x 3 block, elbow column zero
            let djv = sw * jv; // inertial derivative, body part is zero
            let h11 = b.mass_kg * jv.transpose() * jv + b.inertia_kg_m2;
            let c11 = b.mass_kg * jv.transpose() * djv - skew(&(b.inertia_kg_m2 * w));
            h.fixed_view_mut::<3, 3>(0, 0).copy_from(&h11);
            c.fixed_view_mut::<3, 3>(0, 0).copy_from(&c11);
            let gv = -b.mass_kg * jv.transpose() * g_h;
            g.fixed_rows_mut::<3>(0).copy_from(&gv);
        }

        match &self.forearm {
            None => {
                h[(3, 3)] = 1.0;
            }
            Some(f) => {
                let b = &f.body;
                let theta_dot = q_dot[3];
                let re = *nalgebra::Rotation3::from_axis_angle(&f.axis, alpha.elbow_rad).matrix();
                let a = f.axis.into_inner();
                let sa = skew(&a);
                let r2 = re * b.com_m;
                let p2 = f.elbow_m + r2;
                let p2_dot = theta_dot * sa * r2;

                let mut jv = SMatrix::<f64, 3, 4>::zeros();
                jv.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&p2)));
                jv.set_column(3, &(sa * r2));
                let mut djv_body = SMatrix::<f64, 3, 4>::zeros();
                djv_body
                    .fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(&(-skew(&p2_dot)));
                djv_body.set_column(3, &(theta_dot * sa * sa * r2));
                let djv = djv_body + sw * jv;

                let mut jw = SMatrix::<f64, 3, 4>::zeros();
                jw.fixed_view_mut::<3, 3>(0, 0).copy_from(&re.transpose());
                jw.set_column(3, &a);
                let mut djw = SMatrix::<f64, 3, 4>::zeros();
                djw.fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(&(-theta_dot * sa * re.transpose()));

                let w2 = jw * q_dot;
                let i2 = b.inertia_kg_m2;
                h += b.mass_kg * jv.transpose() * jv + jw.transpose() * i2 * jw;
                c += b.mass_kg * jv.transpose() * djv + jw.transpose() * i2 * djw
                    - jw.transpose() * skew(&(i2 * w2)) * jw;
                g -= b.mass_kg * jv.transpose() * g_h;
            }
        }
        Dynamics {
            mass_matrix: h,
            coriolis: c,
            gravity: g,
        }
    }

    /// Forward dynamics: q_ddot = H^-1 (tau - C q_dot - tau_G). `None` if H is not positive
    /// definite (it always is for a valid robot; the check keeps a NaN state from panicking).
    #[must_use]
    pub fn forward_dynamics(
        &self,
        alpha: &Configuration,
        q_dot: &VecQ,
        tau: &VecQ,
    ) -> Option<VecQ> {
        let d = self.dynamics(alpha, q_dot);
        let rhs = tau - d.coriolis * q_dot - d.gravity;
        d.mass_matrix.cholesky().map(|ch| ch.solve(&rhs))
    }

    #[must_use]
    pub fn kinetic_energy_j(&self, alpha: &Configuration, q_dot: &VecQ) -> f64 {
        0.5 * (q_dot.transpose() * self.dynamics(alpha, q_dot).mass_matrix * q_dot)[0]
    }

    /// Potential energy, zero with the centres of mass at the shoulder height.
    #[must_use]
    pub fn potential_energy_j(&self, alpha: &Configuration) -> f64 {
        let p = self.pose(alpha);
        let mut v =
            -self.humerus.mass_kg * self.gravity_m_s2.dot(&(p.r_humerus * self.humerus.com_m));
        if let Some(f) = &self.forearm {
            let p2 = p.elbow_m + p.r_elbow * f.body.com_m;
            v -= f.body.mass_kg * self.gravity_m_s2.dot(&(p.r_humerus * p2));
        }
        v
    }

    /// Total mass of the moving bodies.
    #[must_use]
    pub fn moving_mass_kg(&self) -> f64 {
        self.humerus.mass_kg + self.forearm.map_or(0.0, |f| f.body.mass_kg)
    }

    /// Gravity force on the forearm and on the whole arm, in the scapula frame.
    #[must_use]
    pub fn gravity_m_s2(&self) -> Vector3<f64> {
        self.gravity_m_s2
    }

    #[must_use]
    pub fn forearm_mass_kg(&self) -> f64 {
        self.forearm.map_or(0.0, |f| f.body.mass_kg)
    }
}

/// Quaternion from [w, x, y, z], normalised; for tests and files.
#[must_use]
pub fn quaternion_wxyz(w: f64, x: f64, y: f64, z: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
}

#[cfg(test)]
mod tests;
