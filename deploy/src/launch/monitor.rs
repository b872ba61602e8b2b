//! `arcrl monitor <run-dir>`: a live terminal dashboard of a run, or a replay of a finished one.
//!
//! Records come from the run's `metrics.jsonl` (each process flushes every line) and, while the
//! run is live, from the `arcrl/metrics` service, which also carries every process's heartbeat.
//! A record is applied once: per process, only records newer than the last applied one count, so
//! the file and the service can both feed the view. A process is *alive* while it was heard from
//! within [`SILENT_AFTER`], *silent* after that, and *restarted* when `arcrl up` recorded it.

use anyhow::{Context, Result};
use arcrl_shared::ipc::{Limits, MetricsHeader, MetricsSubscriber, Transport};
use arcrl_shared::metrics::{Record, Tail};
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style, Stylize};
use ratatui::symbols::Marker;
use ratatui::text::Line;
use ratatui::widgets::{Axis, Block, Cell, Chart, Dataset, GraphType, Paragraph, Row, Table};
use ratatui::Frame;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Arguments of `arcrl monitor`.
#[derive(Args, Debug, Clone)]
pub struct MonitorArgs {
    /// The run directory (as `arcrl up` made it: config.toml, metrics.jsonl).
    pub run_dir: PathBuf,
    /// Print one frame as text and exit (for scripts, logs and tests) instead of the live view.
    #[arg(long)]
    pub snapshot: bool,
    /// Replay a finished run at this many times its real speed (0: show its final state).
    #[arg(long, default_value_t = 0.0)]
    pub replay_speed: f64,
    /// Frame width for --snapshot.
    #[arg(long, default_value_t = 140)]
    pub width: u16,
    /// Frame height for --snapshot.
    #[arg(long, default_value_t = 42)]
    pub height: u16,
}

/// A process not heard from for this long is shown as silent.
pub const SILENT_AFTER: f64 = 5.0;

/// One learner iteration.
#[derive(Debug, Clone, Default)]
struct IterationRow {
    iteration: u64,
    return_mean: f64,
    success: Option<f64>,
    eval_success: Option<f64>,
    /// Deterministic evaluation on start/goal pairs a wall separates.
    eval_blocked: Option<f64>,
    kl: f64,
    entropy: f64,
    accepted: bool,
    backtracks: u64,
    lag: (u64, f64, u64),
    steps_per_sec: f64,
}

/// What is known of one process.
#[derive(Debug, Clone, Default)]
struct ProcessRow {
    pid: Option<u64>,
    incarnation: u64,
    restarts: u64,
    last_heard: f64,
    policy_version: Option<u64>,
    steps_per_sec: Option<f64>,
    batches: u64,
    /// What it reported waiting for, until its next other record.
    waiting: Option<String>,
}

/// The newest φ refit.
#[derive(Debug, Clone, Default)]
struct PhiRow {
    version: u64,
    method: String,
    val_loss: Option<f64>,
    /// Held-out R² of φ's distances against their targets (scale-free val_loss).
    val_fit: Option<f64>,
    /// Held-out Spearman correlation of φ's distances with D_act.
    val_rank_corr: Option<f64>,
    train_loss: Option<f64>,
    /// Adam steps of the refit.
    steps: Option<u64>,
    /// Held-out ‖ψ(φ(s)) − s‖ of the decoder fitted after the refit.
    psi_val_error: Option<f64>,
    refit_s: f64,
    policy_version: u64,
    served: u64,
    refused: u64,
}

/// Everything the dashboard shows, built from records.
#[derive(Debug, Default)]
struct RunView {
    env: String,
    total_iterations: u64,
    iterations: Vec<IterationRow>,
    processes: BTreeMap<String, ProcessRow>,
    phi: Option<PhiRow>,
    exit: Option<String>,
    first_time: Option<f64>,
    last_applied: BTreeMap<String, f64>,
    resumes: u64,
}

impl RunView {
    fn process(&mut self, name: &str) -> &mut ProcessRow {
        self.processes.entry(name.to_string()).or_default()
    }

    /// Applies a record unless it is not newer than the last one applied for its process.
    fn apply(&mut self, r: &Record) {
        let (process, time) = (r.process.as_str(), r.time);
        if self.last_applied.get(process).is_some_and(|&t| time <= t) {
            return;
        }
        self.last_applied.insert(process.to_string(), time);
        self.first_time.get_or_insert(time);
        self.heard(process, time);
        self.process(process).waiting = (r.kind == "waiting").then(|| wait_text(r));
        match (process, r.kind.as_str()) {
            ("learner", "iteration") => {
                let elapsed = r.f64("elapsed_s").unwrap_or(f64::NAN);
                self.iterations.push(IterationRow {
                    iteration: r.step,
                    return_mean: r.f64("return_mean").unwrap_or(f64::NAN),
                    success: r.f64("success_rate"),
                    eval_success: r.f64("eval_success_rate"),
                    eval_blocked: r.f64("eval_blocked_success_rate"),
                    kl: r.f64("kl").unwrap_or(f64::NAN),
                    entropy: r.f64("entropy").unwrap_or(f64::NAN),
                    accepted: r.get("accepted").as_bool().unwrap_or(false),
                    backtracks: r.u64("backtracks").unwrap_or(0),
                    lag: (
                        r.u64("lag_min").unwrap_or(0),
                        r.f64("lag_mean").unwrap_or(0.0),
                        r.u64("lag_max").unwrap_or(0),
                    ),
                    steps_per_sec: r.f64("env_steps").unwrap_or(0.0) / elapsed.max(1e-9),
                });
            }
            ("learner", "resume") => self.resumes += 1,
            ("repserver", "refit") => {
                self.phi = Some(PhiRow {
                    version: r.u64("version").unwrap_or(0),
                    method: r.str("method").unwrap_or("").to_string(),
                    val_loss: r.f64("val_loss"),
                    val_fit: r.f64("val_fit"),
                    val_rank_corr: r.f64("val_rank_corr"),
                    train_loss: r.f64("train_loss"),
                    steps: r.u64("steps"),
                    psi_val_error: r.f64("psi_val_error"),
                    refit_s: r.f64("refit_s").unwrap_or(f64::NAN),
                    policy_version: r.u64("policy_version").unwrap_or(0),
                    served: r.u64("served").unwrap_or(0),
                    refused: r.u64("refused").unwrap_or(0),
                });
            }
            ("up", "spawn") => {
                let name = r.str("name").unwrap_or("?").to_string();
                let p = self.process(&name);
                p.pid = r.u64("pid");
                p.incarnation = r.u64("incarnation").unwrap_or(0);
            }
            ("up", "restart") => {
                let name = r.str("name").unwrap_or("?").to_string();
                self.process(&name).restarts += 1;
            }
            ("up", "exit") => self.exit = Some(r.str("outcome").unwrap_or("stopped").to_string()),
            (actor, "batch") => {
                let p = self.process(actor);
                p.policy_version = r.u64("policy_version");
                p.steps_per_sec = r.f64("steps_per_sec");
                p.batches += 1;
            }
            _ => {}
        }
    }

    fn heard(&mut self, process: &str, time: f64) {
        let p = self.process(process);
        p.last_heard = p.last_heard.max(time);
    }

    fn state_of(&self, p: &ProcessRow, now: f64) -> (String, Color) {
        if self.exit.is_some() {
            return ("done".into(), Color::Gray);
        }
        let quiet = now - p.last_heard;
        match (quiet < SILENT_AFTER, p.restarts) {
            (true, _) if p.waiting.is_some() => ("waiting".into(), Color::Yellow),
            (true, 0) => ("alive".into(), Color::Green),
            (true, n) => (format!("alive, restarted {n}×"), Color::Yellow),
            (false, _) => (format!("silent {quiet:.0} s"), Color::Red),
        }
    }
}

/// What a `waiting` record says a process waits for, in words.
pub fn wait_text(r: &Record) -> String {
    let what = match r.str("on") {
        Some("batches") => format!(
            "batches of policy version ≥ {} ({} of {} trajectories)",
            r.u64("min_version").unwrap_or(0),
            r.u64("have").unwrap_or(0),
            r.u64("want").unwrap_or(0)
        ),
        Some("weights") => match r.u64("have_version") {
            Some(v) => format!("weights newer than version {v}"),
            None => "its first weights".into(),
        },
        Some("phi") => "φ from the representation server".into(),
        Some(other) => other.to_string(),
        None => "something".into(),
    };
    format!("waits for {what} ({:.0} s)", r.f64("waited_s").unwrap_or(0.0))
}

fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// The live connection: the run's metrics service.
struct LiveFeed {
    subscriber: MetricsSubscriber,
    _transport: Transport,
}

impl LiveFeed {
    fn drain(&self, view: &mut RunView) {
        while let Ok(Some(s)) = self.subscriber.receive() {
            let h = *s.user_header();
            let text = String::from_utf8_lossy(s.payload());
            match h.kind {
                MetricsHeader::HEARTBEAT => view.heard(&text, h.time),
                MetricsHeader::RECORD => {
                    if let Some(r) = Record::parse(&text) {
                        view.apply(&r);
                    }
                }
                _ => {}
            }
        }
    }
}

/// Runs the dashboard until `q`/Esc (or prints one frame with `--snapshot`).
pub fn run(args: MonitorArgs) -> Result<()> {
    let dir = &args.run_dir;
    let config_text = std::fs::read_to_string(RunDir::new(dir).config())
        .with_context(|| format!("{}: no config.toml; is it a run directory?", dir.display()))?;
    let config: toml::Value = toml::from_str(&config_text).context("reading config.toml")?;
    let prefix = config["pipeline"]["prefix"].as_str().unwrap_or("").to_string();
    let actors = config["pipeline"]["actors"].as_integer().unwrap_or(1).max(1) as usize;
    let mut view = RunView {
        env: config["env"].as_str().unwrap_or("?").to_string(),
        total_iterations: config["iterations"].as_integer().unwrap_or(0) as u64,
        ..RunView::default()
    };
    let metrics_path = RunDir::new(dir).metrics();
    let mut tail = Tail::default();
    let mut pending: Vec<Record> = tail.read(&metrics_path);
    let finished = pending.iter().any(|r| r.is("up", "exit"));
    // Live only while the run's processes exist: attaching to a finished run's prefix would
    // create iceoryx2 files for nothing.
    let live = !finished && !prefix.is_empty() && !crate::launch::shm::leftover_files(&prefix).is_empty();
    let feed = if live {
        let t = Transport::new(&prefix, "monitor", Limits { actors })?;
        Some(LiveFeed { subscriber: t.metrics_subscriber()?, _transport: t })
    } else {
        None
    };
    let replay = feed.is_none() && args.replay_speed > 0.0;
    let replay_start = Instant::now();
    let replay_t0 = pending.first().map_or(0.0, |r| r.time);
    let mut feed_records = |view: &mut RunView, pending: &mut Vec<Record>| {
        if replay {
            let until = replay_t0 + replay_start.elapsed().as_secs_f64() * args.replay_speed;
            let n = pending.iter().take_while(|r| r.time <= until).count();
            pending.drain(..n).for_each(|r| view.apply(&r));
        } else {
            pending.drain(..).for_each(|r| view.apply(&r));
            pending.extend(tail.read(&metrics_path));
            pending.drain(..).for_each(|r| view.apply(&r));
        }
        if let Some(f) = &feed {
            f.drain(view);
        }
    };
    let clock = |pending: &[Record]| {
        if replay {
            (replay_t0 + replay_start.elapsed().as_secs_f64() * args.replay_speed)
                .min(pending.last().map_or(f64::INFINITY, |r| r.time))
        } else {
            now()
        }
    };

    if args.snapshot {
        feed_records(&mut view, &mut pending);
        if feed.is_some() {
            // Hear every process's heartbeat once before drawing.
            let until = Instant::now() + arcrl_shared::metrics::HEARTBEAT_PERIOD + Duration::from_millis(500);
            while Instant::now() < until {
                std::thread::sleep(Duration::from_millis(50));
                feed_records(&mut view, &mut pending);
            }
        }
        let backend = ratatui::backend::TestBackend::new(args.width, args.height);
        let mut terminal = ratatui::Terminal::new(backend)?;
        let t = clock(&pending);
        terminal.draw(|frame| draw(frame, &view, dir, feed.is_some(), t))?;
        let buffer = terminal.backend().buffer();
        for y in 0..buffer.area.height {
            let line: String = (0..buffer.area.width).map(|x| buffer[(x, y)].symbol()).collect();
            println!("{}", line.trim_end());
        }
        return Ok(());
    }

    let mut terminal = ratatui::init();
    let result = (|| -> Result<()> {
        loop {
            feed_records(&mut view, &mut pending);
            let t = clock(&pending);
            terminal.draw(|frame| draw(frame, &view, dir, feed.is_some(), t))?;
            if event::poll(Duration::from_millis(250))? {
                if let Event::Key(k) = event::read()? {
                    if k.kind == KeyEventKind::Press && matches!(k.code, KeyCode::Char('q') | KeyCode::Esc) {
                        return Ok(());
                    }
                }
            }
        }
    })();
    ratatui::restore();
    result
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.filter(|x| x.is_finite()).map_or("–".into(), |x| format!("{x:.digits$}"))
}

fn draw(frame: &mut Frame, view: &RunView, dir: &Path, live: bool, now: f64) {
    let [head, charts, tables, foot] = Layout::vertical([
        Constraint::Length(3),
        Constraint::Min(10),
        Constraint::Length(14),
        Constraint::Length(5),
    ])
    .areas(frame.area());
    let last = view.iterations.last();
    let state = match (&view.exit, live) {
        (Some(how), _) => format!("finished ({how})"),
        (None, true) => "LIVE".into(),
        (None, false) => "not running".into(),
    };
    let elapsed = view.first_time.map_or(0.0, |t0| now - t0);
    let header = format!(
        "{}  |  {}  |  iteration {}/{}  |  {:.0} steps/s  |  {:.0} s  |  {}{}",
        dir.display(),
        view.env,
        last.map_or(0, |r| r.iteration),
        view.total_iterations,
        last.map_or(0.0, |r| r.steps_per_sec),
        elapsed.max(0.0),
        state,
        if view.resumes > 0 { format!("  |  resumed {}×", view.resumes) } else { String::new() }
    );
    frame.render_widget(
        Paragraph::new(header).block(Block::bordered().title(" arcrl monitor (q to quit) ")),
        head,
    );

    let [left, right] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(charts);
    let series = |pick: &dyn Fn(&IterationRow) -> Option<f64>| -> Vec<(f64, f64)> {
        view.iterations
            .iter()
            .filter_map(|r| pick(r).filter(|v| v.is_finite()).map(|v| (r.iteration as f64, v)))
            .collect()
    };
    let success = series(&|r| r.success);
    let eval = series(&|r| r.eval_success);
    let blocked = series(&|r| r.eval_blocked);
    let x_max = last.map_or(1.0, |r| r.iteration as f64).max(1.0);
    draw_chart(
        frame,
        left,
        " success rate (train · eval · eval behind a wall) ",
        &[
            ("train", &success, Color::Cyan),
            ("eval", &eval, Color::Yellow),
            ("blocked", &blocked, Color::Magenta),
        ],
        x_max,
    );
    let ret = series(&|r| Some(r.return_mean));
    draw_chart(frame, right, " return per trajectory ", &[("return", &ret, Color::Green)], x_max);

    let [iters, procs] =
        Layout::horizontal([Constraint::Percentage(55), Constraint::Percentage(45)]).areas(tables);
    let rows: Vec<Row> = view
        .iterations
        .iter()
        .rev()
        .take(iters.height.saturating_sub(3) as usize)
        .map(|r| {
            Row::new(vec![
                Cell::from(r.iteration.to_string()),
                Cell::from(format!("{:.3}", r.return_mean)),
                Cell::from(opt(r.success, 2)),
                Cell::from(opt(r.eval_success, 2)),
                Cell::from(opt(r.eval_blocked, 2)),
                Cell::from(format!("{:.4}", r.kl)),
                Cell::from(format!("{:.2}", r.entropy)),
                Cell::from(if r.accepted {
                    format!("ok/{}", r.backtracks)
                } else {
                    format!("rejected/{}", r.backtracks)
                }),
                Cell::from(format!("{}/{:.1}/{}", r.lag.0, r.lag.1, r.lag.2)),
            ])
        })
        .collect();
    frame.render_widget(
        Table::new(
            rows,
            [
                Constraint::Length(5),
                Constraint::Length(8),
                Constraint::Length(7),
                Constraint::Length(5),
                Constraint::Length(7),
                Constraint::Length(7),
                Constraint::Length(7),
                Constraint::Length(11),
                Constraint::Length(9),
            ],
        )
        .header(
            Row::new(["iter", "return", "success", "eval", "blocked", "KL", "entropy", "line search", "lag"])
                .bold(),
        )
        .block(Block::bordered().title(" iterations (newest first) ")),
        iters,
    );
    // Wide enough for a remote host's `<host>/actor-N` names.
    let name_width =
        view.processes.keys().map(|n| n.chars().count()).max().unwrap_or(0).clamp(10, 28) as u16 + 1;
    let prows: Vec<Row> = view
        .processes
        .iter()
        .filter(|(name, _)| name.as_str() != "monitor")
        .map(|(name, p)| {
            let (state, color) = view.state_of(p, now);
            Row::new(vec![
                Cell::from(name.clone()),
                Cell::from(state).style(Style::new().fg(color)),
                Cell::from(p.pid.map_or("–".into(), |v| v.to_string())),
                Cell::from(p.incarnation.to_string()),
                Cell::from(p.policy_version.map_or("–".into(), |v| format!("v{v}"))),
                Cell::from(opt(p.steps_per_sec, 0)),
            ])
        })
        .collect();
    frame.render_widget(
        Table::new(
            prows,
            [
                Constraint::Length(name_width),
                Constraint::Length(20),
                Constraint::Length(8),
                Constraint::Length(5),
                Constraint::Length(8),
                Constraint::Length(9),
            ],
        )
        .header(Row::new(["process", "state", "pid", "life", "policy", "steps/s"]).bold())
        .block(Block::bordered().title(" processes ")),
        procs,
    );

    let lag = if view.iterations.is_empty() {
        "policy lag –".to_string()
    } else {
        let recent = &view.iterations[view.iterations.len().saturating_sub(20)..];
        let min = recent.iter().map(|r| r.lag.0).min().unwrap_or(0);
        let max = recent.iter().map(|r| r.lag.2).max().unwrap_or(0);
        let mean = recent.iter().map(|r| r.lag.1).sum::<f64>() / recent.len() as f64;
        format!("policy lag over the last {} iterations: min {min}, mean {mean:.2}, max {max}", recent.len())
    };
    let phi = match &view.phi {
        None => "φ: no refit yet".to_string(),
        Some(p) => format!(
            "φ ({}) v{} from policy v{}: val loss {} (fit {}, rank ρ {}), train loss {}, {} steps in {:.1} s, \
             served {}, refused {}",
            p.method,
            p.version,
            p.policy_version,
            opt(p.val_loss, 4),
            opt(p.val_fit, 3),
            opt(p.val_rank_corr, 3),
            opt(p.train_loss, 4),
            p.steps.map_or("–".into(), |s| s.to_string()),
            p.refit_s,
            p.served,
            p.refused
        ),
    };
    let psi = match &view.phi {
        Some(p) if p.psi_val_error.is_some() => {
            format!("ψ of φ v{}: held-out ‖ψ(φ(s)) − s‖ {}", p.version, opt(p.psi_val_error, 4))
        }
        _ => "ψ: none fitted yet".to_string(),
    };
    // Who waits on what comes first: it is what a stalled run is about.
    let waits: Vec<String> = view
        .processes
        .iter()
        .filter(|_| view.exit.is_none())
        .filter_map(|(name, p)| p.waiting.as_ref().map(|w| format!("{name} {w}")))
        .collect();
    let lag = if waits.is_empty() { lag } else { format!("{} | {lag}", waits.join("; ")) };
    frame.render_widget(
        Paragraph::new(vec![Line::from(lag), Line::from(phi), Line::from(psi)])
            .block(Block::bordered().title(" lag, φ and ψ ")),
        foot,
    );
}

/// A named, coloured line of (iteration, value) points.
type Series<'a> = (&'a str, &'a [(f64, f64)], Color);

fn draw_chart(frame: &mut Frame, area: Rect, title: &str, series: &[Series], x_max: f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, s, _) in series {
        for &(_, y) in s.iter() {
            lo = lo.min(y);
            hi = hi.max(y);
        }
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        hi = lo + 1.0;
    }
    let datasets: Vec<Dataset> = series
        .iter()
        .map(|(name, s, color)| {
            Dataset::default()
                .name(*name)
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::new().fg(*color))
                .data(s)
        })
        .collect();
    let chart = Chart::new(datasets)
        .block(Block::bordered().title(title.to_string()))
        .x_axis(Axis::default().bounds([0.0, x_max]).labels(["0".to_string(), format!("{x_max:.0}")]))
        .y_axis(Axis::default().bounds([lo, hi]).labels([format!("{lo:.2}"), format!("{hi:.2}")]));
    frame.render_widget(chart, area);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(line: &str) -> Record {
        Record::parse(line).expect("a record")
    }

    /// The view of `records` drawn as text, as `--snapshot` prints it.
    fn frame(records: &[&str]) -> String {
        let mut view = RunView { env: "nav2d-wall".into(), total_iterations: 10, ..RunView::default() };
        records.iter().for_each(|l| view.apply(&record(l)));
        let mut terminal = ratatui::Terminal::new(ratatui::backend::TestBackend::new(140, 42)).unwrap();
        terminal.draw(|f| draw(f, &view, Path::new("runs/t"), false, 1000.0)).unwrap();
        let buffer = terminal.backend().buffer();
        (0..buffer.area.height)
            .map(|y| (0..buffer.area.width).map(|x| buffer[(x, y)].symbol()).collect::<String>() + "\n")
            .collect()
    }

    const ITERATION: &str = r#"{"process":"learner","kind":"iteration","step":3,"time":10.0,"return_mean":-1.5,
        "success_rate":0.4,"eval_success_rate":0.625,"eval_blocked_success_rate":0.125,"kl":0.01,
        "entropy":2.8,"accepted":true,"backtracks":0,"lag_min":0,"lag_mean":0.5,"lag_max":1,
        "env_steps":1000,"elapsed_s":2.0}"#;

    #[test]
    fn iterations_show_eval_success_behind_a_wall_next_to_eval() {
        let f = frame(&[&ITERATION.replace('\n', "")]);
        let header = f.lines().find(|l| l.contains("iter") && l.contains("blocked")).expect(&f);
        assert!(header.find("eval").unwrap() < header.find("blocked").unwrap(), "{header}");
        let row = f.lines().find(|l| l.contains("0.62") && l.contains("0.12")).expect(&f);
        assert!(row.find("0.62").unwrap() < row.find("0.12").unwrap(), "{row}");
        // An older learner without the field: a dash, not a number.
        let old = ITERATION.replace('\n', "").replace(r#""eval_blocked_success_rate":0.125,"#, "");
        let f = frame(&[&old]);
        assert!(f.lines().any(|l| l.contains("0.62") && l.contains('–')), "{f}");
    }

    #[test]
    fn the_phi_line_shows_the_fit_next_to_the_validation_loss() {
        let refit = r#"{"process":"repserver","kind":"refit","step":2,"time":11.0,"version":2,"method":"arc",
            "train_loss":0.01,"val_loss":0.0123,"val_fit":0.934,"val_rank_corr":0.951,"steps":1500,
            "refit_s":1.3,"policy_version":20,"served":7,"refused":0,"psi_val_error":0.0421}"#
            .replace('\n', "");
        let f = frame(&[&refit]);
        let line = f.lines().find(|l| l.contains("φ (arc) v2")).expect(&f);
        assert!(line.contains("val loss 0.0123 (fit 0.934, rank ρ 0.951)"), "{line}");
        assert!(line.contains("1500 steps in 1.3 s") && line.contains("served 7, refused 0"), "{line}");
        assert!(f.contains("ψ of φ v2: held-out ‖ψ(φ(s)) − s‖ 0.0421"), "{f}");
        // No held-out data yet: the record carries nulls (NaN is not JSON).
        let f = frame(&[&refit.replace("0.934", "null").replace("0.951", "null")]);
        assert!(f.contains("(fit –, rank ρ –)"), "{f}");
    }
}
