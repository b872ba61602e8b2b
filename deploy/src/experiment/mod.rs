//! `arcrl experiment run|report`: a grid of runs (method × sweep value × seed) described by one
//! TOML file, run as real `arcrl up` processes with bounded parallelism, resumable and shardable,
//! and reported as the paper's comparisons are: the best sweep value per method, its mean ± sd
//! over seeds, and learning curves with a band over seeds.
//!
//! The parts: [`spec`] (the file and the grid it expands to), [`run_state`] (where a run stands on
//! disk), [`runner`] (`run`), [`report`] (`report`) and [`keep`] (`keep`). The file format is [`FORMAT`].

pub mod keep;
pub mod report;
pub mod run_state;
pub mod runner;
pub mod spec;

use anyhow::Result;
use clap::{Args, Subcommand};

/// The experiment file format, as `arcrl experiment --help` prints it.
pub const FORMAT: &str = r#"EXPERIMENT FILE (TOML; unknown keys are refused):

  name = "shaping-nav2d-wall"      # [a-z0-9_-]+; default output dir runs/experiments/<name>
  preset = "nav2d-wall"            # what `arcrl up` gets: a preset name, or a TOML path
                                   #   (a relative path is relative to this file)
  seeds = [1, 2, 3]                # every method and sweep value runs once per seed
  set = ["iterations=150"]         # --set overrides of every run (optional)
  metric = "eval_success_rate"     # learner `iteration` field the report ranks by (the default)
  extra_metrics = ["eval_blocked_success_rate"]   # also tabulated and drawn (optional)

  [[methods]]
  name = "arc"                     # unique, [a-z0-9_-]+
  set = ["repr.enabled=true"]      # --set overrides of this method's runs (optional)
  sweep = { key = "shaping.alpha", values = [1, 4, 16] }   # optional: one run per value

  [[methods]]
  name = "sparse"
  set = ["shaping.alpha=0"]
  final_only = false               # true: charts draw its final score as a level line (optional)

GRID: methods in file order, then sweep values, then seeds. Run names: <method>, then with a
sweep -<last segment of the key><value>, then -s<seed> (arc-alpha4-s1, sparse-s2). Each run is
<out>/<run name>/, a normal run directory; its `arcrl up` writes its output to logs/up.log there.
A run gets `--set seed=<seed>`, then the common `set`, the method's `set` and the sweep value
(a later --set of a key wins). `pipeline.prefix` is left to `arcrl up`, which makes one per run.

RESUMING: a run is complete when metrics.jsonl holds the learner `iteration` record of the
last iteration its config.toml asks for; complete runs are skipped. A run with a learner
checkpoint is continued (`arcrl up --resume <dir>`); one without is started again from an empty
directory. Running the same command again after a kill (or a failure) picks the grid up there.
To run more iterations, remove the runs' directories (their config.toml fixes `iterations`)."#;

/// `arcrl experiment`: run a grid, or report on one.
#[derive(Args, Debug, Clone)]
#[command(after_long_help = FORMAT)]
pub struct ExperimentArgs {
    #[command(subcommand)]
    what: ExperimentCommand,
}

/// What `arcrl experiment` does.
#[derive(Subcommand, Debug, Clone)]
pub enum ExperimentCommand {
    /// Run every run of an experiment file (or of one --shard) that is not complete yet.
    ///
    /// Each run is its own `arcrl up`, --jobs at a time; a line per run as it starts and ends,
    /// and a non-zero exit at the end if any failed (the others still run). Ctrl-C or SIGTERM
    /// stops the running runs cleanly; run the same command again to resume.
    #[command(after_long_help = FORMAT)]
    Run(runner::RunArgs),
    /// Compare the methods of a run (or partly run) grid; prints the table.
    ///
    /// Writes <out>/report/report.md, report.json and a PNG per metric (mean over seeds ± one
    /// sd, each method at its best sweep value).
    #[allow(rustdoc::invalid_html_tags)] // `<out>` is --help text, not HTML
    #[command(after_long_help = REPORT_HELP)]
    Report(report::ReportArgs),
    /// Copy the finished runs' config.toml and metrics.jsonl (no checkpoints) to a directory to
    /// commit while the grid goes on in slices.
    ///
    /// The kept directory reports as the grid does (`arcrl experiment report <dir>`); copied back
    /// under the grid's output (`cp -rn <dir>/. <out>/`), its runs count complete and are skipped.
    #[allow(rustdoc::invalid_html_tags)] // `<dir>` is --help text, not HTML
    Keep(keep::KeepArgs),
}

/// How `arcrl experiment report` makes its numbers, as its `--help` prints it.
const REPORT_HELP: &str =
    "NUMBERS: a run's final score is the mean of its last 3 values of `metric` (learner \
`iteration` records; x = iteration). Per method and sweep value: the mean over seeds of the final \
scores; the best sweep value is the highest mean (the first on ties). Per method, at that value: \
mean ± sample standard deviation over seeds, seeds found (with a value) / complete, and the same \
for each extra metric. Incomplete runs are included and marked `*`; methods without data are \
listed as missing; metrics in no record are warned about.";

/// The experiment file a grid's output directory `out` holds (`experiment.toml`), and its path.
pub fn load_output(out: &std::path::Path) -> Result<(spec::ExperimentFile, std::path::PathBuf)> {
    let path = out.join("experiment.toml");
    if !path.exists() {
        anyhow::bail!(
            "{}: no experiment.toml there; is it the output directory of `arcrl experiment run`?",
            out.display()
        );
    }
    let (file, _) = spec::ExperimentFile::load(&path)?;
    Ok((file, path))
}

/// Runs `arcrl experiment <what>`.
pub fn run(args: ExperimentArgs) -> Result<()> {
    match args.what {
        ExperimentCommand::Run(a) => runner::run(a),
        ExperimentCommand::Report(a) => report::run(a),
        ExperimentCommand::Keep(a) => keep::run(a),
    }
}
