//! The deployment file: which processes, their arguments, CPU affinity and scheduling
//! priority, expanded into the list of processes to start. A loader: it reads the file and
//! the robot, trajectory, gains and model files it names, to check them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use config_file::FileError;
use serde::Deserialize;
use shared_types::realtime::RealtimeSettings;
use shared_types::{ControllerKind, ProcessKind, ProcessName};

use super::RestartPolicy;
use crate::Mode;
use crate::e2e::E2eConfig;

/// `[system]`: what the deployment runs on.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SystemSection {
    /// iceoryx2 prefix of the system (files `anthrob_<prefix>_*`); without one in the file, the
    /// user's ([`Overrides::user_prefix`]).
    #[serde(default)]
    pub prefix: String,
    pub robot: PathBuf,
    pub model: PathBuf,
    pub gains: PathBuf,
    pub trajectory: PathBuf,
    pub controller: String,
    /// `lockstep` or `realtime`.
    pub mode: String,
    /// `emulated` or `socketcan:IFACE`.
    #[serde(default = "emulated")]
    pub bus: String,
    /// Where the process binaries are (relative to the working directory).
    pub bin_dir: PathBuf,
    /// Lock every process's memory (mlockall).
    #[serde(default)]
    pub mlock: bool,
    /// How long a process has to exit after SIGTERM before it is killed.
    #[serde(default = "stop_timeout")]
    pub stop_timeout_ms: u64,
    /// How long every process has to send its first heartbeat.
    #[serde(default = "startup_timeout")]
    pub startup_timeout_ms: u64,
    /// First restart delay (doubling with each restart up to 1 s).
    #[serde(default = "restart_backoff")]
    pub restart_backoff_ms: u64,
    /// Restarts of one process allowed within `restart_window_s`; beyond, the system faults.
    #[serde(default = "restart_budget")]
    pub restart_budget: usize,
    #[serde(default = "restart_window")]
    pub restart_window_s: u64,
    /// Restarts of all the processes together allowed within `restart_window_s`; beyond,
    /// the system faults.
    #[serde(default = "system_restart_budget")]
    pub system_restart_budget: usize,
    /// The processes count the supervisor as gone when its status (every 20 ms) is older than
    /// this (a hung supervisor; its death they see at once). At least 60 ms.
    #[serde(default = "supervisor_timeout")]
    pub supervisor_timeout_ms: u64,
    /// The supervisor's own SCHED_FIFO priority (1 to 99): above what it watches, so that a
    /// busy system cannot starve it into looking gone. Normal scheduling when absent.
    #[serde(default)]
    pub supervisor_priority: Option<u8>,
}

fn supervisor_timeout() -> u64 {
    crate::watch::DEFAULT_STATUS_TIMEOUT_NS / crate::MS
}

fn restart_backoff() -> u64 {
    20
}

fn restart_budget() -> usize {
    5
}

fn restart_window() -> u64 {
    60
}

fn system_restart_budget() -> usize {
    10
}

impl SystemSection {
    /// How the processes watch the supervisor `supervisor_pid`, started at the system's
    /// cycle `system_cycle`.
    #[must_use]
    pub fn supervision_by(&self, supervisor_pid: u32, system_cycle: u64) -> crate::Supervision {
        crate::Supervision {
            status_timeout_ns: self.status_timeout_ns(),
            supervisor_pid,
            system_cycle,
        }
    }

    /// How long the supervisor's status may be silent.
    #[must_use]
    pub fn status_timeout_ns(&self) -> crate::Nanos {
        self.supervisor_timeout_ms * crate::MS
    }

    /// The supervisor's own real-time settings.
    #[must_use]
    pub fn supervisor_realtime(&self) -> RealtimeSettings {
        RealtimeSettings {
            cpu: None,
            fifo_priority: self.supervisor_priority,
            mlock: self.mlock,
        }
    }

    /// The restart policy the section gives.
    #[must_use]
    pub fn restart_policy(&self) -> RestartPolicy {
        RestartPolicy {
            backoff_ns: self.restart_backoff_ms * 1_000_000,
            backoff_max_ns: 1_000_000_000,
            budget: self.restart_budget,
            system_budget: self.system_restart_budget,
            window_ns: self.restart_window_s * 1_000_000_000,
        }
    }
}

fn emulated() -> String {
    "emulated".to_owned()
}

fn stop_timeout() -> u64 {
    3000
}

fn startup_timeout() -> u64 {
    60_000
}

/// `[[process]]`: one process, or one per muscle.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSection {
    /// The process's name (its heartbeat name); `{muscle}` in it for per-muscle processes.
    pub name: String,
    /// The binary in `bin_dir`; the name without `{muscle}`'s suffix when omitted.
    pub binary: Option<String>,
    #[serde(default)]
    pub args: Vec<String>,
    /// One process per muscle of the robot, `{muscle}` = 0, 1, ...
    #[serde(default)]
    pub per_muscle: bool,
    /// Pin to this CPU.
    pub cpu: Option<usize>,
    /// Per-muscle processes only, instead of `cpu`: muscle i's process is pinned to
    /// `cpus[i % cpus.len()]` (e.g. `[1, 0]` alternates between CPU 1 and CPU 0).
    pub cpus: Option<Vec<usize>>,
    /// SCHED_FIFO priority (1 to 99); normal scheduling when absent.
    pub priority: Option<u8>,
    /// The run is over when this process exits successfully (the gateway, after its cycles).
    #[serde(default)]
    pub completes_run: bool,
    /// Restart the process when it dies (within the restart budget); when false, its death
    /// is a fault that stops the system.
    #[serde(default)]
    pub restart: bool,
}

/// `[supervision]`: the end-to-end supervision of the 1 kHz streams ([`crate::e2e`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisionSection {
    /// Each muscle node's sensor samples, and the gateway's sensor cycles.
    #[serde(default = "sensor_stream")]
    pub sensors: E2eConfig,
    /// The muscle nodes' commands at the gateway.
    #[serde(default = "command_stream")]
    pub commands: E2eConfig,
}

fn sensor_stream() -> E2eConfig {
    E2eConfig::SENSORS
}

fn command_stream() -> E2eConfig {
    E2eConfig::COMMANDS
}

impl Default for SupervisionSection {
    fn default() -> Self {
        Self {
            sensors: E2eConfig::SENSORS,
            commands: E2eConfig::COMMANDS,
        }
    }
}

/// A deployment file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploymentFile {
    pub system: SystemSection,
    #[serde(default)]
    pub supervision: SupervisionSection,
    #[serde(rename = "process")]
    pub processes: Vec<ProcessSection>,
}

/// CPUs a process may be pinned to: those of a CPU set (`cpu`, `cpus`).
const CPU_LIMIT: usize = 1024;

/// Placeholders an argument may use.
pub const PLACEHOLDERS: [&str; 14] = [
    "prefix",
    "robot",
    "model",
    "gains",
    "trajectory",
    "controller",
    "mode",
    "bus",
    "cycles",
    "out",
    "muscle",
    "start",
    "sensor_supervision",
    "command_supervision",
];

/// One process to start.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcessSpec {
    /// Which process of the system it is (its kind, and its muscle for a muscle node): its
    /// binary follows.
    pub name: ProcessName,
    /// Its arguments but the controller's.
    pub args: Vec<String>,
    /// The high-level controller it runs or follows (`--controller`), if it takes one: a
    /// switch changes it here, and its next start has the new one.
    pub controller: Option<ControllerKind>,
    pub realtime: RealtimeSettings,
    pub completes_run: bool,
    pub restart: bool,
}

/// The flag of a process's controller.
pub const CONTROLLER_FLAG: &str = "--controller";

impl ProcessSpec {
    /// The binary it runs.
    #[must_use]
    pub fn binary(&self) -> &'static str {
        self.name.kind.binary()
    }

    /// Its command line after the program's name: its arguments, then its controller's.
    #[must_use]
    pub fn argv(&self) -> Vec<String> {
        let mut argv = self.args.clone();
        if let Some(c) = self.controller {
            argv.push(CONTROLLER_FLAG.to_owned());
            argv.push(c.name().to_owned());
        }
        argv
    }
}

/// The controller among `args` (`--controller X` or `--controller=X`), taken out of them.
fn take_controller(args: &mut Vec<String>) -> Result<Option<ControllerKind>, String> {
    let at = args
        .iter()
        .position(|a| a == CONTROLLER_FLAG || a.starts_with("--controller="));
    let Some(at) = at else {
        return Ok(None);
    };
    let value = match args[at].split_once('=') {
        Some((_, v)) => {
            let v = v.to_owned();
            args.remove(at);
            v
        }
        None if at + 1 < args.len() => {
            let v = args.remove(at + 1);
            args.remove(at);
            v
        }
        None => return Err(format!("{CONTROLLER_FLAG} without a value")),
    };
    if args
        .iter()
        .any(|a| a == CONTROLLER_FLAG || a.starts_with("--controller="))
    {
        return Err(format!("{CONTROLLER_FLAG} given twice"));
    }
    ControllerKind::from_name(&value)
        .map(Some)
        .map_err(|e| e.to_string())
}

/// What the command line changes of the file's `[system]`, and what it adds.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    pub prefix: Option<String>,
    /// The prefix of a file that names none: the user's own (`runtime::user::default_prefix`;
    /// `anthrob` where none is given).
    pub user_prefix: Option<String>,
    pub robot: Option<PathBuf>,
    pub model: Option<PathBuf>,
    pub gains: Option<PathBuf>,
    pub trajectory: Option<PathBuf>,
    pub controller: Option<String>,
    pub mode: Option<String>,
    pub bus: Option<String>,
    pub cycles: Option<u64>,
    pub bin_dir: Option<PathBuf>,
    /// The run waits in Ready for a start request (`{start}` is `on-request`, else `auto`).
    pub start_on_request: bool,
}

/// A deployment ready to start: the file's system section with the overrides applied, and
/// every process expanded.
#[derive(Debug, Clone)]
pub struct Deployment {
    pub file: PathBuf,
    pub system: SystemSection,
    pub supervision: SupervisionSection,
    pub cycles: u64,
    pub out: PathBuf,
    pub processes: Vec<ProcessSpec>,
    /// The run waits in Ready for a start request.
    pub start_on_request: bool,
    /// The controller the run starts with (`system.controller`).
    pub controller: ControllerKind,
    pub mode: Mode,
    /// The file's text and the overrides it was expanded with (for [`Deployment::pin`]).
    text: String,
    overrides: Overrides,
}

/// Where in a run's folder its fixed files are ([`Deployment::pin`]).
/// The run's bus key among its files (`run-files/`; made by the supervisor at the run's
/// start, owner-only): the gateway and the drivers seal and check every frame under it. It is
/// attached to the run's recording with the others at its end (a replay of the gateway and
/// the drivers checks their frames with it): it protects its run only.
pub const BUS_KEY_FILE: &str = "bus.key";

pub const PINNED_DIR: &str = "run-files";

/// The files of a run fixed at its start ([`Deployment::pin`]), by their name in
/// [`PINNED_DIR`].
pub const PINNED_FILES: [&str; 5] = [
    "deployment.toml",
    "robot.toml",
    "model.json",
    "gains.toml",
    "trajectory.toml",
];

/// Why a run's files could not be fixed.
#[derive(Debug, thiserror::Error)]
pub enum PinError {
    #[error("{}: cannot copy into {}: {error}", from.display(), to.display())]
    Copy {
        from: PathBuf,
        to: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: {error}", dir.display())]
    Folder { dir: PathBuf, error: std::io::Error },
    /// A copy that no longer loads as it did (the original changed while it was copied).
    #[error(transparent)]
    Load(#[from] FileError),
}

impl Deployment {
    /// Reads, checks and expands a deployment file. The robot file gives the muscle count and
    /// cycle time, the trajectory its duration (the default number of cycles).
    pub fn load(path: &Path, overrides: &Overrides, out: &Path) -> Result<Self, FileError> {
        let text = config_file::read(path)?;
        Self::from_text(&text, path, overrides, out)
    }

    /// As [`load`](Self::load), from the file's text.
    pub fn from_text(
        text: &str,
        path: &Path,
        overrides: &Overrides,
        out: &Path,
    ) -> Result<Self, FileError> {
        let file: DeploymentFile = config_file::parse(text, path)?;
        let mut system = file.system;
        let o = overrides.clone();
        system.prefix = o.prefix.unwrap_or(system.prefix);
        if system.prefix.is_empty() {
            system.prefix = o.user_prefix.unwrap_or_else(|| "anthrob".to_owned());
        }
        system.robot = o.robot.unwrap_or(system.robot);
        system.model = o.model.unwrap_or(system.model);
        system.gains = o.gains.unwrap_or(system.gains);
        system.trajectory = o.trajectory.unwrap_or(system.trajectory);
        system.controller = o.controller.unwrap_or(system.controller);
        system.mode = o.mode.unwrap_or(system.mode);
        system.bus = o.bus.unwrap_or(system.bus);
        system.bin_dir = o.bin_dir.unwrap_or(system.bin_dir);
        let bad = |field: &str, reason: String| FileError::invalid(path, field, reason);
        if !shared_types::valid_prefix(&system.prefix) {
            return Err(bad(
                "system.prefix",
                format!(
                    "`{}`: letters, digits, `_`, `-`, at most 32 characters",
                    system.prefix
                ),
            ));
        }
        let controller = ControllerKind::from_name(&system.controller)
            .map_err(|e| bad("system.controller", e.to_string()))?;
        let Some(mode) = Mode::from_name(&system.mode) else {
            return Err(bad(
                "system.mode",
                format!("`{}`: lockstep or realtime", system.mode),
            ));
        };
        if system.bus != "emulated" && !system.bus.starts_with("socketcan:") {
            return Err(bad(
                "system.bus",
                format!("`{}`: emulated or socketcan:IFACE", system.bus),
            ));
        }
        let min_ms = crate::watch::MIN_STATUS_TIMEOUT_NS / crate::MS;
        if system.supervisor_timeout_ms < min_ms || system.supervisor_timeout_ms > 60_000 {
            return Err(bad(
                "system.supervisor_timeout_ms",
                format!(
                    "{}: {min_ms} to 60000 ms (the status comes every 20 ms)",
                    system.supervisor_timeout_ms
                ),
            ));
        }
        if let Some(pr) = system.supervisor_priority
            && !(1..=99).contains(&pr)
        {
            return Err(bad(
                "system.supervisor_priority",
                format!("{pr}: a SCHED_FIFO priority is 1 to 99"),
            ));
        }
        if system.system_restart_budget == 0 {
            return Err(bad(
                "system.system_restart_budget",
                "0 would fault the system at the first restart: give the restarts of all the processes allowed within restart_window_s".into(),
            ));
        }
        if system.restart_window_s == 0 {
            return Err(bad(
                "system.restart_window_s",
                "0 would switch the restart budget off: give the window the budget counts in (s)"
                    .into(),
            ));
        }
        if system.stop_timeout_ms == 0 || system.startup_timeout_ms == 0 {
            return Err(bad(
                "system.stop_timeout_ms",
                "timeouts must be positive".into(),
            ));
        }
        // the robot and trajectory must load: their errors name their own files, and a file
        // given on the command line is the flag's fault, not the deployment file's
        let given = |field: &'static str| match field {
            "system.robot" => overrides.robot.is_some().then_some("--robot"),
            "system.model" => overrides.model.is_some().then_some("--model"),
            "system.gains" => overrides.gains.is_some().then_some("--gains"),
            "system.trajectory" => overrides.trajectory.is_some().then_some("--trajectory"),
            _ => None,
        };
        let bad_file = |field: &'static str, reason: String| match given(field) {
            Some(flag) => FileError::Flag {
                flag: flag.to_owned(),
                reason,
            },
            None => bad(field, reason),
        };
        let robot = robot_description::Robot::from_file(&system.robot)
            .map_err(|e| bad_file("system.robot", e.to_string()))?;
        let traj = trajectory::Trajectory::from_file(&system.trajectory)
            .map_err(|e| bad_file("system.trajectory", e.to_string()))?;
        controllers::Gains::from_file(&system.gains)
            .map_err(|e| bad_file("system.gains", e.to_string()))?;
        let model = muscle_model::MuscleModel::load(&system.model)
            .map_err(|e| bad_file("system.model", e.to_string()))?;
        model.matches(&robot).map_err(|e| {
            bad_file(
                "system.model",
                format!(
                    "{}: {e} (a model learnt for another robot: `anthrob learn --robot {}`)",
                    system.model.display(),
                    system.robot.display()
                ),
            )
        })?;
        if robot.elbow.is_some() && !traj.has_elbow() {
            return Err(bad_file(
                "system.trajectory",
                format!(
                    "{}: the robot has an elbow but the trajectory gives no elbow angles",
                    system.trajectory.display()
                ),
            ));
        }
        let cycles = o
            .cycles
            .unwrap_or_else(|| (traj.duration_s() / robot.driver.cycle_s).round() as u64);
        if cycles == 0 {
            return Err(bad("cycles", "a run needs at least one cycle".into()));
        }
        for (key, c) in [
            ("supervision.sensors", file.supervision.sensors),
            ("supervision.commands", file.supervision.commands),
        ] {
            c.check().map_err(|e| bad(key, e.to_string()))?;
        }
        if file.processes.is_empty() {
            return Err(bad("process", "no processes".into()));
        }
        let mut values: BTreeMap<&str, String> = BTreeMap::new();
        values.insert("prefix", system.prefix.clone());
        values.insert("robot", system.robot.display().to_string());
        values.insert("model", system.model.display().to_string());
        values.insert("gains", system.gains.display().to_string());
        values.insert("trajectory", system.trajectory.display().to_string());
        values.insert("controller", system.controller.clone());
        values.insert("mode", system.mode.clone());
        values.insert("bus", system.bus.clone());
        values.insert("cycles", cycles.to_string());
        values.insert("out", out.display().to_string());
        values.insert("sensor_supervision", file.supervision.sensors.to_string());
        values.insert("command_supervision", file.supervision.commands.to_string());
        values.insert(
            "start",
            if o.start_on_request {
                "on-request"
            } else {
                "auto"
            }
            .to_owned(),
        );
        let mut processes = Vec::new();
        let mut completes = 0;
        for (n, p) in file.processes.iter().enumerate() {
            let field = |f: &str| format!("process[{n}].{f}");
            let binary = p.binary.clone().unwrap_or_else(|| {
                p.name
                    .trim_end_matches("{muscle}")
                    .trim_end_matches('-')
                    .to_owned()
            });
            if ProcessKind::of_binary(&binary).is_none() {
                let known: Vec<&str> = ProcessKind::ALL.iter().map(|k| k.binary()).collect();
                return Err(bad(
                    &field("binary"),
                    format!("unknown process `{binary}` (one of {})", known.join(", ")),
                ));
            }
            if p.per_muscle != p.name.contains("{muscle}") {
                return Err(bad(
                    &field("name"),
                    format!(
                        "`{}`: a per-muscle process has `{{muscle}}` in its name, and only it",
                        p.name
                    ),
                ));
            }
            if let Some(pr) = p.priority
                && !(1..=99).contains(&pr)
            {
                return Err(bad(
                    &field("priority"),
                    format!("{pr}: a SCHED_FIFO priority is 1 to 99"),
                ));
            }
            if let Some(cpu) = p.cpu
                && cpu >= CPU_LIMIT
            {
                return Err(bad(&field("cpu"), format!("{cpu}: no such CPU")));
            }
            if let Some(cpus) = &p.cpus {
                let reason = if !p.per_muscle {
                    Some("only a per-muscle process has `cpus` (the others have `cpu`)".to_owned())
                } else if p.cpu.is_some() {
                    Some("`cpu` and `cpus` together: give one of them".to_owned())
                } else if cpus.is_empty() {
                    Some("empty: give at least one CPU".to_owned())
                } else {
                    cpus.iter()
                        .find(|c| **c >= CPU_LIMIT)
                        .map(|c| format!("{c}: no such CPU"))
                };
                if let Some(reason) = reason {
                    return Err(bad(&field("cpus"), reason));
                }
            }
            completes += usize::from(p.completes_run);
            if p.completes_run && p.restart {
                return Err(bad(
                    &field("restart"),
                    "the process that completes the run is not restarted (it owns the cycle)"
                        .into(),
                ));
            }
            let instances: Vec<Option<usize>> = if p.per_muscle {
                (0..robot.muscle_count()).map(Some).collect()
            } else {
                vec![None]
            };
            for muscle in instances {
                let mut v = values.clone();
                if let Some(i) = muscle {
                    v.insert("muscle", i.to_string());
                }
                let expand = |s: &str, what: String| -> Result<String, FileError> {
                    substitute(s, &v).map_err(|reason| bad(&what, reason))
                };
                let text = expand(&p.name, field("name"))?;
                let name = ProcessName::parse(&text)
                    .filter(|n| n.kind.binary() == binary)
                    .ok_or_else(|| {
                        bad(
                            &field("name"),
                            format!(
                                "`{text}`: `{binary}` runs the process named `{binary}{}`",
                                if p.per_muscle { "-{muscle}" } else { "" }
                            ),
                        )
                    })?;
                let mut args = Vec::new();
                for (j, a) in p.args.iter().enumerate() {
                    args.push(expand(a, field(&format!("args[{j}]")))?);
                }
                args.push("--prefix".into());
                args.push(system.prefix.clone());
                // the two ends of the bus seal and check its frames under the run's key
                if matches!(name.kind, ProcessKind::Gateway | ProcessKind::Sim) {
                    args.push("--bus-key".into());
                    args.push(
                        out.join(PINNED_DIR)
                            .join(BUS_KEY_FILE)
                            .display()
                            .to_string(),
                    );
                }
                if processes.iter().any(|q: &ProcessSpec| q.name == name) {
                    return Err(bad(&field("name"), format!("`{text}` is started twice")));
                }
                let controller =
                    take_controller(&mut args).map_err(|reason| bad(&field("args"), reason))?;
                processes.push(ProcessSpec {
                    name,
                    args,
                    controller,
                    realtime: RealtimeSettings {
                        cpu: match (&p.cpus, muscle) {
                            (Some(cpus), Some(i)) if !cpus.is_empty() => Some(cpus[i % cpus.len()]),
                            _ => p.cpu,
                        },
                        fifo_priority: p.priority,
                        mlock: system.mlock,
                    },
                    completes_run: p.completes_run,
                    restart: p.restart,
                });
            }
        }
        if completes != 1 {
            return Err(bad(
                "process",
                format!(
                    "exactly one process has `completes_run = true` (the gateway), not {completes}"
                ),
            ));
        }
        Ok(Self {
            file: path.to_owned(),
            system,
            supervision: file.supervision,
            cycles,
            out: out.to_owned(),
            processes,
            start_on_request: o.start_on_request,
            controller,
            mode,
            text: text.to_owned(),
            overrides: overrides.clone(),
        })
    }

    /// The run in its folder `out` with its files fixed at its start: the deployment, robot,
    /// model, gains and trajectory files copied into `out/`[`PINNED_DIR`] (the copies
    /// read-only, their SHA-256 in its `SHA256SUMS`, as `sha256sum -c` reads it), and the
    /// deployment expanded again on the copies (and on `out`). Every process, and every
    /// restart of one during the run, then reads the files the run started with, whatever
    /// becomes of the originals.
    ///
    /// # Errors
    /// A folder or copy that cannot be written, or a copy that does not load.
    /// The deployment with every process's real-time settings (and the supervisor's own)
    /// within what the user may apply ([`RealtimeSettings::within`]), and what was left out:
    /// said once by the supervisor, not by each process.
    #[must_use]
    pub fn within(
        mut self,
        permitted: &shared_types::realtime::Permitted,
    ) -> (Self, shared_types::realtime::LeftOut) {
        let (own, mut left) = self.system.supervisor_realtime().within(permitted);
        self.system.supervisor_priority = own.fifo_priority;
        self.system.mlock = own.mlock;
        for p in &mut self.processes {
            let (kept, out) = p.realtime.within(permitted);
            p.realtime = kept;
            left = left.or(out);
        }
        (self, left)
    }

    pub fn pin(&self, out: &Path) -> Result<Self, PinError> {
        use std::fmt::Write as _;
        use std::os::unix::fs::PermissionsExt as _;
        let dir = &out.join(PINNED_DIR);
        std::fs::create_dir_all(dir).map_err(|source| PinError::Folder {
            dir: dir.to_owned(),
            error: source,
        })?;
        let s = &self.system;
        let sources: [(&str, Option<&Path>); 5] = [
            (PINNED_FILES[0], None),
            (PINNED_FILES[1], Some(&s.robot)),
            (PINNED_FILES[2], Some(&s.model)),
            (PINNED_FILES[3], Some(&s.gains)),
            (PINNED_FILES[4], Some(&s.trajectory)),
        ];
        let mut sums = String::new();
        for (name, from) in sources {
            let to = dir.join(name);
            let bytes = match from {
                None => self.text.as_bytes().to_vec(),
                Some(f) => std::fs::read(f).map_err(|source| PinError::Copy {
                    from: f.to_owned(),
                    to: to.clone(),
                    error: source,
                })?,
            };
            let copy_error = |source| PinError::Copy {
                from: from.unwrap_or(&self.file).to_owned(),
                to: to.clone(),
                error: source,
            };
            // a copy of an earlier pin in the same folder is read-only: replaced, not written
            let _ = std::fs::remove_file(&to);
            std::fs::write(&to, &bytes).map_err(copy_error)?;
            std::fs::set_permissions(&to, std::fs::Permissions::from_mode(0o444))
                .map_err(copy_error)?;
            let _ = writeln!(sums, "{}  {name}", sha256_hex(&bytes));
        }
        std::fs::write(dir.join("SHA256SUMS"), sums).map_err(|source| PinError::Folder {
            dir: dir.to_owned(),
            error: source,
        })?;
        let overrides = Overrides {
            robot: Some(dir.join(PINNED_FILES[1])),
            model: Some(dir.join(PINNED_FILES[2])),
            gains: Some(dir.join(PINNED_FILES[3])),
            trajectory: Some(dir.join(PINNED_FILES[4])),
            ..self.overrides.clone()
        };
        Ok(Self::from_text(
            &self.text,
            &dir.join(PINNED_FILES[0]),
            &overrides,
            out,
        )?)
    }

    /// The names of the processes, in start order.
    #[must_use]
    pub fn names(&self) -> Vec<String> {
        self.processes.iter().map(|p| p.name.to_string()).collect()
    }
}

/// `s` with every `{name}` replaced by its value; an unknown or unavailable name is an error.
pub fn substitute(s: &str, values: &BTreeMap<&str, String>) -> Result<String, String> {
    let mut out = String::new();
    let mut rest = s;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let Some(close) = rest[open..].find('}') else {
            return Err(format!("`{s}`: unclosed `{{`"));
        };
        let key = &rest[open + 1..open + close];
        match values.get(key) {
            Some(v) => out.push_str(v),
            None if PLACEHOLDERS.contains(&key) => {
                return Err(format!(
                    "`{s}`: `{{{key}}}` is only known in per-muscle processes"
                ));
            }
            None => {
                return Err(format!(
                    "`{s}`: unknown placeholder `{{{key}}}` (known: {})",
                    PLACEHOLDERS.join(", ")
                ));
            }
        }
        rest = &rest[open + close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

#[cfg(test)]
#[path = "deployment_tests.rs"]
mod tests;

/// The SHA-256 of `bytes` in hex (as `sha256sum` prints it).
#[must_use]
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest as _;
    use std::fmt::Write as _;
    sha2::Sha256::digest(bytes)
        .iter()
        .fold(String::with_capacity(64), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
}
