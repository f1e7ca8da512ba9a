//! `anthrob report DIR`: the result of a multi-process run from its results folder (what the
//! supervisor, the sim and the recorder wrote there): the run's row as `anthrob experiment`
//! prints it, scored from the robot's true joint trajectory (the recording's `/truth`) with the
//! experiment's own scorer, the per-process cycle statistics, the supervisor's events,
//! `DIR/results.json`, `DIR/error.png`, `DIR/forces.png` (each muscle's true force against its
//! reference) and `DIR/latency.png` (each journaled process's latency), the events marked on
//! the time axis. A recording cut short (the run killed) is reported up to
//! where it ends.

use exit_status::OrBadInput as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use cores::supervisor::{Ending, RunReport};
use experiment::{RunResult, Scorer, Trace};
use nalgebra::{Quaternion, UnitQuaternion};
use robot_description::Robot;
use skeleton::Configuration;
use trajectory::Trajectory;

use crate::experiment::{error_panel, print_table, write_results};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The results folder of a run (`supervisor --out DIR`, `deploy/launch.sh --out DIR`).
    dir: PathBuf,
}

/// Points of a time series (s, value).
type Points = Vec<(f64, f64)>;

/// The first truth of each cycle: the cycle; shoulder w x y z, elbow, largest true force.
type TruthRows = Vec<(u64, [f64; 6])>;

/// What a recording says of a run, beyond its truth.
struct Recorded {
    /// Each muscle's true force and its reference over time (s, N).
    forces: Vec<(Points, Points)>,
    /// The supervisor's events at their cycle time.
    events: Vec<(f64, String)>,
    /// Each journaled process's latencies (wake-up to publication, ns), from its journal.
    latencies: std::collections::BTreeMap<String, Latencies>,
    /// The system's cycle latency, cycle by cycle, from the gateway.
    cycle: CycleLatencies,
    /// The high level's force distributions.
    qp: experiment::run::Counts,
    summary: String,
}

/// The gateway's cycle times: sensors out to command frame, and how late it woke for each
/// deadline.
#[derive(Debug, Default)]
struct CycleLatencies {
    /// Cycles whose commands were all in (ns).
    complete_ns: Vec<u64>,
    /// Cycles whose frame went out at the deadline with a command missing.
    incomplete: u64,
    /// Real time: how late the gateway woke for each deadline (ns).
    tick_late_ns: Vec<u64>,
    next_seq: u64,
    /// Batches the recording does not hold (their numbers skipped).
    lost_batches: u64,
}

impl CycleLatencies {
    fn take(&mut self, batch: &shared_types::CycleTimes) {
        self.lost_batches += batch.seq.saturating_sub(self.next_seq);
        self.next_seq = batch.seq + 1;
        for t in batch.used() {
            if t.complete {
                self.complete_ns.push(t.latency_ns);
            } else {
                self.incomplete += 1;
            }
            if t.tick_late_ns > 0 {
                self.tick_late_ns.push(t.tick_late_ns);
            }
        }
    }
}

/// A process's wake-up to publication latencies, as its journal tells them: the time its
/// shell handed the core its inputs, and the time of the publication that followed.
#[derive(Debug, Default)]
struct Latencies {
    /// The time of the newest input (0: none yet).
    woke_ns: u64,
    ns: Vec<u64>,
}

impl Latencies {
    fn take(&mut self, batch: &shared_types::JournalBatch) {
        use shared_types::JournalKind;
        for e in batch.used() {
            match e.kind() {
                Ok(JournalKind::Message | JournalKind::Frame | JournalKind::Timeout) => {
                    self.woke_ns = e.time_ns;
                }
                Ok(JournalKind::Poll) if e.key != 0 && e.time_ns > 0 && self.woke_ns > 0 => {
                    self.ns.push(e.time_ns.saturating_sub(self.woke_ns));
                }
                _ => {}
            }
        }
    }
}

/// The first truth of each cycle and what else the report shows, from the recording.
fn read_recording(path: &Path, dt: f64) -> anyhow::Result<(TruthRows, Recorded)> {
    use shared_types::Message;
    let bytes = std::fs::read(path)
        .with_context(|| path.display().to_string())
        .bad_input()?;
    let reading = recording::Reading::open(&bytes)
        .with_context(|| format!("{}", path.display()))
        .bad_input()?;
    let mut rows: TruthRows = Vec::new();
    let mut rec = Recorded {
        forces: Vec::new(),
        events: Vec::new(),
        latencies: std::collections::BTreeMap::new(),
        cycle: CycleLatencies::default(),
        qp: experiment::run::Counts::default(),
        summary: String::new(),
    };
    let wanted = [
        "/truth",
        "/muscle_references",
        "/supervisor_events",
        "/journal",
        "/cycle_times",
    ];
    for m in reading.stream() {
        let Ok(m) = m else { break };
        if !wanted.contains(&m.channel.as_str()) {
            continue;
        }
        let t = m.log_time_ns as f64 * 1e-9;
        let message = m
            .message()
            .with_context(|| format!("{}: a message on {}", path.display(), m.channel))?;
        match message {
            Some(Message::Truth(truth)) => {
                if rows.last().is_some_and(|r| r.0 >= truth.cycle) {
                    continue;
                }
                let n = usize::from(truth.muscle_count).min(truth.force_n.len());
                let f = &truth.force_n[..n];
                let q = truth.shoulder_wxyz;
                rows.push((
                    truth.cycle,
                    [
                        q[0],
                        q[1],
                        q[2],
                        q[3],
                        truth.elbow_rad,
                        f.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                    ],
                ));
                if rec.forces.len() < n {
                    rec.forces.resize(n, (Vec::new(), Vec::new()));
                }
                if truth.cycle % 10 == 0 {
                    let t = truth.cycle as f64 * dt;
                    for (i, &f) in f.iter().enumerate() {
                        rec.forces[i].0.push((t, f));
                    }
                }
            }
            Some(Message::MuscleReferences(r)) => {
                // each high-level step's force distribution, as the controller said it
                if let Ok(outcome) = r.qp_outcome() {
                    rec.qp.count(outcome, t);
                }
                let n = usize::from(r.muscle_count).min(r.muscles.len());
                if rec.forces.len() < n {
                    rec.forces.resize(n, (Vec::new(), Vec::new()));
                }
                for (i, m) in r.muscles[..n].iter().enumerate() {
                    if m.valid {
                        rec.forces[i].1.push((t, m.force_n));
                    }
                }
            }
            Some(Message::CycleTimes(t)) => rec.cycle.take(&t),
            Some(Message::SupervisorEvent(e)) => rec.events.push((t, e.words())),
            Some(Message::Journal(b)) => rec
                .latencies
                .entry(b.name().to_owned())
                .or_default()
                .take(&b),
            _ => {}
        }
    }
    let missing = reading
        .recorder
        .as_ref()
        .and_then(|m| m.get("missing_cycles"))
        .map_or_else(|| "-".to_owned(), Clone::clone);
    rec.summary = format!(
        "recording: {} messages on {} channels{}, {} cycles of ground truth; cycles missing: {missing}",
        reading.total(),
        reading.counts.len(),
        match &reading.truncated {
            Some(why) => format!(" (cut short, the run was killed or the recorder stopped: {why})"),
            None => String::new(),
        },
        rows.len(),
    );
    Ok((rows, rec))
}

pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let proc_path = args.dir.join("processes.json");
    let text = std::fs::read_to_string(&proc_path)
        .with_context(|| format!("{}: not a run's results folder", proc_path.display()))
        .bad_input()?;
    let run = RunReport::from_json(&text)
        .with_context(|| proc_path.display().to_string())
        .bad_input()?;
    let robot = Robot::from_file(&run.robot).bad_input()?;
    let trajectory = Trajectory::from_file(&run.trajectory).bad_input()?;
    let kind = run.controller;
    let has_elbow = robot.elbow.is_some();
    let dt = robot.driver.cycle_s;
    let recording_path = args.dir.join("run.mcap");
    // the run's score is the recording's ground truth; a run without a recorder has none
    if !recording_path.exists() {
        exit_status::bail_input!(
            "{}: no recording: the run's row needs the simulated robot's ground truth, which the \
             recording holds (a run started with --no-record, or without the recorder, has \
             only its processes' figures in processes.json)",
            recording_path.display()
        );
    }
    let (rows, rec) = read_recording(&recording_path, dt)?;
    let mut scorer = Scorer::new(&trajectory, has_elbow);
    let mut trace = Trace::default();
    let mut max_force: f64 = 0.0;
    for &(k, ref v) in &rows {
        let t = k as f64 * dt;
        let truth = Configuration {
            shoulder: UnitQuaternion::new_unchecked(Quaternion::new(v[0], v[1], v[2], v[3])),
            elbow_rad: v[4],
        };
        let reference = trajectory.sample(t).restricted(has_elbow);
        let dq = scorer.add(t, &truth, &reference.alpha);
        if v[5].is_finite() {
            max_force = max_force.max(v[5]);
        }
        if k % 10 == 0 {
            trace.time_s.push(t);
            trace.error.push([dq[0], dq[1], dq[2], dq[3]]);
            trace.error_norm.push(dq.norm());
        }
    }
    let complete = (rows.len() as f64 * dt) >= trajectory.duration_s() - 2.0 * dt;
    let completed = run.ending == Some(Ending::Completed);
    let result = RunResult {
        robot: robot.name.clone(),
        controller: kind,
        cycle: 1,
        mean_error_rad: scorer.mean(),
        max_error_rad: scorer.max(),
        steady_state_error_rad: scorer.steady_state(),
        elbow_steady_state_error_rad: scorer.elbow_steady_state(),
        hold_names: scorer
            .hold_poses()
            .iter()
            .map(|i| trajectory.poses[*i].name.clone())
            .collect(),
        stable: completed,
        reason: (!completed).then(|| {
            format!(
                "run ended ({}) after {:.3} s of {:.3} s",
                match &run.ending {
                    Some(Ending::Failed(why)) => why.clone(),
                    Some(e) => format!("{e:?}").to_lowercase(),
                    None => "no ending recorded: the run was killed, or goes on".to_owned(),
                },
                rows.len() as f64 * dt,
                trajectory.duration_s()
            )
        }),
        max_force_n: max_force,
        qp: rec.qp,
        joint_weight_norm: f64::NAN,
        muscle_weight_norm: f64::NAN,
        // the recording has the samples, not what the controller did with them
        online_learning: None,
        simulated_s: rows.len() as f64 * dt,
        trace,
    };
    println!(
        "run: {} on {}, {} mode, {} cycles, bus {} ({})",
        kind.name(),
        robot.name,
        run.mode,
        rows.len(),
        run.bus,
        args.dir.display()
    );
    print_table(std::slice::from_ref(&result));
    println!("{}", rec.summary);
    for (t, e) in &rec.events {
        println!("  {t:8.3} s  {e}");
    }
    if !complete {
        println!(
            "(the run covered {:.3} s of the {:.3} s trajectory: holds it did not reach show `-`)",
            rows.len() as f64 * dt,
            trajectory.duration_s()
        );
    }
    let wall = run.wall_s;
    println!(
        "{:<16} {:>9} {:>8} {:>8} {:>8} {:>8} {:>7} {:>6} {:>6}",
        "process", "cycles", "p50 us", "p99 us", "p99.9 us", "max us", "missed", "late", "CPU %"
    );
    for p in &run.processes {
        println!(
            "{:<16} {:>9} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>7} {:>6} {:>6.1}",
            p.name,
            p.cycles_run,
            p.latency_p50_us,
            p.latency_p99_us,
            p.latency_p999_us,
            p.latency_max_us,
            p.deadline_misses,
            p.late_inputs,
            if wall > 0.0 {
                100.0 * p.cpu_time_s / wall
            } else {
                f64::NAN
            }
        );
    }
    println!(
        "(latency: the gateway's from its sensor publication to the last command; the others' from the wake-up to their output)"
    );
    if run.mode == "realtime"
        && let Some(gw) = run.processes.iter().find(|p| p.name == "can-gateway")
    {
        println!(
            "tick jitter (gateway, 1 kHz absolute deadlines): p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us; deadlines missed {}",
            gw.jitter_p50_us,
            gw.jitter_p99_us,
            gw.jitter_p999_us,
            gw.jitter_max_us,
            gw.deadline_misses
        );
    }
    let json = args.dir.join("results.json");
    write_results(&json, &trajectory.name, std::slice::from_ref(&result))?;
    // the safety state's transitions on the plots' time axis (`safe-stop`, `running`)
    let markers: Vec<(f64, String)> = rec
        .events
        .iter()
        .filter_map(|(t, e)| {
            let state = e.strip_prefix("state ")?;
            Some((*t, state.split(':').next().unwrap_or(state).to_owned()))
        })
        .collect();
    let png = args.dir.join("error.png");
    plot::write_png(
        &png,
        &format!(
            "Delta q over the trajectory: {} {}, multi-process run",
            robot.name,
            kind.name()
        ),
        "time [s]",
        &[error_panel(&result, kind.name()).with_markers(markers.clone())],
        1200,
        300,
    )?;
    let mut written = vec![json.display().to_string(), png.display().to_string()];
    let png = args.dir.join("latency.png");
    let title = format!(
        "cycle latency per process, {} mode: {} {}",
        run.mode,
        robot.name,
        kind.name()
    );
    if latency_histograms(rec.latencies, &rec.cycle, &png, &title)? {
        written.push(png.display().to_string());
    }
    if !rec.forces.is_empty() {
        let panels: Vec<plot::Panel> = rec
            .forces
            .into_iter()
            .enumerate()
            .map(|(i, (truth, reference))| {
                let name = robot
                    .muscles
                    .get(i)
                    .map_or_else(|| format!("muscle {i}"), |m| m.name.clone());
                plot::Panel::new(
                    name,
                    "N",
                    vec![
                        plot::Series::new("true force", truth),
                        plot::Series::new("reference", reference),
                    ],
                )
                .with_markers(markers.clone())
            })
            .collect();
        let png = args.dir.join("forces.png");
        plot::write_png(
            &png,
            &format!(
                "muscle forces against their references: {} {}",
                robot.name,
                kind.name()
            ),
            "time [s]",
            &panels,
            1200,
            160,
        )?;
        written.push(png.display().to_string());
    }
    println!("wrote {}", written.join(", "));
    Ok(ExitCode::SUCCESS)
}

/// The quantile `q` of sorted `v`.
fn quantile(v: &[u64], q: f64) -> u64 {
    if v.is_empty() {
        return 0;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// The share of `v` (sorted, ns) per `bin_us` in `bins` bins (% per bin, at the bins' middles).
fn histogram(v: &[u64], bin_us: f64, bins: usize) -> Points {
    let mut counts = vec![0u64; bins];
    for &ns in v {
        let b = ((ns as f64 / 1e3) / bin_us) as usize;
        if let Some(c) = counts.get_mut(b) {
            *c += 1;
        }
    }
    counts
        .iter()
        .enumerate()
        .map(|(i, &c)| ((i as f64 + 0.5) * bin_us, 100.0 * c as f64 / v.len() as f64))
        .collect()
}

/// p50, p99, p99.9 and max of sorted `v` in us, as printed.
fn quantiles_text(v: &[u64]) -> String {
    let us = |ns: u64| ns as f64 / 1e3;
    format!(
        "p50 {:>6.1} us  p99 {:>6.1} us  p99.9 {:>6.1} us  max {:>7.1} us",
        us(quantile(v, 0.5)),
        us(quantile(v, 0.99)),
        us(quantile(v, 0.999)),
        us(v.last().copied().unwrap_or(0))
    )
}

/// A panel of distributions, binned up to the largest p99 among them (at least 4 bins).
fn histogram_panel(title: &str, what: &str, series: &[(String, &[u64])]) -> plot::Panel {
    let top_us = series
        .iter()
        .map(|(_, v)| quantile(v, 0.99) as f64 / 1e3)
        .fold(0.0, f64::max);
    // bins of 2 us, or wider for a panel of hundreds of us (about 100 bins)
    let bin_us = (top_us / 100.0).ceil().max(2.0);
    let bins = (top_us.max(4.0 * bin_us) / bin_us).ceil() as usize + 1;
    let series = series
        .iter()
        .map(|(name, v)| {
            plot::Series::new(
                format!(
                    "{name} (p50 {:.0} us, p99 {:.0} us)",
                    quantile(v, 0.5) as f64 / 1e3,
                    quantile(v, 0.99) as f64 / 1e3
                ),
                histogram(v, bin_us, bins),
            )
        })
        .collect();
    plot::Panel::new(title, format!("% of {what} per {bin_us} us"), series)
}

/// Prints each journaled process's latency quantiles and the gateway's cycle latency, and
/// plots their distributions: muscle nodes in one panel, the other journaled processes in
/// another, the cycle in a third. False when the recording holds neither.
fn latency_histograms(
    latencies: std::collections::BTreeMap<String, Latencies>,
    cycle: &CycleLatencies,
    png: &Path,
    title: &str,
) -> anyhow::Result<bool> {
    let mut sorted: Vec<(String, Vec<u64>)> = latencies
        .into_iter()
        .filter(|(_, l)| !l.ns.is_empty())
        .map(|(n, l)| {
            let mut v = l.ns;
            v.sort_unstable();
            (n, v)
        })
        .collect();
    // muscle-node-10 after muscle-node-9
    sorted.sort_by_key(|(n, _)| {
        let i = n
            .strip_prefix("muscle-node-")
            .and_then(|i| i.parse::<u32>().ok());
        (i.is_some(), i, n.clone())
    });
    let mut panels = Vec::new();
    if !sorted.is_empty() {
        println!("from the journals (wake-up to publication, every output):");
        for (name, v) in &sorted {
            println!("  {name:<16} {:>8} outputs  {}", v.len(), quantiles_text(v));
        }
        let (nodes, others): (Vec<_>, Vec<_>) = sorted
            .iter()
            .map(|(n, v)| (n.clone(), v.as_slice()))
            .partition(|(n, _)| n.starts_with("muscle-node-"));
        for (t, s) in [
            ("muscle nodes: wake-up to publication", nodes),
            (
                "observer, controller, planner: wake-up to publication",
                others,
            ),
        ] {
            if !s.is_empty() {
                panels.push(histogram_panel(t, "outputs", &s));
            }
        }
    }
    let mut complete = cycle.complete_ns.clone();
    complete.sort_unstable();
    let mut late = cycle.tick_late_ns.clone();
    late.sort_unstable();
    if !complete.is_empty() {
        println!(
            "the cycle, from the gateway (sensors published to command frame sent):\n  \
             {:<16} {:>8} cycles   {}{}{}",
            "complete",
            complete.len(),
            quantiles_text(&complete),
            if cycle.incomplete > 0 {
                format!(
                    "; {} cycles with a command missing at the deadline",
                    cycle.incomplete
                )
            } else {
                String::new()
            },
            if cycle.lost_batches > 0 {
                format!(
                    "; {} batches of 64 cycles not in the recording",
                    cycle.lost_batches
                )
            } else {
                String::new()
            }
        );
        let mut series = vec![("sensors to commands".to_owned(), complete.as_slice())];
        if !late.is_empty() {
            println!(
                "  {:<16} {:>8} ticks    {}",
                "tick lateness",
                late.len(),
                quantiles_text(&late)
            );
            series.push(("tick lateness".to_owned(), late.as_slice()));
        }
        panels.push(histogram_panel(
            "the cycle (can-gateway)",
            "cycles",
            &series,
        ));
    }
    if panels.is_empty() {
        return Ok(false);
    }
    plot::write_png(png, title, "latency [us]", &panels, 1200, 320)?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::{JournalBatch, JournalEntry, JournalKind, Topic};

    #[test]
    fn a_journal_gives_each_outputs_latency_from_the_wake_up_before_it() {
        let mut b = JournalBatch::new("muscle-node-0", 1);
        let entry = |kind: JournalKind, time_ns, key| JournalEntry {
            time_ns,
            key,
            kind: kind.code(),
            topic: Topic::MuscleSensors.code(),
            sender_pid: 0,
        };
        let entries = [
            // a poll before any input: no latency
            entry(JournalKind::Poll, 50, 1),
            entry(JournalKind::Message, 1_000, 7),
            entry(JournalKind::Poll, 13_000, 1),
            entry(JournalKind::Poll, 0, 0),
            entry(JournalKind::Timeout, 20_000, 0),
            // a log line said: a poll with an output but no publication
            entry(JournalKind::Poll, 0, 1),
            entry(JournalKind::Message, 30_000, 8),
            entry(JournalKind::Poll, 39_500, 1),
        ];
        b.entries[..entries.len()].copy_from_slice(&entries);
        b.count = entries.len() as u16;
        let mut l = Latencies::default();
        l.take(&b);
        assert_eq!(l.ns, [12_000, 9_500]);
        assert_eq!(quantile(&[1, 2, 3, 4, 5], 0.5), 3);
    }

    #[test]
    fn the_gateways_cycle_times_count_incomplete_cycles_and_lost_batches() {
        use shared_types::{CycleTime, CycleTimes};
        let batch = |seq, cycles: &[(u64, bool)]| {
            let mut t = CycleTimes::new(1);
            t.seq = seq;
            for &(cycle, complete) in cycles {
                t.push(CycleTime {
                    cycle,
                    tick_late_ns: 1_000 * cycle,
                    latency_ns: 100_000 + cycle,
                    complete,
                });
            }
            t
        };
        let mut c = CycleLatencies::default();
        c.take(&batch(0, &[(0, true), (1, false)]));
        // batches 1 and 2 lost
        c.take(&batch(3, &[(192, true)]));
        assert_eq!(c.complete_ns, [100_000, 100_192]);
        assert_eq!(c.incomplete, 1);
        assert_eq!(c.lost_batches, 2);
        // a lateness of 0 is no deadline (lockstep, cycle 0): not counted
        assert_eq!(c.tick_late_ns, [1_000, 192_000]);
        assert_eq!(quantile(&[], 0.99), 0);
    }
}
