//! One 1 kHz cycle's frames and messages (the gateway core decides when; this is what).
//!
//! Cycle k: [`CycleCodec::begin_cycle`] gives the SYNC frame; sensor frames for k go to
//! [`CycleCodec::on_bus_frame`] until [`CycleCodec::sensors_complete`]; then
//! [`CycleCodec::sensors`] is published as `MuscleSensors[k]`; muscle commands for k go to
//! [`CycleCodec::on_command`]; by the deadline [`CycleCodec::command_frame`] gives the
//! command frame.
//!
//! The rule for a missing command (a muscle node late, dead or sending garbage): the muscle's
//! last valid voltage is repeated for `hold_cycles` cycles (of time: cycles the gateway missed
//! count, [`CycleCodec::missed_cycles`]), then the frame says "no command" for it, and its driver, after its own watchdog, cuts the voltage. Every missing command is
//! counted. Stale, corrupted, repeated and unknown frames are rejected by the codec's receiver
//! and counted there.

use can_codec::{
    ELBOW_LSB_RAD, FORCE_LSB_N, Frame, MAX_MUSCLES, MUSCLES_PER_SENSOR_FRAME, Message, Receiver,
    Role, Sender, VELOCITY_LSB_RAD_S, sensor_frame_plan,
};
use shared_types::{MuscleCommand, MuscleSensor, MuscleSensors};

/// What the gateway needs to know about the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CodecConfig {
    pub muscle_count: usize,
    pub has_elbow: bool,
    /// Spindle angle per encoder count.
    pub encoder_step_rad: f64,
    /// Cycles a missing command is covered by the last valid one.
    pub hold_cycles: u32,
    /// The bus's key: the frames it sends are sealed under it, and it takes only frames
    /// sealed under it.
    pub bus_secret: can_codec::BusSecret,
}

/// Counts of what went wrong, for the heartbeat and the dashboard.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GatewayStats {
    pub cycles: u64,
    pub missing_commands: u64,
    pub rejected_commands: u64,
    pub incomplete_sensor_cycles: u64,
}

#[derive(Debug, Clone)]
pub struct CycleCodec {
    config: CodecConfig,
    tx: Sender,
    rx: Receiver,
    cycle: u64,
    sensors: MuscleSensors,
    frames_expected: usize,
    frames_seen: u8,
    commands: [Option<f64>; MAX_MUSCLES],
    /// How many of them are in.
    commands_in: usize,
    last_valid: [f64; MAX_MUSCLES],
    missing_streak: [u32; MAX_MUSCLES],
    stats: GatewayStats,
}

impl CycleCodec {
    #[must_use]
    pub fn new(config: CodecConfig) -> Self {
        let m = config.muscle_count.min(MAX_MUSCLES);
        Self {
            frames_expected: sensor_frame_plan(m, config.has_elbow).1,
            config: CodecConfig {
                muscle_count: m,
                ..config
            },
            tx: Sender::keyed(config.bus_secret.key()),
            rx: Receiver::keyed(Role::Gateway, config.bus_secret.key()),
            cycle: 0,
            sensors: empty_sensors(0, m, config.has_elbow),
            frames_seen: 0,
            commands: [None; MAX_MUSCLES],
            commands_in: 0,
            last_valid: [0.0; MAX_MUSCLES],
            missing_streak: [u32::MAX / 2; MAX_MUSCLES],
            stats: GatewayStats::default(),
        }
    }

    #[must_use]
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    #[must_use]
    pub fn stats(&self) -> &GatewayStats {
        &self.stats
    }

    #[must_use]
    pub fn bus_counters(&self) -> &can_codec::Counters {
        self.rx.counters()
    }

    /// Starts cycle `cycle`: the SYNC frame to put on the bus.
    pub fn begin_cycle(&mut self, cycle: u64) -> Frame {
        if self.stats.cycles > 0 && !self.sensors_complete() {
            self.stats.incomplete_sensor_cycles += 1;
        }
        self.cycle = cycle;
        self.stats.cycles += 1;
        self.sensors = empty_sensors(cycle, self.config.muscle_count, self.config.has_elbow);
        self.frames_seen = 0;
        self.commands = [None; MAX_MUSCLES];
        self.commands_in = 0;
        self.tx.sync(cycle as u32)
    }

    /// The SYNC of the current cycle again, for a new attempt at its sensors (after they did
    /// not come): what arrived of them is forgotten, the drivers sample anew.
    pub fn repeat_sync(&mut self) -> Frame {
        self.sensors = empty_sensors(self.cycle, self.config.muscle_count, self.config.has_elbow);
        self.frames_seen = 0;
        self.rx.take_cycle_again();
        self.tx.sync(self.cycle as u32)
    }

    /// A frame from the bus. Sensor frames of the current cycle fill the sensors; anything else
    /// is rejected and counted.
    pub fn on_bus_frame(&mut self, frame: &Frame) {
        let Ok(Message::Sensors {
            frame: k,
            count,
            muscles,
            elbow,
            ..
        }) = self.rx.accept(frame, Some(self.cycle as u32))
        else {
            return;
        };
        let k = usize::from(k);
        if k >= self.frames_expected || self.frames_seen & (1 << k) != 0 {
            return;
        }
        self.frames_seen |= 1 << k;
        let step = self.config.encoder_step_rad;
        for (j, s) in muscles.iter().enumerate().take(usize::from(count)) {
            let i = k * MUSCLES_PER_SENSOR_FRAME + j;
            if i < self.config.muscle_count {
                self.sensors.muscles[i] = MuscleSensor {
                    spindle_rad: f64::from(s.position_counts) * step,
                    spindle_velocity_rad_s: f64::from(s.velocity) * VELOCITY_LSB_RAD_S,
                    force_n: f64::from(s.force) * FORCE_LSB_N,
                    status: s.status,
                    valid: s.status & can_codec::STATUS_FORCE_INVALID == 0,
                };
            }
        }
        if let Some(e) = elbow {
            self.sensors.elbow_rad = f64::from(e) * ELBOW_LSB_RAD;
        }
    }

    /// Whether every sensor frame of the cycle is in.
    #[must_use]
    pub fn sensors_complete(&self) -> bool {
        u32::from(self.frames_seen).count_ones() as usize == self.frames_expected
    }

    /// The sensors of the cycle (muscles whose frame did not arrive are marked invalid).
    #[must_use]
    pub fn sensors(&self) -> &MuscleSensors {
        &self.sensors
    }

    /// A muscle node's command. Commands for another cycle, for a muscle that does not exist,
    /// or with a non-finite voltage are rejected and counted.
    pub fn on_command(&mut self, cmd: &MuscleCommand) {
        let i = usize::from(cmd.muscle);
        if cmd.cycle != self.cycle || i >= self.config.muscle_count || !cmd.voltage_v.is_finite() {
            self.stats.rejected_commands += 1;
            return;
        }
        if self.commands[i].is_none() {
            self.commands_in += 1;
        }
        self.commands[i] = Some(cmd.voltage_v);
    }

    /// Whether every muscle's command for the cycle is in.
    #[must_use]
    pub fn commands_complete(&self) -> bool {
        self.commands_in >= self.config.muscle_count
    }

    /// How many muscles' commands for the cycle are not in yet.
    #[must_use]
    pub fn commands_missing(&self) -> usize {
        self.config.muscle_count.saturating_sub(self.commands_in)
    }

    /// The gateway ran `cycles` cycles late (stopped, starved): a held command ages with the
    /// time, not only with the cycles run, so one last valid longer ago than the hold is held
    /// no longer (a dead node's last command is not repeated after the gateway's own stall).
    pub fn missed_cycles(&mut self, cycles: u64) {
        let late = u32::try_from(cycles).unwrap_or(u32::MAX);
        for streak in &mut self.missing_streak[..self.config.muscle_count] {
            *streak = streak.saturating_add(late);
        }
    }

    /// How many cycles a missing command's last valid voltage is repeated.
    #[must_use]
    pub fn hold_cycles(&self) -> u32 {
        self.config.hold_cycles
    }

    /// The frame of a cycle whose time is over (finished `late_cycles` after its commands were
    /// due, beyond the hold): its commands and holds were made before what happened meanwhile,
    /// so it commands no muscle (each driver holds or cuts as its watchdog says), and the holds
    /// age with the time lost.
    pub fn stale_frame(&mut self, late_cycles: u64) -> Frame {
        let m = self.config.muscle_count;
        self.stats.missing_commands += self.commands_missing() as u64;
        self.missed_cycles(late_cycles);
        self.tx
            .command(self.cycle as u32, &[None; MAX_MUSCLES][..m])
            .expect("at most MAX_MUSCLES")
    }

    /// The command frame of the cycle, with the rule for missing commands applied.
    pub fn command_frame(&mut self) -> Frame {
        let m = self.config.muscle_count;
        let mut out = [None; MAX_MUSCLES];
        for i in 0..m {
            out[i] = if let Some(v) = self.commands[i] {
                self.last_valid[i] = v;
                self.missing_streak[i] = 0;
                Some(v)
            } else {
                self.stats.missing_commands += 1;
                self.missing_streak[i] = self.missing_streak[i].saturating_add(1);
                (self.missing_streak[i] <= self.config.hold_cycles).then_some(self.last_valid[i])
            };
        }
        self.tx
            .command(self.cycle as u32, &out[..m])
            .expect("at most MAX_MUSCLES")
    }
}

/// Sensors with nothing received yet: every muscle invalid, the elbow NaN (unknown) until its
/// frame arrives.
fn empty_sensors(cycle: u64, m: usize, has_elbow: bool) -> MuscleSensors {
    let elbow_rad = if has_elbow { f64::NAN } else { 0.0 };
    MuscleSensors {
        cycle,
        muscle_count: m as u8,
        has_elbow,
        elbow_rad,
        muscles: [MuscleSensor::default(); MAX_MUSCLES],
    }
}

#[cfg(test)]
#[path = "codec_tests.rs"]
mod tests;
