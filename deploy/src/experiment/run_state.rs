//! Where one run of a grid stands on disk, read from its run directory alone, so that killing a
//! grid and running the same command again skips what finished and continues the rest.

use anyhow::{Context, Result};
use arcrl_shared::config;
use arcrl_shared::run_dir::RunDir;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The state of one run directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunState {
    /// No directory, or an empty one: started fresh.
    New,
    /// Something is there but no learner checkpoint: its contents are removed and it starts fresh.
    Partial,
    /// A learner checkpoint without every iteration: continued with `arcrl up --resume`.
    Resumable {
        /// The newest learner iteration recorded in `metrics.jsonl` (0 if none).
        done: u64,
        /// The run's resolved `iterations` (its `config.toml`).
        of: u64,
    },
    /// `metrics.jsonl` holds the learner iteration record of the run's last iteration.
    Complete {
        /// The run's resolved `iterations` (its `config.toml`).
        iterations: u64,
    },
}

impl RunState {
    /// A few words for progress lines and dry runs.
    pub fn describe(&self) -> String {
        match self {
            RunState::New => "start".into(),
            RunState::Partial => "start again (no checkpoint; its partial contents are removed)".into(),
            RunState::Resumable { done, of } => format!("resume at iteration {done}/{of}"),
            RunState::Complete { iterations } => format!("skip (complete, {iterations} iterations)"),
        }
    }

    /// Whether the run needs a process.
    pub fn needs_run(&self) -> bool {
        !matches!(self, RunState::Complete { .. })
    }
}

/// The resolved `iterations` of the run in `dir`, from its `config.toml` (None if it has none).
pub fn configured_iterations(dir: &RunDir) -> Result<Option<u64>> {
    let path = dir.config();
    if !path.exists() {
        return Ok(None);
    }
    let cfg = config::load(&path.display().to_string(), &[])
        .with_context(|| format!("{}: the run's config does not load", path.display()))?;
    Ok(Some(cfg.iterations as u64))
}

/// Reads where the run in `root` stands.
pub fn run_state(root: &Path) -> Result<RunState> {
    if !root.exists() {
        return Ok(RunState::New);
    }
    if !root.is_dir() {
        anyhow::bail!("{} is not a directory; a run of the grid needs that path", root.display());
    }
    if std::fs::read_dir(root)?.next().is_none() {
        return Ok(RunState::New);
    }
    let dir = RunDir::new(root);
    let iterations = configured_iterations(&dir)?;
    let done = arcrl_learner::pipeline::last_logged_iteration(&dir);
    if let Some(of) = iterations {
        if done >= of {
            return Ok(RunState::Complete { iterations: of });
        }
    }
    if !dir.learner_state().exists() {
        return Ok(RunState::Partial);
    }
    let of = iterations.with_context(|| {
        format!(
            "{} has a learner checkpoint but no config.toml, so it can be neither resumed nor judged \
             complete; remove it to run it again",
            root.display()
        )
    })?;
    Ok(RunState::Resumable { done, of })
}

/// What a grid's run was started with: the experiment file's preset and the run's `--set`
/// overrides. Recorded in the run's directory, so that a run finished under other settings than the
/// file gives it now is not counted as one of the file's results.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunSettings {
    /// The experiment file's `preset`, as written there.
    pub preset: String,
    /// The run's overrides in the order `arcrl up` applied them.
    pub overrides: Vec<String>,
}

impl RunSettings {
    /// The settings recorded in the run at `root` (None for a run made before they were recorded).
    pub fn read(root: &Path) -> Result<Option<Self>> {
        let path = RunDir::new(root).experiment_settings();
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let settings =
            toml::from_str(&text).with_context(|| format!("{}: not a run's settings", path.display()))?;
        Ok(Some(settings))
    }

    /// Records these settings in the run at `root`.
    pub fn write(&self, root: &Path) -> Result<()> {
        let path = RunDir::new(root).experiment_settings();
        std::fs::write(&path, toml::to_string(self)?).with_context(|| format!("writing {}", path.display()))
    }

    /// Each key's value, the last override of a key winning as it does in `arcrl up`.
    fn values(&self) -> BTreeMap<&str, &str> {
        self.overrides
            .iter()
            .map(|o| o.split_once('=').map_or((o.trim(), ""), |(k, v)| (k.trim(), v.trim())))
            .collect()
    }

    /// How `now` differs from these recorded settings, one phrase per difference (none if equal).
    pub fn differences(&self, now: &RunSettings) -> Vec<String> {
        let mut out = Vec::new();
        if self.preset != now.preset {
            out.push(format!("preset {:?} then, {:?} now", self.preset, now.preset));
        }
        let (then, now) = (self.values(), now.values());
        for key in then.keys().chain(now.keys().filter(|k| !then.contains_key(*k))) {
            match (then.get(key), now.get(key)) {
                (Some(a), Some(b)) if a == b => {}
                (a, b) => {
                    out.push(format!("{key} {} then, {} now", a.unwrap_or(&"unset"), b.unwrap_or(&"unset")))
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn iteration(step: u64) -> String {
        format!("{{\"process\":\"learner\",\"kind\":\"iteration\",\"step\":{step},\"time\":1.0,\"eval_success_rate\":0.5}}\n")
    }

    #[test]
    fn completion_is_read_from_the_config_and_the_learner_records() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("run");
        assert_eq!(run_state(&root).unwrap(), RunState::New);
        std::fs::create_dir_all(&root).unwrap();
        assert_eq!(run_state(&root).unwrap(), RunState::New);

        // Started, but nothing durable: start again.
        let dir = RunDir::new(&root);
        std::fs::create_dir_all(dir.logs()).unwrap();
        assert_eq!(run_state(&root).unwrap(), RunState::Partial);
        let cfg = config::load("nav2d-wall", &["iterations=3".into()]).unwrap();
        std::fs::write(dir.config(), toml::to_string(&cfg).unwrap()).unwrap();
        // Other processes' records and other kinds do not count.
        let other = "{\"process\":\"up\",\"kind\":\"iteration\",\"step\":3,\"time\":1.0}\n";
        std::fs::write(dir.metrics(), format!("{}{}{other}", iteration(1), iteration(2))).unwrap();
        assert_eq!(run_state(&root).unwrap(), RunState::Partial);

        // A checkpoint: resume.
        std::fs::create_dir_all(dir.checkpoints()).unwrap();
        std::fs::write(dir.learner_state(), b"x").unwrap();
        assert_eq!(run_state(&root).unwrap(), RunState::Resumable { done: 2, of: 3 });

        // The last iteration's record: complete (a line cut short by a crash is ignored).
        let mut all = std::fs::read_to_string(dir.metrics()).unwrap();
        all.push_str(&iteration(3));
        all.push_str("{\"process\":\"lea");
        std::fs::write(dir.metrics(), all).unwrap();
        assert_eq!(run_state(&root).unwrap(), RunState::Complete { iterations: 3 });
        assert!(!run_state(&root).unwrap().needs_run());

        // A checkpoint without its config cannot be judged.
        std::fs::remove_file(dir.config()).unwrap();
        let e = run_state(&root).unwrap_err().to_string();
        assert!(e.contains("no config.toml"), "{e}");
    }

    #[test]
    fn settings_differences_name_each_changed_key_and_the_last_override_of_a_key_wins() {
        let then = RunSettings {
            preset: "hrl-wheeled".into(),
            overrides: vec!["seed=1".into(), "hrl.action_scale=\"unit\"".into(), "iterations=30".into()],
        };
        assert!(then.differences(&then).is_empty());
        let now = RunSettings {
            preset: "hrl-wheeled".into(),
            overrides: vec![
                "seed=1".into(),
                "iterations = 20".into(),
                "iterations=30".into(),
                "eval_every=2".into(),
            ],
        };
        assert_eq!(
            then.differences(&now),
            ["hrl.action_scale \"unit\" then, unset now", "eval_every unset then, 2 now"]
        );
        let other = RunSettings { preset: "hrl-ant".into(), ..then.clone() };
        assert_eq!(then.differences(&other), ["preset \"hrl-wheeled\" then, \"hrl-ant\" now"]);

        let tmp = tempfile::tempdir().unwrap();
        assert_eq!(RunSettings::read(tmp.path()).unwrap(), None);
        then.write(tmp.path()).unwrap();
        assert_eq!(RunSettings::read(tmp.path()).unwrap(), Some(then));
    }
}
