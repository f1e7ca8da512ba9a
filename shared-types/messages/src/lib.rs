//! Everything that crosses a process boundary.
//!
//! Every message is `#[repr(C)]`, `Copy`, [`ZeroCopySend`] (it lives in iceoryx2 shared memory
//! as is, no serialisation) and carries the cycle of the gateway's 1 kHz clock it belongs to.
//! Every service, with its limits, is listed once in [`SERVICES`]: iceoryx2's defaults (2
//! publishers, 8 subscribers, 20 nodes per service) are too small for this graph of 17
//! processes plus dashboards and tools.
//!
//! No IO here: the runtime crate opens the services from these descriptions.

use iceoryx2::prelude::ZeroCopySend;

/// Most muscles a message carries (the robot description's `MAX_MUSCLES`).
pub const MAX_MUSCLES: usize = 16;

/// A message that belongs to a cycle.
pub trait Cycled: Copy {
    fn cycle(&self) -> u64;
}

macro_rules! cycled {
    ($($t:ty),*) => {
        $(impl Cycled for $t {
            fn cycle(&self) -> u64 {
                self.cycle
            }
        })*
    };
}

cycled!(
    MuscleSensors,
    MocapFrame,
    JointState,
    Reference,
    MuscleReferences,
    MuscleCommand
);

/// One muscle's sensors in a cycle, in SI units (decoded from the CAN frames).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MuscleSensor {
    pub spindle_rad: f64,
    pub spindle_velocity_rad_s: f64,
    pub force_n: f64,
    /// Driver status bits as sent on the bus.
    pub status: u8,
    /// False when this muscle's sensor data did not arrive valid this cycle.
    pub valid: bool,
}

/// The gateway's sensor publication of cycle `cycle`: the start of every cycle.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MuscleSensors {
    pub cycle: u64,
    pub muscle_count: u8,
    pub has_elbow: bool,
    pub elbow_rad: f64,
    pub muscles: [MuscleSensor; MAX_MUSCLES],
}

/// A motion-capture frame of the shoulder, published by the camera system (the sim) when it
/// arrives; `cycle` is the cycle it arrived in.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MocapFrame {
    pub cycle: u64,
    pub capture_time_s: f64,
    /// Shoulder orientation [w, x, y, z].
    pub shoulder_wxyz: [f64; 4],
}

/// The observer's estimate after cycle `cycle`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct JointState {
    pub cycle: u64,
    pub valid: bool,
    pub shoulder_wxyz: [f64; 4],
    pub elbow_rad: f64,
    pub q_dot: [f64; 4],
    pub frame_age_s: f64,
}

/// The planner's reference for cycle `cycle`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Reference {
    pub cycle: u64,
    pub shoulder_wxyz: [f64; 4],
    pub elbow_rad: f64,
    pub q_dot: [f64; 4],
    pub q_ddot: [f64; 4],
    /// 0 moving, 1 holding, 2 done.
    pub phase: u8,
    pub pose: u8,
}

/// What the high level sends one muscle.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MuscleReference {
    pub force_n: f64,
    pub lr_m_s: f64,
    pub length_rate_m_s: f64,
    pub valid: bool,
}

/// The high level's output computed at cycle `cycle`, active from `cycle + 1`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MuscleReferences {
    pub cycle: u64,
    pub muscle_count: u8,
    /// Which controller computed it (index into cfc, dsc, ad-jf, ad-mf, ad-jfmf).
    pub controller: u8,
    /// 0 solved, 1 unreachable, 2 failed.
    pub qp_outcome: u8,
    pub joint_error: [f64; 4],
    pub joint_weight_norm: f64,
    pub muscle_weight_norm: f64,
    pub muscles: [MuscleReference; MAX_MUSCLES],
}

/// One muscle node's command for cycle `cycle`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MuscleCommand {
    pub cycle: u64,
    pub muscle: u8,
    pub voltage_v: f64,
}

/// A CAN FD frame on the emulated bus (the same bytes a kernel CAN socket carries), with the
/// sending endpoint so that nobody receives its own frames (as on a kernel socket).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct CanFrame {
    pub sender: u32,
    pub id: u16,
    pub len: u8,
    pub data: [u8; 64],
}

/// Every process's heartbeat, every 100 ms: where it is and its loop statistics since start
/// (latency: from the wake-up that brought a cycle's input to its output published).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Heartbeat {
    /// Process name, NUL-padded.
    pub name: [u8; 32],
    pub pid: u32,
    pub cycle: u64,
    pub cycles_run: u64,
    pub deadline_misses: u64,
    pub latency_p50_ns: u64,
    pub latency_p99_ns: u64,
    pub latency_max_ns: u64,
    pub latency_p999_ns: u64,
    /// Cycles the process ran on late or missing inputs (what "late" means is the process's:
    /// references for a muscle node, sensors for the gateway).
    pub late_inputs: u64,
    /// CPU time the process has used (user + system).
    pub cpu_time_ns: u64,
    /// How late the process woke for its absolute deadlines (the gateway's 1 kHz tick; zero
    /// for processes driven by their inputs).
    pub jitter_p50_ns: u64,
    pub jitter_p99_ns: u64,
    pub jitter_p999_ns: u64,
    pub jitter_max_ns: u64,
    /// Inputs rejected so far (NaN, out of range, a cycle counter that does not advance).
    pub rejected_inputs: u64,
    /// An `alarm` value: what the process can no longer do safely on its own (the supervisor
    /// safe-stops the system on one).
    pub alarm: u8,
    /// The law the process runs, an index into cfc, dsc, ad-jf, ad-mf, ad-jfmf (a muscle node:
    /// 0 for CFC's force controller, 1 for DSC's); [`NO_LAW`] for a process without one.
    pub law: u8,
}

/// The `law` of a heartbeat from a process that runs no control law.
pub const NO_LAW: u8 = u8::MAX;

/// Why a process asks for a safe stop (the `alarm` of its heartbeat).
pub mod alarm {
    pub const NONE: u8 = 0;
    /// A muscle node's references are older than its bound (the high level is missing).
    pub const STALE_REFERENCES: u8 = 1;
    /// Inputs rejected beyond the process's bound (a broken sensor or a sender gone wrong).
    pub const INVALID_INPUTS: u8 = 2;
    /// The observer has had no valid motion capture for longer than its bound.
    pub const STALE_ESTIMATE: u8 = 3;

    #[must_use]
    pub fn name(alarm: u8) -> &'static str {
        match alarm {
            NONE => "none",
            STALE_REFERENCES => "references stale",
            INVALID_INPUTS => "inputs invalid",
            STALE_ESTIMATE => "motion capture lost",
            _ => "unknown",
        }
    }
}

impl Heartbeat {
    /// The first heartbeat of process `name` (`pid`): every figure zero.
    #[must_use]
    pub fn new(name: &str, pid: u32) -> Self {
        Self {
            name: Self::name_field(name),
            pid,
            cycle: 0,
            cycles_run: 0,
            deadline_misses: 0,
            latency_p50_ns: 0,
            latency_p99_ns: 0,
            latency_max_ns: 0,
            latency_p999_ns: 0,
            late_inputs: 0,
            cpu_time_ns: 0,
            jitter_p50_ns: 0,
            jitter_p99_ns: 0,
            jitter_p999_ns: 0,
            jitter_max_ns: 0,
            rejected_inputs: 0,
            alarm: alarm::NONE,
            law: NO_LAW,
        }
    }

    /// The name as text (up to the first NUL).
    #[must_use]
    pub fn name(&self) -> &str {
        field_text(&self.name)
    }

    /// A name field from text, cut at 31 bytes on a character boundary.
    #[must_use]
    pub fn name_field(name: &str) -> [u8; 32] {
        text_field(name)
    }
}

/// A fixed-size text field from `text`, NUL-padded, cut at `N - 1` bytes on a character
/// boundary.
#[must_use]
pub fn text_field<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = text.len().min(N.saturating_sub(1));
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

/// The text of a NUL-padded field (up to the first NUL; `?` if it is not UTF-8).
#[must_use]
pub fn field_text(field: &[u8]) -> &str {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    std::str::from_utf8(&field[..end]).unwrap_or("?")
}

/// The system's safety state, as the supervisor's state machine holds it.
pub mod safety {
    /// Processes starting.
    pub const INIT: u8 = 0;
    /// Every process up, the trajectory not started.
    pub const READY: u8 = 1;
    /// The trajectory runs.
    pub const RUNNING: u8 = 2;
    /// The arm brought to its passive state; waiting for resume.
    pub const SAFE_STOP: u8 = 3;
    /// A fault the supervisor cannot recover from; everything stopped.
    pub const FAULT: u8 = 4;
    /// The run completed.
    pub const DONE: u8 = 5;

    /// The state's name.
    #[must_use]
    pub fn name(state: u8) -> &'static str {
        match state {
            INIT => "init",
            READY => "ready",
            RUNNING => "running",
            SAFE_STOP => "safe-stop",
            FAULT => "fault",
            DONE => "done",
            _ => "unknown",
        }
    }
}

/// A process as the supervisor sees it.
pub mod process_state {
    pub const STARTING: u8 = 0;
    pub const ALIVE: u8 = 1;
    pub const STALLED: u8 = 2;
    pub const DEAD: u8 = 3;
    pub const RESTARTING: u8 = 4;
    /// Exited on its own after completing (the gateway after its cycles).
    pub const FINISHED: u8 = 5;

    #[must_use]
    pub fn name(state: u8) -> &'static str {
        match state {
            STARTING => "starting",
            ALIVE => "alive",
            STALLED => "stalled",
            DEAD => "dead",
            RESTARTING => "restarting",
            FINISHED => "finished",
            _ => "unknown",
        }
    }
}

/// One process in the supervisor's status.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ProcessStatus {
    pub name: [u8; 32],
    pub pid: u32,
    /// A `process_state` value.
    pub state: u8,
    pub restarts: u32,
    /// Since its last heartbeat (u32::MAX: none yet).
    pub heartbeat_age_ms: u32,
}

/// Most processes the supervisor's status lists.
pub const MAX_PROCESSES: usize = 32;

/// The supervisor's view of the system, published every 100 ms.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct SupervisorStatus {
    /// CLOCK_MONOTONIC of the publication.
    pub time_ns: u64,
    /// A `safety` value, and why the system is in it.
    pub safety_state: u8,
    pub reason: [u8; 96],
    /// Index into cfc, dsc, ad-jf, ad-mf, ad-jfmf.
    pub controller: u8,
    /// Events published so far (a dashboard sees whether it missed some).
    pub events: u64,
    pub process_count: u8,
    pub processes: [ProcessStatus; MAX_PROCESSES],
}

/// Most neurons of one adaptive network (the controllers' RBF networks: up to 9 centres per
/// input, two inputs).
pub const MAX_NEURONS: usize = 81;

/// The high level's adaptive weights, published by the controller every 100 ms and kept by
/// the supervisor, which hands the newest back on `weights_checkpoint`: a restarted controller
/// continues with them instead of from zero.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct AdaptiveWeights {
    /// The high level's cycle when they were taken.
    pub cycle: u64,
    /// The controller process that learnt them (a restarted one takes only another's).
    pub pid: u32,
    /// Index into cfc, dsc, ad-jf, ad-mf, ad-jfmf (taken over only by the same controller).
    pub controller: u8,
    pub muscle_count: u8,
    pub joint_neurons: u16,
    pub muscle_neurons: u16,
    /// One network per joint, then one per muscle; the first `*_neurons` weights of each.
    pub joint: [[f64; MAX_NEURONS]; 4],
    pub muscle: [[f64; MAX_NEURONS]; MAX_MUSCLES],
}

impl AdaptiveWeights {
    /// No weights (all zero, no networks).
    #[must_use]
    pub const fn empty() -> Self {
        Self {
            cycle: 0,
            pid: 0,
            controller: 0,
            muscle_count: 0,
            joint_neurons: 0,
            muscle_neurons: 0,
            joint: [[0.0; MAX_NEURONS]; 4],
            muscle: [[0.0; MAX_NEURONS]; MAX_MUSCLES],
        }
    }
}

/// One entry of the supervisor's event log (restarts, faults, transitions).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct SupervisorEvent {
    pub seq: u64,
    pub time_ns: u64,
    pub text: [u8; 120],
}

/// A command to the supervisor.
pub mod command {
    pub const START: u8 = 0;
    pub const STOP: u8 = 1;
    pub const SAFE_STOP: u8 = 2;
    pub const RESUME: u8 = 3;
    pub const SWITCH_CONTROLLER: u8 = 4;
}

/// A request to the supervisor (request-response).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ControlRequest {
    /// A `command` value.
    pub command: u8,
    /// For SWITCH_CONTROLLER: index into cfc, dsc, ad-jf, ad-mf, ad-jfmf.
    pub controller: u8,
}

/// The supervisor's answer.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ControlResponse {
    pub accepted: bool,
    /// The safety state after the command.
    pub safety_state: u8,
    pub text: [u8; 96],
}

/// The gateway's bus figures, published every 100 ms.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct BusStatus {
    pub cycle: u64,
    pub time_ns: u64,
    pub frames_sent: u64,
    pub frames_received: u64,
    pub accepted: u64,
    pub rejected_length: u64,
    pub rejected_crc: u64,
    pub rejected_unknown: u64,
    pub rejected_repeated: u64,
    pub rejected_stale: u64,
    pub rejected_malformed: u64,
    /// Frames the alive counters show were never received.
    pub lost: u64,
    pub foreign: u64,
    pub kernel_drops: u64,
    pub outages: u64,
    pub missing_commands: u64,
    /// The layout's computed load at 1 kHz, percent.
    pub bus_load_percent: f64,
}

/// Faults the simulated robot's physical world can be told to have (the wire, the sensors,
/// the cameras): `FaultRequest::kind`.
pub mod fault {
    /// Ends every injected fault.
    pub const CLEAR: u8 = 0;
    /// Flip one random bit of a frame on the bus, at `rate` per frame, both directions.
    pub const BUS_FLIP: u8 = 1;
    /// Lose frames at `rate`.
    pub const BUS_DROP: u8 = 2;
    /// Deliver frames `param` ms late, at `rate`.
    pub const BUS_DELAY: u8 = 3;
    /// Deliver frames twice, at `rate`.
    pub const BUS_DUPLICATE: u8 = 4;
    /// Deliver, besides each frame at `rate`, one seen up to 50 frames earlier.
    pub const BUS_REPLAY: u8 = 5;
    /// Muscle `muscle`'s force sensor reads NaN (sent as the codec's "invalid" value).
    pub const SENSOR_NAN: u8 = 6;
    /// Muscle `muscle`'s sensors stay at what they read when the fault began.
    pub const SENSOR_STUCK: u8 = 7;
    /// Muscle `muscle`'s force sensor reads `param` N.
    pub const SENSOR_RANGE: u8 = 8;
    /// No motion-capture frames.
    pub const MOCAP_DROPOUT: u8 = 9;

    /// Every kind with its command-line name.
    pub const NAMES: &[(u8, &str)] = &[
        (CLEAR, "clear"),
        (BUS_FLIP, "bus-flip"),
        (BUS_DROP, "bus-drop"),
        (BUS_DELAY, "bus-delay"),
        (BUS_DUPLICATE, "bus-duplicate"),
        (BUS_REPLAY, "bus-replay"),
        (SENSOR_NAN, "sensor-nan"),
        (SENSOR_STUCK, "sensor-stuck"),
        (SENSOR_RANGE, "sensor-range"),
        (MOCAP_DROPOUT, "mocap-dropout"),
    ];

    #[must_use]
    pub fn name(kind: u8) -> &'static str {
        NAMES
            .iter()
            .find(|(k, _)| *k == kind)
            .map_or("unknown", |(_, n)| n)
    }
}

/// A fault for the simulated robot to have, from now for `duration_ms`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct FaultRequest {
    /// A `fault` value.
    pub kind: u8,
    /// The muscle of a sensor fault.
    pub muscle: u8,
    /// Per frame, for the bus faults (0 to 1).
    pub rate: f64,
    /// The delay in ms (BUS_DELAY) or the force in N (SENSOR_RANGE).
    pub param: f64,
    pub duration_ms: u32,
    /// Seeds the bus faults' random draws (the same seed, the same frames hit).
    pub seed: u64,
}

/// What the simulated robot's motor drivers did, published on every change of `cut` and every
/// 100 ms (CLOCK_MONOTONIC times, comparable across processes).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct DriverStatus {
    pub time_ns: u64,
    /// Plant steps so far.
    pub steps: u64,
    /// Steps the drivers' own clock took without a command frame.
    pub steps_without_commands: u64,
    /// When the last command frame arrived.
    pub last_command_ns: u64,
    /// Drivers whose watchdog has cut the voltage.
    pub cut: u8,
    pub muscle_count: u8,
    /// When the last driver was cut (0: not all are).
    pub all_cut_ns: u64,
    /// The largest |voltage| applied in the last step.
    pub max_abs_voltage_v: f64,
    /// Faults active in the physical world (a bit per `fault` kind).
    pub active_faults: u32,
    /// Frames the injected bus faults hit so far.
    pub frames_faulted: u64,
    /// Frames the drivers rejected so far (CRC, repeated, stale, unknown...).
    pub rejected_frames: u64,
    /// Of those, corrupted ones (CRC, length, malformed).
    pub rejected_corrupt: u64,
}

/// How a service is used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    PublishSubscribe,
    Event,
    RequestResponse,
}

/// One service and its limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSpec {
    /// Below the system's prefix: `<prefix>/<name>`.
    pub name: &'static str,
    pub pattern: Pattern,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
    /// Samples a subscriber buffers (publish-subscribe).
    pub buffer: usize,
}

/// Subscriber buffers hold 64 samples: in lockstep the gateway may run up to a high-level
/// period (5 cycles) ahead of the observer and the controller, and a sample that overflows a
/// buffer is lost, which would stall the cycle that needs it.
///
/// Room for the processes that use a service plus dashboards, recorders and tests.
const SPARE_NODES: usize = 8;

/// The gateway waits here for sensor frames (the sim's driver boards ring) and commands (the
/// muscle nodes ring).
pub const WAKE_GATEWAY: &str = "wake_gateway";
/// The sim's driver boards wait here for SYNC and command frames (the gateway rings).
pub const WAKE_SIM: &str = "wake_sim";
/// The muscle nodes wait here for sensors (the gateway rings) and references (the controller).
pub const WAKE_MUSCLES: &str = "wake_muscles";
/// The planner waits here for the cycle's sensors (the gateway rings).
pub const WAKE_PLANNER: &str = "wake_planner";
/// The observer waits here for sensors (gateway) and references (planner).
pub const WAKE_OBSERVER: &str = "wake_observer";
/// The controller waits here for estimates (observer) and references (planner).
pub const WAKE_CONTROLLER: &str = "wake_controller";

/// An event service: up to `notifiers` processes ring it; its listeners are the processes of
/// one kind (up to 16 muscle nodes) plus tools.
const fn wake(name: &'static str, notifiers: usize) -> ServiceSpec {
    ServiceSpec {
        name,
        pattern: Pattern::Event,
        max_publishers: notifiers + SPARE_NODES,
        max_subscribers: 16 + SPARE_NODES,
        max_nodes: 16 + notifiers + SPARE_NODES,
        buffer: 0,
    }
}

/// Every service of the system.
pub const SERVICES: &[ServiceSpec] = &[
    // gateway -> observer, 11 muscle nodes, dashboards
    ServiceSpec {
        name: "muscle_sensors",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 1,
        max_subscribers: 24,
        max_nodes: 17 + SPARE_NODES,
        buffer: 64,
    },
    // the sim's camera system -> observer
    ServiceSpec {
        name: "mocap",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 4 + SPARE_NODES,
        buffer: 64,
    },
    ServiceSpec {
        name: "joint_state",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 4 + SPARE_NODES,
        buffer: 64,
    },
    ServiceSpec {
        name: "reference",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 4 + SPARE_NODES,
        buffer: 64,
    },
    // controller -> 11 muscle nodes
    ServiceSpec {
        name: "muscle_references",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 1,
        max_subscribers: 24,
        max_nodes: 14 + SPARE_NODES,
        buffer: 64,
    },
    // 11 muscle nodes -> gateway
    ServiceSpec {
        name: "muscle_commands",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 16,
        max_subscribers: 8,
        max_nodes: 17 + SPARE_NODES,
        buffer: 64,
    },
    // the emulated CAN bus, both directions (gateway and the drivers' side)
    ServiceSpec {
        name: "can_bus",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 4,
        max_subscribers: 8,
        max_nodes: 4 + SPARE_NODES,
        buffer: 64,
    },
    // every process -> supervisor, dashboards
    ServiceSpec {
        name: "heartbeat",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 24,
        max_subscribers: 8,
        max_nodes: 24 + SPARE_NODES,
        buffer: 64,
    },
    // supervisor -> every process (the safety state: muscle nodes go passive in a safe stop),
    // dashboards, tests; published on every transition and every 100 ms
    ServiceSpec {
        name: "supervisor_status",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 1,
        max_subscribers: 24 + SPARE_NODES,
        max_nodes: 24 + SPARE_NODES,
        buffer: 8,
    },
    ServiceSpec {
        name: "supervisor_events",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 2 + SPARE_NODES,
        buffer: 64,
    },
    // launcher, dashboards, tests -> supervisor (max_publishers: clients, max_subscribers:
    // servers)
    ServiceSpec {
        name: "supervisor_control",
        pattern: Pattern::RequestResponse,
        max_publishers: 8,
        max_subscribers: 1,
        max_nodes: 2 + SPARE_NODES,
        buffer: 8,
    },
    // fault-injection tools -> the simulated robot
    ServiceSpec {
        name: "faults",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 4,
        max_subscribers: 2,
        max_nodes: 2 + SPARE_NODES,
        buffer: 16,
    },
    // the simulated robot's drivers -> tools, tests
    ServiceSpec {
        name: "driver_status",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 2 + SPARE_NODES,
        buffer: 64,
    },
    // controller -> supervisor, every 100 ms
    ServiceSpec {
        name: "adaptive_weights",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 2,
        max_subscribers: 4,
        max_nodes: 2 + SPARE_NODES,
        buffer: 4,
    },
    // supervisor -> a (restarted) controller: the newest weights it has, every 100 ms
    ServiceSpec {
        name: "weights_checkpoint",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 1,
        max_subscribers: 4,
        max_nodes: 2 + SPARE_NODES,
        buffer: 2,
    },
    // gateway -> dashboards
    ServiceSpec {
        name: "bus_status",
        pattern: Pattern::PublishSubscribe,
        max_publishers: 1,
        max_subscribers: 8,
        max_nodes: 2 + SPARE_NODES,
        buffer: 64,
    },
    // wake-ups, one event service per kind of listener (see WAKE_*): a notification wakes
    // only the processes that wait for what was just published
    wake(WAKE_GATEWAY, 16),
    wake(WAKE_SIM, 2),
    wake(WAKE_MUSCLES, 4),
    wake(WAKE_PLANNER, 2),
    wake(WAKE_OBSERVER, 4),
    wake(WAKE_CONTROLLER, 4),
];

/// The spec of a service by name.
#[must_use]
pub fn spec(name: &str) -> Option<&'static ServiceSpec> {
    SERVICES.iter().find(|s| s.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_service_exceeds_the_iceoryx2_defaults_where_the_graph_needs_it() {
        let sensors = spec("muscle_sensors").unwrap();
        assert!(
            sensors.max_subscribers > 8 && sensors.max_nodes > 20,
            "11 muscle nodes + observer + tools"
        );
        let commands = spec("muscle_commands").unwrap();
        assert!(commands.max_publishers >= 11);
        let names: Vec<&str> = SERVICES.iter().map(|s| s.name).collect();
        let mut unique = names.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), names.len(), "service names are unique");
    }

    #[test]
    fn heartbeat_names_round_trip_and_truncate_safely() {
        let h = Heartbeat::new("muscle-node-10", 1);
        assert_eq!(h.name(), "muscle-node-10");
        let long = "é".repeat(40);
        let f = Heartbeat::name_field(&long);
        assert!(std::str::from_utf8(&f[..f.iter().position(|&b| b == 0).unwrap()]).is_ok());
    }
}
