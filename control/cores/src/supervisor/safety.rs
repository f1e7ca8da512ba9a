//! The system's safety state machine: a pure core, events in, transitions (each with its
//! reason) out.
//!
//! ```text
//!  Init --all processes up--> (Ready --start request-->) Running --run completed / stop--> Done
//!                              |   ^
//!   alarm of a process,        |   | resume (every process alive, no alarm)
//!   safe-stop request          v   |
//!                             SafeStop --stop / run completed--> Done
//!  any --a process that cannot be restarted died, restart budget spent,
//!        no heartbeat at start--> Fault
//! ```
//!
//! In SafeStop and Fault every muscle node holds its muscle at its pretension (the passive
//! state); in Fault the supervisor then stops the system. A controller switch is taken in
//! SafeStop only: the arm is passive while the high level is replaced, and a resume starts the
//! new law from where the arm is.

use shared_types::SafetyState;

/// What happened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    AllUp {
        processes: usize,
        after_ms: u64,
    },
    /// A process's heartbeat carries an alarm.
    Alarm {
        process: String,
        what: &'static str,
    },
    /// The supervisor itself was silent (stopped, starved) for `ms`, beyond the time its
    /// processes wait for its status: they have taken it for gone.
    Silent {
        ms: u64,
    },
    SafeStopRequest,
    StartRequest,
    /// A resume request; `blocked` names why it cannot be taken (a process down, an alarm).
    ResumeRequest {
        blocked: Option<String>,
    },
    StopRequest,
    Completed {
        cycles: u64,
    },
    Failed(String),
}

/// A change of state.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Transition {
    pub from: SafetyState,
    pub to: SafetyState,
    pub reason: String,
}

/// A request that was not taken, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal(pub String);

#[derive(Debug, Clone)]
pub struct SafetyMachine {
    state: SafetyState,
    reason: String,
    /// Ready waits for a start request; without, Init goes on to Running.
    start_on_request: bool,
}

impl Default for SafetyMachine {
    fn default() -> Self {
        Self::new(false)
    }
}

impl SafetyMachine {
    #[must_use]
    pub fn new(start_on_request: bool) -> Self {
        Self {
            state: SafetyState::Init,
            reason: "starting the processes".into(),
            start_on_request,
        }
    }

    #[must_use]
    pub fn state(&self) -> SafetyState {
        self.state
    }

    #[must_use]
    pub fn reason(&self) -> &str {
        &self.reason
    }

    /// Whether the system has ended (Done or Fault: the supervisor stops it).
    #[must_use]
    pub fn ended(&self) -> bool {
        matches!(self.state, SafetyState::Done | SafetyState::Fault)
    }

    fn go(&mut self, to: SafetyState, reason: String) -> Transition {
        let from = self.state;
        self.state = to;
        self.reason.clone_from(&reason);
        Transition { from, to, reason }
    }

    /// Takes `event`: `Ok(Some(t))` a transition, `Ok(None)` nothing to do (e.g. an alarm
    /// while already safe-stopped), `Err` a refused request with its reason.
    ///
    /// # Errors
    /// A request that the state does not allow.
    pub fn on(&mut self, event: Event) -> Result<Option<Transition>, Refusal> {
        use SafetyState::{
            Done as DONE, Fault as FAULT, Init as INIT, Ready as READY, Running as RUNNING,
            SafeStop as SAFE_STOP,
        };
        if self.ended() {
            return match event {
                Event::SafeStopRequest | Event::ResumeRequest { .. } | Event::StopRequest => {
                    Err(Refusal(format!("the system has ended ({})", self.state)))
                }
                _ => Ok(None),
            };
        }
        let s = self.state;
        Ok(Some(match event {
            Event::Failed(why) => self.go(FAULT, why),
            Event::AllUp {
                processes,
                after_ms,
            } if s == INIT => {
                let up = format!("all {processes} processes up after {after_ms} ms");
                if self.start_on_request {
                    self.go(READY, format!("{up}, waiting for a start request"))
                } else {
                    self.go(RUNNING, up)
                }
            }
            Event::StartRequest if s == READY => self.go(RUNNING, "started on request".into()),
            Event::StartRequest => {
                return Err(Refusal(format!(
                    "nothing to start: the system is {s} (a start is taken in ready, with --wait-for-start)"
                )));
            }
            Event::Alarm { process, what } if s == RUNNING => {
                self.go(SAFE_STOP, format!("{process}: {what}"))
            }
            Event::Silent { ms } if s != SAFE_STOP => self.go(
                SAFE_STOP,
                format!("the supervisor was silent for {ms} ms: its processes took it for gone"),
            ),
            Event::AllUp { .. } | Event::Alarm { .. } | Event::Silent { .. } => return Ok(None),
            Event::SafeStopRequest if s == RUNNING || s == INIT || s == READY => {
                self.go(SAFE_STOP, "safe stop requested".into())
            }
            Event::SafeStopRequest => {
                return Err(Refusal("already in a safe stop".into()));
            }
            Event::ResumeRequest { blocked } if s == SAFE_STOP => {
                if let Some(why) = blocked {
                    return Err(Refusal(format!("cannot resume: {why}")));
                }
                self.go(RUNNING, "resumed on request".into())
            }
            Event::ResumeRequest { .. } => {
                return Err(Refusal(format!("nothing to resume: the system is {s}")));
            }
            Event::StopRequest => self.go(DONE, "stop requested".into()),
            Event::Completed { cycles } => {
                self.go(DONE, format!("the run completed ({cycles} cycles)"))
            }
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn running() -> SafetyMachine {
        let mut m = SafetyMachine::new(false);
        m.on(Event::AllUp {
            processes: 17,
            after_ms: 300,
        })
        .unwrap();
        m
    }

    #[test]
    fn the_run_starts_when_every_process_is_up_and_ends_done() {
        let mut m = SafetyMachine::new(false);
        assert_eq!(m.state(), SafetyState::Init);
        let t = m
            .on(Event::AllUp {
                processes: 17,
                after_ms: 300,
            })
            .unwrap()
            .unwrap();
        assert_eq!((t.from, t.to), (SafetyState::Init, SafetyState::Running));
        assert_eq!(t.reason, "all 17 processes up after 300 ms");
        let t = m.on(Event::Completed { cycles: 100 }).unwrap().unwrap();
        assert_eq!(t.to, SafetyState::Done);
        assert!(m.ended());
        assert!(m.on(Event::SafeStopRequest).is_err());
    }

    #[test]
    fn with_start_on_request_the_run_waits_in_ready_for_a_start() {
        let mut m = SafetyMachine::new(true);
        let t = m
            .on(Event::AllUp {
                processes: 17,
                after_ms: 300,
            })
            .unwrap()
            .unwrap();
        assert_eq!(t.to, SafetyState::Ready);
        assert!(
            t.reason.contains("waiting for a start request"),
            "{}",
            t.reason
        );
        let t = m.on(Event::StartRequest).unwrap().unwrap();
        assert_eq!((t.from, t.to), (SafetyState::Ready, SafetyState::Running));
        assert!(matches!(m.on(Event::StartRequest), Err(Refusal(r)) if r.contains("running")));
        let mut auto = running();
        assert!(
            auto.on(Event::StartRequest).is_err(),
            "no ready without the option"
        );
    }

    #[test]
    fn an_alarm_safe_stops_and_only_a_clear_resume_runs_again() {
        let mut m = running();
        let t = m
            .on(Event::Alarm {
                process: "muscle-node-3".into(),
                what: "references stale",
            })
            .unwrap()
            .unwrap();
        assert_eq!(t.to, SafetyState::SafeStop);
        assert_eq!(m.reason(), "muscle-node-3: references stale");
        // further alarms change nothing
        assert_eq!(
            m.on(Event::Alarm {
                process: "muscle-node-4".into(),
                what: "references stale",
            }),
            Ok(None)
        );
        let refused = m.on(Event::ResumeRequest {
            blocked: Some("controller is not alive".into()),
        });
        assert_eq!(
            refused,
            Err(Refusal("cannot resume: controller is not alive".into()))
        );
        assert_eq!(m.state(), SafetyState::SafeStop);
        let t = m
            .on(Event::ResumeRequest { blocked: None })
            .unwrap()
            .unwrap();
        assert_eq!(
            (t.from, t.to),
            (SafetyState::SafeStop, SafetyState::Running)
        );
    }

    #[test]
    fn requests_the_state_does_not_allow_are_refused_with_a_reason() {
        let mut m = running();
        assert!(matches!(
            m.on(Event::ResumeRequest { blocked: None }),
            Err(Refusal(r)) if r.contains("running")
        ));
        m.on(Event::SafeStopRequest).unwrap();
        assert_eq!(
            m.on(Event::SafeStopRequest),
            Err(Refusal("already in a safe stop".into()))
        );
        let t = m.on(Event::StopRequest).unwrap().unwrap();
        assert_eq!((t.from, t.to), (SafetyState::SafeStop, SafetyState::Done));
    }

    #[test]
    fn a_failure_is_a_fault_from_any_state_and_final() {
        for mut m in [SafetyMachine::new(false), running()] {
            let t = m
                .on(Event::Failed("can-gateway died".into()))
                .unwrap()
                .unwrap();
            assert_eq!(t.to, SafetyState::Fault);
            assert!(m.ended());
            assert_eq!(m.on(Event::Completed { cycles: 1 }), Ok(None));
        }
    }
}
