//! `arcrl plot <run-dir>…`: learning-curve PNGs from `metrics.jsonl` into each run's `plots/`:
//! return, success (train, evaluation and evaluation on blocked pairs), KL, entropy, policy lag (min/mean/max) and φ's
//! validation and training loss and its held-out fit, each drawn by [`crate::analysis::draw::line_chart`].

use crate::analysis::draw::{line_chart, Curve, LineChart, BLUE, GREEN, ORANGE};
use anyhow::{bail, Context, Result};
use arcrl_shared::metrics::{read_records, Record};
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

/// Arguments of `arcrl plot`.
#[derive(Args, Debug, Clone)]
pub struct PlotArgs {
    /// Run directories (each gets its own `plots/`).
    #[arg(required = true)]
    pub run_dirs: Vec<PathBuf>,
}

/// Plots every run; a progress bar when there are several.
pub fn run(args: PlotArgs) -> Result<()> {
    let bar = ProgressBar::new(args.run_dirs.len() as u64);
    bar.set_style(ProgressStyle::with_template("{bar:40} {pos}/{len} runs {msg}").expect("a valid template"));
    if args.run_dirs.len() < 2 {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    for dir in &args.run_dirs {
        bar.set_message(dir.display().to_string());
        let written = plot_run(dir)?;
        bar.suspend(|| eprintln!("arcrl plot: {}: {}", dir.display(), written.join(", ")));
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(())
}

/// One learning-curve figure: its file, title, axis names and curves.
struct Figure {
    file: &'static str,
    title: &'static str,
    x_label: &'static str,
    y_label: &'static str,
    curves: Vec<Curve>,
}

/// Writes the learning curves of one run; returns the file names written.
pub fn plot_run(dir: &Path) -> Result<Vec<String>> {
    let run = RunDir::new(dir);
    let recs = read_records(&run.metrics());
    let its: Vec<&Record> = recs.iter().filter(|r| r.is("learner", "iteration")).collect();
    let refits: Vec<&Record> = recs.iter().filter(|r| r.is("repserver", "refit")).collect();
    if its.is_empty() {
        bail!("{}: no learner iterations to plot", run.metrics().display());
    }
    // x is the record's step: the learner's iteration, the representation server's φ version.
    let series = |rows: &[&Record], y: &str| -> Vec<(f64, f64)> {
        rows.iter().filter_map(|r| Some((r.step as f64, r.f64(y).filter(|v| v.is_finite())?))).collect()
    };
    let curve = |name: &str, colour, points| Curve { name: name.to_string(), colour, points };
    let per_iteration =
        |file, title, y_label, curves| Figure { file, title, x_label: "iteration", y_label, curves };
    let mut figures = vec![
        per_iteration(
            "return.png",
            "Return per trajectory (training batches)",
            "mean return",
            vec![curve("return", BLUE, series(&its, "return_mean"))],
        ),
        per_iteration(
            "success.png",
            "Success rate: reaching the goal within ε",
            "success rate",
            vec![
                curve("train (behaviour policy)", BLUE, series(&its, "success_rate")),
                curve("evaluation", ORANGE, series(&its, "eval_success_rate")),
                curve("evaluation, pairs a wall blocks", GREEN, series(&its, "eval_blocked_success_rate")),
            ],
        ),
        per_iteration(
            "kl.png",
            "KL divergence of each TRPO step",
            "KL(π_old ‖ π_new)",
            vec![curve("mean KL", BLUE, series(&its, "kl"))],
        ),
        per_iteration(
            "entropy.png",
            "Policy entropy",
            "entropy (nats)",
            vec![curve("entropy", BLUE, series(&its, "entropy"))],
        ),
        per_iteration(
            "lag.png",
            "Policy lag of the batches used",
            "versions behind the learner",
            vec![
                curve("max", ORANGE, series(&its, "lag_max")),
                curve("mean", BLUE, series(&its, "lag_mean")),
                curve("min", GREEN, series(&its, "lag_min")),
            ],
        ),
    ];
    if !refits.is_empty() {
        figures.push(Figure {
            file: "phi_loss.png",
            title: "Representation φ loss at each refit",
            x_label: "φ version",
            y_label: "loss",
            curves: vec![
                curve("validation (held-out trajectories)", ORANGE, series(&refits, "val_loss")),
                curve("train", BLUE, series(&refits, "train_loss")),
            ],
        });
        figures.push(Figure {
            file: "phi_fit.png",
            title: "How well φ fits D_act on held-out trajectories, at each refit",
            x_label: "φ version",
            y_label: "score (1 = perfect)",
            curves: vec![
                curve("R² of ‖φ_i − φ_j‖ against the target", ORANGE, series(&refits, "val_fit")),
                curve("rank correlation with D_act", BLUE, series(&refits, "val_rank_corr")),
            ],
        });
    }
    std::fs::create_dir_all(run.plots())?;
    let mut written = vec![];
    for f in figures.iter().filter(|f| f.curves.iter().any(|c| !c.points.is_empty())) {
        let chart = LineChart { title: f.title, x_label: f.x_label, y_label: f.y_label, lines: &f.curves };
        line_chart(&run.plot(f.file), &chart).with_context(|| format!("drawing {}", f.file))?;
        written.push(f.file.to_string());
    }
    Ok(written)
}
