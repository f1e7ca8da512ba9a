//! Faults of the simulated robot's physical world, injected on request: the wire between the
//! gateway and the driver boards (bit flips, lost, late, doubled and replayed frames), the
//! sensors (a force sensor reading NaN or out of range, sensors stuck) and the cameras (no
//! motion capture). A pure state machine: requests, frames and readings in, frames and
//! readings out; time is given, randomness is seeded by the request. Fixed capacity, no
//! allocation.

use can_codec::Frame;
use plant::Sensors;
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use shared_types::{FaultKind, FaultRequest, MAX_MUSCLES};

/// Frames a wire keeps for replay.
const HISTORY: usize = 50;
/// Frames a wire can hold back (late frames beyond it are delivered on time).
const DELAYED: usize = 128;

/// One direction of the wire.
#[derive(Debug, Clone)]
pub struct Wire {
    kind: FaultKind,
    rate: f64,
    delay_ns: u64,
    /// Bits a flip changes in a hit frame.
    flip_bits: u32,
    until_ns: u64,
    rng: ChaCha8Rng,
    history: [Frame; HISTORY],
    seen: usize,
    delayed: [(Frame, u64); DELAYED],
    held: usize,
    faulted: u64,
    /// The bus's key: an inserted frame is sealed under it (a faulty board, not a forger).
    key: can_codec::BusKey,
}

const EMPTY: Frame = Frame {
    id: 0,
    len: 0,
    data: [0; 64],
};

impl Wire {
    fn new() -> Self {
        Self {
            kind: FaultKind::Clear,
            rate: 0.0,
            delay_ns: 0,
            flip_bits: 1,
            until_ns: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
            history: [EMPTY; HISTORY],
            seen: 0,
            delayed: [(EMPTY, 0); DELAYED],
            held: 0,
            faulted: 0,
            key: can_codec::BusKey::public(),
        }
    }

    fn set(&mut self, kind: FaultKind, r: &FaultRequest, until_ns: u64, salt: u64) {
        self.kind = kind;
        self.rate = if r.rate.is_finite() {
            r.rate.clamp(0.0, 1.0)
        } else {
            0.0
        };
        // a flip's `param`: the bits it changes (1 when not given, at most 32)
        self.flip_bits = if r.param.is_finite() && r.param >= 1.0 {
            r.param.round().min(32.0) as u32
        } else {
            1
        };
        self.delay_ns = if r.param.is_finite() && r.param > 0.0 {
            (r.param.min(1_000.0) * 1e6) as u64
        } else {
            0
        };
        self.until_ns = until_ns;
        self.rng = ChaCha8Rng::seed_from_u64(r.seed ^ salt);
    }

    fn active(&self, now_ns: u64) -> bool {
        self.kind != FaultKind::Clear && now_ns < self.until_ns
    }

    /// When the next frame held back is due, if any.
    #[must_use]
    pub fn next_release(&self) -> Option<u64> {
        self.delayed[..self.held].iter().map(|(_, t)| *t).min()
    }

    /// The first frame held back whose time has come, taken off the wire.
    pub fn pop_due(&mut self, now_ns: u64) -> Option<Frame> {
        let i = (0..self.held).find(|&i| self.delayed[i].1 <= now_ns)?;
        let f = self.delayed[i].0;
        self.delayed.copy_within(i + 1..self.held, i);
        self.held -= 1;
        Some(f)
    }

    /// Frames held back whose time has come.
    pub fn release(&mut self, now_ns: u64, mut deliver: impl FnMut(&Frame)) {
        while let Some(f) = self.pop_due(now_ns) {
            deliver(&f);
        }
    }

    /// One frame through the wire: delivered (maybe changed, twice, with an old one, later)
    /// or lost.
    pub fn pass(&mut self, frame: &Frame, now_ns: u64, mut deliver: impl FnMut(&Frame)) {
        let original = *frame;
        if !self.active(now_ns) || !self.rng.random_bool(self.rate) {
            self.remember(&original);
            deliver(&original);
            return;
        }
        self.faulted += 1;
        match self.kind {
            FaultKind::BusFlip => {
                // `flip_bits` distinct bits of the frame's bytes (its CRC's included)
                let mut f = original;
                let bits = usize::from(f.len.max(1)) * 8;
                let n = (self.flip_bits as usize).min(bits);
                let mut flipped = 0;
                while flipped < n {
                    let bit = self.rng.random_range(0..bits);
                    if f.data[bit / 8] & (1 << (bit % 8))
                        == original.data[bit / 8] & (1 << (bit % 8))
                    {
                        f.data[bit / 8] ^= 1 << (bit % 8);
                        flipped += 1;
                    }
                }
                deliver(&f);
            }
            FaultKind::BusDrop => {}
            FaultKind::BusDelay => {
                if self.held < DELAYED {
                    self.delayed[self.held] = (original, now_ns + self.delay_ns);
                    self.held += 1;
                } else {
                    deliver(&original);
                }
            }
            FaultKind::BusDuplicate => {
                deliver(&original);
                deliver(&original);
            }
            FaultKind::BusReplay => {
                deliver(&original);
                let n = self.seen.min(HISTORY);
                if n > 0 {
                    let back = self.rng.random_range(0..n);
                    let old = self.history[(self.seen - 1 - back) % HISTORY];
                    deliver(&old);
                }
            }
            FaultKind::BusInsert => {
                deliver(&original);
                if let Some((cycle, alive)) = original.header() {
                    let jump = self
                        .rng
                        .random_range(u32::from(can_codec::MAX_COUNTER_DELTA) + 1..256)
                        as u8;
                    if let Some(f) = original.resealed(&self.key, cycle, alive.wrapping_add(jump)) {
                        deliver(&f);
                    }
                }
            }
            _ => deliver(&original),
        }
        self.remember(&original);
    }

    fn remember(&mut self, frame: &Frame) {
        self.history[self.seen % HISTORY] = *frame;
        self.seen += 1;
    }

    /// Frames the fault hit so far.
    #[must_use]
    pub fn faulted(&self) -> u64 {
        self.faulted
    }
}

/// A sensor fault of one muscle.
#[derive(Debug, Clone, Copy)]
struct SensorFault {
    kind: FaultKind,
    param: f64,
    until_ns: u64,
    /// What a stuck sensor keeps reading (taken at the first reading under the fault).
    stuck: Option<plant::MuscleReading>,
}

/// Every fault of the physical world.
#[derive(Debug, Clone)]
pub struct WorldFaults {
    /// Gateway to drivers.
    pub down: Wire,
    /// Drivers to gateway.
    pub up: Wire,
    sensors: [Option<SensorFault>; MAX_MUSCLES],
    mocap_until_ns: u64,
}

impl Default for WorldFaults {
    fn default() -> Self {
        Self::new()
    }
}

/// Why a request was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FaultError {
    #[error(transparent)]
    Kind(#[from] shared_types::UnknownCode),
    #[error("muscle {0} does not exist (the robot has {1})")]
    Muscle(u8, usize),
}

impl WorldFaults {
    /// The faults of a bus under the public key.
    #[must_use]
    pub fn new() -> Self {
        Self::keyed(can_codec::BusSecret::PUBLIC)
    }

    /// The faults of the bus of `secret`: a frame inserted on it is well-formed to its last
    /// byte (a faulty board's, with the key), so what rejects it is its counter.
    #[must_use]
    pub fn keyed(secret: can_codec::BusSecret) -> Self {
        let wire = || Wire {
            key: secret.key(),
            ..Wire::new()
        };
        Self {
            down: wire(),
            up: wire(),
            sensors: [None; MAX_MUSCLES],
            mocap_until_ns: 0,
        }
    }

    /// Starts the fault `r` at `now_ns` (a bus fault replaces the one before it).
    ///
    /// # Errors
    /// An unknown kind, or a muscle the robot does not have.
    pub fn request(
        &mut self,
        r: &FaultRequest,
        muscle_count: usize,
        now_ns: u64,
    ) -> Result<(), FaultError> {
        let until = now_ns.saturating_add(u64::from(r.duration_ms) * 1_000_000);
        let kind = r.kind()?;
        match kind {
            FaultKind::Clear => *self = Self::new(),
            k if k.is_bus() => {
                self.down.set(k, r, until, 0x646f_776e);
                self.up.set(k, r, until, 0x7570);
            }
            k if k.is_sensor() => {
                let i = usize::from(r.muscle);
                if i >= muscle_count {
                    return Err(FaultError::Muscle(r.muscle, muscle_count));
                }
                self.sensors[i] = Some(SensorFault {
                    kind: k,
                    param: r.param,
                    until_ns: until,
                    stuck: None,
                });
            }
            FaultKind::MocapDropout => self.mocap_until_ns = until,
            _ => {}
        }
        Ok(())
    }

    /// Whether a sensor or camera fault may change a reading (one was requested and has not
    /// been seen to end).
    #[must_use]
    pub fn touches_readings(&self) -> bool {
        self.mocap_until_ns > 0 || self.sensors.iter().any(Option::is_some)
    }

    /// The sensors as the faulty world reads them.
    pub fn read(&mut self, s: &mut Sensors, now_ns: u64) {
        for (i, slot) in self.sensors.iter_mut().enumerate() {
            let Some(f) = slot else { continue };
            if now_ns >= f.until_ns {
                *slot = None;
                continue;
            }
            let r = &mut s.muscles[i];
            match f.kind {
                FaultKind::SensorNan => r.force_n = f64::NAN,
                FaultKind::SensorRange => r.force_n = f.param,
                FaultKind::SensorStuck => *r = *f.stuck.get_or_insert(*r),
                _ => {}
            }
        }
        if now_ns < self.mocap_until_ns {
            s.mocap = None;
        }
    }

    /// The faults active at `now_ns`, one bit per `fault` kind.
    #[must_use]
    pub fn active(&self, now_ns: u64) -> u32 {
        let mut bits = 0u32;
        for w in [&self.down, &self.up] {
            if w.active(now_ns) {
                bits |= 1 << w.kind.code();
            }
        }
        for f in self.sensors.iter().flatten() {
            if now_ns < f.until_ns {
                bits |= 1 << f.kind.code();
            }
        }
        if now_ns < self.mocap_until_ns {
            bits |= 1 << FaultKind::MocapDropout.code();
        }
        bits
    }

    /// When the next frame a delay fault holds back is due, either direction.
    #[must_use]
    pub fn next_release(&self) -> Option<u64> {
        match (self.down.next_release(), self.up.next_release()) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Frames the bus faults hit so far, both directions.
    #[must_use]
    pub fn frames_faulted(&self) -> u64 {
        self.down.faulted() + self.up.faulted()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn frame(n: u8) -> Frame {
        let mut f = Frame {
            id: 0x200,
            len: 16,
            data: [0; 64],
        };
        f.data[0] = n;
        f
    }

    fn request(kind: FaultKind, rate: f64, param: f64) -> FaultRequest {
        FaultRequest {
            kind: kind.code(),
            muscle: 0,
            rate,
            param,
            duration_ms: 1_000,
            seed: 7,
        }
    }

    fn through(w: &mut Wire, f: &Frame, now: u64) -> Vec<Frame> {
        let mut out = Vec::new();
        w.pass(f, now, |f| out.push(*f));
        out
    }

    #[test]
    fn a_flip_of_several_bits_changes_that_many_distinct_bits() {
        let mut world = WorldFaults::new();
        world
            .request(&request(FaultKind::BusFlip, 1.0, 5.0), 11, 0)
            .unwrap();
        let f = frame(3);
        for _ in 0..100 {
            let out = through(&mut world.up, &f, MS);
            let bits: u32 = out[0]
                .data
                .iter()
                .zip(&f.data)
                .map(|(a, b)| (a ^ b).count_ones())
                .sum();
            assert_eq!(bits, 5);
            assert!(out[0].data[16..].iter().all(|&b| b == 0), "within len");
        }
    }

    #[test]
    fn flips_change_exactly_one_bit_at_the_requested_rate() {
        let mut world = WorldFaults::new();
        world
            .request(&request(FaultKind::BusFlip, 1.0, 0.0), 11, 0)
            .unwrap();
        let f = frame(3);
        for _ in 0..100 {
            let out = through(&mut world.up, &f, MS);
            assert_eq!(out.len(), 1);
            let bits: u32 = out[0]
                .data
                .iter()
                .zip(&f.data)
                .map(|(a, b)| (a ^ b).count_ones())
                .sum();
            assert_eq!(bits, 1);
            assert!(out[0].data[16..].iter().all(|&b| b == 0), "within len");
        }
        let hits = |seed: u64| {
            let mut w = WorldFaults::new();
            let r = FaultRequest {
                seed,
                ..request(FaultKind::BusFlip, 0.01, 0.0)
            };
            w.request(&r, 11, 0).unwrap();
            (0..10_000)
                .filter(|_| through(&mut w.down, &f, MS)[0] != f)
                .count()
        };
        let n = hits(7);
        assert!((50..=160).contains(&n), "{n} of 10000 at 1 %");
        assert_eq!(n, hits(7), "the same seed hits the same frames");
        assert_eq!(world.frames_faulted(), 100);
    }

    #[test]
    fn an_insertion_is_the_frame_and_a_well_formed_copy_with_its_counter_beyond_the_delta() {
        let mut w = WorldFaults::new();
        w.request(&request(FaultKind::BusInsert, 1.0, 0.0), 11, 0)
            .unwrap();
        let f = frame(3).forged(7, 10).unwrap();
        for _ in 0..50 {
            let out = through(&mut w.up, &f, MS);
            assert_eq!(out.len(), 2);
            assert_eq!(out[0], f);
            assert!(out[1].crc_matches(), "well-formed");
            let (cycle, alive) = out[1].header().unwrap();
            let step = alive.wrapping_sub(10);
            assert_eq!(cycle, 7);
            assert!(step > can_codec::MAX_COUNTER_DELTA, "step {step}");
        }
    }

    #[test]
    fn drop_delay_duplicate_and_replay_do_what_they_say_until_they_end() {
        let mut w = WorldFaults::new();
        w.request(&request(FaultKind::BusDrop, 1.0, 0.0), 11, 0)
            .unwrap();
        assert!(through(&mut w.up, &frame(1), MS).is_empty());
        assert_eq!(through(&mut w.up, &frame(1), 1_000 * MS).len(), 1, "ended");

        w.request(&request(FaultKind::BusDelay, 1.0, 3.0), 11, 0)
            .unwrap();
        assert!(through(&mut w.down, &frame(2), MS).is_empty());
        let mut late = Vec::new();
        w.down.release(3 * MS, |f| late.push(*f));
        assert!(late.is_empty(), "not before its time");
        w.down.release(4 * MS, |f| late.push(*f));
        assert_eq!(late, vec![frame(2)]);

        w.request(&request(FaultKind::BusDuplicate, 1.0, 0.0), 11, 0)
            .unwrap();
        assert_eq!(
            through(&mut w.down, &frame(4), MS),
            vec![frame(4), frame(4)]
        );

        let mut w = WorldFaults::new();
        for n in 0..10 {
            through(&mut w.up, &frame(n), 0);
        }
        w.request(&request(FaultKind::BusReplay, 1.0, 0.0), 11, 0)
            .unwrap();
        let out = through(&mut w.up, &frame(10), MS);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0], frame(10));
        assert!(out[1].data[0] < 10, "an earlier frame: {}", out[1].data[0]);
    }

    #[test]
    fn sensor_faults_and_mocap_dropout_change_the_readings_for_their_duration() {
        let mut w = WorldFaults::new();
        let mut s = Sensors::empty(3);
        s.muscles[1].force_n = 10.0;
        s.mocap = Some(plant::MocapFrame {
            capture_time_s: 0.0,
            shoulder: nalgebra::UnitQuaternion::identity(),
        });
        w.request(
            &FaultRequest {
                muscle: 1,
                ..request(FaultKind::SensorNan, 0.0, 0.0)
            },
            3,
            0,
        )
        .unwrap();
        w.request(&request(FaultKind::MocapDropout, 0.0, 0.0), 3, 0)
            .unwrap();
        let mut r = s;
        w.read(&mut r, MS);
        assert!(r.muscles[1].force_n.is_nan());
        assert!(r.mocap.is_none());
        assert_eq!(
            w.active(MS),
            (1 << FaultKind::SensorNan.code()) | (1 << FaultKind::MocapDropout.code())
        );
        let mut r = s;
        w.read(&mut r, 1_001 * MS);
        assert_eq!(r.muscles[1].force_n, 10.0, "ended");
        assert!(r.mocap.is_some());

        w.request(
            &FaultRequest {
                muscle: 2,
                ..request(FaultKind::SensorStuck, 0.0, 0.0)
            },
            3,
            2_000 * MS,
        )
        .unwrap();
        w.request(&request(FaultKind::SensorRange, 0.0, 900.0), 3, 2_000 * MS)
            .unwrap();
        let mut first = s;
        first.muscles[2].force_n = 7.0;
        w.read(&mut first, 2_001 * MS);
        let mut later = s;
        later.muscles[2].force_n = 30.0;
        w.read(&mut later, 2_002 * MS);
        assert_eq!(later.muscles[2].force_n, 7.0, "stuck at its first reading");
        assert_eq!(later.muscles[0].force_n, 900.0, "out of range");
    }

    #[test]
    fn bad_requests_are_refused() {
        let mut w = WorldFaults::new();
        let bad = FaultRequest {
            kind: 200,
            ..request(FaultKind::BusDrop, 0.0, 0.0)
        };
        assert!(matches!(
            w.request(&bad, 3, 0),
            Err(FaultError::Kind(shared_types::UnknownCode {
                code: 200,
                ..
            }))
        ));
        assert_eq!(
            w.request(
                &FaultRequest {
                    muscle: 3,
                    ..request(FaultKind::SensorNan, 0.0, 0.0)
                },
                3,
                0
            ),
            Err(FaultError::Muscle(3, 3))
        );
        // a rate that is no probability is taken as none
        w.request(&request(FaultKind::BusDrop, f64::NAN, 0.0), 3, 0)
            .unwrap();
        assert_eq!(through(&mut w.up, &frame(1), MS).len(), 1);
    }
}
