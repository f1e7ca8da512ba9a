use std::path::{Path, PathBuf};

use shared_types::{ControlRequest, ControllerKind, SafetyState};

use super::*;

const FILE: &str = r#"
[robot]
connect = ["tls/10.77.0.2:7447"]
commands = ["safe-stop", "resume"]
hosts = ["lab"]

[remote]
name = "lab"
listen = ["tls/10.77.0.2:7447"]

[tls]
folder = "certs"
"#;

/// The robot's wall clock in these tests (ns since 1970: late 2026); a request's id is the
/// time it was made.
const NOW: u64 = 1_798_000_000_000_000_000;

fn config() -> TunnelConfig {
    TunnelConfig::parse(FILE, Path::new("tunnel.toml")).unwrap()
}

fn error(text: &str) -> String {
    TunnelConfig::parse(text, Path::new("tunnel.toml"))
        .unwrap_err()
        .to_string()
}

#[test]
fn the_file_gives_the_default_topics_without_the_1khz_sensors_and_commands() {
    let c = config();
    assert_eq!(c.connect, ["tls/10.77.0.2:7447"]);
    assert_eq!(c.commands, [Command::SafeStop, Command::Resume]);
    assert_eq!(c.hosts, ["lab"]);
    assert_eq!(c.lease_ms, 1_000);
    assert!(c.topics.contains(&Topic::Heartbeat));
    assert!(c.topics.contains(&Topic::SupervisorStatus));
    for t in [Topic::MuscleSensors, Topic::MuscleCommands, Topic::CanBus] {
        assert!(!c.topics.contains(&t), "{t:?} leaves only when asked");
    }
    let asked = FILE.replace(
        "commands =",
        "topics = [\"muscle_sensors\", \"supervisor_status\"]\ncommands =",
    );
    let c = TunnelConfig::parse(&asked, Path::new("tunnel.toml")).unwrap();
    assert_eq!(
        c.topics,
        [
            Topic::MuscleSensors,
            Topic::Heartbeat,
            Topic::SupervisorStatus
        ],
        "asked for, with the heartbeats that tell the far side the link is up"
    );
}

/// The link's policy: the robot connects to the file's hosts and listens on nothing, a remote
/// host the other way round; neither scouts; the lease is the file's and a link dead after it;
/// the robot never gives up on a host it cannot reach. A name with quotes stays one string.
#[test]
fn the_link_policy_is_the_files_endpoints_and_lease_without_scouting() {
    let c = config();
    let robot: std::collections::BTreeMap<&str, String> =
        c.zenoh_settings(true).into_iter().collect();
    let remote: std::collections::BTreeMap<&str, String> =
        c.zenoh_settings(false).into_iter().collect();
    assert_eq!(robot["connect/endpoints"], r#"["tls/10.77.0.2:7447"]"#);
    assert_eq!(robot["listen/endpoints"], "[]");
    assert_eq!(remote["connect/endpoints"], "[]");
    assert_eq!(remote["listen/endpoints"], r#"["tls/10.77.0.2:7447"]"#);
    for side in [&robot, &remote] {
        assert_eq!(side["mode"], r#""peer""#);
        assert_eq!(side["scouting/multicast/enabled"], "false");
        assert_eq!(side["scouting/gossip/enabled"], "false");
        assert_eq!(side["transport/link/tx/lease"], "1000");
        assert_eq!(side["transport/link/tx/keep_alive"], "4");
        assert_eq!(side["connect/timeout_ms"], "-1");
        assert_eq!(side["connect/exit_on_failure"], "false");
    }
    assert!(robot["connect/retry"].contains("period_init_ms: 250"));
    assert!(robot["connect/retry"].contains("period_max_ms: 1000"));
    let odd = TunnelConfig {
        connect: vec![r#"tcp/a"b\c:1"#.to_owned()],
        ..c
    };
    assert_eq!(
        odd.zenoh_settings(true)
            .into_iter()
            .find(|(k, _)| *k == "connect/endpoints")
            .map(|(_, v)| v),
        Some(r#"["tcp/a\"b\\c:1"]"#.to_owned())
    );
}

#[test]
fn a_wrong_tunnel_file_is_refused_naming_the_field() {
    let e = error(&FILE.replace("\"safe-stop\"", "\"reboot\""));
    assert!(e.contains("robot.commands") && e.contains("reboot"), "{e}");
    let e = error(&FILE.replace("commands =", "topics = [\"can_bus\"]\ncommands ="));
    assert!(
        e.contains("robot.topics") && e.contains("never leaves"),
        "{e}"
    );
    let e = error(&FILE.replace("commands =", "topics = [\"joint\"]\ncommands ="));
    assert!(
        e.contains("no topic `joint`") && e.contains("joint_state"),
        "{e}"
    );
    let e = error(&FILE.replace("hosts = [\"lab\"]", "hosts = []"));
    assert!(e.contains("robot.hosts"), "{e}");
    let e = error(&FILE.replace(
        "connect = [\"tls/10.77.0.2:7447\"]",
        "connect = [\"10.77.0.2\"]",
    ));
    assert!(
        e.contains("robot.connect") && e.contains("no endpoint"),
        "{e}"
    );
    let e = error(&FILE.replace("name = \"lab\"", "name = \"a b\""));
    assert!(e.contains("remote.name"), "{e}");
    let e = error(&format!("{FILE}\n[zenoh]\nlease_ms = 5\n"));
    assert!(e.contains("zenoh.lease_ms"), "{e}");
    let e = error(&FILE.replace("[remote]", "[remote]\nport = 1"));
    assert!(e.contains("port"), "unknown keys are errors: {e}");
}

/// A request made `id` ns after [`NOW`].
fn request(id: u64, host: &str, command: Command) -> RemoteRequest {
    RemoteRequest {
        id: NOW + id,
        host: text_field(host),
        command: command.code(),
        controller: 0,
    }
}

fn drain(r: &mut RequestRelay) -> Vec<RelayOutput> {
    std::iter::from_fn(|| r.poll_output()).collect()
}

fn forwarded(out: &[RelayOutput]) -> Vec<ControlRequest> {
    out.iter()
        .filter_map(|o| match o {
            RelayOutput::Forward(r) => Some(*r),
            _ => None,
        })
        .collect()
}

fn responses(out: &[RelayOutput]) -> Vec<RemoteResponse> {
    out.iter()
        .filter_map(|o| match o {
            RelayOutput::Respond(r) => Some(**r),
            _ => None,
        })
        .collect()
}

fn accepted(text: &str) -> ControlResponse {
    ControlResponse {
        accepted: true,
        safety_state: SafetyState::SafeStop.code(),
        text: text_field(text),
    }
}

#[test]
fn an_allowed_request_from_a_named_host_reaches_the_supervisor_once_and_is_answered() {
    let mut r = RequestRelay::new(&config());
    r.handle_request(&request(7, "lab", Command::SafeStop), NOW);
    let out = drain(&mut r);
    assert_eq!(
        forwarded(&out),
        [ControlRequest::new(Command::SafeStop, None)]
    );
    // sent again while the supervisor has it: nothing more
    r.handle_request(&request(7, "lab", Command::SafeStop), NOW);
    assert!(forwarded(&drain(&mut r)).is_empty());
    r.handle_answer(Ok(accepted("safe stop")));
    let answers = responses(&drain(&mut r));
    assert_eq!(answers.len(), 1);
    assert!(answers[0].accepted && answers[0].id == NOW + 7 && answers[0].host() == "lab");
    assert_eq!(answers[0].text(), "safe stop");
    // sent again after the answer (it was lost on the way): the same answer, not done twice
    r.handle_request(&request(7, "lab", Command::SafeStop), NOW);
    let out = drain(&mut r);
    assert!(forwarded(&out).is_empty());
    assert_eq!(responses(&out), answers);
}

#[test]
fn requests_of_other_kinds_or_hosts_are_refused_with_why_and_never_forwarded() {
    let mut r = RequestRelay::new(&config());
    r.handle_request(&request(1, "intruder", Command::SafeStop), NOW);
    r.handle_request(&request(2, "lab", Command::SwitchController), NOW);
    r.handle_request(&request(3, "lab", Command::Stop), NOW);
    let mut bad = request(4, "lab", Command::SafeStop);
    bad.command = 99;
    r.handle_request(&bad, NOW);
    let out = drain(&mut r);
    assert!(forwarded(&out).is_empty());
    let answers = responses(&out);
    assert_eq!(answers.len(), 4);
    assert!(
        answers
            .iter()
            .all(|a| !a.accepted && a.safety_state == u8::MAX)
    );
    assert!(
        answers[0].text().contains("may not command"),
        "{}",
        answers[0].text()
    );
    assert!(
        answers[1].text().contains("`switch` is not allowed"),
        "{}",
        answers[1].text()
    );
    assert!(answers[2].text().contains("`stop` is not allowed"));
    assert!(answers[3].text().contains("no such command"));
}

#[test]
fn requests_go_to_the_supervisor_one_at_a_time_in_order_and_a_flood_is_refused() {
    let mut r = RequestRelay::new(&config());
    for id in 0..(QUEUED_REQUESTS as u64 + 2) {
        r.handle_request(&request(id, "lab", Command::Resume), NOW);
    }
    let out = drain(&mut r);
    assert_eq!(forwarded(&out).len(), 1, "one at a time");
    let refused = responses(&out);
    assert_eq!(refused.len(), 1, "the one beyond the queue");
    assert!(refused[0].text().contains("too many"));
    let mut answered = Vec::new();
    for _ in 0..=QUEUED_REQUESTS {
        r.handle_answer(Err("timed out".into()));
        let out = drain(&mut r);
        answered.extend(responses(&out).iter().map(|a| a.id - NOW));
        for a in responses(&out) {
            assert!(
                a.text()
                    .contains("no answer from the supervisor: timed out")
            );
        }
    }
    assert_eq!(answered, (0..=QUEUED_REQUESTS as u64).collect::<Vec<_>>());
    // a switch carries its controller
    let mut c = config();
    c.commands.push(Command::SwitchController);
    let mut r = RequestRelay::new(&c);
    let mut switch = request(9, "lab", Command::SwitchController);
    switch.controller = ControllerKind::Dsc.code();
    r.handle_request(&switch, NOW);
    assert_eq!(
        forwarded(&drain(&mut r)),
        [ControlRequest::new(
            Command::SwitchController,
            Some(ControllerKind::Dsc)
        )]
    );
}

fn beat(name: &str) -> Message {
    Message::Heartbeat(Heartbeat::new(name, 1))
}

fn statuses(w: &mut LinkWatch) -> Vec<LinkStatus> {
    std::iter::from_fn(|| w.poll_output())
        .filter_map(|o| match o {
            Output::Publish(Message::LinkStatus(s)) => Some(s),
            _ => None,
        })
        .collect()
}

#[test]
fn the_link_is_up_while_the_robots_tunnel_is_heard_lost_after_its_silence_and_back() {
    let mut w = LinkWatch::new("lab", 0);
    w.handle_timeout(0);
    let s = statuses(&mut w);
    assert_eq!(s.len(), 1);
    assert_eq!(s[0].state(), Ok(LinkState::Waiting));
    assert_eq!(s[0].last_heard_ms, u32::MAX);
    // other processes' heartbeats say nothing of the link
    w.handle_message(&beat("planner"), 10 * MS);
    assert_eq!(w.state(), LinkState::Waiting);
    w.handle_message(&beat(ROBOT_TUNNEL), 20 * MS);
    assert_eq!(w.state(), LinkState::Up);
    let s = statuses(&mut w);
    assert_eq!(s.last().unwrap().state(), Ok(LinkState::Up), "said at once");
    assert_eq!(w.poll_timeout(), Some(20 * MS + STATUS_EVERY_NS));
    w.handle_timeout(20 * MS + STATUS_EVERY_NS);
    assert_eq!(statuses(&mut w).len(), 1, "and every 100 ms");
    w.handle_timeout(20 * MS + LOST_AFTER_NS - 1);
    assert_eq!(w.state(), LinkState::Up);
    w.handle_timeout(20 * MS + LOST_AFTER_NS);
    assert_eq!(w.state(), LinkState::Lost);
    let s = statuses(&mut w);
    let lost = s.last().unwrap();
    assert_eq!(lost.state(), Ok(LinkState::Lost));
    assert_eq!(lost.losses, 1);
    assert_eq!(lost.last_heard_ms, 500);
    assert_eq!(lost.host(), "lab");
    w.handle_host(&HostEvent::Mirrored { count: 5 }, 0);
    w.handle_message(&beat(ROBOT_TUNNEL), 2_000 * MS);
    let s = statuses(&mut w);
    let back = s.last().unwrap();
    assert_eq!(back.state(), Ok(LinkState::Up));
    assert_eq!(back.since_ns, 2_000 * MS);
    assert_eq!((back.losses, back.mirrored, back.last_heard_ms), (1, 5, 0));
}

#[test]
fn the_robots_tunnel_as_a_core_asks_the_supervisor_and_publishes_its_answer() {
    let mut t = RobotTunnel::new(&config(), i128::from(NOW));
    assert_eq!(t.inputs(), [Topic::RemoteRequests]);
    t.handle_message(
        &Message::RemoteRequest(request(3, "lab", Command::SafeStop)),
        0,
    );
    let mut asked = Vec::new();
    while let Some(o) = t.poll_output() {
        if let Output::Ask(r) = o {
            asked.push(r);
        }
    }
    assert_eq!(asked, [ControlRequest::new(Command::SafeStop, None)]);
    t.handle_host(&HostEvent::Answered(Ok(accepted("safe stop"))), MS);
    let published: Vec<RemoteResponse> = std::iter::from_fn(|| t.poll_output())
        .filter_map(|o| match o {
            Output::Publish(Message::RemoteResponse(r)) => Some(*r),
            _ => None,
        })
        .collect();
    assert_eq!(published.len(), 1);
    assert!(published[0].accepted && published[0].id == NOW + 3);
    // no answer at all: the remote host is told why
    t.handle_message(
        &Message::RemoteRequest(request(4, "lab", Command::Resume)),
        2 * MS,
    );
    t.handle_host(
        &HostEvent::Answered(Err(crate::Unanswered::Timeout { ms: 2000 })),
        3 * MS,
    );
    let told: Vec<String> = std::iter::from_fn(|| t.poll_output())
        .filter_map(|o| match o {
            Output::Publish(Message::RemoteResponse(r)) => Some(r.text().to_owned()),
            _ => None,
        })
        .collect();
    assert_eq!(
        told,
        ["no answer from the supervisor: timed out after 2000 ms"]
    );
    t.handle_host(&HostEvent::Mirrored { count: 40 }, 4 * MS);
    assert_eq!(t.status().cycles_run, 40);
}

#[test]
fn with_tls_each_side_links_by_the_labs_certificates_and_the_robot_only_with_its_hosts() {
    let c = config();
    assert_eq!(c.tls, Some(PathBuf::from("certs")));
    let side = |robot: bool| -> std::collections::BTreeMap<&str, String> {
        c.zenoh_settings(robot).into_iter().collect()
    };
    let (robot, remote) = (side(true), side(false));
    for s in [&robot, &remote] {
        assert_eq!(
            s["transport/link/tls/root_ca_certificate"],
            r#""certs/ca.pem""#
        );
        assert_eq!(s["transport/link/tls/enable_mtls"], "true");
        assert_eq!(s["transport/link/tls/verify_name_on_connect"], "true");
    }
    assert_eq!(
        robot["transport/link/tls/connect_certificate"],
        r#""certs/robot.pem""#
    );
    assert_eq!(
        robot["transport/link/tls/connect_private_key"],
        r#""certs/robot.key""#
    );
    assert_eq!(
        remote["transport/link/tls/listen_certificate"],
        r#""certs/lab.pem""#
    );
    assert_eq!(
        remote["transport/link/tls/listen_private_key"],
        r#""certs/lab.key""#
    );
    let acl = &robot["access_control"];
    assert!(
        acl.contains("default_permission: \"deny\"")
            && acl.contains(r#"cert_common_names: ["lab"]"#),
        "{acl}"
    );
    assert!(!remote.contains_key("access_control"));
    // what the remote host's certificate names: the address the robot connects to, its name
    assert_eq!(c.remote_certificate_names(), ["10.77.0.2", "lab"]);
    // watching only: any host with the lab's certificate may link
    let watching = TunnelConfig {
        commands: Vec::new(),
        ..c.clone()
    };
    assert!(
        !watching
            .zenoh_settings(true)
            .iter()
            .any(|(k, _)| *k == "access_control")
    );
    // no TLS: none of it
    let plain = TunnelConfig::parse(
        &FILE
            .replace("tls/", "tcp/")
            .replace("commands = [\"safe-stop\", \"resume\"]", "")
            .replace("[tls]\nfolder = \"certs\"", ""),
        Path::new("deploy/tunnel.toml"),
    )
    .unwrap();
    assert_eq!(plain.tls, None);
    assert!(
        !plain
            .zenoh_settings(true)
            .iter()
            .any(|(k, _)| k.starts_with("transport/link/tls"))
    );
}

#[test]
fn commands_go_only_over_tls_and_with_tls_every_endpoint_is_tls() {
    let e = error(&FILE.replace("[tls]\nfolder = \"certs\"", ""));
    assert!(e.contains("tls") && e.contains("mutual TLS"), "{e}");
    let e = error(&FILE.replacen("tls/10.77.0.2:7447", "tcp/10.77.0.2:7447", 1));
    assert!(
        e.contains("robot.connect") && e.contains("with [tls]"),
        "{e}"
    );
    let e = error(&FILE.replace("listen = [\"tls/", "listen = [\"quic/"));
    assert!(e.contains("remote.listen"), "{e}");
    // the folder beside the tunnel file
    let c = TunnelConfig::parse(FILE, Path::new("deploy/tunnel.toml")).unwrap();
    assert_eq!(c.tls, Some(PathBuf::from("deploy/certs")));
    assert_eq!(
        c.tls_files("robot").unwrap().certificate,
        PathBuf::from("deploy/certs/robot.pem")
    );
    assert_eq!(endpoint_host("tls/[::1]:7447"), "::1");
    assert_eq!(endpoint_host("tls/lab.local:7447"), "lab.local");
}

#[test]
fn a_request_kept_and_sent_again_later_is_refused() {
    let mut r = RequestRelay::new(&config());
    // made 31 s ago (or by a host whose clock is that far off)
    let mut old = request(0, "lab", Command::SafeStop);
    old.id = NOW - 31_000_000_000;
    r.handle_request(&old, NOW);
    let out = drain(&mut r);
    assert!(forwarded(&out).is_empty());
    assert!(
        responses(&out)[0].text().contains("from the robot's time"),
        "{:?}",
        responses(&out)[0].text()
    );
    // a fresh one is taken; an older one than it, after it, is refused
    r.handle_request(&request(2_000, "lab", Command::SafeStop), NOW + 1_000);
    assert_eq!(forwarded(&drain(&mut r)).len(), 1);
    r.handle_answer(Ok(accepted("safe stop")));
    drain(&mut r);
    r.handle_request(&request(1_000, "lab", Command::Resume), NOW + 2_000);
    let out = drain(&mut r);
    assert!(forwarded(&out).is_empty());
    assert!(
        responses(&out)[0]
            .text()
            .contains("older than a request already taken")
    );
    // one made after it is taken
    r.handle_request(&request(3_000, "lab", Command::Resume), NOW + 3_000);
    assert_eq!(forwarded(&drain(&mut r)).len(), 1);
}
