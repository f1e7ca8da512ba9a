//! Helpers for the cross-process tests: find the workspace's binaries, start a system of them
//! under a unique prefix, stop it, and check that nothing is left in /dev/shm.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// The workspace root: `$ANTHROB_ROOT` if set (a test binary run elsewhere than where it was
/// built, with a copy of `deploy/`), else the workspace the tests were built in.
#[must_use]
pub fn root() -> PathBuf {
    match std::env::var_os("ANTHROB_ROOT") {
        Some(dir) => PathBuf::from(dir),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".."),
    }
}

/// The binaries the system tests start: the supervisor, the fault tool and every process
/// kind's (`shared_types::ProcessKind`).
#[must_use]
pub fn binaries() -> Vec<&'static str> {
    let mut b = vec!["supervisor", "anthrob-fault", "recorder"];
    b.extend(shared_types::ProcessKind::ALL.iter().map(|k| k.binary()));
    b
}

/// A binary of the workspace, in the target directory of the running test. `cargo test` does
/// not build other packages' binaries, so the first call builds them (same profile, same
/// target directory) with the cargo that runs the test: every binary and every test of the
/// workspace, so that dependency features unify as in `cargo test --workspace` and nothing but
/// the binaries themselves is compiled (a selection of packages would unify fewer features
/// and compile most dependencies a second time). The variables cargo sets for the running
/// test (its package's name, version, directory) are not passed on: build scripts that watch
/// them (`ring`'s) would otherwise run again, and everything above them be compiled again,
/// once for each package whose tests call this. With `$ANTHROB_BIN_DIR` set (prebuilt
/// binaries, e.g. in a machine without cargo) the binary is taken from there, unbuilt.
#[must_use]
pub fn binary(name: &str) -> PathBuf {
    static BUILT: std::sync::Once = std::sync::Once::new();
    if let Some(dir) = std::env::var_os("ANTHROB_BIN_DIR") {
        return PathBuf::from(dir).join(name);
    }
    BUILT.call_once(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(root()).args([
            "build",
            "--profile",
            "test",
            "--workspace",
            "--bins",
            "--tests",
        ]);
        for (key, _) in std::env::vars_os() {
            if key.to_str().is_some_and(set_for_the_running_test) {
                cmd.env_remove(key);
            }
        }
        let status = cmd.status().expect("cargo runs");
        assert!(status.success(), "building the process binaries failed");
    });
    let exe = std::env::current_exe().expect("test executable");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    dir.join(name)
}

/// Whether cargo sets the variable `key` for the test it runs (and not for itself: the
/// top-level `cargo test` saw none of these).
fn set_for_the_running_test(key: &str) -> bool {
    [
        "CARGO_PKG_",
        "CARGO_MANIFEST_",
        "CARGO_CRATE_",
        "CARGO_BIN_",
    ]
    .iter()
    .any(|p| key.starts_with(p))
        || matches!(
            key,
            "OUT_DIR" | "CARGO_PRIMARY_PACKAGE" | "CARGO_TARGET_TMPDIR" | "CARGO_RUSTC_CURRENT_DIR"
        )
}

/// The first of `tools` that is not installed, said as a test's reason to skip.
#[must_use]
pub fn missing_tool(tools: &[&str]) -> Option<String> {
    tools.iter().find_map(|tool| {
        let found = Command::new("sh")
            .args(["-c", &format!("command -v {tool}")])
            .output()
            .is_ok_and(|o| o.status.success());
        (!found).then(|| format!("`{tool}` is not installed"))
    })
}

/// Where a process's stdout and stderr went.
#[derive(Debug, Clone)]
pub struct Output {
    pub stdout: PathBuf,
    pub stderr: PathBuf,
}

impl Output {
    /// Both files' text (empty if missing), and removes them.
    #[must_use]
    pub fn take(&self) -> (String, String) {
        let read = |p: &Path| {
            let t = std::fs::read_to_string(p).unwrap_or_default();
            let _ = std::fs::remove_file(p);
            t
        };
        (read(&self.stdout), read(&self.stderr))
    }
}

/// A running system: its processes, killed (SIGTERM, then SIGKILL) when dropped.
#[derive(Debug, Default)]
pub struct System {
    pub prefix: String,
    children: Vec<(String, Child)>,
    /// The controller's gains file, if not the shipped one.
    pub controller_gains: Option<PathBuf>,
    /// The run's bus key file, handed to the sim and the gateway (none: the public key).
    pub bus_key: Option<PathBuf>,
}

impl System {
    #[must_use]
    pub fn new(tag: &str) -> Self {
        Self {
            prefix: format!("s{}{tag}", std::process::id()),
            children: Vec::new(),
            controller_gains: None,
            bus_key: None,
        }
    }

    /// A key of its own for the run's bus (owner-only, in the temporary folder), as the
    /// supervisor makes one: the sim and the gateway then take only frames sealed with it.
    ///
    /// # Panics
    /// The key file cannot be made.
    #[must_use]
    pub fn keyed(mut self) -> Self {
        let path = std::env::temp_dir().join(format!("{}-bus.key", self.prefix));
        let _ = std::fs::remove_file(&path);
        runtime::bus_key::make(&path).expect("the run's bus key");
        self.bus_key = Some(path);
        self
    }

    /// Starts `binary` with `args` plus `--prefix`.
    pub fn spawn(&mut self, name: &str, binary_name: &str, args: &[&str]) {
        self.spawn_to(name, binary_name, args, None);
    }

    /// As [`System::spawn`], with stdout and stderr to `output`'s files.
    fn spawn_to(&mut self, name: &str, binary_name: &str, args: &[&str], output: Option<&Output>) {
        let mut cmd = Command::new(binary(binary_name));
        cmd.current_dir(root())
            .args(args)
            .args(["--prefix", &self.prefix]);
        if let Some(o) = output {
            let file = |p: &Path| std::fs::File::create(p).expect("an output file in temp");
            cmd.stdout(file(&o.stdout)).stderr(file(&o.stderr));
        }
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {binary_name}: {e}"));
        self.children.push((name.to_owned(), child));
    }

    /// Starts the shoulder robot's 13 processes (sim, planner, observer, controller with
    /// adaptive DSC, 8 muscle nodes, gateway) in `mode` for `cycles` cycles; the returned tap
    /// takes the robot's ground truth of every cycle.
    pub fn start_shoulder(&mut self, mode: &str, cycles: u64) -> TruthTap {
        self.start_shoulder_with(mode, cycles, "emulated", None)
    }

    /// As [`System::start_shoulder`], with sim and gateway on `bus` (`emulated`,
    /// `socketcan:vcan0`), and the gateway's stdout and stderr in files.
    pub fn start_shoulder_on(&mut self, mode: &str, cycles: u64, bus: &str) -> (TruthTap, Output) {
        let tmp = std::env::temp_dir();
        let output = Output {
            stdout: tmp.join(format!("{}-gateway.out", self.prefix)),
            stderr: tmp.join(format!("{}-gateway.err", self.prefix)),
        };
        let truth = self.start_shoulder_with(mode, cycles, bus, Some(&output));
        (truth, output)
    }

    fn start_shoulder_with(
        &mut self,
        mode: &str,
        cycles: u64,
        bus: &str,
        gateway_output: Option<&Output>,
    ) -> TruthTap {
        let robot = "deploy/robots/anthrob-shoulder.toml";
        let model = "deploy/models/anthrob-shoulder.json";
        // listening before the sim publishes its first cycle
        let truth = TruthTap::start(&self.prefix);
        let key = self
            .bus_key
            .as_ref()
            .map(|k| k.to_string_lossy().into_owned());
        let keyed: Vec<&str> = key.iter().flat_map(|k| ["--bus-key", k.as_str()]).collect();
        let mut sim = vec!["--robot", robot, "--bus", bus, "--mode", mode];
        sim.extend(&keyed);
        self.spawn("sim", "sim", &sim);
        self.spawn("planner", "planner", &["--robot", robot]);
        self.spawn("observer", "observer", &["--robot", robot]);
        let gains = self.controller_gains.as_ref().map_or_else(
            || "deploy/gains/paper.toml".to_owned(),
            |p| p.display().to_string(),
        );
        self.spawn(
            "controller",
            "controller",
            &[
                "--robot",
                robot,
                "--model",
                model,
                "--controller",
                "ad-jfmf",
                "--gains",
                &gains,
            ],
        );
        for i in 0..8 {
            let n = i.to_string();
            self.spawn(
                &format!("muscle-node-{i}"),
                "muscle-node",
                &[
                    "--robot",
                    robot,
                    "--muscle",
                    &n,
                    "--controller",
                    "ad-jfmf",
                    "--mode",
                    mode,
                ],
            );
        }
        let cycles = cycles.to_string();
        let mut gateway = vec![
            "--robot", robot, "--cycles", &cycles, "--mode", mode, "--bus", bus,
        ];
        gateway.extend(&keyed);
        self.spawn_to("gateway", "can-gateway", &gateway, gateway_output);
        truth
    }

    /// Waits for process `name` to exit; `None` on timeout.
    pub fn wait_for(&mut self, name: &str, timeout: Duration) -> Option<std::process::ExitStatus> {
        let start = Instant::now();
        let child = &mut self.children.iter_mut().find(|(n, _)| n == name)?.1;
        while start.elapsed() < timeout {
            if let Ok(Some(status)) = child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// The processes that have exited so far.
    pub fn exited(&mut self) -> Vec<String> {
        let mut out = Vec::new();
        for (n, c) in &mut self.children {
            if !matches!(c.try_wait(), Ok(None)) {
                out.push(n.clone());
            }
        }
        out
    }

    /// SIGTERM to every process still running, then waits (SIGKILL after 5 s); then removes
    /// the system's cycle latch.
    pub fn stop(&mut self) {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        for (_, c) in &mut self.children {
            if let Ok(None) = c.try_wait() {
                let _ = kill(
                    Pid::from_raw(i32::try_from(c.id()).unwrap_or(i32::MAX)),
                    Signal::SIGTERM,
                );
            }
        }
        let start = Instant::now();
        for (_, c) in &mut self.children {
            while start.elapsed() < Duration::from_secs(5) {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        self.children.clear();
        // whoever starts a system removes its wake-up words when it has stopped (as the
        // supervisor does)
        runtime::CycleLatch::remove(&self.prefix);
    }

    /// Files of this system in /dev/shm, iceoryx2's management file aside.
    #[must_use]
    pub fn leftovers(&self) -> Vec<String> {
        runtime::leftovers(&self.prefix)
    }

    /// Removes this system's management file (after everything stopped).
    pub fn remove_management_file(&self) {
        remove_management_file(&self.prefix);
    }
}

/// Removes what is left in /dev/shm under system `prefix` (iceoryx2's management file), once
/// everything of it stopped.
pub fn remove_management_file(prefix: &str) {
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name()
                .to_string_lossy()
                .starts_with(&format!("anthrob_{prefix}_"))
            {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

impl Drop for System {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The truth of one cycle: its number, shoulder w, x, y, z and elbow.
type TruthRow = (u64, [f64; 5]);

/// The simulated robot's ground truth of every cycle (`/truth`), taken by a thread of the
/// test as the system runs: the topic keeps a second of it, so a test thread that is late
/// loses none.
#[derive(Debug)]
pub struct TruthTap {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<Vec<TruthRow>>>,
}

impl TruthTap {
    /// Starts listening on system `prefix` (returns once it does).
    #[must_use]
    pub fn start(prefix: &str) -> Self {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let (ready, listening) = std::sync::mpsc::channel();
        let (flag, prefix) = (std::sync::Arc::clone(&stop), prefix.to_owned());
        let thread = std::thread::spawn(move || {
            let rt = runtime::Runtime::new("tool-truth-tap", &prefix).expect("a node");
            let truth = rt.subscriber(shared_types::TRUTH).expect("the truth topic");
            let _ = ready.send(());
            let mut rows: Vec<TruthRow> = Vec::new();
            // asked to stop, it takes what still comes until 100 ms pass without any
            let mut quiet_since: Option<Instant> = None;
            loop {
                let stopping = flag.load(Ordering::Relaxed);
                // a new cycle's truth (in real time the drivers' own clock goes on stepping
                // the robot after the gateway's last cycle, with that cycle's number)
                let mut took = false;
                while let Ok(Some(t)) = truth.receive() {
                    // one row per cycle: the drivers' own clock may step the robot between
                    // cycles (real time)
                    if rows.last().is_some_and(|r| r.0 >= t.cycle) {
                        continue;
                    }
                    took = true;
                    let [w, x, y, z] = t.shoulder_wxyz;
                    rows.push((t.cycle, [w, x, y, z, t.elbow_rad]));
                }
                if stopping {
                    let since = *quiet_since.get_or_insert_with(Instant::now);
                    if took {
                        quiet_since = Some(Instant::now());
                    } else if since.elapsed() >= Duration::from_millis(100) {
                        return rows;
                    }
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        });
        let _ = listening.recv_timeout(Duration::from_secs(10));
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// Every cycle's truth from the first, in order (shoulder w, x, y, z, elbow): it stops
    /// listening (after 100 ms without a new one; before the system's leftovers are looked
    /// for, since its node is one of the system's). Panics when a cycle is missing (a tap that lost rows would score a wrong
    /// trajectory).
    #[must_use]
    pub fn rows(self) -> Vec<[f64; 5]> {
        let rows = self.taken();
        for (k, (cycle, _)) in rows.iter().enumerate() {
            assert_eq!(*cycle, k as u64, "the truth of cycle {k} is missing");
        }
        rows.into_iter().map(|(_, r)| r).collect()
    }

    /// Each step of the robot's truth as it came, with its cycle: a cycle whose command frame
    /// never reached the robot (a bus that went down with it in flight) has no step.
    #[must_use]
    pub fn steps(self) -> Vec<(u64, [f64; 5])> {
        self.taken()
    }

    fn taken(mut self) -> Vec<(u64, [f64; 5])> {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for TruthTap {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Mean and max |Delta q| (eq. 13) of a shoulder robot's trace against the paper trajectory.
#[must_use]
pub fn shoulder_tracking(rows: &[[f64; 5]]) -> (f64, f64) {
    use nalgebra::{Quaternion, UnitQuaternion};
    use skeleton::{Configuration, joint_error};
    let traj = trajectory::Trajectory::from_file(root().join("deploy/trajectories/paper.toml"))
        .expect("the paper trajectory");
    let (mut sum, mut max) = (0.0, 0.0f64);
    for (k, v) in rows.iter().enumerate() {
        let alpha = Configuration {
            shoulder: UnitQuaternion::new_unchecked(Quaternion::new(v[0], v[1], v[2], v[3])),
            elbow_rad: 0.0,
        };
        let r = traj.sample(k as f64 * 1e-3).restricted(false);
        let e = joint_error(&alpha, &r.alpha).norm();
        sum += e;
        max = max.max(e);
    }
    (sum / rows.len().max(1) as f64, max)
}

/// The host a real-time test runs on, watched from the test's start by a thread at the
/// highest real-time priority on each CPU (`runtime::host_watch`). A virtual machine whose
/// host holds it still for longer than a muscle node's stall bound makes the system stop
/// safely, as it must: a test then charges a safe stop to the host, resumes and goes on,
/// and still fails on anything else (a fault, a restart, a refused resume, a stop on a host
/// that never stood still). The rule is the fault suite's (`anthrob_fault::host`).
#[derive(Debug)]
pub struct HostWatched {
    watch: runtime::host_watch::HostWatch,
    from: runtime::host_watch::Mark,
}

impl HostWatched {
    /// Watches for up to `seconds` (the records' room).
    #[must_use]
    pub fn start(seconds: u64) -> Self {
        let (watch, _warnings) = runtime::host_watch::HostWatch::on_every_cpu(seconds);
        let from = watch.mark();
        Self { watch, from }
    }

    /// What the host did since the watch began.
    #[must_use]
    pub fn seen(&self) -> runtime::host_watch::HostSeen {
        self.watch.since(self.from)
    }

    /// The host's largest stillness since the watch began, if it reached the muscle nodes'
    /// stall bound: a safe stop then is the stated reaction to the host, not the test's fault.
    #[must_use]
    pub fn froze(&self) -> Option<runtime::host_watch::HostSeen> {
        let seen = self.seen();
        seen.stood_still_for(runtime::host_watch::FREEZE_BOUND_MS)
            .then_some(seen)
    }
}
