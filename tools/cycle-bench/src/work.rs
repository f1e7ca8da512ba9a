//! The cycle's work and its data: each muscle's sensors of a cycle, its controller step (the
//! shipped `MuscleController`), and the bytes the socket transports carry.

use controllers::{Gains, LowLevelKind, MuscleController, MuscleInput, MuscleReference};
use robot_description::Robot;

/// The muscles of the full arm.
pub const MUSCLES: usize = 11;

/// One muscle's inputs of a cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MuscleInputs {
    pub force_n: f64,
    pub spindle_velocity_rad_s: f64,
}

/// The sensors of cycle `k`: the same on every transport, so every transport's workers compute
/// the same voltages.
#[must_use]
pub fn sensors(k: u64) -> [MuscleInputs; MUSCLES] {
    std::array::from_fn(|i| {
        let phase = k as f64 * 0.01 + i as f64;
        MuscleInputs {
            force_n: 20.0 + 5.0 * phase.sin(),
            spindle_velocity_rad_s: 0.5 * (1.3 * phase).cos(),
        }
    })
}

/// Each muscle holds 20 N: the reference of every cycle.
const HOLD: MuscleReference = MuscleReference {
    force_n: 20.0,
    lr_m_s: 0.0,
    length_rate_m_s: 0.0,
    valid: true,
};

/// One muscle's controller, as a muscle node runs it.
#[derive(Debug, Clone)]
pub struct Muscle(MuscleController);

impl Muscle {
    #[must_use]
    pub fn new(robot: &Robot, gains: &Gains, index: usize) -> Self {
        Self(MuscleController::new(
            LowLevelKind::Dsc,
            robot,
            index,
            gains,
        ))
    }

    /// The voltage of a cycle.
    pub fn step(&mut self, x: MuscleInputs) -> f64 {
        self.0.step(
            &MuscleInput {
                force_n: x.force_n,
                spindle_velocity_rad_s: x.spindle_velocity_rad_s,
            },
            &HOLD,
            1e-3,
        )
    }
}

/// The sensors message on a socket: the cycle, then force and spindle velocity per muscle.
pub const SENSORS_BYTES: usize = 8 + MUSCLES * 16;
/// A command on a socket: the cycle, the muscle, the voltage.
pub const COMMAND_BYTES: usize = 8 + 1 + 8;

#[must_use]
pub fn encode_sensors(k: u64, s: &[MuscleInputs; MUSCLES]) -> [u8; SENSORS_BYTES] {
    let mut b = [0u8; SENSORS_BYTES];
    b[..8].copy_from_slice(&k.to_le_bytes());
    for (i, x) in s.iter().enumerate() {
        let at = 8 + 16 * i;
        b[at..at + 8].copy_from_slice(&x.force_n.to_le_bytes());
        b[at + 8..at + 16].copy_from_slice(&x.spindle_velocity_rad_s.to_le_bytes());
    }
    b
}

fn f64_at(b: &[u8], at: usize) -> Option<f64> {
    Some(f64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// The cycle and muscle `i`'s inputs of a sensors message (none if it is not one).
#[must_use]
pub fn decode_sensors(b: &[u8], i: usize) -> Option<(u64, MuscleInputs)> {
    if b.len() != SENSORS_BYTES || i >= MUSCLES {
        return None;
    }
    let at = 8 + 16 * i;
    Some((
        u64_at(b, 0)?,
        MuscleInputs {
            force_n: f64_at(b, at)?,
            spindle_velocity_rad_s: f64_at(b, at + 8)?,
        },
    ))
}

#[must_use]
pub fn encode_command(k: u64, muscle: usize, voltage_v: f64) -> [u8; COMMAND_BYTES] {
    let mut b = [0u8; COMMAND_BYTES];
    b[..8].copy_from_slice(&k.to_le_bytes());
    b[8] = u8::try_from(muscle).unwrap_or(u8::MAX);
    b[9..].copy_from_slice(&voltage_v.to_le_bytes());
    b
}

/// Cycle, muscle and voltage of a command message (none if it is not one).
#[must_use]
pub fn decode_command(b: &[u8]) -> Option<(u64, usize, f64)> {
    if b.len() != COMMAND_BYTES {
        return None;
    }
    Some((u64_at(b, 0)?, usize::from(b[8]), f64_at(b, 9)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_socket_messages_round_trip_and_others_are_refused() {
        let s = sensors(7);
        let b = encode_sensors(7, &s);
        for (i, x) in s.iter().enumerate() {
            assert_eq!(decode_sensors(&b, i), Some((7, *x)));
        }
        assert_eq!(decode_sensors(&b[..10], 0), None);
        assert_eq!(decode_sensors(&b, MUSCLES), None);
        let c = encode_command(9, 3, -1.5);
        assert_eq!(decode_command(&c), Some((9, 3, -1.5)));
        assert_eq!(decode_command(&c[..5]), None);
    }
}
