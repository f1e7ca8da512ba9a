//! Drawing: pure functions of the [`Model`] onto a ratatui frame (tested on `TestBackend`).
//!
//! Colours that carry meaning: green alive / running / within limits, yellow stalled,
//! safe-stop, saturated or counted rejects, red dead / fault / out of limits / invalid,
//! magenta restarting.

use ratatui::Frame;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span, Text};
use ratatui::widgets::{
    Axis, Block, Borders, Cell, Chart, Clear, Dataset, GraphType, LegendPosition, Paragraph, Row,
    Table, Tabs, Wrap,
};
use shared_types::{SafetyState, field_text};

use crate::model::{HISTORY_S, LinkView, Model, ProcState, Tab, Weight, printable, safety_name};

/// The colour of a process state.
#[must_use]
pub fn state_color(state: ProcState) -> Color {
    match state {
        ProcState::Alive => Color::Green,
        ProcState::Stalled => Color::Yellow,
        ProcState::Dead => Color::Red,
        ProcState::Restarting => Color::Magenta,
        ProcState::Starting => Color::Cyan,
        ProcState::Finished => Color::Gray,
    }
}

/// The colour of a safety state.
#[must_use]
pub fn safety_color(state: u8) -> Color {
    match SafetyState::try_from(state) {
        Ok(SafetyState::Ready) => Color::Cyan,
        Ok(SafetyState::Running) => Color::Green,
        Ok(SafetyState::SafeStop) => Color::Yellow,
        Ok(SafetyState::Fault) => Color::Red,
        Ok(SafetyState::Done) => Color::Blue,
        Ok(SafetyState::Init) | Err(_) => Color::Gray,
    }
}

/// A number with `digits` decimals, `-` when absent; NaN and infinities as such.
fn num(v: Option<f64>, digits: usize) -> String {
    match v {
        None => "-".into(),
        Some(x) if x.is_nan() => "NaN".into(),
        Some(x) if x.is_infinite() => if x > 0.0 { "inf" } else { "-inf" }.into(),
        Some(x) => format!("{x:.digits$}"),
    }
}

fn bold(color: Color) -> Style {
    Style::default().fg(color).add_modifier(Modifier::BOLD)
}

/// Draws the whole dashboard.
pub fn render(model: &Model, frame: &mut Frame) {
    let [header, tabs, body, footer] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(1),
        Constraint::Min(3),
        Constraint::Length(1),
    ])
    .areas(frame.area());
    render_header(model, frame, header);
    let titles = Tab::ALL
        .iter()
        .enumerate()
        .map(|(i, t)| format!("{} {}", i + 1, t.title()));
    frame.render_widget(
        Tabs::new(titles)
            .select(model.tab.index())
            .highlight_style(bold(Color::Yellow).add_modifier(Modifier::REVERSED)),
        tabs,
    );
    if model.waiting() && model.rows().is_empty() {
        render_waiting(model, frame, body);
    } else {
        match model.tab {
            Tab::Processes => render_processes(model, frame, body),
            Tab::Control => render_control(model, frame, body),
            Tab::Muscles => render_muscles(model, frame, body),
            Tab::Bus => render_bus(model, frame, body),
            Tab::Supervisor => render_supervisor(model, frame, body),
        }
    }
    render_footer(model, frame, footer);
    if model.help {
        render_help(frame, body);
    } else if model.choosing_controller {
        render_controller_choice(frame, body);
    }
}

fn render_header(model: &Model, frame: &mut Frame, area: Rect) {
    let mut spans = vec![
        Span::styled("Anthrob", bold(Color::White)),
        Span::raw(format!("  prefix {}  ", model.prefix)),
    ];
    match model.link() {
        None => {}
        Some(LinkView::Up { host }) => {
            spans.push(Span::styled("link up", bold(Color::Green)));
            spans.push(Span::raw(format!(" ({host})  ")));
        }
        Some(LinkView::Lost { for_s, losses }) => {
            spans.push(Span::styled(
                format!("LINK LOST {for_s:.1} s"),
                bold(Color::Red).add_modifier(Modifier::REVERSED),
            ));
            spans.push(Span::raw(format!(
                " (lost {losses}x; below: as last heard)  "
            )));
        }
        Some(LinkView::Waiting) => {
            spans.push(Span::styled(
                "link: waiting for the robot",
                bold(Color::Yellow),
            ));
            spans.push(Span::raw("  "));
        }
        Some(LinkView::TunnelSilent) => {
            spans.push(Span::styled(
                "link unknown: this host's tunnel is silent",
                bold(Color::Red),
            ));
            spans.push(Span::raw("  "));
        }
    }
    if model.waiting() {
        spans.push(Span::styled("waiting for the system", bold(Color::Yellow)));
    } else if let Some(s) = model.status() {
        spans.push(Span::raw("safety "));
        spans.push(Span::styled(
            safety_name(s.safety_state),
            bold(safety_color(s.safety_state)),
        ));
    } else {
        spans.push(Span::styled("attached", bold(Color::Green)));
        spans.push(Span::raw(" (no supervisor status)"));
    }
    if let Some(c) = model.controller() {
        spans.push(Span::raw(format!("  controller {c}")));
    }
    // the system's processes: visitors (the tunnel, tools) are listed but not counted
    let processes = || {
        model
            .rows()
            .iter()
            .filter(|r| !shared_types::is_visitor(&r.name))
    };
    let alive = processes().filter(|r| r.state == ProcState::Alive).count();
    spans.push(Span::raw(format!(
        "  {alive}/{} processes alive",
        processes().count()
    )));
    frame.render_widget(Paragraph::new(Line::from(spans)), area);
}

fn render_waiting(model: &Model, frame: &mut Frame, area: Rect) {
    let text = Text::from(vec![
        Line::from(""),
        Line::from(Span::styled("waiting for the system", bold(Color::Yellow))),
        Line::from(""),
        Line::from(format!(
            "no process of the system `{}` is running; the dashboard attaches when it starts",
            model.prefix
        )),
        Line::from("(supervisor --prefix PREFIX, or deploy/launch.sh --tui)"),
    ]);
    frame.render_widget(
        Paragraph::new(text)
            .alignment(Alignment::Center)
            .wrap(Wrap { trim: true })
            .block(Block::default().borders(Borders::ALL)),
        area,
    );
}

fn render_footer(model: &Model, frame: &mut Frame, area: Rect) {
    let mut spans = Vec::new();
    if let Some(p) = model.pending() {
        spans.push(Span::styled(
            format!(
                "{}: waiting for the answer  ",
                crate::model::command_name(&p.request)
            ),
            Style::default().fg(Color::Yellow),
        ));
    } else if let Some(a) = model.answer() {
        let color = if a.accepted { Color::Green } else { Color::Red };
        spans.push(Span::styled(
            format!("{}  ", a.text),
            Style::default().fg(color),
        ));
    }
    spans.push(Span::styled(
        "? help  Tab view  s start  x stop  space safe-stop  r resume  c ctrl  q quit",
        Style::default().fg(Color::DarkGray),
    ));
    let stats = format!(
        " dashboard {:.0} Hz, {:.1} % CPU",
        model.self_stats.redraw_hz, model.self_stats.cpu_percent
    );
    let [left, right] =
        Layout::horizontal([Constraint::Min(10), Constraint::Length(stats.len() as u16)])
            .areas(area);
    frame.render_widget(Paragraph::new(Line::from(spans)), left);
    frame.render_widget(
        Paragraph::new(stats).style(Style::default().fg(Color::DarkGray)),
        right,
    );
}

fn render_processes(model: &Model, frame: &mut Frame, area: Rect) {
    let header = Row::new([
        "process", "state", "pid", "restarts", "beat ms", "rate Hz", "p50 us", "p99 us", "max us",
        "misses", "late", "CPU %",
    ])
    .style(bold(Color::White));
    let rows = model.rows().iter().map(|r| {
        let color = state_color(r.state);
        let age = r
            .heartbeat_age_ms
            .map_or_else(|| "-".into(), |a| a.to_string());
        let misses_style = if r.deadline_misses > 0 {
            Style::default().fg(Color::Yellow)
        } else {
            Style::default()
        };
        let live = matches!(r.state, ProcState::Alive | ProcState::Stalled);
        let or_dash = |v: Option<f64>, d| if live { num(v, d) } else { "-".into() };
        Row::new([
            Cell::from(r.name.clone()),
            Cell::from(Span::styled(r.state.name(), bold(color))),
            Cell::from(if r.pid == 0 {
                "-".into()
            } else {
                r.pid.to_string()
            }),
            Cell::from(Span::styled(
                r.restarts.to_string(),
                if r.restarts > 0 {
                    Style::default().fg(Color::Magenta)
                } else {
                    Style::default()
                },
            )),
            Cell::from(Span::styled(age, Style::default().fg(color))),
            Cell::from(or_dash(r.cycle_rate_hz, 0)),
            Cell::from(num(Some(r.latency_p50_us), 0)),
            Cell::from(num(Some(r.latency_p99_us), 0)),
            Cell::from(num(Some(r.latency_max_us), 0)),
            Cell::from(Span::styled(r.deadline_misses.to_string(), misses_style)),
            Cell::from(r.late_inputs.to_string()),
            Cell::from(or_dash(r.cpu_percent, 1)),
        ])
    });
    let widths = [
        Constraint::Max(16),
        Constraint::Length(10),
        Constraint::Length(7),
        Constraint::Length(8),
        Constraint::Length(7),
        Constraint::Length(7),
        Constraint::Length(6),
        Constraint::Length(6),
        Constraint::Length(7),
        Constraint::Length(6),
        Constraint::Length(5),
        Constraint::Length(5),
    ];
    let source = if model.status().is_some() {
        "states from the supervisor".to_owned()
    } else {
        format!(
            "states from heartbeats (alive < {} ms, stalled, dead > {} s or pid gone)",
            crate::model::STALL_AFTER_NS / 1_000_000,
            crate::model::DEAD_AFTER_NS / 1_000_000_000
        )
    };
    frame.render_widget(
        Table::new(rows, widths).header(header).block(
            Block::default()
                .borders(Borders::ALL)
                .title(format!(" Processes: {source} ")),
        ),
        area,
    );
}

fn render_control(model: &Model, frame: &mut Frame, area: Rect) {
    let [chart_area, lower] =
        Layout::vertical([Constraint::Percentage(60), Constraint::Min(8)]).areas(area);
    let history = model.history();
    let latest = history.back().map_or(0, |s| s.cycle);
    let deg = 180.0 / std::f64::consts::PI;
    let points = |f: &dyn Fn(&crate::model::ErrorSample) -> f64| -> Vec<(f64, f64)> {
        history
            .iter()
            .map(|s| (-((latest - s.cycle) as f64) / 1000.0, f(s) * deg))
            .filter(|(_, y)| y.is_finite())
            .collect()
    };
    let norm = points(&|s| s.norm);
    let comps: Vec<Vec<(f64, f64)>> = (0..4).map(|i| points(&move |s| s.components[i])).collect();
    let top = norm
        .iter()
        .chain(comps.iter().flatten())
        .map(|(_, y)| y.abs())
        .fold(0.0f64, f64::max);
    let top = if top > 0.0 { top * 1.1 } else { 1.0 };
    let names = [
        "dq shoulder x",
        "dq shoulder y",
        "dq shoulder z",
        "dq elbow",
    ];
    let colors = [Color::Cyan, Color::Magenta, Color::Blue, Color::Yellow];
    let mut datasets = vec![
        Dataset::default()
            .name("|dq|")
            .marker(symbols::Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::White))
            .data(&norm),
    ];
    for i in 0..4 {
        if comps[i].iter().any(|(_, y)| *y != 0.0) {
            datasets.push(
                Dataset::default()
                    .name(names[i])
                    .marker(symbols::Marker::Braille)
                    .graph_type(GraphType::Line)
                    .style(Style::default().fg(colors[i]))
                    .data(&comps[i]),
            );
        }
    }
    let now = history.back().map(|s| s.norm * deg);
    let title = format!(
        " Joint error Delta q, deg, last {HISTORY_S:.0} s: |dq| = {} ",
        num(now, 3)
    );
    let chart = Chart::new(datasets)
        .block(Block::default().borders(Borders::ALL).title(title))
        .legend_position(Some(LegendPosition::TopLeft))
        .hidden_legend_constraints((Constraint::Percentage(50), Constraint::Percentage(60)))
        .x_axis(
            Axis::default()
                .title("s")
                .bounds([-HISTORY_S, 0.0])
                .labels([format!("-{HISTORY_S:.0}"), "-5".into(), "0".into()]),
        )
        .y_axis(Axis::default().bounds([-top, top]).labels([
            format!("{:.2}", -top),
            "0".into(),
            format!("{top:.2}"),
        ]));
    frame.render_widget(chart, chart_area);

    let [joints, info] =
        Layout::horizontal([Constraint::Percentage(60), Constraint::Percentage(40)]).areas(lower);
    let r = model.reference();
    let e = model.estimate();
    let row = |label: &str, rv: Option<f64>, ev: Option<f64>, scale: f64| {
        let d = rv.zip(ev).map(|(a, b)| (a - b) * scale);
        Row::new([
            label.to_owned(),
            num(rv.map(|v| v * scale), 4),
            num(ev.map(|v| v * scale), 4),
            num(d, 4),
        ])
    };
    let mut rows = Vec::new();
    for (i, label) in ["shoulder w", "shoulder x", "shoulder y", "shoulder z"]
        .iter()
        .enumerate()
    {
        rows.push(row(
            label,
            r.map(|r| r.shoulder_wxyz[i]),
            e.map(|e| e.shoulder_wxyz[i]),
            1.0,
        ));
    }
    rows.push(row(
        "elbow deg",
        r.map(|r| r.elbow_rad),
        e.map(|e| e.elbow_rad),
        deg,
    ));
    let estimate_title = match e {
        Some(e) if !e.valid => " Reference vs estimate (estimate INVALID) ",
        _ => " Reference vs estimate ",
    };
    frame.render_widget(
        Table::new(
            rows,
            [
                Constraint::Length(12),
                Constraint::Length(10),
                Constraint::Length(10),
                Constraint::Length(10),
            ],
        )
        .header(Row::new(["joint", "reference", "estimate", "ref - est"]).style(bold(Color::White)))
        .block(
            Block::default()
                .borders(Borders::ALL)
                .title(estimate_title)
                .border_style(match e {
                    Some(e) if !e.valid => Style::default().fg(Color::Red),
                    _ => Style::default(),
                }),
        ),
        joints,
    );
    let refs = model.references();
    let qp = refs.map(|r| r.qp_outcome);
    let (qp_text, qp_color) = match qp {
        None => ("-", Color::Gray),
        Some(0) => ("solved", Color::Green),
        Some(1) => ("unreachable", Color::Yellow),
        Some(_) => ("failed", Color::Red),
    };
    let lines = vec![
        Line::from(vec![
            Span::raw("controller   "),
            Span::styled(model.controller().unwrap_or("-"), bold(Color::Cyan)),
        ]),
        Line::from(vec![
            Span::raw("QP           "),
            Span::styled(qp_text, bold(qp_color)),
        ]),
        // how much more torque the muscles could make in the worst direction (negative: the
        // demand is beyond them; below the validate allowance: near their limit)
        Line::from(vec![
            Span::raw("margin       "),
            match refs.map(|r| r.torque_margin_nm).filter(|m| m.is_finite()) {
                None => Span::styled("-", Style::default().fg(Color::Gray)),
                Some(m) => Span::styled(
                    format!("{m:.2} N m"),
                    bold(if m < 0.0 {
                        Color::Red
                    } else if m < feasibility_allowance_nm() {
                        Color::Yellow
                    } else {
                        Color::Green
                    }),
                ),
            },
        ]),
        Line::from(format!(
            "|W joint|    {}",
            num(refs.map(|r| r.joint_weight_norm), 4)
        )),
        Line::from(format!(
            "|W muscle|   {}",
            num(refs.map(|r| r.muscle_weight_norm), 4)
        )),
        Line::from(format!(
            "cycle        {}",
            refs.map_or_else(|| "-".into(), |r| r.cycle.to_string())
        )),
    ];
    frame.render_widget(
        Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" Controller ")),
        info,
    );
}

/// A bar of `width` cells for `value` on `[0, top]`, `|` at `marker`.
fn bar(value: f64, marker: Option<f64>, top: f64, width: usize) -> String {
    let cells = |v: f64| {
        if v.is_finite() && top > 0.0 {
            ((v / top).clamp(0.0, 1.0) * width as f64).round() as usize
        } else {
            0
        }
    };
    let filled = cells(value);
    let mark = marker
        .filter(|m| m.is_finite())
        .map(|m| cells(m).min(width.saturating_sub(1)));
    (0..width)
        .map(|i| {
            if Some(i) == mark {
                '|'
            } else if i < filled {
                '#'
            } else {
                '.'
            }
        })
        .collect()
}

fn render_muscles(model: &Model, frame: &mut Frame, area: Rect) {
    let sensors = model.sensors();
    let refs = model.references();
    let count = sensors
        .map(|s| usize::from(s.muscle_count))
        .or(refs.map(|r| usize::from(r.muscle_count)))
        .unwrap_or(model.muscles.len())
        .min(shared_types::MAX_MUSCLES);
    let top = model
        .muscles
        .iter()
        .map(|m| m.force_max_n)
        .filter(|f| f.is_finite())
        .fold(0.0f64, f64::max);
    let top = if top > 0.0 {
        top
    } else {
        // no robot description: scale to what is there
        (0..count)
            .flat_map(|i| {
                [
                    sensors.map_or(0.0, |s| s.muscles[i].force_n),
                    refs.map_or(0.0, |r| r.muscles[i].force_n),
                ]
            })
            .filter(|f| f.is_finite())
            .fold(1.0f64, f64::max)
    };
    let bar_width = 24;
    let header = Row::new([
        "#",
        "muscle",
        "# measured, | reference",
        "force N",
        "ref N",
        "volt V",
        "vel rad/s",
        "limits",
    ])
    .style(bold(Color::White));
    let rows = (0..count).map(|i| {
        let info = model.muscles.get(i);
        let s = sensors.map(|s| s.muscles[i]);
        let force = s.map(|s| s.force_n);
        let reference = refs
            .map(|r| r.muscles[i])
            .filter(|m| m.valid)
            .map(|m| m.force_n);
        let voltage = model.voltage(i);
        let out_of_limits = match (force, info) {
            (Some(f), Some(m)) => !f.is_finite() || f < m.force_min_n || f > m.force_max_n,
            (Some(f), None) => !f.is_finite(),
            _ => false,
        };
        let invalid = s.is_some_and(|s| !s.valid);
        let force_style = if invalid || out_of_limits {
            bold(Color::Red)
        } else if force.is_some() {
            Style::default().fg(Color::Green)
        } else {
            Style::default()
        };
        let saturated = match (voltage, info) {
            (Some(v), Some(m)) => !v.is_finite() || v.abs() >= m.supply_voltage_v,
            (Some(v), None) => !v.is_finite(),
            _ => false,
        };
        let limits = info.map_or_else(
            || "-".into(),
            |m| {
                format!(
                    "{:.0}-{:.0} N, +-{:.0} V",
                    m.force_min_n, m.force_max_n, m.supply_voltage_v
                )
            },
        );
        let name = info.map_or_else(|| format!("muscle {i}"), |m| m.name.clone());
        Row::new([
            Cell::from(i.to_string()),
            Cell::from(name),
            Cell::from(Span::styled(
                bar(force.unwrap_or(0.0), reference, top, bar_width),
                force_style,
            )),
            Cell::from(Span::styled(
                if invalid {
                    "invalid".into()
                } else {
                    num(force, 1)
                },
                force_style,
            )),
            Cell::from(num(reference, 1)),
            Cell::from(Span::styled(
                num(voltage, 2),
                if saturated {
                    bold(Color::Yellow)
                } else {
                    Style::default()
                },
            )),
            Cell::from(num(s.map(|s| s.spindle_velocity_rad_s), 2)),
            Cell::from(limits),
        ])
    });
    let widths = [
        Constraint::Length(2),
        Constraint::Length(18),
        Constraint::Length(bar_width as u16),
        Constraint::Length(8),
        Constraint::Length(7),
        Constraint::Length(7),
        Constraint::Length(9),
        Constraint::Length(18),
    ];
    let title = format!(
        " Muscles: {count}, bars 0-{top:.0} N{} ",
        sensors.map_or_else(String::new, |s| format!(", cycle {}", s.cycle))
    );
    frame.render_widget(
        Table::new(rows, widths)
            .header(header)
            .block(Block::default().borders(Borders::ALL).title(title)),
        area,
    );
}

fn render_bus(model: &Model, frame: &mut Frame, area: Rect) {
    let block = Block::default().borders(Borders::ALL).title(" CAN bus ");
    let Some(b) = model.bus() else {
        frame.render_widget(
            Paragraph::new("no bus status yet (the gateway publishes it every 100 ms)")
                .block(block),
            area,
        );
        return;
    };
    let count = |label: &str, v: u64, bad: bool| {
        Row::new([
            Cell::from(label.to_owned()),
            Cell::from(Span::styled(
                v.to_string(),
                if bad && v > 0 {
                    bold(Color::Yellow)
                } else {
                    Style::default()
                },
            )),
        ])
    };
    let load_color = if b.bus_load_percent.is_finite() && b.bus_load_percent < 70.0 {
        Color::Green
    } else {
        Color::Red
    };
    let rows = vec![
        Row::new([Cell::from("frames/s"), Cell::from(num(model.bus_fps(), 0))]),
        Row::new([
            Cell::from("bus load %"),
            Cell::from(Span::styled(
                num(Some(b.bus_load_percent), 1),
                Style::default().fg(load_color),
            )),
        ]),
        count("frames sent", b.frames_sent, false),
        count("frames received", b.frames_received, false),
        count("accepted", b.accepted, false),
        count("rejected: CRC", b.rejected_crc, true),
        count("rejected: MAC (forged)", b.rejected_mac, true),
        count("rejected: counter", b.rejected_repeated, true),
        count("rejected: stale", b.rejected_stale, true),
        count("rejected: future", b.rejected_future, true),
        count("rejected: sequence", b.rejected_sequence, true),
        count("rejected: unknown", b.rejected_unknown, true),
        count(
            "rejected: length, form",
            b.rejected_length + b.rejected_malformed,
            true,
        ),
        count("lost (counter gaps)", b.lost, true),
        count("foreign frames", b.foreign, false),
        count("kernel drops", b.kernel_drops, true),
        count("outages", b.outages, true),
        count("missing commands", b.missing_commands, true),
        Row::new([Cell::from("cycle"), Cell::from(b.cycle.to_string())]),
    ];
    frame.render_widget(
        Table::new(rows, [Constraint::Length(22), Constraint::Length(14)]).block(block),
        area,
    );
}

fn render_supervisor(model: &Model, frame: &mut Frame, area: Rect) {
    let [state, log] = Layout::vertical([Constraint::Length(4), Constraint::Min(3)]).areas(area);
    let lines = if let Some(s) = model.status() {
        vec![
            Line::from(vec![
                Span::raw("safety state  "),
                Span::styled(
                    safety_name(s.safety_state),
                    bold(safety_color(s.safety_state)),
                ),
                Span::raw(format!(
                    "  controller {}  events {}",
                    model.controller().unwrap_or("-"),
                    s.events
                )),
            ]),
            Line::from(format!(
                "reason        {}",
                printable(field_text(&s.reason))
            )),
        ]
    } else {
        vec![
            Line::from(vec![
                Span::raw("safety state  "),
                Span::styled("unknown", bold(Color::Gray)),
            ]),
            Line::from(if model.status_seen() {
                "the supervisor's status stopped (none for over 1 s)"
            } else {
                "no supervisor status received: states come from heartbeats"
            }),
        ]
    };
    frame.render_widget(
        Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" Supervisor ")),
        state,
    );
    let height = log.height.saturating_sub(2) as usize;
    let events = model.events();
    let lines: Vec<Line> = events
        .iter()
        .skip(events.len().saturating_sub(height))
        .map(|e| {
            let ago = model.now_ns.saturating_sub(e.time_ns) as f64 / 1e9;
            let who = if e.from_supervisor {
                Span::styled("supervisor ", Style::default().fg(Color::Cyan))
            } else {
                Span::styled("dashboard  ", Style::default().fg(Color::DarkGray))
            };
            let color = match e.weight {
                Weight::Alarm => Color::Red,
                Weight::Notice => Color::Yellow,
                Weight::Plain => Color::White,
            };
            Line::from(vec![
                Span::raw(format!("{ago:>7.1} s ago  ")),
                who,
                Span::styled(e.text.clone(), Style::default().fg(color)),
            ])
        })
        .collect();
    frame.render_widget(
        Paragraph::new(lines).block(
            Block::default()
                .borders(Borders::ALL)
                .title(" Events (restarts, faults, transitions) "),
        ),
        log,
    );
}

/// A centred rectangle of `w` x `h` cells inside `area`.
fn centered(area: Rect, w: u16, h: u16) -> Rect {
    let w = w.min(area.width);
    let h = h.min(area.height);
    Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    }
}

fn render_help(frame: &mut Frame, area: Rect) {
    let keys = [
        ("? h F1", "this help (any key closes it)"),
        ("Tab, Right / BackTab, Left", "next / previous view"),
        ("1-5", "Processes, Control, Muscles, Bus, Supervisor"),
        ("s", "start the trajectory"),
        ("x", "stop the trajectory"),
        ("space, e", "safe stop"),
        ("r", "resume after a safe stop"),
        (
            "c then 1-5",
            "switch controller: cfc dsc ad-jf ad-mf ad-jfmf",
        ),
        ("q, Ctrl-C", "quit the dashboard (the system keeps running)"),
    ];
    let mut lines: Vec<Line> = keys
        .iter()
        .map(|(k, what)| {
            Line::from(vec![
                Span::styled(format!("{k:>28}  "), bold(Color::Yellow)),
                Span::raw(*what),
            ])
        })
        .collect();
    lines.push(Line::from(""));
    lines.push(Line::from(
        "Commands go to the supervisor; its answer shows at the bottom.",
    ));
    let rect = centered(area, 80, lines.len() as u16 + 2);
    frame.render_widget(Clear, rect);
    frame.render_widget(
        Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" Keys ")),
        rect,
    );
}

fn render_controller_choice(frame: &mut Frame, area: Rect) {
    let lines: Vec<Line> = shared_types::ControllerKind::ALL
        .iter()
        .enumerate()
        .map(|(i, c)| Line::from(format!(" {}  {c}", i + 1)))
        .collect();
    let rect = centered(area, 30, lines.len() as u16 + 2);
    frame.render_widget(Clear, rect);
    frame.render_widget(
        Paragraph::new(lines).block(
            Block::default()
                .borders(Borders::ALL)
                .title(" Switch controller "),
        ),
        rect,
    );
}

/// The margin below which the dashboard calls the muscles near their limit: the allowance
/// `anthrob validate` keeps for what the nominal model leaves out.
fn feasibility_allowance_nm() -> f64 {
    feasibility::Settings::default().allowance_nm
}
