//! The real dashboard on the real system, inside tmux: keys sent, the pane captured and read
//! as a person would read it. The dashboard starts before the system ("waiting for the
//! system"), lists the processes once they run, charts a joint error that moves, shows a
//! killed muscle node as dead and its replacement as alive with one restart, goes back to
//! waiting when the system stops, and attaches again when it is started anew.
//!
//! Prints every view's pane (the captures in README.md come from here) and the dashboard's own
//! redraw rate and CPU.

use std::process::Command;
use std::time::{Duration, Instant};

use system_tests::{System, binary};

const ROBOT: &str = "deploy/robots/anthrob-shoulder.toml";

struct Tmux {
    socket: String,
    session: String,
}

impl Tmux {
    fn cmd(&self, args: &[&str]) -> std::process::Output {
        Command::new("tmux")
            .args(["-L", &self.socket])
            .args(args)
            .output()
            .expect("tmux runs (apt-get install tmux)")
    }

    fn start(socket: &str, command: &str) -> Self {
        let t = Self {
            socket: socket.to_owned(),
            session: "dash".to_owned(),
        };
        let out = t.cmd(&[
            "new-session",
            "-d",
            "-s",
            &t.session,
            "-x",
            "140",
            "-y",
            "42",
            command,
        ]);
        assert!(
            out.status.success(),
            "tmux new-session: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        t
    }

    fn keys(&self, keys: &str) {
        self.cmd(&["send-keys", "-t", &self.session, keys]);
    }

    fn pane(&self) -> String {
        String::from_utf8_lossy(
            &self
                .cmd(&["capture-pane", "-p", "-t", &self.session])
                .stdout,
        )
        .into_owned()
    }

    /// Waits until the pane satisfies `ok`; the pane.
    fn wait_for(&self, what: &str, timeout: Duration, ok: impl Fn(&str) -> bool) -> String {
        let start = Instant::now();
        loop {
            let p = self.pane();
            if ok(&p) {
                eprintln!("{what}: after {} ms", start.elapsed().as_millis());
                return p;
            }
            assert!(
                start.elapsed() < timeout,
                "{what}: not seen within {} s; the pane:\n{p}",
                timeout.as_secs()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.cmd(&["kill-server"]);
    }
}

/// The pane's line of process `name`.
fn row<'a>(pane: &'a str, name: &str) -> Option<&'a str> {
    pane.lines().find(|l| {
        l.trim_start_matches('│')
            .split_whitespace()
            .next()
            .is_some_and(|w| w == name)
    })
}

/// (state, pid, restarts) of process `name` in the processes view.
fn process(pane: &str, name: &str) -> Option<(String, u32, u32)> {
    let words: Vec<&str> = row(pane, name)?
        .trim_matches('│')
        .split_whitespace()
        .collect();
    Some((
        words.get(1)?.to_string(),
        words.get(2)?.parse().ok()?,
        words.get(3)?.parse().ok()?,
    ))
}

/// The |dq| figure in the control view's chart title.
fn joint_error(pane: &str) -> Option<String> {
    let at = pane.find("|dq| = ")?;
    Some(pane[at + 7..].split_whitespace().next()?.to_owned())
}

fn show(title: &str, pane: &str) {
    println!("---- {title}\n{}", pane.trim_end());
}

fn muscle_node_args(muscle: &str) -> Vec<&str> {
    vec![
        "--robot",
        ROBOT,
        "--muscle",
        muscle,
        "--controller",
        "ad-jfmf",
        "--mode",
        "realtime",
    ]
}

#[test]
fn the_dashboard_in_tmux_follows_the_real_system() {
    let started = Instant::now();
    // the process binaries first (built once, by the helper), then the dashboard
    for b in system_tests::binaries() {
        assert!(binary(b).is_file(), "{b} built");
    }
    let mut sys = System::new("tui");
    let prefix = sys.prefix.clone();
    let stats = std::env::temp_dir().join(format!("{prefix}-tui-stats.txt"));
    let dash = env!("CARGO_BIN_EXE_anthrob-tui");
    let root = system_tests::root();
    let command = format!(
        "cd {} && {dash} --prefix {prefix} --robot {ROBOT} --stats {} 2>{}",
        root.display(),
        stats.display(),
        std::env::temp_dir()
            .join(format!("{prefix}-tui-stderr.txt"))
            .display()
    );
    let tmux = Tmux::start(&format!("anthrob-{prefix}"), &command);

    // before the system
    let pane = tmux.wait_for("waiting for the system", Duration::from_secs(10), |p| {
        p.contains("waiting for the system")
    });
    show("before the system starts", &pane);

    // the system: 13 processes in real time
    sys.start_shoulder("realtime", 60_000);
    let pane = tmux.wait_for("13 processes alive", Duration::from_secs(30), |p| {
        p.contains("13/13 processes alive")
    });
    for name in ["sim", "planner", "observer", "controller", "can-gateway"] {
        assert_eq!(
            process(&pane, name).map(|p| p.0).as_deref(),
            Some("alive"),
            "{name} listed alive:\n{pane}"
        );
    }
    for i in 0..8 {
        assert!(row(&pane, &format!("muscle-node-{i}")).is_some(), "{pane}");
    }
    // rates need a second of heartbeats
    let pane = tmux.wait_for("cycle rates", Duration::from_secs(5), |p| {
        row(p, "can-gateway").is_some_and(|r| !r.contains(" - "))
    });
    show("Processes", &pane);

    // the control view: the joint error chart moves
    tmux.keys("2");
    let first = tmux.wait_for("joint error", Duration::from_secs(5), |p| {
        joint_error(p).is_some_and(|e| e != "-")
    });
    std::thread::sleep(Duration::from_millis(1500));
    let second = tmux.pane();
    let (e1, e2) = (joint_error(&first), joint_error(&second));
    println!("joint error shown: {e1:?} then {e2:?}");
    assert_ne!(e1, e2, "the joint error moves:\n{first}\n{second}");
    let chart = |p: &str| -> String { p.lines().skip(3).take(20).collect::<Vec<_>>().join("\n") };
    assert_ne!(chart(&first), chart(&second), "the chart moves");
    assert!(
        second.contains("ad-jfmf"),
        "the controller in use:\n{second}"
    );
    show("Control", &second);

    tmux.keys("3");
    let pane = tmux.wait_for("muscles view", Duration::from_secs(5), |p| {
        p.contains("subscapularis") && p.contains("5-120 N")
    });
    show("Muscles", &pane);
    tmux.keys("4");
    let pane = tmux.wait_for("bus view", Duration::from_secs(5), |p| {
        p.contains("frames/s") && p.contains("bus load %")
    });
    show("Bus", &pane);

    // a muscle node killed: dead; a new one in its place: alive, one restart
    tmux.keys("1");
    let pane = tmux.wait_for("processes view", Duration::from_secs(5), |p| {
        process(p, "muscle-node-3").is_some()
    });
    let (_, pid, _) = process(&pane, "muscle-node-3").expect("listed");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(i32::try_from(pid).expect("a pid")),
        nix::sys::signal::Signal::SIGKILL,
    )
    .expect("kill the muscle node");
    // within a pid check (0.5 s): the pid is gone, whatever the heartbeat age says
    let pane = tmux.wait_for("killed muscle node dead", Duration::from_secs(2), |p| {
        process(p, "muscle-node-3").is_some_and(|r| r.0 == "dead")
    });
    assert_eq!(
        process(&pane, "muscle-node-4").map(|p| p.0).as_deref(),
        Some("alive"),
        "the others run on"
    );
    show("a killed muscle node", &pane);
    sys.spawn("muscle-node-3-again", "muscle-node", &muscle_node_args("3"));
    let pane = tmux.wait_for("muscle node restarted", Duration::from_secs(10), |p| {
        process(p, "muscle-node-3").is_some_and(|r| r.0 == "alive" && r.1 != pid && r.2 == 1)
    });
    show("the muscle node restarted", &pane);
    tmux.keys("5");
    let pane = tmux.wait_for("event log", Duration::from_secs(5), |p| {
        // dead straight from alive, or through stalled when the machine is slow to show it
        p.lines()
            .any(|l| l.contains("muscle-node-3: ") && l.contains("-> dead"))
            && p.contains("muscle-node-3 restarted")
    });
    show("Supervisor", &pane);

    // the system stops: waiting again; started anew: attached again
    sys.stop();
    tmux.keys("1");
    let pane = tmux.wait_for("waiting after the stop", Duration::from_secs(10), |p| {
        p.contains("waiting for the system") && process(p, "sim").is_some_and(|r| r.0 == "dead")
    });
    show("after the system stopped", &pane);
    let _ = runtime::clean_dead_nodes(&prefix);
    sys.start_shoulder("realtime", 60_000);
    let pane = tmux.wait_for("attached to the new system", Duration::from_secs(30), |p| {
        p.contains("13/13 processes alive") && process(p, "muscle-node-3").is_some_and(|r| r.2 == 0)
    });
    show("the system started anew", &pane);

    // help, quit
    tmux.keys("?");
    let pane = tmux.wait_for("help", Duration::from_secs(5), |p| p.contains("safe stop"));
    show("help", &pane);
    tmux.keys("Escape");
    tmux.keys("q");
    let start = Instant::now();
    while !stats.is_file() && start.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let figures = std::fs::read_to_string(&stats).expect("the dashboard's figures on exit");
    let _ = std::fs::remove_file(&stats);
    println!("dashboard: {}", figures.trim());
    assert!(figures.contains("redraw_hz"), "{figures}");
    sys.stop();
    let _ = runtime::clean_dead_nodes(&prefix);
    std::thread::sleep(Duration::from_millis(200));
    let left = sys.leftovers();
    sys.remove_management_file();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    println!("tmux test: {:.1} s", started.elapsed().as_secs_f64());
}
