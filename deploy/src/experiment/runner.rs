//! `arcrl experiment run`: every run of a grid (or of one shard of it) as its own `arcrl up`
//! child process, a bounded number at a time, skipping complete runs and resuming interrupted
//! ones, so that the same command run again after a kill picks the grid up where it stopped.

use super::run_state::{run_state, RunSettings, RunState};
use super::spec::{ExperimentFile, GridRun, Shard};
use anyhow::{bail, Context, Result};
use arcrl_shared::config;
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use std::collections::VecDeque;
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::{Duration, Instant};

/// Arguments of `arcrl experiment run`.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// The experiment file (TOML; `arcrl experiment --help` describes it).
    pub file: PathBuf,
    /// Output directory: one run directory per run, a copy of the file as `experiment.toml`, and
    /// later `report/` [default: runs/experiments/<name>].
    #[allow(rustdoc::invalid_html_tags)] // `<name>` is --help text, not HTML
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Runs at the same time; each is a whole `arcrl up` (learner, actors, representation server),
    /// so mind the cores.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Only shard i of n (1-based): the runs whose grid index % n == i − 1, grid order being
    /// methods in file order, then sweep values, then seeds. n commands with shards 1/n … n/n
    /// (on one host or several sharing the output directory) run every run exactly once.
    #[arg(long, value_name = "i/n")]
    pub shard: Option<Shard>,
    /// Only the runs of these methods (names from the file, comma-separated), e.g. to add a
    /// method to a grid whose other runs are done or were run elsewhere.
    #[arg(long, value_delimiter = ',', value_name = "NAME,...")]
    pub methods: Vec<String>,
    /// Print each run's command line and whether it would be started, resumed or skipped; start
    /// nothing and write nothing.
    #[arg(long)]
    pub dry_run: bool,
}

/// The output directory of `file` unless `--out` says otherwise.
pub fn default_out(file: &ExperimentFile) -> PathBuf {
    PathBuf::from("runs/experiments").join(&file.name)
}

/// The log of a run's `arcrl up` (its standard output and error), inside the run's `logs/`
/// beside the logs of the processes it starts.
pub fn up_log(run_dir: &Path) -> PathBuf {
    RunDir::new(run_dir).log("up")
}

/// One selected run and what is to be done with it.
struct Planned {
    /// 1-based position among the selected runs (progress lines count these).
    position: usize,
    run: GridRun,
    dir: PathBuf,
    state: RunState,
    /// Arguments of the `arcrl` child (empty for a complete run).
    args: Vec<String>,
    /// What the experiment file gives the run now, recorded in its directory when it starts.
    settings: RunSettings,
    /// Something the user should know about this run.
    note: Option<String>,
}

/// The `arcrl up` arguments that bring `run` from `state` to completion.
fn up_args(preset: &str, dir: &Path, run: &GridRun, state: &RunState) -> Vec<String> {
    let dir = dir.display().to_string();
    match state {
        RunState::Complete { .. } => vec![],
        // The run's own config.toml already holds every override.
        RunState::Resumable { .. } => vec!["up".into(), "--resume".into(), dir, "--quiet".into()],
        RunState::New | RunState::Partial => {
            let mut a = vec!["up".into(), preset.to_string(), "--quiet".into(), "--run-dir".into(), dir];
            for o in &run.overrides {
                a.extend(["--set".to_string(), o.clone()]);
            }
            a
        }
    }
}

/// `arg` as a POSIX shell word, so a printed command line can be pasted.
fn shell_word(arg: &str) -> String {
    let plain =
        !arg.is_empty() && arg.bytes().all(|b| b.is_ascii_alphanumeric() || b"_-./=:,+@%".contains(&b));
    if plain {
        arg.to_string()
    } else {
        format!("'{}'", arg.replace('\'', "'\\''"))
    }
}

/// Validates every run's config up front (a bad key fails the grid before anything starts) and
/// plans the selected runs.
fn plan(
    file: &ExperimentFile,
    file_path: &Path,
    out: &Path,
    shard: Option<Shard>,
    methods: &[String],
    jobs: usize,
) -> Result<Vec<Planned>> {
    if let Some(unknown) = methods.iter().find(|m| !file.methods.iter().any(|f| &f.name == *m)) {
        let known: Vec<&str> = file.methods.iter().map(|m| m.name.as_str()).collect();
        bail!(
            "--methods {unknown}: {} has no such method (it has {})",
            file_path.display(),
            known.join(", ")
        );
    }
    let preset = file.preset_for(file_path);
    let grid = file.grid();
    let mut resolved = Vec::with_capacity(grid.len());
    for r in &grid {
        let cfg = config::load(&preset, &r.overrides).with_context(|| {
            format!(
                "run `{}` of {}: `arcrl up {preset}` would refuse its config",
                r.name,
                file_path.display()
            )
        })?;
        resolved.push(cfg);
    }
    if jobs > 1 {
        if let Some((r, c)) = grid.iter().zip(&resolved).find(|(_, c)| !c.pipeline.prefix.is_empty()) {
            bail!(
                "run `{}` sets `pipeline.prefix = {:?}`: concurrent runs would share one iceoryx2 prefix and \
                 see each other's services; leave it empty (each `arcrl up` then makes a unique one) \
                 or use --jobs 1",
                r.name,
                c.pipeline.prefix
            );
        }
    }
    let mut planned = Vec::new();
    let mut changed = Vec::new();
    for (r, cfg) in grid.into_iter().zip(resolved) {
        if shard.is_some_and(|s| !s.contains(r.index)) || !(methods.is_empty() || methods.contains(&r.method))
        {
            continue;
        }
        let dir = out.join(&r.name);
        let state = run_state(&dir).with_context(|| format!("run `{}`", r.name))?;
        let note = match &state {
            RunState::Complete { iterations } if *iterations != cfg.iterations as u64 => Some(format!(
                "its config.toml has {iterations} iterations, the experiment file now {}; remove {} to run it again",
                cfg.iterations,
                dir.display()
            )),
            _ => None,
        };
        let settings = RunSettings { preset: file.preset.clone(), overrides: r.overrides.clone() };
        if matches!(state, RunState::Complete { .. } | RunState::Resumable { .. }) {
            if let Some(then) = RunSettings::read(&dir).with_context(|| format!("run `{}`", r.name))? {
                let differences = then.differences(&settings);
                if !differences.is_empty() {
                    changed.push(format!("{}: {}", dir.display(), differences.join("; ")));
                }
            }
        }
        let args = up_args(&preset, &dir, &r, &state);
        planned.push(Planned { position: planned.len() + 1, run: r, dir, state, args, note, settings });
    }
    if !changed.is_empty() {
        bail!(
            "{} run(s) were started with other settings than {} gives them now, and the grid would \
             count them as its own:\n  {}\nremove or rename those directories to run them under the file's \
             settings, or give the file back the settings they were made with",
            changed.len(),
            file_path.display(),
            changed.join("\n  ")
        );
    }
    Ok(planned)
}

/// The signal that asked the grid to stop (0 = none yet).
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_stop_signal(sig: libc::c_int) {
    STOP_SIGNAL.store(sig, Ordering::SeqCst);
}

/// Catches SIGINT and SIGTERM, so that the runner can stop its children cleanly before it exits.
fn catch_stop_signals() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            libc::signal(sig, on_stop_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
        }
    }
}

/// A run whose `arcrl up` is running.
struct Active {
    planned: usize,
    child: Child,
    started: Instant,
}

/// Prepares a run's directory and starts its `arcrl up`, output to [`up_log`].
fn spawn(exe: &Path, p: &Planned) -> Result<Child> {
    if p.state == RunState::Partial {
        // No checkpoint: nothing worth keeping, and `arcrl up` wants a clean start.
        std::fs::remove_dir_all(&p.dir).with_context(|| format!("clearing {}", p.dir.display()))?;
    }
    std::fs::create_dir_all(RunDir::new(&p.dir).logs())?;
    if matches!(p.state, RunState::New | RunState::Partial) {
        p.settings.write(&p.dir)?;
    }
    let log = up_log(&p.dir);
    let out = std::fs::File::options()
        .create(true)
        .append(true)
        .open(&log)
        .with_context(|| format!("opening {}", log.display()))?;
    let mut command = Command::new(exe);
    command.args(&p.args).stdin(Stdio::null()).stdout(out.try_clone()?).stderr(out);
    // A runner that dies (SIGKILL included) takes its runs with it instead of leaving them orphaned.
    // SAFETY: prctl(2) is async-signal-safe and touches only the child being started.
    unsafe {
        command.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    command.spawn().with_context(|| format!("starting {}", exe.display()))
}

/// The last non-empty line of a log, for a failure message.
fn last_log_line(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines().rev().find(|l| !l.trim().is_empty()).map(|l| l.trim().to_string())
}

/// How a finished `arcrl up` left its run: `Ok` with a remark, or `Err` with the reason.
fn outcome(p: &Planned, status: ExitStatus) -> std::result::Result<(), String> {
    let state = run_state(&p.dir).map_err(|e| format!("{e:#}"))?;
    let log = up_log(&p.dir);
    let tail = || last_log_line(&log).map(|l| format!("; last log line: {l}")).unwrap_or_default();
    match (status.success(), &state) {
        (true, RunState::Complete { .. }) => Ok(()),
        (true, s) => Err(format!(
            "exited cleanly but is not complete ({}); see {}{}",
            s.describe(),
            log.display(),
            tail()
        )),
        (false, _) => Err(format!("{status}; see {}{}", log.display(), tail())),
    }
}

/// A line on stdout; a closed stdout (`| head`, a dead `tee`) does not stop the grid.
fn say(line: String) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}").and_then(|_| out.flush());
}

/// SIGTERM to every running child (each `arcrl up` stops its processes cleanly), then waits;
/// SIGKILL for any still there after `grace`.
fn stop_children(active: &mut [Active], grace: Duration) {
    for a in active.iter() {
        // SAFETY: kill(2) on our own child's pid; a stale pid only yields ESRCH.
        unsafe {
            libc::kill(a.child.id() as i32, libc::SIGTERM);
        }
    }
    let deadline = Instant::now() + grace;
    for a in active.iter_mut() {
        while matches!(a.child.try_wait(), Ok(None)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        if matches!(a.child.try_wait(), Ok(None)) {
            let _ = a.child.kill();
            let _ = a.child.wait();
        }
    }
}

/// How long stopped runs get to exit cleanly (an `arcrl up` gives its own processes 10 s).
const STOP_GRACE: Duration = Duration::from_secs(60);

/// Prints what a run would do: the command line that would bring it to completion, or why not.
fn print_dry_run(exe: &Path, planned: &[Planned]) {
    let n = planned.len();
    for p in planned {
        say(format!("[{}/{n}] {}: {}", p.position, p.run.name, p.state.describe()));
        if !p.args.is_empty() {
            let exe = exe.display().to_string();
            let words: Vec<String> = std::iter::once(&exe).chain(&p.args).map(|a| shell_word(a)).collect();
            say(format!("    {}", words.join(" ")));
        }
        if let Some(note) = &p.note {
            say(format!("    note: {note}"));
        }
    }
}

/// What became of the runs that needed a process.
#[derive(Default)]
struct Tally {
    done: usize,
    failed: Vec<String>,
}

/// Collects every child that exited, with a line for each.
fn reap(active: &mut Vec<Active>, planned: &[Planned], tally: &mut Tally) -> Result<()> {
    let n = planned.len();
    let mut k = 0;
    while k < active.len() {
        let Some(status) = active[k].child.try_wait().context("waiting for a run's arcrl up")? else {
            k += 1;
            continue;
        };
        let a = active.swap_remove(k);
        let p = &planned[a.planned];
        let secs = a.started.elapsed().as_secs_f64();
        match outcome(p, status) {
            Ok(()) => {
                tally.done += 1;
                say(format!("[{}/{n}] {} done in {secs:.0} s (ok)", p.position, p.run.name));
            }
            Err(why) => {
                tally.failed.push(p.run.name.clone());
                say(format!("[{}/{n}] {} failed in {secs:.0} s ({why})", p.position, p.run.name));
            }
        }
    }
    Ok(())
}

/// Runs every planned run that needs it, at most `jobs` at a time, until all have ended or a
/// stop signal arrives (then the running ones are stopped and the grid ends with an error).
fn run_planned(exe: &Path, planned: &[Planned], jobs: usize) -> Result<Tally> {
    let n = planned.len();
    let mut todo: VecDeque<usize> = VecDeque::new();
    for (i, p) in planned.iter().enumerate() {
        match p.state {
            RunState::Complete { iterations } => {
                say(format!(
                    "[{}/{n}] {} skipped (complete, {iterations} iterations)",
                    p.position, p.run.name
                ));
                if let Some(note) = &p.note {
                    say(format!("    note: {note}"));
                }
            }
            _ => todo.push_back(i),
        }
    }
    let mut active: Vec<Active> = Vec::new();
    let mut tally = Tally::default();
    loop {
        let sig = STOP_SIGNAL.load(Ordering::SeqCst);
        if sig != 0 {
            say(format!(
                "arcrl experiment: signal {sig}: stopping {} running run(s); run the same command again to resume",
                active.len()
            ));
            stop_children(&mut active, STOP_GRACE);
            for a in &active {
                let (p, secs) = (&planned[a.planned], a.started.elapsed().as_secs_f64());
                say(format!("[{}/{n}] {} interrupted after {secs:.0} s", p.position, p.run.name));
            }
            bail!(
                "interrupted by signal {sig}: {} run(s) done, {} failed, {} not finished",
                tally.done,
                tally.failed.len(),
                active.len() + todo.len()
            );
        }
        while active.len() < jobs {
            let Some(i) = todo.pop_front() else { break };
            let p = &planned[i];
            match spawn(exe, p) {
                Ok(child) => {
                    let how = match &p.state {
                        RunState::New => String::new(),
                        RunState::Partial => {
                            " again (no checkpoint; its partial contents were removed)".into()
                        }
                        s => format!(" ({})", s.describe()),
                    };
                    say(format!("[{}/{n}] {} started{how}", p.position, p.run.name));
                    active.push(Active { planned: i, child, started: Instant::now() });
                }
                Err(e) => {
                    say(format!("[{}/{n}] {} failed to start: {e:#}", p.position, p.run.name));
                    tally.failed.push(p.run.name.clone());
                }
            }
        }
        if active.is_empty() && todo.is_empty() {
            return Ok(tally);
        }
        reap(&mut active, planned, &mut tally)?;
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Runs `arcrl experiment run`.
pub fn run(args: RunArgs) -> Result<()> {
    if args.jobs == 0 {
        bail!("--jobs 0: at least one run must be able to run");
    }
    let (file, text) = ExperimentFile::load(&args.file)?;
    let out = args.out.clone().unwrap_or_else(|| default_out(&file));
    let planned = plan(&file, &args.file, &out, args.shard, &args.methods, args.jobs)?;
    let shard = args.shard.map(|s| format!(", shard {}/{}", s.index, s.count)).unwrap_or_default();
    let count = |f: fn(&RunState) -> bool| planned.iter().filter(|p| f(&p.state)).count();
    let fresh = count(|s| matches!(s, RunState::New | RunState::Partial));
    let resume = count(|s| matches!(s, RunState::Resumable { .. }));
    let skip = count(|s| !s.needs_run());
    let exe = std::env::current_exe().context("locating the arcrl executable")?;
    say(format!(
        "arcrl experiment: {}{shard}: {} of {} runs ({fresh} to start, {resume} to resume, {skip} \
         complete), {} at a time, output {}{}",
        file.name,
        planned.len(),
        file.grid().len(),
        args.jobs,
        out.display(),
        if args.dry_run { " (dry run: nothing is started)" } else { "" }
    ));
    if args.dry_run {
        print_dry_run(&exe, &planned);
        return Ok(());
    }

    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    // The report reads the grid from this copy, so it always describes what was run here.
    let copy = out.join("experiment.toml");
    if std::fs::read_to_string(&copy).is_ok_and(|old| old != text) {
        say(format!("note: {} differs from {}; replacing it", copy.display(), args.file.display()));
    }
    std::fs::write(&copy, &text).with_context(|| format!("writing {}", copy.display()))?;

    catch_stop_signals();
    let start = Instant::now();
    let tally = run_planned(&exe, &planned, args.jobs)?;
    say(format!(
        "arcrl experiment: {}{shard}: {} run(s) done, {skip} skipped (complete), {} failed, in {:.0} s",
        file.name,
        tally.done,
        tally.failed.len(),
        start.elapsed().as_secs_f64()
    ));
    if !tally.failed.is_empty() {
        bail!("{} of {} run(s) failed: {}", tally.failed.len(), planned.len(), tally.failed.join(", "));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_lines_start_fresh_runs_with_every_override_and_resume_others_from_their_dir() {
        let text = "name = \"e\"\npreset = \"nav2d-wall\"\nseeds = [7]\nset = [\"iterations=3\"]\n\
                    [[methods]]\nname = \"b\"\nsweep = { key = \"trpo.max_kl\", values = [0.02] }\n";
        let file = ExperimentFile::parse(text, "e.toml").unwrap();
        let run = &file.grid()[0];
        let dir = Path::new("out/b-max_kl0.02-s7");
        let fresh = up_args("nav2d-wall", dir, run, &RunState::New);
        assert_eq!(
            fresh.join(" "),
            "up nav2d-wall --quiet --run-dir out/b-max_kl0.02-s7 --set seed=7 --set iterations=3 --set trpo.max_kl=0.02"
        );
        let resume = up_args("nav2d-wall", dir, run, &RunState::Resumable { done: 1, of: 3 });
        assert_eq!(resume.join(" "), "up --resume out/b-max_kl0.02-s7 --quiet");
        assert!(up_args("nav2d-wall", dir, run, &RunState::Complete { iterations: 3 }).is_empty());
        assert_eq!(shell_word("repr.method=\"arc\""), "'repr.method=\"arc\"'");
        assert_eq!(shell_word("it's"), "'it'\\''s'");
        assert_eq!(shell_word("seed=1"), "seed=1");
    }

    #[test]
    fn a_bad_key_fails_the_plan_naming_the_run_and_the_key() {
        let text = "name = \"e\"\npreset = \"nav2d-wall\"\nseeds = [1]\n\
                    [[methods]]\nname = \"a\"\nset = [\"trpo.no_such_key=1\"]\n";
        let file = ExperimentFile::parse(text, "e.toml").unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let e = plan(&file, Path::new("e.toml"), tmp.path(), None, &[], 1).err().unwrap();
        let e = format!("{e:#}");
        assert!(e.contains("a-s1") && e.contains("no_such_key"), "{e}");
        let prefixed = text.replace("trpo.no_such_key=1", "pipeline.prefix=mine_");
        let file = ExperimentFile::parse(&prefixed, "e.toml").unwrap();
        assert!(plan(&file, Path::new("e.toml"), tmp.path(), None, &[], 1).is_ok());
        let e = plan(&file, Path::new("e.toml"), tmp.path(), None, &[], 2).err().unwrap().to_string();
        assert!(e.contains("pipeline.prefix"), "{e}");
    }

    #[test]
    fn a_finished_run_of_other_settings_fails_the_plan_naming_it_and_the_key() {
        let text = "name = \"e\"\npreset = \"nav2d-wall\"\nseeds = [1]\nset = [\"iterations=2\"]\n\
                    [[methods]]\nname = \"a\"\nset = [\"trpo.max_kl=0.02\"]\n";
        let file = ExperimentFile::parse(text, "e.toml").unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("a-s1");
        let dir = RunDir::new(&root);
        std::fs::create_dir_all(dir.logs()).unwrap();
        let cfg = config::load("nav2d-wall", &["iterations=2".into()]).unwrap();
        std::fs::write(dir.config(), toml::to_string(&cfg).unwrap()).unwrap();
        let record = |step: u64| {
            format!("{{\"process\":\"learner\",\"kind\":\"iteration\",\"step\":{step},\"time\":1.0}}\n")
        };
        std::fs::write(dir.metrics(), record(1) + &record(2)).unwrap();
        // A run made before settings were recorded is taken as it is.
        let plan_of = |file: &ExperimentFile| plan(file, Path::new("e.toml"), tmp.path(), None, &[], 1);
        assert_eq!(plan_of(&file).unwrap()[0].state, RunState::Complete { iterations: 2 });
        let settings = plan_of(&file).unwrap().remove(0).settings;
        settings.write(&root).unwrap();
        assert_eq!(plan_of(&file).unwrap()[0].state, RunState::Complete { iterations: 2 });

        let changed = ExperimentFile::parse(&text.replace("0.02", "0.05"), "e.toml").unwrap();
        let e = plan_of(&changed).err().unwrap().to_string();
        assert!(e.contains("a-s1") && e.contains("trpo.max_kl 0.02 then, 0.05 now"), "{e}");
    }

    #[test]
    fn methods_select_their_runs_and_an_unknown_name_is_refused_naming_it() {
        let text = "name = \"e\"\npreset = \"nav2d-wall\"\nseeds = [1, 2]\n\
                    [[methods]]\nname = \"a\"\n[[methods]]\nname = \"b\"\n";
        let file = ExperimentFile::parse(text, "e.toml").unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let only_b = plan(&file, Path::new("e.toml"), tmp.path(), None, &["b".into()], 1).unwrap();
        let names: Vec<&str> = only_b.iter().map(|p| p.run.name.as_str()).collect();
        assert_eq!(names, ["b-s1", "b-s2"]);
        let e =
            plan(&file, Path::new("e.toml"), tmp.path(), None, &["c".into()], 1).err().unwrap().to_string();
        assert!(e.contains("--methods c") && e.contains("a, b"), "{e}");
    }
}
