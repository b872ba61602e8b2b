//! The experiment file: a grid of runs (method × sweep value × seed) of one preset, its strict
//! parsing and validation, and the grid it expands to, in one deterministic order that naming,
//! sharding and the report all share.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// The learner `iteration` field the report ranks by when the file names none.
pub const DEFAULT_METRIC: &str = "eval_success_rate";

/// An experiment file (`deploy/experiments/<name>.toml`), exactly as written. Unknown keys are
/// refused so that a typo never silently drops a setting from every run of a grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentFile {
    /// Name of the experiment; the default output directory is `runs/experiments/<name>`.
    pub name: String,
    /// What `arcrl up` gets: a preset name, or a TOML path (relative to the experiment file).
    pub preset: String,
    /// Seeds; every method and sweep value runs once per seed.
    pub seeds: Vec<u64>,
    /// `--set key=value` overrides of every run.
    #[serde(default)]
    pub set: Vec<String>,
    /// Field of the learner's `iteration` records that the report ranks sweep values by.
    #[serde(default = "default_metric")]
    pub metric: String,
    /// Further fields the report tabulates and draws (at each method's best sweep value).
    #[serde(default)]
    pub extra_metrics: Vec<String>,
    /// The methods compared, in the order the grid runs and the report lists them.
    pub methods: Vec<MethodSpec>,
}

fn default_metric() -> String {
    DEFAULT_METRIC.to_string()
}

/// One method of the comparison: its overrides and an optional sweep of one key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodSpec {
    /// Unique name, `[a-z0-9_-]+`: the first part of each of its runs' names.
    pub name: String,
    /// `--set key=value` overrides of this method's runs (after the common ones).
    #[serde(default)]
    pub set: Vec<String>,
    /// One run per value of one key (per seed); the report picks the best value.
    #[serde(default)]
    pub sweep: Option<Sweep>,
    /// Draw only its final score, as a level line across the charts: how the paper draws
    /// model-based MPC, whose rounds are not iterations of the other methods.
    #[serde(default)]
    pub final_only: bool,
}

/// A sweep: one config key and the values it takes, each given to `arcrl up` as `--set key=value`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    /// Dotted config key, e.g. `shaping.alpha`.
    pub key: String,
    /// Its values: numbers, strings or booleans.
    pub values: Vec<toml::Value>,
}

impl Sweep {
    /// The last segment of the key (`alpha` of `shaping.alpha`): what run names carry.
    pub fn short_key(&self) -> &str {
        short_key(&self.key)
    }
}

/// The last segment of a dotted config key (`alpha` of `shaping.alpha`).
pub fn short_key(key: &str) -> &str {
    key.rsplit('.').next().unwrap_or(key)
}

/// One sweep value as the grid uses it.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepValue {
    /// The swept key.
    pub key: String,
    /// The value as written in the file (a TOML value).
    pub value: toml::Value,
}

impl SweepValue {
    /// The value as TOML text, what `--set key=<text>` passes (`4`, `0.005`, `"arc"`).
    pub fn toml_text(&self) -> String {
        self.value.to_string()
    }

    /// The value for people and run names: strings unquoted (`4`, `0.005`, `arc`), a path by its
    /// last component (`vae-w3` of `runs/sweeps/wheeled/vae-w3`).
    pub fn label(&self) -> String {
        match &self.value {
            toml::Value::String(s) => s.rsplit('/').next().unwrap_or(s).to_string(),
            v => v.to_string(),
        }
    }
}

/// One run of the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct GridRun {
    /// Position in the whole grid (the order sharding uses).
    pub index: usize,
    /// `<method>[-<short key><value>]-s<seed>`: its directory name under the output directory.
    pub name: String,
    /// Its method's name.
    pub method: String,
    /// Its sweep value, if the method sweeps.
    pub sweep: Option<SweepValue>,
    /// Its seed.
    pub seed: u64,
    /// Its `--set` overrides in the order `arcrl up` applies them: the seed, the common ones,
    /// the method's, the sweep value (a later one wins).
    pub overrides: Vec<String>,
}

/// Names of methods and experiments: safe as directory names and unambiguous in run names.
fn is_plain_name(s: &str) -> bool {
    !s.is_empty() && s.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
}

/// The key of a `key=value` override, refusing anything else.
fn override_key<'a>(o: &'a str, whose: &str) -> Result<&'a str> {
    match o.split_once('=') {
        Some((k, _)) if !k.trim().is_empty() => Ok(k.trim()),
        _ => bail!("{whose}: `{o}` is not key=value"),
    }
}

impl ExperimentFile {
    /// Parses and validates experiment text; `source` names it in every error.
    pub fn parse(text: &str, source: &str) -> Result<Self> {
        let file: ExperimentFile = toml::from_str(text).map_err(|e| {
            // toml's message already names an unknown key and where it is; add which file.
            anyhow::anyhow!("{source}: {}", e.to_string().trim_end())
        })?;
        file.validate().with_context(|| format!("{source}: invalid experiment"))?;
        Ok(file)
    }

    /// Reads, parses and validates the experiment file at `path`.
    pub fn load(path: &Path) -> Result<(Self, String)> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the experiment file {}", path.display()))?;
        Ok((Self::parse(&text, &path.display().to_string())?, text))
    }

    /// Checks what parses but cannot make a grid.
    fn validate(&self) -> Result<()> {
        if !is_plain_name(&self.name) {
            bail!("`name = {:?}` must be non-empty and only a-z, 0-9, `_` and `-`", self.name);
        }
        if self.preset.trim().is_empty() {
            bail!("`preset` is empty");
        }
        if self.seeds.is_empty() {
            bail!("`seeds` is empty: give at least one seed");
        }
        let mut seen = HashSet::new();
        if let Some(s) = self.seeds.iter().find(|s| !seen.insert(**s)) {
            bail!("seed {s} is listed twice in `seeds`");
        }
        if self.metric.trim().is_empty() {
            bail!("`metric` is empty");
        }
        for o in &self.set {
            let k = override_key(o, "`set`")?;
            if k == "seed" {
                bail!("`set`: `{o}`: seeds come from `seeds`, not from `set`");
            }
        }
        if self.methods.is_empty() {
            bail!("no `[[methods]]`: an experiment needs at least one method");
        }
        let mut names = HashSet::new();
        for m in &self.methods {
            if !is_plain_name(&m.name) {
                bail!("method name {:?} must be non-empty and only a-z, 0-9, `_` and `-`", m.name);
            }
            if !names.insert(m.name.as_str()) {
                bail!("method `{}` is defined twice; method names must be unique", m.name);
            }
            for o in &m.set {
                if override_key(o, &format!("method `{}`", m.name))? == "seed" {
                    bail!("method `{}`: `{o}`: seeds come from `seeds`, not from `set`", m.name);
                }
            }
            if let Some(s) = &m.sweep {
                let whose = format!("method `{}`: sweep", m.name);
                if s.key.trim().is_empty() || s.key.contains('=') || s.key.contains(char::is_whitespace) {
                    bail!("{whose}: `key = {:?}` is not a config key", s.key);
                }
                if s.key == "seed" {
                    bail!("{whose}: seeds come from `seeds`; sweep another key");
                }
                if s.values.is_empty() {
                    bail!("{whose} over `{}` has no values", s.key);
                }
                for v in &s.values {
                    if !matches!(
                        v,
                        toml::Value::Integer(_)
                            | toml::Value::Float(_)
                            | toml::Value::String(_)
                            | toml::Value::Boolean(_)
                    ) {
                        bail!("{whose} over `{}`: value {v} is not a number, string or boolean", s.key);
                    }
                    if let toml::Value::String(t) = v {
                        if t.is_empty()
                            || t.ends_with('/')
                            || !t.bytes().all(|b| b.is_ascii_alphanumeric() || b"._-/".contains(&b))
                        {
                            bail!(
                                "{whose} over `{}`: string value {t:?} must be only A-Z, a-z, 0-9, `.`, `_`, \
                                 `-` and `/` (a path such as a source directory), not ending in `/`: \
                                 it becomes part of run names",
                                s.key
                            );
                        }
                    }
                }
            }
        }
        let mut runs = HashSet::new();
        for r in self.grid() {
            if !runs.insert(r.name.clone()) {
                bail!("two runs would both be named `{}`; make the sweep values distinct", r.name);
            }
        }
        Ok(())
    }

    /// Every run, in the grid's order: methods in file order, then sweep values, then seeds.
    pub fn grid(&self) -> Vec<GridRun> {
        let mut out = Vec::new();
        for m in &self.methods {
            let values: Vec<Option<SweepValue>> = match &m.sweep {
                Some(s) => s
                    .values
                    .iter()
                    .map(|v| Some(SweepValue { key: s.key.clone(), value: v.clone() }))
                    .collect(),
                None => vec![None],
            };
            for v in values {
                for &seed in &self.seeds {
                    let mut name = m.name.clone();
                    if let (Some(v), Some(s)) = (&v, &m.sweep) {
                        name.push_str(&format!("-{}{}", s.short_key(), v.label()));
                    }
                    name.push_str(&format!("-s{seed}"));
                    let mut overrides = vec![format!("seed={seed}")];
                    overrides.extend(self.set.iter().cloned());
                    overrides.extend(m.set.iter().cloned());
                    if let Some(v) = &v {
                        overrides.push(format!("{}={}", v.key, v.toml_text()));
                    }
                    out.push(GridRun {
                        index: out.len(),
                        name,
                        method: m.name.clone(),
                        sweep: v.clone(),
                        seed,
                        overrides,
                    });
                }
            }
        }
        out
    }

    /// The preset as `arcrl up` should get it from a process started in the current directory:
    /// a relative path (anything with a `/` or ending in `.toml`) is taken relative to the
    /// experiment file's directory, a preset name passes unchanged.
    pub fn preset_for(&self, experiment_file: &Path) -> String {
        let p = Path::new(&self.preset);
        let is_path = self.preset.contains('/') || self.preset.ends_with(".toml");
        if !is_path || p.is_absolute() {
            return self.preset.clone();
        }
        let base: PathBuf = experiment_file.parent().map(Path::to_path_buf).unwrap_or_default();
        base.join(p).display().to_string()
    }
}

/// One shard `i/n` of a grid: the runs whose index % n == i − 1, so n machines (or n commands)
/// each given one shard run every run exactly once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 1-based shard number.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// Whether grid run `index` belongs to this shard.
    pub fn contains(&self, index: usize) -> bool {
        index % self.count == self.index - 1
    }
}

impl std::str::FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad =
            || format!("shard `{s}` is not i/n with 1 ≤ i ≤ n (e.g. `2/3`: the second of three shards)");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (i, n): (usize, usize) =
            (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if n == 0 || i == 0 || i > n {
            return Err(bad());
        }
        Ok(Shard { index: i, count: n })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The format's example, as the module docs show it.
    const EXAMPLE: &str = r#"
name = "shaping-nav2d-wall"
preset = "nav2d-wall"
seeds = [1, 2, 3]
set = ["iterations=150"]
metric = "eval_success_rate"
extra_metrics = ["eval_blocked_success_rate"]

[[methods]]
name = "arc"
set = ["repr.enabled=true"]
sweep = { key = "shaping.alpha", values = [1, 4, 16] }

[[methods]]
name = "sparse"
set = ["shaping.alpha=0"]
"#;

    #[test]
    fn a_good_file_parses_with_defaults() {
        let f = ExperimentFile::parse(EXAMPLE, "example.toml").unwrap();
        assert_eq!(f.name, "shaping-nav2d-wall");
        assert_eq!(f.seeds, [1, 2, 3]);
        assert_eq!(f.methods.len(), 2);
        assert_eq!(f.methods[0].sweep.as_ref().unwrap().short_key(), "alpha");
        assert!(f.methods[1].sweep.is_none());
        let minimal = "name = \"m\"\npreset = \"nav2d-wall\"\nseeds = [0]\n[[methods]]\nname = \"a\"\n";
        let m = ExperimentFile::parse(minimal, "m.toml").unwrap();
        assert_eq!(m.metric, DEFAULT_METRIC);
        assert!(m.set.is_empty() && m.extra_metrics.is_empty() && m.methods[0].set.is_empty());
    }

    #[test]
    fn unknown_keys_are_refused_naming_the_key_and_the_file() {
        for (text, key) in [
            (EXAMPLE.replace("metric = ", "metrik = "), "metrik"),
            (EXAMPLE.replace("name = \"sparse\"", "name = \"sparse\"\nsets = []"), "sets"),
            (EXAMPLE.replace("values = [1, 4, 16]", "values = [1], step = 2"), "step"),
        ] {
            let e = ExperimentFile::parse(&text, "grid/x.toml").unwrap_err().to_string();
            assert!(e.contains(key) && e.contains("grid/x.toml"), "{e}");
        }
    }

    #[test]
    fn impossible_grids_are_refused_naming_the_problem() {
        let dup = EXAMPLE.replace("name = \"sparse\"", "name = \"arc\"");
        let cases = [
            (dup, "defined twice"),
            (EXAMPLE.replace("seeds = [1, 2, 3]", "seeds = []"), "`seeds` is empty"),
            (EXAMPLE.replace("seeds = [1, 2, 3]", "seeds = [1, 1]"), "seed 1 is listed twice"),
            (EXAMPLE.split("[[methods]]").next().unwrap().to_string() + "methods = []\n", "no `[[methods]]`"),
            (EXAMPLE.replace("name = \"sparse\"", "name = \"Sparse!\""), "method name"),
            (EXAMPLE.replace("values = [1, 4, 16]", "values = []"), "has no values"),
            (EXAMPLE.replace("values = [1, 4, 16]", "values = [1, 1]"), "both be named"),
            (EXAMPLE.replace("\"iterations=150\"", "\"iterations\""), "not key=value"),
            (EXAMPLE.replace("\"iterations=150\"", "\"seed=4\""), "seeds come from `seeds`"),
        ];
        for (text, want) in cases {
            let e = format!("{:#}", ExperimentFile::parse(&text, "x.toml").unwrap_err());
            assert!(e.contains(want), "wanted `{want}` in: {e}");
        }
    }

    #[test]
    fn the_grid_runs_methods_then_values_then_seeds_with_readable_names() {
        let f = ExperimentFile::parse(EXAMPLE, "x.toml").unwrap();
        let grid = f.grid();
        let names: Vec<&str> = grid.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "arc-alpha1-s1",
                "arc-alpha1-s2",
                "arc-alpha1-s3",
                "arc-alpha4-s1",
                "arc-alpha4-s2",
                "arc-alpha4-s3",
                "arc-alpha16-s1",
                "arc-alpha16-s2",
                "arc-alpha16-s3",
                "sparse-s1",
                "sparse-s2",
                "sparse-s3"
            ]
        );
        assert!(grid.iter().enumerate().all(|(i, r)| r.index == i));
        assert_eq!(grid[4].overrides, ["seed=2", "iterations=150", "repr.enabled=true", "shaping.alpha=4"]);
        assert_eq!(grid[10].overrides, ["seed=2", "iterations=150", "shaping.alpha=0"]);
        let floats = EXAMPLE.replace("values = [1, 4, 16]", "values = [0.005, 16.0]");
        let names: Vec<String> =
            ExperimentFile::parse(&floats, "x.toml").unwrap().grid().into_iter().map(|r| r.name).collect();
        assert_eq!(names[0], "arc-alpha0.005-s1");
        assert_eq!(names[3], "arc-alpha16.0-s1");
        let strings = EXAMPLE.replace("values = [1, 4, 16]", "values = [\"vae\", \"arc\"]");
        let g = ExperimentFile::parse(&strings, "x.toml").unwrap().grid();
        assert_eq!(
            (g[0].name.as_str(), g[0].overrides[3].as_str()),
            ("arc-alphavae-s1", "shaping.alpha=\"vae\"")
        );
        // A source directory: the whole path to `arcrl up`, its last component in the name.
        let paths =
            EXAMPLE.replace("values = [1, 4, 16]", "values = [\"runs/sweep/arc-w2\", \"runs/sweep/arc-w3\"]");
        let g = ExperimentFile::parse(&paths, "x.toml").unwrap().grid();
        assert_eq!(
            (g[3].name.as_str(), g[3].overrides[3].as_str()),
            ("arc-alphaarc-w3-s1", "shaping.alpha=\"runs/sweep/arc-w3\"")
        );
        let trailing = EXAMPLE.replace("values = [1, 4, 16]", "values = [\"runs/sweep/\"]");
        let e = format!("{:#}", ExperimentFile::parse(&trailing, "x.toml").unwrap_err());
        assert!(e.contains("not ending in `/`"), "{e}");
        let same_leaf = EXAMPLE.replace("values = [1, 4, 16]", "values = [\"a/arc-w2\", \"b/arc-w2\"]");
        let e = format!("{:#}", ExperimentFile::parse(&same_leaf, "x.toml").unwrap_err());
        assert!(e.contains("make the sweep values distinct"), "{e}");
    }

    #[test]
    fn shards_split_the_grid_exactly_once() {
        let f = ExperimentFile::parse(EXAMPLE, "x.toml").unwrap();
        let grid = f.grid();
        let shards: Vec<Shard> = (1..=5).map(|i| format!("{i}/5").parse().unwrap()).collect();
        for r in &grid {
            assert_eq!(shards.iter().filter(|s| s.contains(r.index)).count(), 1, "{}", r.name);
        }
        let second: Vec<usize> =
            grid.iter().filter(|r| shards[1].contains(r.index)).map(|r| r.index).collect();
        assert_eq!(second, [1, 6, 11]);
        assert!("1/1".parse::<Shard>().unwrap().contains(7));
        for bad in ["0/3", "4/3", "3", "a/b", "1/0", "-1/3", ""] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains("i/n"), "{bad}: {e}");
        }
    }

    #[test]
    fn preset_paths_are_relative_to_the_experiment_file() {
        let mut f = ExperimentFile::parse(EXAMPLE, "x.toml").unwrap();
        let file = Path::new("deploy/experiments/x.toml");
        assert_eq!(f.preset_for(file), "nav2d-wall");
        f.preset = "../configs/mine.toml".into();
        assert_eq!(f.preset_for(file), "deploy/experiments/../configs/mine.toml");
        f.preset = "/abs/p.toml".into();
        assert_eq!(f.preset_for(file), "/abs/p.toml");
    }
}
