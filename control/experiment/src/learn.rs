//! Samples for learning the muscle lengths, taken as the paper took them: every muscle held at
//! a small force by its force controller while the arm is swept by hand through its working
//! range; samples whose forces leave the band are dropped; lengths come from the spindle
//! positions.
//!
//! The sweep is a slow, space-filling motion: the shoulder swings in a direction that turns
//! round once every 97 s with an amplitude between 0.05 and 1.05 rad, twists by up to 0.6 rad,
//! and the elbow moves between 0.1 and 2.3 rad, with incommensurate periods. Each motion-capture
//! frame (60 Hz, late, noisy) is paired with the spindle, force and potentiometer readings of the
//! cycle nearest its exposure time. The length of muscle i is `-r_s theta_i + d_i(f_i)`: the
//! tendon taken up by the spindle, corrected by the nominal spring stretch at the measured force
//! (the paper neglects the stretch; within the band it is about a third of a millimetre).

use controllers::{Gains, LowLevelKind, MuscleController, MuscleInput, MuscleReference};
use muscle_model::{LengthReadout, Sample};
use nalgebra::{Unit, UnitQuaternion, Vector3};
use plant::Plant;
use robot_description::{MAX_MUSCLES, Robot};
use skeleton::{Configuration, VecQ, joint_error};

/// The sweep's settings.
#[derive(Debug, Clone, Copy)]
pub struct SweepConfig {
    pub samples: usize,
    pub force_n: f64,
    pub tolerance_n: f64,
}

impl Default for SweepConfig {
    fn default() -> Self {
        // the paper's numbers
        Self {
            samples: 42_208,
            force_n: 2.0,
            tolerance_n: 1.0,
        }
    }
}

/// What the sweep did.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct SweepStats {
    pub frames: usize,
    pub accepted: usize,
    pub dropped_force: usize,
    pub simulated_s: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("plant: {0}")]
    Plant(#[from] plant::PlantError),
    #[error("{0}")]
    Diverged(#[from] plant::Diverged),
    #[error(
        "only {accepted} of {wanted} samples within the force band after {simulated_s:.0} s of sweep"
    )]
    TooFew {
        accepted: usize,
        wanted: usize,
        simulated_s: f64,
    },
}

/// Cycles of readings kept to pair with late camera frames.
const HISTORY: usize = 64;

/// The hand's motion at time t.
#[must_use]
pub fn sweep_pose(t: f64, has_elbow: bool) -> Configuration {
    use std::f64::consts::TAU;
    let dir = TAU * t / 97.0;
    let swing = 0.55 - 0.5 * (TAU * t / 23.3).cos();
    let twist = 0.6 * (TAU * t / 29.1).sin();
    let axis = Unit::new_normalize(Vector3::new(dir.cos(), dir.sin(), 0.0));
    let shoulder = UnitQuaternion::from_axis_angle(&axis, swing)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), twist);
    let elbow = if has_elbow {
        1.2 - 1.1 * (TAU * t / 31.7).cos()
    } else {
        0.0
    };
    Configuration {
        shoulder,
        elbow_rad: elbow,
    }
}

fn sweep_velocity(t: f64, dt: f64, has_elbow: bool) -> VecQ {
    let a = sweep_pose(t - 0.5 * dt, has_elbow);
    let b = sweep_pose(t + 0.5 * dt, has_elbow);
    let mut v = joint_error(&a, &b) * (2.0 / dt);
    v[3] = (b.elbow_rad - a.elbow_rad) / dt;
    v
}

/// Runs the sweep on the true plant until `config.samples` samples are in.
pub fn collect_samples(
    description: &Robot,
    plant_robot: &Robot,
    gains: &Gains,
    config: &SweepConfig,
    mut progress: impl FnMut(usize),
) -> Result<(Vec<Sample>, SweepStats), SweepError> {
    let has_elbow = description.elbow.is_some();
    let m = description.muscle_count();
    let dt = description.driver.cycle_s;
    let mut plant = Plant::new(plant_robot)?;
    // start the hand where the sweep starts
    plant.set_configuration(sweep_pose(0.0, has_elbow));
    let mut low: Vec<MuscleController> = (0..m)
        .map(|i| MuscleController::new(LowLevelKind::Dsc, description, i, gains))
        .collect();
    let hold = MuscleReference {
        force_n: config.force_n,
        lr_m_s: 0.0,
        length_rate_m_s: 0.0,
        valid: true,
    };
    // recent readings by cycle, to pair with late camera frames
    let mut history = vec![(f64::NAN, [0.0; MAX_MUSCLES], [0.0; MAX_MUSCLES], 0.0); HISTORY];
    let mut commands = [None; MAX_MUSCLES];
    let mut samples = Vec::with_capacity(config.samples);
    let readout = LengthReadout::of(description);
    let mut stats = SweepStats::default();
    let max_cycles = ((config.samples as f64 / 60.0) * 4.0 / dt) as u64 + 10_000;
    let mut k = 0u64;
    while samples.len() < config.samples {
        if k > max_cycles {
            return Err(SweepError::TooFew {
                accepted: samples.len(),
                wanted: config.samples,
                simulated_s: k as f64 * dt,
            });
        }
        let t = k as f64 * dt;
        let s = *plant.sensors();
        let slot = &mut history[(k as usize) % HISTORY];
        slot.0 = t;
        for i in 0..m {
            slot.1[i] = s.muscles[i].spindle_rad;
            slot.2[i] = s.muscles[i].force_n;
        }
        slot.3 = s.elbow_rad.unwrap_or(0.0);
        if let Some(frame) = s.mocap {
            stats.frames += 1;
            // the reading nearest the exposure
            let nearest = history.iter().filter(|h| h.0.is_finite()).min_by(|a, b| {
                (a.0 - frame.capture_time_s)
                    .abs()
                    .total_cmp(&(b.0 - frame.capture_time_s).abs())
            });
            if let Some((_, spindle, force, elbow)) = nearest {
                let in_band = force[..m]
                    .iter()
                    .all(|f| (f - config.force_n).abs() <= config.tolerance_n);
                if in_band {
                    let mut lengths_m = [0.0; MAX_MUSCLES];
                    for i in 0..m {
                        lengths_m[i] = readout.length_m(i, spindle[i], force[i]);
                    }
                    samples.push(Sample {
                        alpha: Configuration {
                            shoulder: frame.shoulder,
                            elbow_rad: *elbow,
                        },
                        lengths_m,
                    });
                    stats.accepted += 1;
                    if samples.len() % 1000 == 0 {
                        progress(samples.len());
                    }
                } else {
                    stats.dropped_force += 1;
                }
            }
        }
        for i in 0..m {
            let r = &s.muscles[i];
            commands[i] = Some(low[i].step(
                &MuscleInput {
                    force_n: r.force_n,
                    spindle_velocity_rad_s: r.spindle_velocity_rad_s,
                },
                &hold,
                dt,
            ));
        }
        plant.step_guided(
            &commands[..m],
            sweep_pose(t, has_elbow),
            sweep_velocity(t + 0.5 * dt, dt, has_elbow),
        )?;
        k += 1;
    }
    stats.simulated_s = k as f64 * dt;
    progress(samples.len());
    Ok((samples, stats))
}
