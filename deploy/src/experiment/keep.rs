//! `arcrl experiment keep <out> --to <dir>`: the small files of a grid's finished runs, to commit
//! while the grid goes on in slices. A run's `config.toml` and the learner's records of its
//! `metrics.jsonl` are all that `arcrl experiment report` reads and all that `arcrl experiment
//! run` needs to count it complete (with `experiment-run.toml`, the settings it was started with,
//! to check it is still the file's run), so a kept directory is reported as it is and, copied back
//! under the grid's output, its runs are skipped rather than run again.

use super::run_state::{run_state, RunState};
use crate::downstream::copy;
use anyhow::{Context, Result};
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use std::path::{Path, PathBuf};

/// Arguments of `arcrl experiment keep`.
#[derive(Args, Debug, Clone)]
pub struct KeepArgs {
    /// The grid's output directory (what `arcrl experiment run` wrote).
    pub out: PathBuf,
    /// Where the kept files go: `experiment.toml`, and `<run>/config.toml`,
    /// `<run>/experiment-run.toml` and the learner's records of `<run>/metrics.jsonl` of every
    /// complete run (a few kB a run; no checkpoints).
    #[allow(rustdoc::invalid_html_tags)] // `<run>` is --help text, not HTML
    #[arg(long)]
    pub to: PathBuf,
}

/// What a keep copied: the complete runs, and the grid's runs that are not complete yet.
#[derive(Debug, PartialEq, Eq)]
pub struct Kept {
    /// Names of the runs whose files were copied.
    pub complete: Vec<String>,
    /// Names of the runs left out (not started, or not finished).
    pub left: Vec<String>,
}

/// Copies the grid at `out`'s finished runs' small files to `to`.
pub fn keep(out: &Path, to: &Path) -> Result<Kept> {
    let (file, file_path) = super::load_output(out)?;
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    copy(&file_path, &to.join("experiment.toml"))?;
    let (mut complete, mut left) = (vec![], vec![]);
    for run in file.grid() {
        let root = out.join(&run.name);
        if !matches!(run_state(&root)?, RunState::Complete { .. }) {
            left.push(run.name);
            continue;
        }
        let (from, dest) = (RunDir::new(&root), RunDir::new(to.join(&run.name)));
        std::fs::create_dir_all(dest.root())
            .with_context(|| format!("creating {}", dest.root().display()))?;
        copy(&from.config(), &dest.config())?;
        if from.experiment_settings().exists() {
            copy(&from.experiment_settings(), &dest.experiment_settings())?;
        }
        keep_learner_records(&from.metrics(), &dest.metrics())?;
        complete.push(run.name);
    }
    Ok(Kept { complete, left })
}

/// Copies the learner's records of `from` (a `metrics.jsonl`) to `to`: the report's curves and the
/// run's completion are in them; the actors' per-batch records, most of the file, are left out.
fn keep_learner_records(from: &Path, to: &Path) -> Result<()> {
    let text = std::fs::read_to_string(from).with_context(|| format!("reading {}", from.display()))?;
    let kept: String = text
        .lines()
        .filter(|l| serde_json::from_str::<serde_json::Value>(l).is_ok_and(|r| r["process"] == "learner"))
        .flat_map(|l| [l, "\n"])
        .collect();
    std::fs::write(to, kept).with_context(|| format!("writing {}", to.display()))?;
    Ok(())
}

/// Runs `arcrl experiment keep`.
pub fn run(args: KeepArgs) -> Result<()> {
    let kept = keep(&args.out, &args.to)?;
    eprintln!(
        "arcrl experiment keep: {} complete run(s) kept in {}; {} not complete yet{}",
        kept.complete.len(),
        args.to.display(),
        kept.left.len(),
        if kept.left.is_empty() { String::new() } else { format!(" ({})", kept.left.join(", ")) }
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "name = \"t\"\npreset = \"nav2d-wall\"\nseeds = [1, 2]\n\n[[methods]]\nname = \"a\"\n";

    /// A run directory of `iterations` configured iterations with `done` learner records.
    fn run_dir(root: &Path, iterations: usize, done: u64) {
        let dir = RunDir::new(root);
        std::fs::create_dir_all(dir.checkpoints()).unwrap();
        let mut cfg = arcrl_shared::config::load("nav2d-wall", &[]).unwrap();
        cfg.iterations = iterations;
        std::fs::write(dir.config(), toml::to_string(&cfg).unwrap()).unwrap();
        let lines: String = (1..=done)
            .map(|i| {
                format!("{{\"process\":\"learner\",\"kind\":\"iteration\",\"step\":{i},\"time\":1.0}}\n")
            })
            .collect();
        let actor = "{\"process\":\"actor-0\",\"kind\":\"batch\",\"step\":0,\"time\":1.0}\n";
        std::fs::write(dir.metrics(), format!("{actor}{lines}")).unwrap();
        std::fs::write(dir.checkpoints().join("policy.safetensors"), b"big").unwrap();
    }

    #[test]
    fn only_complete_runs_small_files_are_kept_and_they_count_complete_there() {
        let tmp = tempfile::tempdir().unwrap();
        let (out, to) = (tmp.path().join("out"), tmp.path().join("kept"));
        std::fs::create_dir_all(&out).unwrap();
        std::fs::write(out.join("experiment.toml"), FILE).unwrap();
        run_dir(&out.join("a-s1"), 3, 3);
        run_dir(&out.join("a-s2"), 3, 2);
        let kept = keep(&out, &to).unwrap();
        assert_eq!(kept, Kept { complete: vec!["a-s1".into()], left: vec!["a-s2".into()] });
        assert!(!to.join("a-s2").exists() && !to.join("a-s1/checkpoints").exists());
        assert_eq!(run_state(&to.join("a-s1")).unwrap(), RunState::Complete { iterations: 3 });
        assert_eq!(std::fs::read_to_string(to.join("experiment.toml")).unwrap(), FILE);
        let records = std::fs::read_to_string(RunDir::new(to.join("a-s1")).metrics()).unwrap();
        assert_eq!(records.lines().count(), 3, "the learner's records only: {records}");
        let err = keep(&tmp.path().join("nowhere"), &to).unwrap_err().to_string();
        assert!(err.contains("no experiment.toml"), "{err}");
    }
}
