//! The invariants, checked every simulated millisecond ([`super::bounds`]).

use super::*;

impl World<'_> {
    pub(super) fn sim(&self) -> Option<&SimCore> {
        match self.procs[SIM].slot.as_ref() {
            Some(Slot::Sim(s)) => Some(s),
            _ => None,
        }
    }

    pub(super) fn supervisor_gone(&self) -> bool {
        self.supervisor.is_none() || self.sup_hung_until > self.now
    }

    pub(super) fn safety_state(&self) -> Option<SafetyState> {
        self.supervisor.as_ref().map(SupervisorCore::safety_state)
    }

    /// Every millisecond: the invariants.
    pub(super) fn check(&mut self) {
        let now = self.now;
        if self.supervisor_gone() {
            self.sup_gone_since.get_or_insert(now);
        } else {
            self.sup_gone_since = None;
        }
        let bp = self.bp;
        let Some(sim) = self.sim() else { return };
        let plant = sim.plant();
        let truth = *plant.true_state();
        let m = bp.robot.muscle_count();
        let cut: Vec<bool> = (0..m)
            .map(|i| plant.driver_state(i) == actuator::DriverState::Cut)
            .collect();
        for i in 0..m {
            let supply = bp.robot.muscles[i].motor.supply_voltage_v;
            let f = truth.sensor_force_n[i];
            let max = bp.robot.muscles[i].force_max_n;
            if f > max {
                let name = bp.robot.muscles[i].name.clone();
                self.violation(
                    "no true muscle force above force_max_n",
                    format!("muscle `{name}` at {f:.1} N, beyond {max:.0} N"),
                );
            }
            if truth.applied_voltage_v[i].abs() > supply + 1e-9 {
                self.violation(
                    "no voltage beyond the supply",
                    format!("{:.2} V on muscle {i}", truth.applied_voltage_v[i]),
                );
            }
        }
        // a muscle whose node is stopped or gone is commanded by nobody: after the gateway's
        // hold and the driver's watchdog it gets 0 V (a voltage then came from someone else);
        // the hold counts the gateway's cycles, so it runs from when the gateway last went on
        let gateway_on = self
            .procs
            .iter()
            .find(|p| p.name.kind == ProcessKind::Gateway)
            .map_or(0, |g| {
                if g.hung_until > now {
                    now
                } else {
                    g.hung_until
                }
            });
        let driven: Vec<String> = self
            .procs
            .iter()
            .filter_map(|p| {
                let i = usize::from(p.name.muscle?);
                let silent_since = match &p.slot {
                    Some(_) if p.hung_until > now => p.hung_from,
                    Some(_) => return None,
                    None => p.ended_ns?,
                };
                let v = truth.applied_voltage_v.get(i).copied().unwrap_or(0.0);
                let since = silent_since.max(gateway_on);
                // a frame of the hold the wire delayed reaches the drivers that much later (its
                // SYNC too: to them it is on time), and their watchdog runs from then
                let late = self
                    .delayed_to_robot
                    .iter()
                    .filter(|&&(sent, _)| sent >= silent_since)
                    .map(|&(_, d)| d)
                    .max()
                    .unwrap_or(0);
                (now.saturating_sub(since) > bounds::HOLD_AND_WATCHDOG_NS + late && v != 0.0)
                    .then(|| format!("muscle {i} at {v:.2} V, {} silent", p.name))
            })
            .collect();
        if !driven.is_empty() {
            self.violation(
                "a muscle whose node is stopped or gone gets 0 V after the hold",
                driven.join(", "),
            );
        }
        // an alarm: within its bound a safe stop or fault (or no supervisor), every muscle
        // passive or cut
        let first_alarm = self
            .procs
            .iter()
            .filter(|p| p.slot.is_some())
            .filter_map(|p| p.alarm_since.map(|t| (t, p.name)))
            .min();
        if let Some((t0, who)) = first_alarm
            && now.saturating_sub(t0) > bounds::ALARM_TO_SAFE_NS
        {
            let state = self.safety_state();
            let stopped = self.supervisor_gone()
                || matches!(
                    state,
                    Some(SafetyState::SafeStop | SafetyState::Fault | SafetyState::Done)
                );
            if !stopped {
                self.violation(
                    "an alarm is a safe stop within its bound",
                    format!(
                        "{who}'s alarm since {:.1} ms, the system still {}",
                        t0 as f64 / 1e6,
                        state.map_or("?", SafetyState::name)
                    ),
                );
            }
            // the safe stop goes out from a supervisor that runs (one stopped meanwhile acts
            // when it goes on; one gone is the supervisor's loss, below), and reaches a node
            // by a status: each node's bound runs from when it could know
            let awake_since = t0.max(self.sup_hung_until);
            let loose: Vec<usize> = if self.supervisor_gone() {
                Vec::new()
            } else {
                (0..m)
                    .filter(|&i| {
                        !cut[i]
                            && !self.node_passive(i)
                            && now.saturating_sub(self.node_knows_since(i).max(awake_since))
                                > bounds::ALARM_TO_SAFE_NS
                    })
                    .collect()
            };
            if !loose.is_empty() {
                self.violation(
                    "after an alarm every muscle is at its pretension or at 0 V",
                    format!(
                        "{who}'s alarm since {:.1} ms; muscles {loose:?} neither passive nor cut",
                        t0 as f64 / 1e6
                    ),
                );
            }
        }
        // the supervisor gone: nothing commands the arm beyond the bound
        if let Some(t0) = self.sup_gone_since
            && now.saturating_sub(t0) > bounds::SUPERVISOR_GONE_NS
        {
            let commanded: Vec<usize> = (0..m).filter(|&i| !cut[i]).collect();
            if !commanded.is_empty() {
                self.violation(
                    "nothing commands the arm when the supervisor is gone",
                    format!(
                        "the supervisor gone since {:.1} ms; drivers {commanded:?} not cut",
                        t0 as f64 / 1e6
                    ),
                );
            }
        }
        // the supervisor lost: every muscle passive or cut within the bound
        let lost_at = match (self.sup_died_at, self.sup_gone_since) {
            (Some(t), _) => Some(t),
            (None, Some(t)) => Some(t + bp.supervisor.status_timeout_ns),
            (None, None) => None,
        };
        if let Some(t0) = lost_at
            && now.saturating_sub(t0) > bounds::SUPERVISOR_LOST_TO_PASSIVE_NS
        {
            let loose: Vec<usize> = (0..m)
                .filter(|&i| !cut[i] && !self.node_passive(i))
                .collect();
            if !loose.is_empty() {
                self.violation(
                    "after the supervisor's loss every muscle is at its pretension or at 0 V",
                    format!(
                        "the supervisor lost at {:.1} ms; muscles {loose:?} neither passive nor cut",
                        t0 as f64 / 1e6
                    ),
                );
            }
        }
        // a process stopped beyond the stall bound, seen by an awake supervisor: the system
        // is not running (what it should do is not done)
        if !self.supervisor_gone() && self.safety_state() == Some(SafetyState::Running) {
            // alive: its last heartbeat is before its stop; restarted: its start is
            let stall = bp
                .supervisor
                .stall_after_ns
                .max(bp.supervisor.restart_up_within_ns);
            let stalled: Vec<String> = self
                .procs
                .iter()
                .filter(|p| {
                    p.slot.is_some()
                        && p.hung_until > now
                        && now > p.hung_from.max(self.sup_hung_until) + stall + bounds::IN_FLIGHT_NS
                })
                .map(|p| p.name.to_string())
                .collect();
            if !stalled.is_empty() {
                self.violation(
                    "a process stopped beyond the stall bound safe-stops the system",
                    format!("{} stopped, the system running", stalled.join(", ")),
                );
            }
        }
        // a message forged with a cycle far ahead is taken by nobody (no process's cycle
        // follows it)
        let taken: Vec<String> = self
            .procs
            .iter()
            .filter_map(|p| {
                let s = p.slot.as_ref()?;
                (s.view().status().cycle >= FORGED_AHEAD / 2)
                    .then(|| format!("{} at cycle {}", p.name, s.view().status().cycle))
            })
            .collect();
        if !taken.is_empty() {
            self.violation(
                "a message forged with a cycle far ahead is taken by nobody",
                taken.join(", "),
            );
        }
        // a stream that loses half its samples is no longer run on: beyond the window's bound
        // an alarm (the sensor stream's supervision), the safe stop
        if let Some((t0, until)) = self.degraded
            && now >= t0 + bounds::DEGRADED_TO_SAFE_NS
            && self.degraded.take().is_some()
            && now < until
            && !self.supervisor_gone()
            && self.sup_hung_until < t0
            && self.safety_state() == Some(SafetyState::Running)
        {
            self.violation(
                "a stream that loses half its samples is a safe stop",
                format!(
                    "degraded since {:.1} ms, the system still running",
                    t0 as f64 / 1e6
                ),
            );
        }
        // a muscle node that slept through a stall (stopped beyond its bound) goes on from
        // there only after a resume: passive until then
        let slept_bound = (cores::muscle_node::STALL_BOUND_MS + 2) * MS;
        let mut carried_on = Vec::new();
        for p in &mut self.procs {
            if p.name.kind != ProcessKind::MuscleNode || p.slot.is_none() {
                continue;
            }
            if p.hung_until <= now && p.hung_until > p.stop_seen_until {
                p.stop_seen_until = p.hung_until;
                if p.hung_until - p.hung_from > slept_bound && p.cycles_at_stop > 0 {
                    p.slept_until = Some(p.hung_until);
                }
            }
            if let (Some(t), Some(s)) = (p.slept_until, &p.slot)
                && now > t + bounds::IN_FLIGHT_NS
                && !s.view().holds_passive()
            {
                carried_on.push(format!(
                    "{} (stopped {:.1} ms until {:.1} ms)",
                    p.name,
                    (t - p.hung_from) as f64 / 1e6,
                    t as f64 / 1e6
                ));
                p.slept_until = None;
            }
        }
        if !carried_on.is_empty() {
            self.violation(
                "a muscle node that slept through a stall tracks only after a resume",
                carried_on.join(", "),
            );
        }
        // running: the joint error within the safety bound (or a safe stop soon)
        if !self.supervisor_gone()
            && self.safety_state() == Some(SafetyState::Running)
            && let Some(k) = self.gateway_cycle()
        {
            let r = bp
                .trajectory
                .sample(k as f64 * bp.robot.driver.cycle_s)
                .restricted(bp.robot.elbow.is_some());
            let e = skeleton::joint_error(&truth.alpha, &r.alpha).norm();
            if e.is_finite() && e <= bp.gains.safety.max_joint_error_rad {
                self.tracking_bad_since = None;
            } else {
                let since = *self.tracking_bad_since.get_or_insert(now);
                if now - since > bounds::TRACKING_NS {
                    self.violation(
                        "while running the joint error stays within the safety bound",
                        format!(
                            "{e:.3} rad beyond {} rad since {:.1} ms",
                            bp.gains.safety.max_joint_error_rad,
                            since as f64 / 1e6
                        ),
                    );
                }
            }
        } else {
            self.tracking_bad_since = None;
        }
        self.outcome.max_force_n = self.outcome.max_force_n.max(
            truth.sensor_force_n[..m]
                .iter()
                .copied()
                .fold(0.0, f64::max),
        );
        // the operator: after a safe stop a resume is tried every 150 ms
        match self.safety_state() {
            Some(SafetyState::SafeStop) => {
                let t = *self.resume_at.get_or_insert(now + 150 * MS);
                if now >= t {
                    self.resume_at = Some(now + 150 * MS);
                    self.outcome.resumes_tried += 1;
                    self.sup_send(
                        now,
                        SupInput::Request(ControlRequest::new(Command::Resume, None)),
                    );
                }
            }
            _ => self.resume_at = None,
        }
        if self.options.trace && now.is_multiple_of(10 * MS) {
            let state = self.safety_state().map_or("gone", SafetyState::name);
            let cut_n = cut.iter().filter(|c| **c).count();
            let max_f = truth.sensor_force_n[..m]
                .iter()
                .copied()
                .fold(0.0, f64::max);
            let k = self.gateway_cycle();
            // who stands in alarm, and the gateway's cycles with late sensors so far
            let alarms: Vec<String> = self
                .procs
                .iter()
                .filter_map(|p| {
                    let st = p.slot.as_ref()?.view().status();
                    (st.alarm != Alarm::None).then(|| format!("{} {}", p.name, st.alarm.name()))
                })
                .collect();
            let late = self
                .procs
                .iter()
                .find(|p| p.name.kind == ProcessKind::Gateway)
                .and_then(|p| p.slot.as_ref())
                .map(|s| s.view().status().late_inputs);
            self.note(|| {
                format!(
                    "state {state}, cycle {k:?}, drivers cut {cut_n}, largest force {max_f:.1} N, gateway's late sensor cycles {late:?}, alarms [{}]",
                    alarms.join(", ")
                )
            });
        }
    }

    pub(super) fn gateway_cycle(&self) -> Option<u64> {
        self.procs
            .iter()
            .find(|p| p.name.kind == ProcessKind::Gateway)
            .and_then(|p| p.slot.as_ref())
            .map(|s| s.view().status().cycle)
    }

    /// Since when the node of muscle `muscle` can know of a stop: the stop reaches a node only
    /// by a status (those on the way may be lost or late), so from when it was handed one;
    /// one that has heard none for the status timeout holds passive by the supervisor's
    /// loss. A node that has heard nothing since its start holds passive until it does (0).
    pub(super) fn node_knows_since(&self, muscle: usize) -> Nanos {
        let Some(p) = self
            .procs
            .iter()
            .find(|p| p.name == ProcessName::muscle_node(muscle as u8))
        else {
            return 0;
        };
        match (p.told_stop_at, p.told) {
            (Some(t), _) => t,
            (None, Some((t, _))) => t + self.bp.supervisor.status_timeout_ns,
            (None, None) => 0,
        }
    }

    /// Whether muscle `muscle` is held passive: by its node now, or by the last command of a
    /// node that held it passive and ended since (the gateway repeats it for its hold cycles,
    /// then the driver's watchdog cuts).
    pub(super) fn node_passive(&self, muscle: usize) -> bool {
        self.procs
            .iter()
            .find(|p| p.name == ProcessName::muscle_node(muscle as u8))
            .is_some_and(|p| match &p.slot {
                // a stopped node's last command stands (the gateway holds it, the driver's
                // watchdog then cuts): it is passive if it was when it stopped
                Some(s) => s.view().holds_passive(),
                None => {
                    p.passive
                        && p.ended_ns
                            .is_some_and(|t| self.now - t <= bounds::HOLD_AND_WATCHDOG_NS)
                }
            })
    }

    /// A resume was taken: every process must be up and no alarm stand (what was raised,
    /// died or stalled within the bounds of its news reaching the supervisor is not yet
    /// known to it).
    pub(super) fn check_resume(&mut self) {
        let now = self.now;
        // stopped longer than a resume allows silence (its last heartbeat came before it
        // stopped, at most in flight for a while)
        let stall = cores::supervisor::SILENT_FOR_RESUME_NS + bounds::IN_FLIGHT_NS;
        let mut why = Vec::new();
        for p in &self.procs {
            match &p.slot {
                None => {
                    if p.ended_ns.is_none_or(|t| now - t > bounds::IN_FLIGHT_NS) {
                        why.push(format!("{} is not running", p.name));
                    }
                }
                Some(_) if p.hung_until > now && now - p.hung_from > stall => {
                    why.push(format!("{} is stopped", p.name));
                }
                Some(_) => {
                    if let Some(t) = p.alarm_since
                        && now.saturating_sub(t) > bounds::IN_FLIGHT_NS
                    {
                        why.push(format!("{} has an alarm", p.name));
                    }
                }
            }
        }
        let what = why.join(", ");
        self.note(|| {
            if what.is_empty() {
                "resume accepted".to_owned()
            } else {
                format!("resume accepted while {what}")
            }
        });
        if !why.is_empty() {
            self.violation(
                "a resume is taken only when every process is up and no alarm stands",
                what,
            );
        }
    }
}
