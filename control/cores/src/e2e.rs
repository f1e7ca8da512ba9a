//! End-to-end supervision of an input stream over a window, as the state machine of the
//! AUTOSAR E2E profiles does it.
//!
//! Each cycle a receiver records what it got: a valid sample, none (lost), or one it rejected
//! (invalid). [`E2eWindow`] keeps the last `window_cycles` of them and says what the stream
//! is:
//!
//! ```text
//!  NoData --first reception--> Init --window full, errors <= max_errors--> Valid
//!                               |                                           |
//!                               +--errors > max_errors--> Invalid <---------+ errors > max_errors
//!                                                            |
//!            Valid <--window full, errors <= recover_max_errors
//! ```
//!
//! `errors` are the lost and invalid receptions in the window. Unlike a streak of rejections
//! in a row, which one good sample resets, a stream that loses every other sample is invalid
//! here; and one that was invalid is valid again only once nearly the whole window is good.
//! The thresholds are the deployment's (`[supervision]` in the deployment file).

use core::fmt;
use core::str::FromStr;

use serde::Deserialize;

/// The largest window (cycles) a stream may be judged over.
pub const MAX_WINDOW_CYCLES: u32 = 1024;

/// The thresholds of one stream's supervision.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct E2eConfig {
    /// The receptions judged together (1 to [`MAX_WINDOW_CYCLES`]).
    pub window_cycles: u32,
    /// More lost or invalid receptions than this in the window make the stream invalid.
    pub max_errors: u32,
    /// An invalid stream is valid again once the full window holds at most this many.
    pub recover_max_errors: u32,
}

/// Why thresholds cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum E2eConfigError {
    #[error("window_cycles {0}: 1 to {MAX_WINDOW_CYCLES}")]
    Window(u32),
    #[error(
        "max_errors {max} of a window of {window}: below the window (else nothing is ever invalid)"
    )]
    MaxErrors { max: u32, window: u32 },
    #[error(
        "recover_max_errors {recover} above max_errors {max}: a stream would be valid again while still invalid"
    )]
    Recover { recover: u32, max: u32 },
    #[error(
        "`{0}`: give window_cycles=N,max_errors=N,recover_max_errors=N (e.g. window_cycles=100,max_errors=10,recover_max_errors=2)"
    )]
    Syntax(String),
}

impl E2eConfig {
    /// A muscle's sensor samples (each node) and the bus's sensor cycles (the gateway): 100
    /// cycles, invalid beyond 10 errors, valid again at 2 or fewer. At 1 % frame loss a cycle
    /// loses one of the two sensor frames 2-3 % of the time: ridden through; at 50 % the
    /// stream is invalid within some 20 cycles.
    pub const SENSORS: Self = Self {
        window_cycles: 100,
        max_errors: 10,
        recover_max_errors: 2,
    };

    /// The muscle nodes' commands at the gateway (a cycle with any command missing is an
    /// error): 1000 cycles, invalid beyond 600, valid again at 100 or fewer. A node restarted
    /// within its budget (tens to a few hundred milliseconds of missing commands) is the
    /// supervisor's to handle; a node that runs but misses its deadlines most of a second is
    /// a degraded one.
    pub const COMMANDS: Self = Self {
        window_cycles: 1000,
        max_errors: 600,
        recover_max_errors: 100,
    };

    /// Whether the thresholds can be used.
    pub fn check(&self) -> Result<(), E2eConfigError> {
        if !(1..=MAX_WINDOW_CYCLES).contains(&self.window_cycles) {
            return Err(E2eConfigError::Window(self.window_cycles));
        }
        if self.max_errors >= self.window_cycles {
            return Err(E2eConfigError::MaxErrors {
                max: self.max_errors,
                window: self.window_cycles,
            });
        }
        if self.recover_max_errors > self.max_errors {
            return Err(E2eConfigError::Recover {
                recover: self.recover_max_errors,
                max: self.max_errors,
            });
        }
        Ok(())
    }
}

/// The command-line spelling: `window_cycles=100,max_errors=10,recover_max_errors=2`.
impl fmt::Display for E2eConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "window_cycles={},max_errors={},recover_max_errors={}",
            self.window_cycles, self.max_errors, self.recover_max_errors
        )
    }
}

impl FromStr for E2eConfig {
    type Err = E2eConfigError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let syntax = || E2eConfigError::Syntax(s.to_owned());
        let (mut window, mut max, mut recover) = (None, None, None);
        for part in s.split(',') {
            let (key, value) = part.split_once('=').ok_or_else(syntax)?;
            let value: u32 = value.trim().parse().map_err(|_| syntax())?;
            let slot = match key.trim() {
                "window_cycles" => &mut window,
                "max_errors" => &mut max,
                "recover_max_errors" => &mut recover,
                _ => return Err(syntax()),
            };
            if slot.replace(value).is_some() {
                return Err(syntax());
            }
        }
        let (Some(window_cycles), Some(max_errors), Some(recover_max_errors)) =
            (window, max, recover)
        else {
            return Err(syntax());
        };
        let c = Self {
            window_cycles,
            max_errors,
            recover_max_errors,
        };
        c.check()?;
        Ok(c)
    }
}

/// What a receiver got in a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reception {
    Valid,
    /// Nothing arrived.
    Lost,
    /// It arrived and was rejected.
    Invalid,
}

/// What the stream is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum E2eState {
    /// Nothing received yet.
    NoData,
    /// Fewer receptions than the window, errors within the bound.
    Init,
    Valid,
    Invalid,
}

/// One stream's window and state. Allocation-free: the window is a fixed ring.
#[derive(Clone)]
pub struct E2eWindow {
    config: E2eConfig,
    /// 0 valid, 1 lost, 2 invalid; the last `len` receptions end before `head`.
    ring: [u8; MAX_WINDOW_CYCLES as usize],
    head: usize,
    len: u32,
    lost: u32,
    invalid: u32,
    state: E2eState,
}

impl fmt::Debug for E2eWindow {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("E2eWindow")
            .field("config", &self.config)
            .field("state", &self.state)
            .field("len", &self.len)
            .field("lost", &self.lost)
            .field("invalid", &self.invalid)
            .finish_non_exhaustive()
    }
}

impl E2eWindow {
    /// A stream judged by `config` (checked: one that fails [`E2eConfig::check`] is clamped
    /// into range).
    #[must_use]
    pub fn new(config: E2eConfig) -> Self {
        let window_cycles = config.window_cycles.clamp(1, MAX_WINDOW_CYCLES);
        let max_errors = config.max_errors.min(window_cycles - 1);
        let config = E2eConfig {
            window_cycles,
            max_errors,
            recover_max_errors: config.recover_max_errors.min(max_errors),
        };
        Self {
            config,
            ring: [0; MAX_WINDOW_CYCLES as usize],
            head: 0,
            len: 0,
            lost: 0,
            invalid: 0,
            state: E2eState::NoData,
        }
    }

    #[must_use]
    pub fn config(&self) -> &E2eConfig {
        &self.config
    }

    /// One cycle's reception; the state after it.
    pub fn record(&mut self, r: Reception) -> E2eState {
        self.push(r);
        self.judge()
    }

    /// `n` cycles of the same reception (e.g. the samples a jump of the cycle counter lost);
    /// at most a window's worth is recorded.
    pub fn record_many(&mut self, r: Reception, n: u64) -> E2eState {
        let n = n.min(u64::from(self.config.window_cycles));
        for _ in 0..n {
            self.push(r);
            self.judge();
        }
        self.state
    }

    /// Starts over: nothing received (a receiver that slept through a stall, or restarted).
    pub fn reset(&mut self) {
        *self = Self::new(self.config);
    }

    #[must_use]
    pub fn state(&self) -> E2eState {
        self.state
    }

    /// Lost and invalid receptions in the window.
    #[must_use]
    pub fn errors(&self) -> u32 {
        self.lost + self.invalid
    }

    /// (lost, invalid) in the window.
    #[must_use]
    pub fn counts(&self) -> (u32, u32) {
        (self.lost, self.invalid)
    }

    fn push(&mut self, r: Reception) {
        let w = self.config.window_cycles as usize;
        let code = match r {
            Reception::Valid => 0,
            Reception::Lost => 1,
            Reception::Invalid => 2,
        };
        if self.len as usize == w {
            // the oldest leaves the window
            let oldest = (self.head + MAX_WINDOW_CYCLES as usize - w) % MAX_WINDOW_CYCLES as usize;
            match self.ring[oldest] {
                1 => self.lost -= 1,
                2 => self.invalid -= 1,
                _ => {}
            }
        } else {
            self.len += 1;
        }
        self.ring[self.head] = code;
        self.head = (self.head + 1) % MAX_WINDOW_CYCLES as usize;
        match code {
            1 => self.lost += 1,
            2 => self.invalid += 1,
            _ => {}
        }
    }

    fn judge(&mut self) -> E2eState {
        let c = &self.config;
        let errors = self.errors();
        let full = self.len == c.window_cycles;
        self.state = match self.state {
            _ if errors > c.max_errors => E2eState::Invalid,
            E2eState::NoData | E2eState::Init if full => E2eState::Valid,
            E2eState::NoData | E2eState::Init => E2eState::Init,
            E2eState::Valid => E2eState::Valid,
            E2eState::Invalid if full && errors <= c.recover_max_errors => E2eState::Valid,
            E2eState::Invalid => E2eState::Invalid,
        };
        self.state
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const C: E2eConfig = E2eConfig {
        window_cycles: 10,
        max_errors: 2,
        recover_max_errors: 0,
    };

    #[test]
    fn a_stream_starts_without_data_is_valid_once_the_window_is_full() {
        let mut w = E2eWindow::new(C);
        assert_eq!(w.state(), E2eState::NoData);
        for _ in 0..9 {
            assert_eq!(w.record(Reception::Valid), E2eState::Init);
        }
        assert_eq!(w.record(Reception::Valid), E2eState::Valid);
    }

    #[test]
    fn every_other_sample_lost_is_invalid_though_no_two_are_in_a_row() {
        let mut w = E2eWindow::new(E2eConfig::SENSORS);
        let mut invalid_at = None;
        for k in 0..200 {
            let r = if k % 2 == 0 {
                Reception::Valid
            } else {
                Reception::Invalid
            };
            if w.record(r) == E2eState::Invalid && invalid_at.is_none() {
                invalid_at = Some(k);
            }
        }
        assert_eq!(invalid_at, Some(21), "the 11th error of the window");
        assert_eq!(w.state(), E2eState::Invalid);
    }

    #[test]
    fn errors_within_the_bound_are_ridden_through_and_old_ones_leave_the_window() {
        let mut w = E2eWindow::new(C);
        w.record_many(Reception::Valid, 10);
        w.record(Reception::Lost);
        w.record(Reception::Invalid);
        assert_eq!(w.state(), E2eState::Valid);
        assert_eq!(w.counts(), (1, 1));
        w.record_many(Reception::Valid, 8);
        assert_eq!(w.errors(), 2);
        w.record(Reception::Valid);
        assert_eq!(w.counts(), (0, 1), "the lost one left the window");
        // a third error within a window: invalid
        w.record(Reception::Lost);
        w.record(Reception::Lost);
        assert_eq!(w.state(), E2eState::Valid);
        w.record(Reception::Lost);
        assert_eq!(w.state(), E2eState::Invalid);
    }

    #[test]
    fn an_invalid_stream_is_valid_again_only_once_the_window_is_clean() {
        let mut w = E2eWindow::new(C);
        w.record_many(Reception::Invalid, 5);
        assert_eq!(w.state(), E2eState::Invalid);
        // one good sample does not clear it, nor a window with one error left
        w.record(Reception::Valid);
        assert_eq!(w.state(), E2eState::Invalid);
        w.record_many(Reception::Valid, 8);
        assert_eq!(w.errors(), 1);
        assert_eq!(w.state(), E2eState::Invalid);
        w.record(Reception::Valid);
        assert_eq!(w.state(), E2eState::Valid);
        w.reset();
        assert_eq!(w.state(), E2eState::NoData);
        assert_eq!(w.errors(), 0);
    }

    #[test]
    fn a_jump_records_at_most_a_window() {
        let mut w = E2eWindow::new(C);
        assert_eq!(w.record_many(Reception::Lost, 1 << 40), E2eState::Invalid);
        assert_eq!(w.counts(), (10, 0));
    }

    #[test]
    fn thresholds_are_parsed_and_checked_with_the_reason() {
        let c: E2eConfig = "window_cycles=100,max_errors=10,recover_max_errors=2"
            .parse()
            .unwrap();
        assert_eq!(c, E2eConfig::SENSORS);
        assert_eq!(c.to_string().parse::<E2eConfig>().unwrap(), c);
        assert!(E2eConfig::COMMANDS.check().is_ok());
        let e = |s: &str| s.parse::<E2eConfig>().unwrap_err().to_string();
        assert!(e("window_cycles=0,max_errors=0,recover_max_errors=0").contains("1 to 1024"));
        assert!(
            e("window_cycles=10,max_errors=10,recover_max_errors=0").contains("below the window")
        );
        assert!(e("window_cycles=10,max_errors=2,recover_max_errors=3").contains("still invalid"));
        assert!(e("window_cycles=10").contains("give window_cycles=N"));
        assert!(e("window_cycles=10,max_errors=x,recover_max_errors=1").contains("give"));
        assert!(e("window=10,max_errors=1,recover_max_errors=1").contains("give"));
    }
}
