//! The values that cross processes as one-byte codes, as enums with checked decoding.
//!
//! A message keeps the code (`u8`: a byte in shared memory is whatever its writer put there,
//! and an enum with an invalid value would be undefined behaviour); its accessors decode it
//! into the enum and say so when the byte is none of its values ([`UnknownCode`]). Each list
//! is written once, here: its values, codes and names.

use core::fmt;

/// A code that is none of its enum's values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} code {code}")]
pub struct UnknownCode {
    pub what: &'static str,
    pub code: u8,
}

/// A name that is none of its enum's values.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{name}` (one of {known})")]
pub struct UnknownName {
    pub what: &'static str,
    pub name: String,
    pub known: String,
}

macro_rules! code_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident ($what:literal) {
            $($(#[$vmeta:meta])* $variant:ident = $code:literal, $text:literal;)*
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum $name {
            $($(#[$vmeta])* $variant,)*
        }

        impl $name {
            /// Every value, in code order.
            pub const ALL: &'static [Self] = &[$(Self::$variant),*];

            /// The byte that stands for it in a message.
            #[must_use]
            pub const fn code(self) -> u8 {
                match self {
                    $(Self::$variant => $code,)*
                }
            }

            /// Its name (as the command lines and logs spell it).
            #[must_use]
            pub const fn name(self) -> &'static str {
                match self {
                    $(Self::$variant => $text,)*
                }
            }

            /// The value of a name.
            ///
            /// # Errors
            /// A name that is none of the values', with the known ones.
            pub fn from_name(name: &str) -> Result<Self, UnknownName> {
                Self::ALL
                    .iter()
                    .copied()
                    .find(|v| v.name() == name)
                    .ok_or_else(|| UnknownName {
                        what: $what,
                        name: name.to_owned(),
                        known: Self::ALL
                            .iter()
                            .map(|v| v.name())
                            .collect::<Vec<_>>()
                            .join(", "),
                    })
            }
        }

        impl TryFrom<u8> for $name {
            type Error = UnknownCode;

            fn try_from(code: u8) -> Result<Self, UnknownCode> {
                match code {
                    $($code => Ok(Self::$variant),)*
                    _ => Err(UnknownCode { what: $what, code }),
                }
            }
        }

        impl From<$name> for u8 {
            fn from(v: $name) -> u8 {
                v.code()
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }

        impl core::str::FromStr for $name {
            type Err = UnknownName;

            fn from_str(s: &str) -> Result<Self, UnknownName> {
                Self::from_name(s)
            }
        }
    };
}

code_enum! {
    /// How a log line weighs.
    pub enum LogLevel ("log level") {
        Info = 0, "info";
        Warn = 1, "warn";
        Error = 2, "error";
    }
}

code_enum! {
    /// What an event of the supervisor's is: the dashboard weighs it and the fault suite
    /// judges it by this, never by its words.
    pub enum EventKind ("supervisor event") {
        /// The safety state changed (or was set at the start): the event's state is the new
        /// one, its particulars the reason.
        State = 0, "state";
        /// A process came up again after it died.
        Restarted = 1, "restarted";
        /// A process died, and is restarted.
        Died = 2, "died";
        /// A process stopped beating, or one restarted did not come up in time.
        Stalled = 3, "stalled";
        /// A message for a process from another than the one started as it: ignored.
        Impostor = 4, "impostor";
        /// Another process publishes on the supervisor's status service.
        ForeignPublisher = 5, "foreign-publisher";
        /// An operator's request, taken.
        RequestAccepted = 6, "request-accepted";
        /// An operator's request, refused.
        RequestRefused = 7, "request-refused";
        /// A request or a signal from a process of the system: refused (only an operator
        /// commands it).
        FromProcess = 8, "from-process";
        /// A safe stop asked for by signal.
        SafeStopSignal = 9, "safe-stop-signal";
        /// The supervisor's own status was silent beyond what its processes wait.
        Silent = 10, "silent";
    }
}

code_enum! {
    /// The system's safety state, as the supervisor's state machine holds it.
    pub enum SafetyState ("safety state") {
        /// Processes starting.
        Init = 0, "init";
        /// Every process up, the trajectory not started.
        Ready = 1, "ready";
        /// The trajectory runs.
        Running = 2, "running";
        /// The arm brought to its passive state; waiting for resume.
        SafeStop = 3, "safe-stop";
        /// A fault the supervisor cannot recover from; everything stopped.
        Fault = 4, "fault";
        /// The run ended (completed or stopped).
        Done = 5, "done";
    }
}

impl SafetyState {
    /// Whether the muscles are held passive in it (safe stop, fault).
    #[must_use]
    pub const fn is_passive(self) -> bool {
        matches!(self, Self::SafeStop | Self::Fault)
    }
}

code_enum! {
    /// A process as the supervisor sees it.
    pub enum ProcessState ("process state") {
        Starting = 0, "starting";
        Alive = 1, "alive";
        /// No heartbeat for longer than its bound.
        Stalled = 2, "stalled";
        Dead = 3, "dead";
        Restarting = 4, "restarting";
        /// Exited on its own after completing (the gateway after its cycles).
        Finished = 5, "finished";
    }
}

code_enum! {
    /// Why a process asks for a safe stop (the `alarm` of its heartbeat).
    pub enum Alarm ("alarm") {
        None = 0, "none";
        /// A muscle node's references are older than its bound (the high level is missing).
        StaleReferences = 1, "references stale";
        /// Inputs rejected beyond the process's bound (a broken sensor or a sender gone wrong).
        InvalidInputs = 2, "inputs invalid";
        /// The observer has had no valid motion capture for longer than its bound.
        StaleEstimate = 3, "motion capture lost";
        /// The supervisor's status stopped: it is dead or stopped.
        SupervisorLost = 4, "supervisor lost";
        /// The process slept through cycles it should have run (it was stopped or starved):
        /// what it held from before is no basis to go on from.
        Stalled = 5, "stalled";
        /// The estimated joint error beyond the robot's safety bound while running.
        TrackingError = 6, "joint error beyond the safety bound";
        /// The gateway: cycles whose sensor frames were not all there, beyond the bound of
        /// their window (a degraded bus).
        SensorFramesMissing = 7, "sensor frames missing";
        /// The gateway: cycles with a muscle's command missing at the deadline, beyond the
        /// bound of their window (a node that runs but misses its deadlines).
        CommandsMissing = 8, "muscle commands missing";
        /// The gateway: frames on the bus whose MAC does not hold (made without the run's
        /// key: a sender on the bus that is neither the gateway nor the drivers), two within
        /// a window of cycles.
        ForgedFrames = 9, "frames forged on the bus";
    }
}

code_enum! {
    /// A command to the supervisor.
    pub enum Command ("command") {
        Start = 0, "start";
        Stop = 1, "stop";
        SafeStop = 2, "safe-stop";
        Resume = 3, "resume";
        SwitchController = 4, "switch";
    }
}

code_enum! {
    /// A remote host's link to the robot (`LinkStatus::state`).
    pub enum LinkState ("link state") {
        /// The robot's tunnel has not been heard yet.
        Waiting = 0, "waiting";
        Up = 1, "up";
        /// The robot's tunnel was heard, and has been silent beyond the bound since.
        Lost = 2, "lost";
    }
}

code_enum! {
    /// Faults the simulated robot's physical world can be told to have (the wire, the
    /// sensors, the cameras): `FaultRequest::kind`.
    pub enum FaultKind ("fault") {
        /// Ends every injected fault.
        Clear = 0, "clear";
        /// Flip `param` random bits (1 when not given, at most 32) of a frame on the bus, at
        /// `rate` per frame, both directions.
        BusFlip = 1, "bus-flip";
        /// Lose frames at `rate`.
        BusDrop = 2, "bus-drop";
        /// Deliver frames `param` ms late, at `rate`.
        BusDelay = 3, "bus-delay";
        /// Deliver frames twice, at `rate`.
        BusDuplicate = 4, "bus-duplicate";
        /// Deliver, besides each frame at `rate`, one seen up to 50 frames earlier.
        BusReplay = 5, "bus-replay";
        /// Muscle `muscle`'s force sensor reads NaN (sent as the codec's "invalid" value).
        SensorNan = 6, "sensor-nan";
        /// Muscle `muscle`'s sensors stay at what they read when the fault began.
        SensorStuck = 7, "sensor-stuck";
        /// Muscle `muscle`'s force sensor reads `param` N.
        SensorRange = 8, "sensor-range";
        /// No motion-capture frames.
        MocapDropout = 9, "mocap-dropout";
        /// Deliver, besides each frame at `rate`, a well-formed copy of it (a valid CRC) whose
        /// alive counter is moved beyond the receivers' delta: an insertion only the sequence
        /// check can tell from the sender's own.
        BusInsert = 10, "bus-insert";
    }
}

impl FaultKind {
    /// Whether it is a fault of the wire (both directions).
    #[must_use]
    pub const fn is_bus(self) -> bool {
        matches!(
            self,
            Self::BusFlip
                | Self::BusDrop
                | Self::BusDelay
                | Self::BusDuplicate
                | Self::BusReplay
                | Self::BusInsert
        )
    }

    /// Whether it is a fault of one muscle's sensors.
    #[must_use]
    pub const fn is_sensor(self) -> bool {
        matches!(
            self,
            Self::SensorNan | Self::SensorStuck | Self::SensorRange
        )
    }
}

code_enum! {
    /// The controllers of the paper's comparison (the one list of them).
    pub enum ControllerKind ("controller") {
        /// Computed force control (eq. 9, 10) over a state-space force controller.
        Cfc = 0, "cfc";
        /// Dynamic surface control (eq. 11, 12, 20, 21).
        Dsc = 1, "dsc";
        /// DSC with adaptive joint-friction compensation.
        AdJf = 2, "ad-jf";
        /// DSC with adaptive muscle-friction compensation.
        AdMf = 3, "ad-mf";
        /// DSC with both.
        AdJfmf = 4, "ad-jfmf";
    }
}

impl ControllerKind {
    /// Whether it has adaptive networks (and weights to carry over).
    #[must_use]
    pub const fn is_adaptive(self) -> bool {
        matches!(self, Self::AdJf | Self::AdMf | Self::AdJfmf)
    }

    /// Whether it compensates joint friction adaptively.
    #[must_use]
    pub const fn joint_friction(self) -> bool {
        matches!(self, Self::AdJf | Self::AdJfmf)
    }

    /// Whether it compensates muscle friction adaptively.
    #[must_use]
    pub const fn muscle_friction(self) -> bool {
        matches!(self, Self::AdMf | Self::AdJfmf)
    }
}

impl serde::Serialize for ControllerKind {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for ControllerKind {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::from_name(&s).map_err(serde::de::Error::custom)
    }
}

code_enum! {
    /// How the force distribution of a high-level step ended.
    pub enum QpOutcome ("QP outcome") {
        Solved = 0, "solved";
        /// The torque is beyond what the force bounds allow: the nearest forces were sent.
        Unreachable = 1, "unreachable";
        /// The solver failed: the fallback forces were sent.
        Failed = 2, "failed";
    }
}

code_enum! {
    /// Where the reference is on its trajectory.
    pub enum Phase ("phase") {
        Moving = 0, "moving";
        Holding = 1, "holding";
        Done = 2, "done";
    }
}

code_enum! {
    /// What a process's shell did to its core (a [`crate::JournalEntry`]).
    pub enum JournalKind ("journal kind") {
        /// Handed it a message (topic and key).
        Message = 0, "message";
        /// Its timer.
        Timeout = 1, "timeout";
        /// Told it the supervisor is gone.
        SupervisorGone = 2, "supervisor gone";
        /// Asked it for its next output.
        Poll = 3, "poll";
        /// Handed it a frame from the CAN bus (key: the frame's `can_codec::Frame::key`).
        Frame = 4, "frame";
        /// Told it the bus could not be read.
        ReceiveError = 5, "receive error";
        /// Told it the frame it gave last could not be sent (key: that frame's key).
        SendError = 6, "send error";
        /// Asked it to end (SIGTERM, SIGINT).
        Terminate = 7, "terminate";
        /// Told it one of its bus transport's counts changed (topic: which,
        /// `cores::TransportCount`; key: its value).
        Transport = 8, "transport count";
        /// Told it its host's event (topic: the event's kind, `cores::HostEvent::code`; key
        /// and sender: what fits of it, `cores::journal::Journal::host`).
        Host = 9, "host event";
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_code_round_trips_and_unknown_codes_and_names_are_errors() {
        for s in SafetyState::ALL {
            assert_eq!(SafetyState::try_from(s.code()), Ok(*s));
            assert_eq!(SafetyState::from_name(s.name()), Ok(*s));
        }
        for a in Alarm::ALL {
            assert_eq!(Alarm::try_from(a.code()), Ok(*a));
        }
        for f in FaultKind::ALL {
            assert_eq!(FaultKind::try_from(f.code()), Ok(*f));
        }
        assert_eq!(
            SafetyState::try_from(6),
            Err(UnknownCode {
                what: "safety state",
                code: 6
            })
        );
        let e = ControllerKind::from_name("pid").unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown controller `pid` (one of cfc, dsc, ad-jf, ad-mf, ad-jfmf)"
        );
        assert_eq!(ControllerKind::AdJfmf.to_string(), "ad-jfmf");
    }

    #[test]
    fn codes_are_dense_from_zero() {
        // a list's codes are its positions: ALL[code] is the value
        for (i, k) in ControllerKind::ALL.iter().enumerate() {
            assert_eq!(usize::from(k.code()), i);
        }
        for (i, k) in Command::ALL.iter().enumerate() {
            assert_eq!(usize::from(k.code()), i);
        }
        for (i, k) in LinkState::ALL.iter().enumerate() {
            assert_eq!(usize::from(k.code()), i);
        }
        for (i, k) in LogLevel::ALL.iter().enumerate() {
            assert_eq!(usize::from(k.code()), i);
        }
    }
}
