//! The system watched and commanded from another host, through the tunnel (`services/tunnel`,
//! iceoryx2 over Zenoh). The robot's side (the shoulder's 13 processes, its tunnel) runs in
//! this machine's network namespace; the remote host is a network namespace of its own, joined
//! by a veth pair on addresses of the test's own, with its own `/dev/shm` and iceoryx2 folder
//! (a mount namespace with private tmpfs: iceoryx2's files are not shared, so whatever the
//! remote side sees came over the link; the rest of `/tmp` stays, for a checkout may be there). There run the remote tunnel, a recorder and the dashboard in tmux.
//!
//! The link is mutual TLS under an authority the test makes (`tunnel certs`). Checked: a
//! remote host with another authority's certificate, or with none (a plain link), gets no
//! link; the remote dashboard lists the processes and its chart moves; a safe stop and a
//! resume sent from the remote host are taken; the link cut (the veth down) is said on the
//! dashboard ("LINK LOST"), a request then fails with why, and the link restored is said too;
//! the robot's side notices nothing (no alarm, no restart, its run completes); the remote
//! recording marks the gap. Needs root (namespaces, `ip`, `unshare`, `nsenter`, `tmux`); where
//! namespaces cannot be made it says why and passes without checking.
//!
//! Recipe by hand: `cargo test -p system-tests --test remote -- --nocapture`.

use std::fmt::Write as _;
use std::io::BufRead as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use system_tests::{HostWatched, binary, root};

const ROBOT: &str = "deploy/robots/anthrob-shoulder.toml";

/// This test's namespace, veth pair and addresses (from its pid: two runs never meet).
struct Net {
    ns: String,
    here: String,
    there: String,
    robot_ip: String,
    remote_ip: String,
}

impl Net {
    fn new() -> Self {
        let id = std::process::id();
        let x = 1 + id % 250;
        Self {
            ns: format!("anthrob-remote-{id}"),
            here: format!("anr{}", id % 100_000),
            there: format!("anf{}", id % 100_000),
            robot_ip: format!("10.231.{x}.1"),
            remote_ip: format!("10.231.{x}.2"),
        }
    }

    fn ip(args: &[&str]) -> Result<(), String> {
        let out = Command::new("ip")
            .args(args)
            .output()
            .map_err(|e| format!("`ip` cannot run: {e}"))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(format!(
                "ip {}: {}",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr).trim()
            ))
        }
    }

    /// The namespace and the pair, addressed and up; why not, if it cannot be made.
    fn make(&self) -> Result<(), String> {
        Self::ip(&["netns", "add", &self.ns])?;
        Self::ip(&[
            "link",
            "add",
            &self.here,
            "type",
            "veth",
            "peer",
            "name",
            &self.there,
        ])?;
        Self::ip(&["link", "set", &self.there, "netns", &self.ns])?;
        Self::ip(&[
            "addr",
            "add",
            &format!("{}/24", self.robot_ip),
            "dev",
            &self.here,
        ])?;
        Self::ip(&["link", "set", &self.here, "up"])?;
        let inside = |args: &[&str]| {
            let mut a = vec!["netns", "exec", &self.ns, "ip"];
            a.extend_from_slice(args);
            Self::ip(&a)
        };
        inside(&[
            "addr",
            "add",
            &format!("{}/24", self.remote_ip),
            "dev",
            &self.there,
        ])?;
        inside(&["link", "set", &self.there, "up"])?;
        inside(&["link", "set", "lo", "up"])?;
        Ok(())
    }

    fn link(&self, up: bool) {
        Self::ip(&["link", "set", &self.here, if up { "up" } else { "down" }]).expect("veth");
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        // deleting the namespace removes its end of the pair, and the pair with it
        let _ = Self::ip(&["netns", "del", &self.ns]);
        let _ = Self::ip(&["link", "del", &self.here]);
    }
}

/// The remote host: a process holding the namespace's network and mounts (private tmpfs on
/// /dev/shm and on iceoryx2's folder, not on all of /tmp: the checkout and its binaries
/// may be under /tmp), and the processes started in it.
struct RemoteHost {
    holder: Child,
    /// In a cell: started and stopped while the dashboard's pane is read.
    children: std::cell::RefCell<Vec<Child>>,
    /// The tmux servers started in it (their sockets), ended with it: pass or fail, nothing
    /// of the test keeps running.
    tmux_servers: Vec<PathBuf>,
}

impl RemoteHost {
    fn start(net: &Net) -> Result<Self, String> {
        // iceoryx2's folder of the user (root here), owner-only as the runtime requires
        let ipc = runtime::user::iceoryx2_root();
        let holder = Command::new("ip")
            .args(["netns", "exec", &net.ns, "unshare", "--mount", "--propagation", "private"])
            .args([
                "sh",
                "-c",
                &format!(
                    "mkdir -p {ipc} && mount -t tmpfs tmpfs /dev/shm && mount -t tmpfs -o mode=700 tmpfs {ipc} && echo ready && exec sleep 3600",
                    ipc = ipc.display()
                ),
            ])
            .stdout(Stdio::piped())
            .spawn()
            .map_err(|e| format!("unshare cannot run: {e}"))?;
        let mut host = Self {
            holder,
            children: std::cell::RefCell::new(Vec::new()),
            tmux_servers: Vec::new(),
        };
        let mut line = String::new();
        let stdout = host.holder.stdout.take().ok_or("no stdout")?;
        std::io::BufReader::new(stdout)
            .read_line(&mut line)
            .map_err(|e| e.to_string())?;
        if line.trim() != "ready" {
            return Err(
                "the remote host's private /dev/shm and iceoryx2 folder could not be mounted"
                    .into(),
            );
        }
        Ok(host)
    }

    /// A command run inside the remote host.
    fn command(&self, program: &Path) -> Command {
        let mut c = Command::new("nsenter");
        let wd = root();
        c.args(["-t", &self.holder.id().to_string(), "-n", "-m"])
            .arg(format!("--wd={}", wd.display()))
            .arg("--")
            .arg(program);
        c
    }

    /// Starts `program` in the remote host; its index (for [`Self::stop`]).
    fn spawn(&self, program: &Path, args: &[&str], log: &Path) -> usize {
        let file = std::fs::File::create(log).unwrap();
        let child = self
            .command(program)
            .args(args)
            .stdout(file.try_clone().unwrap())
            .stderr(file)
            .spawn()
            .expect("nsenter runs");
        let mut children = self.children.borrow_mut();
        children.push(child);
        children.len() - 1
    }

    /// Ends the process `spawn` gave `index` (SIGINT, then SIGKILL after 5 s).
    fn stop(&self, index: usize) {
        let mut children = self.children.borrow_mut();
        let c = &mut children[index];
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(c.id().cast_signed()),
            nix::sys::signal::Signal::SIGINT,
        );
        let end = Instant::now() + Duration::from_secs(5);
        while c.try_wait().ok().flatten().is_none() && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = c.kill();
        let _ = c.wait();
    }

    /// A tmux server on `socket` to end with the host (before its first session).
    fn own_tmux_server(&mut self, socket: &Path) {
        self.tmux_servers.push(socket.to_owned());
    }

    fn tmux(&self, socket: &Path, args: &[&str]) -> std::process::Output {
        self.command(Path::new("tmux"))
            .arg("-S")
            .arg(socket)
            .args(args)
            .output()
            .expect("tmux runs (apt-get install tmux)")
    }
}

impl Drop for RemoteHost {
    fn drop(&mut self) {
        // the dashboard's tmux server, and the dashboard with it
        for socket in &self.tmux_servers {
            let _ = self.tmux(socket, &["kill-server"]);
        }
        let children = self.children.get_mut();
        for c in children.iter_mut() {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(c.id().cast_signed()),
                nix::sys::signal::Signal::SIGINT,
            );
        }
        let end = Instant::now() + Duration::from_secs(5);
        for c in children.iter_mut() {
            while c.try_wait().ok().flatten().is_none() && Instant::now() < end {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = self.holder.kill();
        let _ = self.holder.wait();
    }
}

/// A child of the robot's side, ended with SIGINT (then SIGKILL) when dropped.
struct Local(Child);

impl Drop for Local {
    fn drop(&mut self) {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.0.id().cast_signed()),
            nix::sys::signal::Signal::SIGINT,
        );
        let end = Instant::now() + Duration::from_secs(10);
        while self.0.try_wait().ok().flatten().is_none() && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait_until(what: &str, timeout: Duration, ok: impl FnMut() -> Option<String>) -> String {
    wait_until_or(what, timeout, ok, String::new)
}

/// [`wait_until`], with what `said` tells (the pane, the logs) in the failure.
fn wait_until_or(
    what: &str,
    timeout: Duration,
    mut ok: impl FnMut() -> Option<String>,
    said: impl Fn() -> String,
) -> String {
    let start = Instant::now();
    loop {
        if let Some(v) = ok() {
            eprintln!("{what}: after {} ms", start.elapsed().as_millis());
            return v;
        }
        assert!(
            start.elapsed() < timeout,
            "{what}: not within {} s\n{}",
            timeout.as_secs(),
            said()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The last lines of every log in `dir`, for a failure's message.
fn logs(dir: &Path) -> String {
    let mut out = String::new();
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "log" || x == "err"))
        .collect();
    files.sort();
    for path in files {
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let lines: Vec<_> = text.lines().collect();
        let tail = lines[lines.len().saturating_sub(15)..].join("\n");
        let _ = writeln!(out, "---- {}\n{tail}", path.display());
    }
    out
}

fn why_not_root() -> Option<String> {
    if !nix::unistd::geteuid().is_root() {
        return Some("not root: network and mount namespaces need it".into());
    }
    system_tests::missing_tool(&["ip", "unshare", "nsenter", "tmux"])
}

/// The tunnel file in `dir`: mutual TLS under an authority of its own, made by `tunnel
/// certs` into `dir/certs` (`tls`), or a plain link that carries no commands.
fn tunnel_file(dir: &Path, net: &Net, tls: bool) -> PathBuf {
    let port = 17_000 + std::process::id() % 1000;
    let (proto, commands, section) = if tls {
        (
            "tls",
            "commands = [\"safe-stop\", \"resume\"]",
            "[tls]\nfolder = \"certs\"\n",
        )
    } else {
        ("tcp", "", "")
    };
    let text = format!(
        r#"[robot]
connect = ["{proto}/{remote}:{port}"]
{commands}
hosts = ["lab"]

[remote]
name = "lab"
listen = ["{proto}/{remote}:{port}"]

{section}"#,
        remote = net.remote_ip
    );
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("tunnel.toml");
    std::fs::write(&path, text).unwrap();
    if tls {
        let made = Command::new(binary("tunnel"))
            .args(["certs", "--config"])
            .arg(&path)
            .output()
            .unwrap();
        assert!(
            made.status.success(),
            "tunnel certs: {}",
            String::from_utf8_lossy(&made.stderr)
        );
    }
    path
}

#[test]
fn the_system_is_watched_and_safely_stopped_from_another_host_through_the_tunnel() {
    if let Some(why) = why_not_root() {
        eprintln!("skipped: {why}");
        return;
    }
    let net = Net::new();
    if let Err(why) = net.make() {
        eprintln!("skipped: the namespaces cannot be made here: {why}");
        return;
    }
    // a host that stands still makes the robot stop safely, as it must: such a stop is the
    // host's, resumed on the robot's host; anything else the robot does is the test's
    let host = HostWatched::start(600);
    let dir =
        PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("remote-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut remote = match RemoteHost::start(&net) {
        Ok(r) => r,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    let tunnel = tunnel_file(&dir, &net, true);
    let tunnel_arg = tunnel.to_string_lossy().into_owned();
    // a host that is not the lab's: the same file, certificates of another authority; and
    // one with no certificate at all (a plain link)
    let impostor = tunnel_file(&dir.join("impostor"), &net, true);
    let plain = tunnel_file(&dir.join("plain"), &net, false);
    let prefix = format!("r{}", std::process::id());

    // the remote host: first the impostor's tunnel, a recorder, the dashboard in tmux
    let impostor_tunnel = remote.spawn(
        &binary("tunnel"),
        &[
            "remote",
            "--prefix",
            &prefix,
            "--config",
            &impostor.to_string_lossy(),
        ],
        &dir.join("tunnel-impostor.log"),
    );
    let recording = dir.join("remote.mcap");
    let recorder = remote.spawn(
        &binary("recorder"),
        &[
            "--prefix",
            &prefix,
            "--out",
            &recording.to_string_lossy(),
            "--robot",
            ROBOT,
        ],
        &dir.join("recorder.log"),
    );
    let socket = dir.join("tmux.sock");
    remote.own_tmux_server(&socket);
    let dash = format!(
        "cd {} && {} --prefix {prefix} --robot {ROBOT}",
        root().display(),
        binary("anthrob-tui").display()
    );
    let started = remote.tmux(
        &socket,
        &[
            "new-session",
            "-d",
            "-s",
            "dash",
            "-x",
            "150",
            "-y",
            "42",
            &dash,
        ],
    );
    assert!(
        started.status.success(),
        "tmux: {}",
        String::from_utf8_lossy(&started.stderr)
    );
    let pane = || {
        String::from_utf8_lossy(
            &remote
                .tmux(&socket, &["capture-pane", "-p", "-t", "dash"])
                .stdout,
        )
        .into_owned()
    };

    // the robot's host: the system, then its tunnel
    let out = dir.join("run");
    let log_path = dir.join("supervisor.log");
    let log = std::fs::File::create(&log_path).unwrap();
    let bin_dir = binary("sim").parent().unwrap().to_owned();
    let system = Local(
        Command::new(binary("supervisor"))
            .current_dir(root())
            .args(["--deployment", "deploy/anthrob.toml", "--robot", ROBOT])
            .args([
                "--model",
                "deploy/models/anthrob-shoulder.json",
                "--mode",
                "realtime",
            ])
            .args(["--cycles", "600000", "--prefix", &prefix])
            .arg("--bin-dir")
            .arg(&bin_dir)
            .arg("--out")
            .arg(&out)
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .expect("the supervisor starts"),
    );
    let tunnel_log = dir.join("tunnel-robot.log");
    let robot_tunnel = Local(
        Command::new(binary("tunnel"))
            .current_dir(root())
            .args(["robot", "--prefix", &prefix, "--config", &tunnel_arg])
            .stdout(std::fs::File::create(&tunnel_log).unwrap())
            .stderr(std::fs::File::create(dir.join("tunnel-robot.err")).unwrap())
            .spawn()
            .expect("the robot's tunnel starts"),
    );

    let dashboard_and_logs = || format!("---- the remote dashboard\n{}\n{}", pane(), logs(&dir));
    // neither the impostor nor a host without a certificate gets a link (the robot's tunnel
    // tries again every second)
    for (what, file) in [
        ("another authority's certificate", None),
        ("no certificate", Some(&plain)),
    ] {
        let index = match file {
            None => impostor_tunnel,
            Some(f) => remote.spawn(
                &binary("tunnel"),
                &[
                    "remote",
                    "--prefix",
                    &prefix,
                    "--config",
                    &f.to_string_lossy(),
                ],
                &dir.join("tunnel-plain.log"),
            ),
        };
        let end = Instant::now() + Duration::from_secs(6);
        while Instant::now() < end {
            let p = pane();
            assert!(
                !p.contains("link up") && !p.contains("muscle-node"),
                "a remote host with {what} got a link:\n{p}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        println!("a remote host with {what}: no link in 6 s");
        remote.stop(index);
    }
    remote.spawn(
        &binary("tunnel"),
        &["remote", "--prefix", &prefix, "--config", &tunnel_arg],
        &dir.join("tunnel-remote.log"),
    );
    let p = wait_until_or(
        "the remote dashboard shows the 13 processes",
        Duration::from_mins(1),
        || {
            let p = pane();
            (p.contains("link up (lab)")
                && p.contains("13/13 processes alive")
                && p.contains("muscle-node-7"))
            .then_some(p)
        },
        dashboard_and_logs,
    );
    println!("---- the remote dashboard\n{}", p.trim_end());

    // the chart moves
    remote.tmux(&socket, &["send-keys", "-t", "dash", "2"]);
    let first = wait_until(
        "the control view's joint error",
        Duration::from_secs(10),
        || {
            let p = pane();
            p.contains("|dq| = ").then_some(p)
        },
    );
    std::thread::sleep(Duration::from_millis(1500));
    let second = pane();
    let chart = |p: &str| p.lines().skip(3).take(20).collect::<Vec<_>>().join("\n");
    assert_ne!(
        chart(&first),
        chart(&second),
        "the remote chart moves:\n{first}\n{second}"
    );

    let ctl = |args: &[&str]| {
        let o = remote
            .command(&binary("anthrob"))
            .args(["ctl", "--prefix", &prefix])
            .args(args)
            .output()
            .unwrap();
        (
            o.status.success(),
            format!(
                "{}{}",
                String::from_utf8_lossy(&o.stdout),
                String::from_utf8_lossy(&o.stderr)
            ),
        )
    };
    let local_state = || {
        let o = Command::new(binary("anthrob"))
            .current_dir(root())
            .args(["ctl", "--prefix", &prefix, "status"])
            .output()
            .unwrap();
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .next()
            .unwrap_or_default()
            .to_owned()
    };
    // the robot runs on; a safe stop only on a host that stood still, resumed there
    let robot_runs = |what: &str| {
        let state = local_state();
        if state.contains("running") {
            return;
        }
        let gap_ms = host.seen().largest_gap_ms;
        assert!(
            host.froze().is_some() && state.contains("safe-stop"),
            "{what}: {state} (the host's largest gap {gap_ms:.1} ms)"
        );
        println!("{what}: {state}, on a host that stood still {gap_ms:.0} ms: resumed here");
        let o = Command::new(binary("anthrob"))
            .current_dir(root())
            .args(["ctl", "--prefix", &prefix, "resume"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        wait_until(what, Duration::from_secs(10), || {
            let state = local_state();
            state.contains("running").then_some(state)
        });
    };

    // a safe stop from the remote host, taken on the robot's; then a resume
    let (ok, said) = ctl(&["safe-stop"]);
    assert!(
        ok && said.contains("accepted"),
        "the remote safe stop: {said}"
    );
    assert!(
        local_state().contains("safe-stop"),
        "the robot is in a safe stop: {}",
        local_state()
    );
    wait_until(
        "the remote dashboard shows the safe stop",
        Duration::from_secs(5),
        || {
            pane()
                .contains("safe-stop")
                .then_some(())
                .map(|()| String::new())
        },
    );
    let (ok, said) = ctl(&["resume"]);
    assert!(ok && said.contains("accepted"), "the remote resume: {said}");
    // what the robot does not allow from remote hosts is refused there
    let (ok, said) = ctl(&["stop"]);
    assert!(
        !ok && said.contains("not allowed from remote hosts"),
        "{said}"
    );
    robot_runs("the robot runs after the remote resume");

    // the link cut: said on the remote side; a request then fails with why
    net.link(false);
    let lost = wait_until_or(
        "LINK LOST on the remote dashboard",
        Duration::from_secs(10),
        || {
            let p = pane();
            p.contains("LINK LOST").then_some(p)
        },
        dashboard_and_logs,
    );
    println!("---- the link cut\n{}", lost.trim_end());
    let (ok, said) = ctl(&["safe-stop"]);
    assert!(
        !ok && said.contains("the link to the robot is lost"),
        "{said}"
    );
    robot_runs("the robot goes on without the link");
    std::thread::sleep(Duration::from_secs(2));

    // restored: said again
    net.link(true);
    let back = wait_until_or(
        "the link back on the remote dashboard",
        Duration::from_secs(30),
        || {
            let p = pane();
            (p.contains("link up (lab)") && !p.contains("LINK LOST")).then_some(p)
        },
        dashboard_and_logs,
    );
    println!("---- the link back\n{}", back.trim_end());
    let (ok, said) = ctl(&["safe-stop"]);
    assert!(
        ok && said.contains("accepted"),
        "after the link's return: {said}"
    );
    let (ok, said) = ctl(&["resume"]);
    assert!(ok, "{said}");

    // the run ends on the robot's host; the robot's side noticed nothing of the link
    let stopped = Command::new(binary("anthrob"))
        .current_dir(root())
        .args(["ctl", "--prefix", &prefix, "stop"])
        .output()
        .unwrap();
    assert!(
        stopped.status.success(),
        "{}",
        String::from_utf8_lossy(&stopped.stderr)
    );
    let mut system = system;
    let status = wait_until("the robot's run ends", Duration::from_secs(30), || {
        system.0.try_wait().unwrap().map(|s| format!("{s}"))
    });
    let supervisor_log = std::fs::read_to_string(&log_path).unwrap();
    assert!(
        status.contains("exit status: 0"),
        "the run completes: {status}\n{supervisor_log}"
    );
    // a host that stood still explains a safe stop for a stall or an alarm, nothing else
    let froze = host.froze().is_some();
    for word in ["alarm", "restart", "stalled", "fault"] {
        let host_explains =
            |l: &str| froze && l.contains("safe-stop") && (word == "alarm" || word == "stalled");
        assert!(
            !supervisor_log
                .lines()
                .any(|l| l.contains("state") && l.contains(word) && !host_explains(l)),
            "the robot's side noticed `{word}`:\n{supervisor_log}"
        );
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("processes.json")).unwrap())
            .unwrap();
    for p in report["processes"].as_array().unwrap() {
        assert_eq!(p["restarts"].as_u64(), Some(0), "{p}");
    }
    let gateway = report["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "can-gateway")
        .unwrap();
    println!("the robot's cycle with the tunnel: {gateway}");
    drop(robot_tunnel);
    let tunnel_said = std::fs::read_to_string(&tunnel_log).unwrap_or_default();
    assert!(tunnel_said.contains("remote request"), "{tunnel_said}");

    // the remote recording: ended with the run, the gap marked
    wait_until(
        "the remote recorder ends with the run",
        Duration::from_secs(20),
        || {
            remote.children.borrow_mut()[recorder]
                .try_wait()
                .unwrap()
                .map(|s| s.to_string())
        },
    );
    let bytes = std::fs::read(&recording).expect("the remote recording");
    let reading = recording::Reading::open(&bytes).expect("a recording");
    let meta = reading.recorder.clone().expect("finished");
    assert_eq!(
        meta.get("link_gaps").map(String::as_str),
        Some("1"),
        "{meta:?}"
    );
    assert!(
        reading.counts.get("/link_status").copied().unwrap_or(0) > 10,
        "{:?}",
        reading.counts
    );
    assert!(
        reading
            .counts
            .get("/supervisor_status")
            .copied()
            .unwrap_or(0)
            > 10,
        "{:?}",
        reading.counts
    );
    assert_eq!(
        reading.counts.get("/muscle_sensors").copied().unwrap_or(0),
        0,
        "the 1 kHz sensors stay on the robot's host"
    );
    drop(remote);
    drop(net);
    assert_eq!(
        runtime::leftovers(&prefix),
        Vec::<String>::new(),
        "nothing left in /dev/shm"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
