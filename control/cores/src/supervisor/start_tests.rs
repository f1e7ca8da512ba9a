use super::*;

const MS: Nanos = 1_000_000;

fn member(name: &str, pid: u32, found: Found) -> Member {
    Member {
        name: name.to_owned(),
        pid: Some(pid),
        found,
    }
}

fn orphan(name: &str, pid: u32) -> Member {
    member(name, pid, Found::Orphan { supervisor_pid: 7 })
}

fn outputs(core: &mut StartCore) -> Vec<StartOutput> {
    std::iter::from_fn(|| core.poll_output()).collect()
}

/// Runs the shell's side: `ends_at` says when each pid stops being a remain (None: never),
/// `after_kill` is the census after a kill. Returns every output and the time it ended.
fn drive(
    census: Census,
    ends_at: &[(u32, Option<Nanos>)],
    after: Census,
) -> (Vec<StartOutput>, Nanos) {
    let mut core = StartCore::new("p");
    let mut seen = Vec::new();
    let mut now = 0;
    let mut first = Some(census);
    let mut after = Some(after);
    while !core.is_done() {
        while let Some(o) = core.poll_output() {
            match &o {
                StartOutput::Recount => {
                    let c = first
                        .take()
                        .or_else(|| after.take())
                        .expect("two censuses at most");
                    core.handle_census(c, now);
                }
                StartOutput::Look(pids) => {
                    let left: Vec<u32> = pids
                        .iter()
                        .copied()
                        .filter(|p| {
                            ends_at
                                .iter()
                                .any(|(q, end)| q == p && end.is_none_or(|e| now < e))
                        })
                        .collect();
                    core.handle_left(&left, now);
                }
                _ => {}
            }
            seen.push(o);
        }
        if core.is_done() {
            break;
        }
        now = core
            .poll_timeout()
            .expect("a start that waits has a timeout");
        core.handle_timeout(now);
    }
    seen.extend(outputs(&mut core));
    (seen, now)
}

fn logs(outputs: &[StartOutput]) -> Vec<&str> {
    outputs
        .iter()
        .filter_map(|o| match o {
            StartOutput::Log(l) => Some(l.text.as_str()),
            _ => None,
        })
        .collect()
}

#[test]
fn nothing_alive_is_ready_at_once_and_says_what_it_cleaned() {
    let census = Census {
        removed: vec!["sim".into()],
        failed: vec!["planner: busy".into()],
        ..Census::default()
    };
    let (out, now) = drive(census, &[], Census::default());
    assert_eq!(now, 0);
    assert_eq!(out.last(), Some(&StartOutput::Ready));
    assert_eq!(
        logs(&out),
        [
            "removed the stale resources of 1 dead processes of an earlier run (sim)",
            "warning: could not clean up planner: busy"
        ]
    );
}

#[test]
fn a_running_system_is_refused_and_nothing_of_it_is_killed() {
    let census = Census {
        alive: vec![
            member("can-gateway", 10, Found::Live),
            orphan("sim", 11),
            member("tui-3", 12, Found::Live),
        ],
        ..Census::default()
    };
    let (out, _) = drive(census, &[(11, None)], Census::default());
    assert!(
        !out.iter().any(|o| matches!(o, StartOutput::Kill(_))),
        "{out:?}"
    );
    let Some(StartOutput::Refused(why)) = out.last() else {
        panic!("{out:?}");
    };
    // the dashboard is a visitor: it is not the running system
    assert!(why.contains("(nodes can-gateway, sim)"), "{why}");
}

#[test]
fn visitors_alone_are_no_system() {
    let census = Census {
        alive: vec![member("tui-1", 5, Found::Live)],
        ..Census::default()
    };
    let (out, _) = drive(census, &[], Census::default());
    assert_eq!(out.last(), Some(&StartOutput::Ready));
}

#[test]
fn remains_that_end_on_their_own_are_waited_for_and_never_killed() {
    let census = Census {
        alive: vec![
            orphan("sim", 11),
            orphan("planner", 12),
            member("x", 13, Found::Ending),
        ],
        removed: vec!["observer".into()],
        ..Census::default()
    };
    let after = Census {
        removed: vec!["sim".into(), "planner".into()],
        ..Census::default()
    };
    let (out, now) = drive(census, &[(11, Some(400 * MS)), (12, Some(900 * MS))], after);
    assert!(
        !out.iter().any(|o| matches!(o, StartOutput::Kill(_))),
        "{out:?}"
    );
    assert_eq!(out.last(), Some(&StartOutput::Ready));
    assert!(
        (900 * MS..900 * MS + 2 * LOOK_EVERY_NS).contains(&now),
        "{now}"
    );
    let said = logs(&out);
    assert!(
        said[0].starts_with("2 processes of a run whose supervisor (pid 7) died"),
        "{said:?}"
    );
    assert!(
        said[1].starts_with("1 processes are in their exit (x)"),
        "{said:?}"
    );
    assert!(
        said[2].starts_with("they ended on their own within 9"),
        "{said:?}"
    );
    // both censuses' clean-up said once
    assert_eq!(
        said[3],
        "removed the stale resources of 3 dead processes of an earlier run (sim, planner, observer)"
    );
}

#[test]
fn remains_that_outlast_the_bound_are_killed_then_counted_again() {
    let census = Census {
        alive: vec![orphan("sim", 11), orphan("planner", 12)],
        ..Census::default()
    };
    // the planner ends in time, the sim hangs
    let (out, now) = drive(
        census.clone(),
        &[(11, None), (12, Some(100 * MS))],
        Census::default(),
    );
    let kills: Vec<&StartOutput> = out
        .iter()
        .filter(|o| matches!(o, StartOutput::Kill(_)))
        .collect();
    assert_eq!(kills, [&StartOutput::Kill(11)]);
    assert!(logs(&out)[1].contains("1 of them did not end within 3 s: killed (sim)"));
    assert!(now >= ORPHANS_END_WITHIN_NS + REAPED_WITHIN_NS, "{now}");
    assert_eq!(out.last(), Some(&StartOutput::Ready));

    // still there after the kill: refused, not started beside it
    let after = Census {
        alive: vec![orphan("sim", 11)],
        ..Census::default()
    };
    let (out, _) = drive(census, &[(11, None), (12, None)], after);
    assert!(
        matches!(out.last(), Some(StartOutput::Refused(_))),
        "{out:?}"
    );
}

#[test]
fn an_infeasible_trajectory_is_refused_unless_allowed() {
    assert_eq!(
        judge_feasibility("t: ok".into(), true, false).map(|l| l.level),
        Ok(Level::Info)
    );
    let warned = judge_feasibility("t: 3 steps beyond".into(), false, true).unwrap();
    assert_eq!(warned.level, Level::Warn);
    assert!(warned.text.ends_with("run anyway (--allow-infeasible)"));
    let refused = judge_feasibility("t: 3 steps beyond".into(), false, false).unwrap_err();
    assert!(
        refused.contains("--allow-infeasible runs it anyway"),
        "{refused}"
    );
}

#[test]
fn a_process_in_its_exit_is_waited_for_and_never_killed() {
    let census = Census {
        alive: vec![member("sim", 11, Found::Ending)],
        ..Census::default()
    };
    let (out, _) = drive(census.clone(), &[(11, Some(30 * MS))], Census::default());
    assert!(
        !out.iter().any(|o| matches!(o, StartOutput::Kill(_))),
        "{out:?}"
    );
    assert!(
        logs(&out)[0].starts_with("1 processes are in their exit (sim)"),
        "{out:?}"
    );
    assert_eq!(out.last(), Some(&StartOutput::Ready));

    // one that never leaves its exit is not killed: still there, the start is refused
    let after = Census {
        alive: vec![member("sim", 11, Found::Ending)],
        ..Census::default()
    };
    let (out, now) = drive(census, &[(11, None)], after);
    assert!(
        !out.iter().any(|o| matches!(o, StartOutput::Kill(_))),
        "{out:?}"
    );
    assert!(now >= ORPHANS_END_WITHIN_NS, "{now}");
    assert!(
        matches!(out.last(), Some(StartOutput::Refused(_))),
        "{out:?}"
    );
}
