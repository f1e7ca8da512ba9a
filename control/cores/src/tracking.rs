//! The tracking monitor: while the system runs, an estimated joint error beyond the robot's
//! safety bound (`gains.safety.max_joint_error_rad`) for [`BEYOND_STEPS`] high-level steps in
//! a row is an alarm (the supervisor's safe stop).
//!
//! A run that (re)starts away from its reference (a restarted controller, a resume: the
//! controller rejoins the trajectory from the sagged arm, but its estimate may lag) is judged
//! once the error has stayed within the bound for [`ARM_STEPS`] steps since, so that the
//! monitor never stops the resume that brings the arm back. (A run that never settles within the bound is not judged by it: the muscle
//! nodes' and the observer's alarms, and the operator, remain.) In a safe stop or fault the
//! alarm has done its work and is cleared.

use shared_types::SafetyState;

/// High-level steps in a row beyond the bound that raise the alarm (50 ms at 200 Hz).
pub const BEYOND_STEPS: u32 = 10;

/// High-level steps in a row within the bound after a (re)start before the monitor judges:
/// the arm has caught up (0.5 s at 200 Hz).
pub const ARM_STEPS: u32 = 100;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingMonitor {
    bound_rad: f64,
    running: bool,
    /// The error has stayed within the bound for [`ARM_STEPS`] since the run (re)started.
    armed: bool,
    within: u32,
    beyond: u32,
    alarm: bool,
}

impl TrackingMonitor {
    /// A monitor of `bound_rad`; `running`: whether the system runs before any status says
    /// (a controller with no supervisor).
    #[must_use]
    pub fn new(bound_rad: f64, running: bool) -> Self {
        Self {
            bound_rad,
            running,
            armed: false,
            within: 0,
            beyond: 0,
            alarm: false,
        }
    }

    /// The supervisor's safety state.
    pub fn on_safety(&mut self, state: SafetyState) {
        let running = state == SafetyState::Running;
        if running && !self.running {
            self.armed = false;
            self.within = 0;
            self.beyond = 0;
        }
        if !running {
            self.alarm = false;
        }
        self.running = running;
    }

    /// The estimated joint error of a high-level step.
    pub fn on_error(&mut self, error_rad: f64) {
        if !self.running {
            return;
        }
        if error_rad.is_finite() && error_rad <= self.bound_rad {
            self.within = self.within.saturating_add(1);
            self.armed |= self.within >= ARM_STEPS;
            self.beyond = 0;
            return;
        }
        self.within = 0;
        if !self.armed {
            return;
        }
        self.beyond = self.beyond.saturating_add(1);
        if self.beyond >= BEYOND_STEPS {
            self.alarm = true;
        }
    }

    /// Whether the alarm stands.
    #[must_use]
    pub fn alarm(&self) -> bool {
        self.alarm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn armed(bound_rad: f64) -> TrackingMonitor {
        let mut m = TrackingMonitor::new(bound_rad, true);
        for _ in 0..ARM_STEPS {
            m.on_error(0.1);
        }
        m
    }

    #[test]
    fn an_error_beyond_the_bound_for_ten_steps_while_running_is_an_alarm() {
        let mut m = armed(0.8);
        for _ in 0..9 {
            m.on_error(0.9);
        }
        assert!(!m.alarm(), "nine steps are ridden through");
        m.on_error(0.1);
        for _ in 0..9 {
            m.on_error(0.9);
        }
        assert!(!m.alarm(), "the count starts again within the bound");
        m.on_error(f64::NAN);
        assert!(m.alarm(), "not finite is beyond");
        // the safe stop it brings clears it; nothing is judged while stopped
        m.on_safety(SafetyState::SafeStop);
        assert!(!m.alarm());
        for _ in 0..100 {
            m.on_error(2.0);
        }
        assert!(!m.alarm());
    }

    #[test]
    fn after_a_resume_a_sagged_arm_may_swing_through_the_bound_while_it_catches_up() {
        let mut m = armed(0.8);
        m.on_safety(SafetyState::SafeStop);
        m.on_safety(SafetyState::Running);
        for i in 0..1_000 {
            // beyond, and now and then within for less than the arming steps
            m.on_error(if i % 50 < 40 { 1.2 } else { 0.5 });
        }
        assert!(!m.alarm(), "catching up from the sag");
        for _ in 0..ARM_STEPS {
            m.on_error(0.5);
        }
        for _ in 0..BEYOND_STEPS {
            m.on_error(1.0);
        }
        assert!(m.alarm(), "judged once it has settled within the bound");
    }
}
