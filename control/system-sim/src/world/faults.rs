//! The scenario's faults, injected as they come due.

use super::{
    Active, Command, ControlRequest, Core, ExitStatus, Fault, FaultKind, FaultRequest, Injection,
    MS, Nanos, ProcessName, SIM, SensorFault, Slot, SupInput, Topic, TopicFault, WireFault, World,
};

impl World<'_> {
    pub(super) fn process_index(&self, name: ProcessName) -> Option<usize> {
        self.procs.iter().position(|p| p.name == name)
    }

    pub(super) fn inject(&mut self, inj: &Injection) {
        let now = self.now;
        self.note(|| format!("FAULT {}", inj.fault));
        // half the frames of the wire, or of the muscles' sensors, lost
        let degrading = match &inj.fault {
            Fault::Wire {
                fault: WireFault::Dropped,
                rate,
                for_ns,
            }
            | Fault::Topic {
                topic: Topic::MuscleSensors,
                fault: TopicFault::Lost,
                rate,
                for_ns,
            } if *rate >= 0.5 => Some(*for_ns),
            _ => None,
        };
        if let Some(d) = degrading {
            // a frame or message takes the first fault active on its wire or topic: this one
            // is in force once those injected before it have ended
            let before = match &inj.fault {
                Fault::Wire { .. } => self
                    .wire_faults
                    .iter()
                    .map(|f| f.until)
                    .filter(|&u| u > now)
                    .max(),
                _ => self
                    .topic_faults
                    .iter()
                    .filter(|(t, _)| *t == Topic::MuscleSensors)
                    .map(|(_, f)| f.until)
                    .filter(|&u| u > now)
                    .max(),
            };
            let from = before.map_or(now, |u| u.max(now));
            self.degraded = (from < now + d).then_some((from, now + d));
        }
        match &inj.fault {
            Fault::Crash(p) => {
                if let Some(i) = self.process_index(*p) {
                    self.end(i, ExitStatus::Signal(9));
                }
            }
            Fault::Hang(p, d) => {
                if let Some(i) = self.process_index(*p) {
                    self.hang(i, now + d);
                }
            }
            Fault::Impostor(p, d) => {
                if let Some(i) = self.process_index(*p) {
                    self.hang(i, now + d);
                    self.impostor = Some((i, now + d));
                }
            }
            Fault::RestartLoop(p, n) => {
                if let Some(i) = self.process_index(*p) {
                    self.procs[i].kills_left = *n;
                    self.end(i, ExitStatus::Signal(9));
                }
            }
            Fault::SupervisorDeath => {
                self.supervisor = None;
                self.sup_inbox.clear();
                self.sup_gone_since.get_or_insert(now);
                self.sup_died_at.get_or_insert(now);
                // its children see it at their next wake (at most the shell's idle wait)
                for i in 0..self.procs.len() {
                    let t = now + self.dice.between(0, 10 * MS);
                    self.wake(i, t);
                }
            }
            Fault::SupervisorHang(d) => {
                self.sup_hung_until = self.sup_hung_until.max(now + d);
            }
            Fault::Topic {
                topic,
                fault,
                rate,
                for_ns,
            } => self.topic_faults.push((
                *topic,
                Active {
                    fault: *fault,
                    rate: *rate,
                    until: now + for_ns,
                },
            )),
            Fault::Wire {
                fault,
                rate,
                for_ns,
            } => self.wire_faults.push(Active {
                fault: *fault,
                rate: *rate,
                until: now + for_ns,
            }),
            Fault::Sensor {
                muscle,
                fault,
                for_ns,
            } => {
                let (kind, param) = match fault {
                    SensorFault::Nan => (FaultKind::SensorNan, 0.0),
                    SensorFault::Range(f) => (FaultKind::SensorRange, *f),
                    SensorFault::Stuck => (FaultKind::SensorStuck, 0.0),
                };
                self.world_fault(FaultRequest {
                    kind: kind.code(),
                    muscle: *muscle,
                    rate: 0.0,
                    param,
                    duration_ms: (*for_ns / MS) as u32,
                    seed: 1,
                });
            }
            Fault::CameraDropout(d) => self.world_fault(FaultRequest {
                kind: FaultKind::MocapDropout.code(),
                muscle: 0,
                rate: 0.0,
                param: 0.0,
                duration_ms: (*d / MS) as u32,
                seed: 1,
            }),
            Fault::HostStall(d) => {
                for i in 1..self.procs.len() {
                    self.hang(i, now + d);
                }
                self.sup_hung_until = self.sup_hung_until.max(now + d);
            }
            Fault::SafeStopRequest => {
                self.sup_send(
                    now,
                    SupInput::Request(ControlRequest::new(Command::SafeStop, None)),
                );
            }
        }
    }

    pub(super) fn hang(&mut self, p: usize, until: Nanos) {
        let proc = &mut self.procs[p];
        if proc.hung_until <= self.now {
            proc.hung_from = self.now;
            proc.cycles_at_stop = proc
                .slot
                .as_ref()
                .map_or(0, |s| s.view().status().cycles_run);
        }
        proc.hung_until = proc.hung_until.max(until);
    }

    /// A fault of the robot's world, as the fault tool asks for it.
    pub(super) fn world_fault(&mut self, r: FaultRequest) {
        if let Some(Slot::Sim(s)) = self.procs[SIM].slot.as_mut() {
            s.handle_fault(&r, self.now);
            while s.poll_output().is_some() {}
        }
    }
}
