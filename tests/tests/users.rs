//! Ordinary users on one machine, as a lab computer has them: nobody runs the robot stack as
//! root. Two real users (made here with `useradd`, without real-time priority, locked memory
//! or any capability, with the default memlock limit) each run the shipped deployment at once,
//! each on their own default prefix and iceoryx2 folder; the one records its run and asks
//! `anthrob ctl` how it goes. Then the second user stands in the first one's way, three times
//! (the first one's iceoryx2 folder made first, a cycle latch of its prefix made first, a muscle
//! node's claim held): each start is refused with words that name the other user.
//!
//! Needs root (to make the users and start processes as them); elsewhere it says so and
//! passes. The binaries and `deploy/` are staged in a folder the users can read (the checkout
//! may be in root's home). Lockstep: each cycle waits for every process, so two systems on two
//! CPUs at normal priority finish whatever the load.

use std::os::unix::fs::{MetadataExt as _, PermissionsExt as _};
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use system_tests::{binaries, binary, root};

const USERS: [&str; 2] = ["anthrob-test-a", "anthrob-test-b"];
const CYCLES: &str = "1200";

fn why_not() -> Option<String> {
    if !nix::unistd::geteuid().is_root() {
        return Some("not root: making users needs it".into());
    }
    system_tests::missing_tool(&["useradd", "python3"])
}

/// The user `name` (made if missing: no home, no login shell); its uid.
fn user(name: &str) -> u32 {
    let uid = |name: &str| {
        nix::unistd::User::from_name(name)
            .ok()
            .flatten()
            .map(|u| u.uid.as_raw())
    };
    if let Some(u) = uid(name) {
        return u;
    }
    let made = Command::new("useradd")
        .args(["--no-create-home", "--shell", "/usr/sbin/nologin", name])
        .output()
        .expect("useradd runs");
    assert!(
        made.status.success(),
        "useradd {name}: {}",
        String::from_utf8_lossy(&made.stderr)
    );
    uid(name).expect("the user just made")
}

/// A folder every user can read: the binaries (hard links where the file system allows,
/// else copies) and `deploy/`.
struct Stage(PathBuf);

impl Stage {
    fn new() -> Self {
        let dir = PathBuf::from(format!("/tmp/anthrob-users-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("bin")).unwrap();
        for name in binaries().into_iter().chain(["anthrob"]) {
            let from = binary(name);
            let to = dir.join("bin").join(name);
            if std::fs::hard_link(&from, &to).is_err() {
                std::fs::copy(&from, &to).unwrap();
            }
        }
        copy_dir(&root().join("deploy"), &dir.join("deploy"));
        for d in [dir.as_path(), &dir.join("bin")] {
            std::fs::set_permissions(d, std::fs::Permissions::from_mode(0o755)).unwrap();
        }
        Self(dir)
    }

    fn bin(&self, name: &str) -> PathBuf {
        self.0.join("bin").join(name)
    }

    /// `program args...` of the stage as `user`, in the stage.
    fn as_user(&self, user: &str, program: &str, args: &[&str]) -> Command {
        let mut c = run_as(user, &self.bin(program).to_string_lossy());
        c.current_dir(&self.0).args(args);
        c
    }

    /// A supervisor of `user` on the shipped deployment (the shoulder robot), lockstep.
    fn supervisor(&self, user: &str, out: &Path, cycles: &str) -> Command {
        let bin = self.0.join("bin");
        let args = [
            "--robot",
            "deploy/robots/anthrob-shoulder.toml",
            "--model",
            "deploy/models/anthrob-shoulder.json",
            "--mode",
            "lockstep",
            "--cycles",
            cycles,
            "--no-table",
        ];
        let mut c = self.as_user(user, "supervisor", &args);
        c.arg("--bin-dir").arg(bin).arg("--out").arg(out);
        c
    }
}

/// `program` as `user`: its uid and group, no supplementary groups (the standard library drops
/// root's when it sets the uid), none of root's real-time settings, no capabilities.
fn run_as(user: &str, program: &str) -> Command {
    let u = nix::unistd::User::from_name(user)
        .ok()
        .flatten()
        .expect("the user");
    let mut c = Command::new(program);
    c.uid(u.uid.as_raw())
        .gid(u.gid.as_raw())
        .env_remove("ANTHROB_RT")
        .env("HOME", "/tmp")
        .env("USER", user);
    c
}

impl Drop for Stage {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    std::fs::set_permissions(to, std::fs::Permissions::from_mode(0o755)).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let path = e.path();
        if path.is_dir() {
            copy_dir(&path, &to.join(e.file_name()));
        } else {
            let dest = to.join(e.file_name());
            std::fs::copy(&path, &dest).unwrap();
            std::fs::set_permissions(&dest, std::fs::Permissions::from_mode(0o644)).unwrap();
        }
    }
}

/// A run folder `tag` of `user`'s, in a folder of theirs (the supervisor makes it).
fn out_of(stage: &Stage, user: &str, uid: u32, tag: &str) -> PathBuf {
    let d = stage.0.join(format!("out-{user}"));
    std::fs::create_dir_all(&d).unwrap();
    nix::unistd::chown(&d, Some(nix::unistd::Uid::from_raw(uid)), None).unwrap();
    std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o700)).unwrap();
    d.join(tag)
}

fn text(o: &Output) -> String {
    format!(
        "exit {:?}\n--- stdout\n{}\n--- stderr\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Waits for `child` up to `timeout`, killing it after; its output.
fn finish(child: Child, timeout: Duration) -> Output {
    let pid = nix::unistd::Pid::from_raw(child.id().cast_signed());
    let start = Instant::now();
    let watcher = std::thread::spawn(move || {
        while start.elapsed() < timeout {
            std::thread::sleep(Duration::from_millis(200));
            if nix::sys::signal::kill(pid, None).is_err() {
                return;
            }
        }
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGKILL);
    });
    let out = child.wait_with_output().expect("waited");
    let _ = watcher.join();
    out
}

/// The test's users start from nothing: no iceoryx2 folder, nothing in /dev/shm of their
/// default prefix (what an earlier run of this test, killed, may have left).
fn clear_user_state(uid: u32) {
    let _ = std::fs::remove_dir_all(format!("/tmp/anthrob-iceoryx2-{uid}"));
    let start = format!("anthrob_anthrob-{uid}_");
    for e in std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
    {
        if e.file_name().to_string_lossy().starts_with(&start) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

#[test]
fn ordinary_users_run_their_own_systems_side_by_side_and_are_refused_each_others_things() {
    if let Some(why) = why_not() {
        eprintln!("skipped: {why}");
        return;
    }
    let [a, b] = USERS;
    let (uid_a, uid_b) = (user(a), user(b));
    clear_user_state(uid_a);
    clear_user_state(uid_b);
    let stage = Stage::new();
    let prefix_a = format!("anthrob-{uid_a}");
    let prefix_b = format!("anthrob-{uid_b}");

    // both at once, each on their default prefix; the first one recorded and asked how it goes
    let out_a = out_of(&stage, a, uid_a, "run");
    let out_b = out_of(&stage, b, uid_b, "run");
    let recorder = stage
        .as_user(
            a,
            "recorder",
            &[
                "--mode",
                "lockstep",
                "--robot",
                "deploy/robots/anthrob-shoulder.toml",
                "--out",
                &out_a.with_extension("mcap").to_string_lossy(),
            ],
        )
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the recorder starts");
    let recording = out_a.with_extension("mcap");
    let deadline = Instant::now() + Duration::from_secs(20);
    while !recording.exists() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    // long enough for `anthrob ctl` to find it running
    let run_a = stage
        .supervisor(a, &out_a, "6000")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("a's supervisor starts");
    let run_b = stage
        .supervisor(b, &out_b, CYCLES)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("b's supervisor starts");
    // `anthrob ctl` as the first user, while its run goes on (its default prefix too)
    let mut status = None;
    let deadline = Instant::now() + Duration::from_mins(1);
    while Instant::now() < deadline {
        let o = stage
            .as_user(a, "anthrob", &["ctl", "status"])
            .output()
            .unwrap();
        if o.status.success() {
            status = Some(text(&o));
            break;
        }
        std::thread::sleep(Duration::from_millis(300));
    }
    let done_a = finish(run_a, Duration::from_mins(3));
    let done_b = finish(run_b, Duration::from_mins(3));
    let recorded = finish(recorder, Duration::from_secs(30));
    let (said_a, said_b) = (text(&done_a), text(&done_b));
    assert!(done_a.status.success(), "{a}: {said_a}");
    assert!(done_b.status.success(), "{b}: {said_b}");
    for said in [&said_a, &said_b] {
        assert!(said.contains("the run completed"), "{said}");
        // what an ordinary user may not do is a warning, and the run goes on
        assert!(!said.contains("SIGSEGV"), "{said}");
        // said once, by the supervisor, for all its processes: none of them tries and warns
        let once = said
            .lines()
            .filter(|l| l.contains("may not apply every real-time setting"))
            .count();
        assert_eq!(once, 1, "{said}");
        assert!(
            !said.contains("not permitted") && !said.contains("cannot lock memory"),
            "{said}"
        );
    }
    let status = status.unwrap_or_else(|| panic!("anthrob ctl status as {a} never answered"));
    assert!(status.contains(&format!("system {prefix_a}: ")), "{status}");
    assert!(
        recorded.status.success(),
        "the recorder: {}",
        text(&recorded)
    );
    let meta = std::fs::metadata(&recording).expect("the recording");
    assert_eq!(meta.uid(), uid_a, "the recording is the user's");
    assert!(meta.len() > 10_000, "{} bytes", meta.len());
    // each user's iceoryx2 folder is their own, owner-only
    for uid in [uid_a, uid_b] {
        let m = std::fs::metadata(format!("/tmp/anthrob-iceoryx2-{uid}")).unwrap();
        assert_eq!((m.uid(), m.permissions().mode() & 0o777), (uid, 0o700));
    }
    assert_eq!(runtime::leftovers(&prefix_a), Vec::<String>::new());
    assert_eq!(runtime::leftovers(&prefix_b), Vec::<String>::new());

    // the second user in the first one's way: each refused with the other user named
    let named_b = format!("{b} (uid {uid_b})");
    // (1) the first one's iceoryx2 folder, made first by the second
    let folder = PathBuf::from(format!("/tmp/anthrob-iceoryx2-{uid_a}"));
    let _ = std::fs::remove_dir_all(&folder);
    let made = run_as(b, "mkdir")
        .args(["-m", "700"])
        .arg(&folder)
        .status()
        .unwrap();
    assert!(made.success());
    let o = stage
        .supervisor(a, &out_of(&stage, a, uid_a, "squatted-1"), CYCLES)
        .output()
        .unwrap();
    std::fs::remove_dir_all(&folder).unwrap();
    let said = text(&o);
    assert!(!o.status.success(), "{said}");
    assert!(
        said.contains(&named_b) && said.contains("another user's"),
        "{said}"
    );
    // (2) a cycle latch of the first one's prefix, made first by the second
    let latch = format!("/dev/shm/anthrob_{prefix_a}_cycle_latch");
    let made = run_as(b, "touch").arg(&latch).status().unwrap();
    assert!(made.success());
    let o = stage
        .supervisor(a, &out_of(&stage, a, uid_a, "squatted-2"), CYCLES)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&latch);
    let said = text(&o);
    assert!(!o.status.success(), "{said}");
    assert!(
        said.contains(&named_b) && said.contains("another user's"),
        "{said}"
    );
    assert!(
        !said.contains("is starting"),
        "not taken for a start: {said}"
    );
    // (3) a muscle node's claim on the first one's prefix, held by the second
    let claim = format!(
        "import socket, time\ns = socket.socket(socket.AF_UNIX)\ns.bind('\\0anthrob/{prefix_a}/muscle-node-3')\ns.listen(1)\nprint('held', flush=True)\ntime.sleep(60)\n"
    );
    let mut holder = run_as(b, "python3")
        .args(["-c", &claim])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(holder.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    assert_eq!(line.trim(), "held");
    let o = stage
        .supervisor(a, &out_of(&stage, a, uid_a, "squatted-3"), CYCLES)
        .output()
        .unwrap();
    let _ = holder.kill();
    let _ = holder.wait();
    let said = text(&o);
    assert!(!o.status.success(), "{said}");
    assert!(
        said.contains(&format!("of another user, {named_b}")),
        "{said}"
    );
    assert_eq!(runtime::leftovers(&prefix_a), Vec::<String>::new());

    // (4) the user's own system killed whole (kill -9 of its process group): the user's next
    // start removes what it left and runs
    let killed = stage
        .supervisor(a, &out_of(&stage, a, uid_a, "killed"), "600000")
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline
        && !stage
            .as_user(a, "anthrob", &["ctl", "status"])
            .output()
            .unwrap()
            .status
            .success()
    {
        std::thread::sleep(Duration::from_millis(200));
    }
    let group = nix::unistd::Pid::from_raw(-(killed.id().cast_signed()));
    nix::sys::signal::kill(group, nix::sys::signal::Signal::SIGKILL).unwrap();
    let _ = finish(killed, Duration::from_secs(5));
    let o = stage
        .supervisor(a, &out_of(&stage, a, uid_a, "after-kill"), CYCLES)
        .output()
        .unwrap();
    let said = text(&o);
    assert!(o.status.success(), "{said}");
    assert!(
        said.contains("removed the stale resources of") && !said.contains("could not clean up"),
        "{said}"
    );
    assert_eq!(runtime::leftovers(&prefix_a), Vec::<String>::new());
}
