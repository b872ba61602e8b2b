//! `arcrl experiment report`: the comparison a grid was run for. Per method, the best sweep value
//! (highest mean final score over seeds), its mean ± sample standard deviation over seeds, and
//! learning curves with a band over seeds; as Markdown, JSON and PNG under `<out>/report/`.
//!
//! Runs of one seed meet the same evaluation goals (the evaluation environments are seeded by the
//! run's seed alone), so the report also pairs every method with a reference method seed by seed
//! ([`Paired`]; the leader unless `--against` names one): a difference on the same seed cancels
//! that seed's goal draw, which the unpaired spread over seeds still holds.
//!
//! A run's final score is the mean of its last [`FINAL_WINDOW`] values of the metric: evaluations
//! are noisy, and one lucky evaluation should not pick a sweep value. Its learning speed is the
//! mean of every value after iteration 0 ([`RunData::curve_mean`]): "learns faster" is a claim
//! about the whole curve, not its end.

use super::run_state::{run_state, RunState};
use super::spec::{short_key, ExperimentFile, GridRun, SweepValue};
use crate::analysis::draw::{band_chart, Band, BandChart, BandPoint, PALETTE};
use anyhow::{bail, Context, Result};
use arcrl_shared::metrics::{read_records, Record};
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Values at the end of a run averaged into its final score.
pub const FINAL_WINDOW: usize = 3;

/// Arguments of `arcrl experiment report`.
#[derive(Args, Debug, Clone)]
pub struct ReportArgs {
    /// The experiment's output directory (what `arcrl experiment run --out` wrote; it holds
    /// `experiment.toml` and one directory per run).
    pub out: PathBuf,
    /// Pair every method seed by seed with this one (default: the leader, the method with the
    /// highest mean final score).
    #[arg(long, value_name = "METHOD")]
    pub against: Option<String>,
}

/// One value of a metric in a run: at which iteration, after how many environment steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MetricPoint {
    /// Learner iteration (the record's step).
    pub iteration: u64,
    /// Environment steps used for training so far, if recorded.
    pub env_steps: Option<f64>,
    /// The value.
    pub value: f64,
}

/// What the report needs of one run of the grid.
#[derive(Debug, Clone)]
pub struct RunData {
    /// The run.
    pub run: GridRun,
    /// Whether its directory exists.
    pub exists: bool,
    /// Whether it recorded its last iteration.
    pub complete: bool,
    /// Newest learner iteration recorded.
    pub iterations_done: u64,
    /// Its resolved `iterations`, if it has a config.
    pub iterations_of: Option<u64>,
    /// Each reported metric's values, by iteration.
    pub curves: BTreeMap<String, Vec<MetricPoint>>,
    /// Every field seen in its learner iteration records (to name what exists when a metric does not).
    pub fields: BTreeSet<String>,
}

/// The learner's iteration records, one per iteration (the last written wins), in order.
fn iterations(recs: &[Record]) -> Vec<&Record> {
    let mut by_step: BTreeMap<u64, &Record> = BTreeMap::new();
    for r in recs.iter().filter(|r| r.is("learner", "iteration")) {
        by_step.insert(r.step, r);
    }
    by_step.into_values().collect()
}

impl RunData {
    /// Reads run `run` of the grid from its directory under `out`.
    pub fn read(out: &Path, run: &GridRun, metrics: &[String]) -> Result<Self> {
        let root = out.join(&run.name);
        let dir = RunDir::new(&root);
        let state = run_state(&root).with_context(|| format!("run `{}`", run.name))?;
        let iterations_of = super::run_state::configured_iterations(&dir)?;
        let recs = read_records(&dir.metrics());
        let its = iterations(&recs);
        let fields = its.iter().flat_map(|r| r.fields.keys().cloned()).collect();
        let curves = metrics
            .iter()
            .map(|m| {
                let points = its
                    .iter()
                    .filter_map(|r| {
                        let value = r.f64(m).filter(|v| v.is_finite())?;
                        Some(MetricPoint { iteration: r.step, env_steps: r.f64("env_steps"), value })
                    })
                    .collect();
                (m.clone(), points)
            })
            .collect();
        Ok(Self {
            run: run.clone(),
            exists: root.exists(),
            complete: matches!(state, RunState::Complete { .. }),
            iterations_done: its.last().map(|r| r.step).unwrap_or(0),
            iterations_of,
            curves,
            fields,
        })
    }

    /// How fast it learned on `metric`: the mean of every value after iteration 0, the area under
    /// its learning curve over the curve's length (None without any). Iteration 0, a downstream
    /// run's starting policy, is the same for every method and left out.
    pub fn curve_mean(&self, metric: &str) -> Option<f64> {
        let v: Vec<f64> =
            self.curves.get(metric)?.iter().filter(|p| p.iteration > 0).map(|p| p.value).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }

    /// Its final score on `metric`: the mean of its last [`FINAL_WINDOW`] values (None without any).
    pub fn final_score(&self, metric: &str) -> Option<f64> {
        let points = self.curves.get(metric)?;
        let tail = &points[points.len().saturating_sub(FINAL_WINDOW)..];
        (!tail.is_empty()).then(|| tail.iter().map(|p| p.value).sum::<f64>() / tail.len() as f64)
    }
}

/// A mean over seeds with its sample standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    /// Mean (None without values).
    pub mean: Option<f64>,
    /// Sample standard deviation, n − 1 in the denominator (None with fewer than two values).
    pub sd: Option<f64>,
    /// Values averaged.
    pub n: usize,
}

impl Stat {
    /// The mean and sample standard deviation of `values`.
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Stat { mean: None, sd: None, n };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let sd = (n >= 2)
            .then(|| (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt());
        Stat { mean: Some(mean), sd, n }
    }

    /// `0.912 ± 0.021`, `0.912 (1 seed)` or `–`.
    pub fn text(&self) -> String {
        match (self.mean, self.sd) {
            (Some(m), Some(s)) => format!("{m:.3} ± {s:.3}"),
            (Some(m), None) => format!("{m:.3} (1 seed)"),
            _ => "–".into(),
        }
    }
}

/// One run as the report lists it.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Run name (its directory under the output directory).
    pub name: String,
    /// Its seed.
    pub seed: u64,
    /// Whether it recorded its last iteration.
    pub complete: bool,
    /// Newest learner iteration recorded.
    pub iterations_done: u64,
    /// Its resolved `iterations`, if it has a config.
    pub iterations_of: Option<u64>,
    /// Final score on the metric.
    pub final_metric: Option<f64>,
    /// Final score on each extra metric.
    pub final_extras: BTreeMap<String, Option<f64>>,
}

/// The scores of one sweep value over its seeds (of a method: at its best value).
#[derive(Debug, Clone, Serialize)]
pub struct Scores {
    /// Seeds in the grid.
    pub seeds_expected: usize,
    /// Seeds with at least one value of the metric.
    pub seeds_found: usize,
    /// Seeds whose run is complete.
    pub seeds_complete: usize,
    /// Final score on the metric over the seeds found.
    pub metric: Stat,
    /// Learning speed on the metric over the seeds found ([`RunData::curve_mean`]).
    pub speed: Stat,
    /// Final score on each extra metric over the seeds that have it.
    pub extras: BTreeMap<String, Stat>,
}

/// One sweep value of a method (the only "value" of a method without a sweep).
#[derive(Debug, Clone, Serialize)]
pub struct ValueSummary {
    /// The value as written in the experiment file (None for a method without a sweep).
    pub value: Option<serde_json::Value>,
    /// The value for people (`alpha = 4`; `–` without a sweep).
    pub label: String,
    /// Its scores over the seeds.
    #[serde(flatten)]
    pub scores: Scores,
    /// Its runs, one per seed.
    pub runs: Vec<RunSummary>,
}

/// One point of a method's mean curve over seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CurvePoint {
    /// Learner iteration.
    pub iteration: u64,
    /// Mean environment steps of the seeds at this iteration.
    pub env_steps: Option<f64>,
    /// Mean over the seeds with a value at this iteration.
    pub mean: f64,
    /// Their sample standard deviation (0 with one seed).
    pub sd: f64,
    /// How many seeds have a value here.
    pub n: usize,
}

/// One method of the report.
#[derive(Debug, Clone, Serialize)]
pub struct MethodSummary {
    /// Method name.
    pub name: String,
    /// The swept key, if it sweeps.
    pub sweep_key: Option<String>,
    /// `ok`, or `missing` when none of its runs has a value of the metric.
    pub status: &'static str,
    /// The best sweep value (highest mean final score; the first on ties; None without a sweep
    /// or without data).
    pub best_value: Option<serde_json::Value>,
    /// That value for people.
    pub best_label: Option<String>,
    /// The scores at the best value (without data: none, of the grid's seeds).
    #[serde(flatten)]
    pub scores: Scores,
    /// Every sweep value, in file order.
    pub values: Vec<ValueSummary>,
    /// Mean curve over seeds at the best value, per metric (the main one and the extras).
    pub curves: BTreeMap<String, Vec<CurvePoint>>,
    /// Index into `values` of the best one.
    #[serde(skip)]
    pub best: Option<usize>,
    /// Drawn as a level line at its final score ([`super::spec::MethodSpec::final_only`]).
    pub final_only: bool,
}

/// The whole report, as `report.json` holds it.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Experiment name.
    pub experiment: String,
    /// The metric ranked by.
    pub metric: String,
    /// Further metrics reported.
    pub extra_metrics: Vec<String>,
    /// Values averaged into a run's final score.
    pub final_window: usize,
    /// Methods in file order.
    pub methods: Vec<MethodSummary>,
    /// Methods without any data.
    pub missing: Vec<String>,
    /// The method every other one is paired with: the leader ([`Report::leader`]) unless
    /// [`Report::pair_against`] chose another.
    pub reference: Option<String>,
    /// Every other method with data, paired with the reference seed by seed, in file order.
    pub paired: Vec<Paired>,
    /// What the reader should know (incomplete runs, unknown metrics, runs without data).
    pub warnings: Vec<String>,
}

/// One method against the reference, both at their best sweep values, on the seeds both have.
#[derive(Debug, Clone, Serialize)]
pub struct Paired {
    /// The method compared with the reference.
    pub method: String,
    /// Per metric (the main one and the extras): the reference's final score minus the method's,
    /// seed by seed.
    pub metrics: BTreeMap<String, PairedDiff>,
}

/// The per-seed differences reference − method of one metric.
#[derive(Debug, Clone, Serialize)]
pub struct PairedDiff {
    /// Mean and sample standard deviation of the differences; `n` seeds paired.
    pub diff: Stat,
    /// On how many of those seeds the reference scored higher.
    pub reference_higher: usize,
}

impl PairedDiff {
    /// `+0.046 ± 0.012, 3 of 3` (the reference higher on 3 of 3 seeds), or `–` without a pair.
    pub fn text(&self) -> String {
        match (self.diff.mean, self.diff.sd) {
            (Some(m), Some(s)) => format!("{m:+.3} ± {s:.3}, {} of {}", self.reference_higher, self.diff.n),
            (Some(m), None) => format!("{m:+.3}, {} of 1", self.reference_higher),
            _ => "–".into(),
        }
    }
}

/// Final scores by seed of the runs at a method's best sweep value: of the main metric, or of
/// extra metric `extra`.
fn finals_by_seed(m: &MethodSummary, extra: Option<&str>) -> BTreeMap<u64, f64> {
    let Some(best) = m.best else { return BTreeMap::new() };
    m.values[best]
        .runs
        .iter()
        .filter_map(|r| {
            let v = match extra {
                None => r.final_metric,
                Some(e) => r.final_extras.get(e).copied().flatten(),
            };
            v.map(|v| (r.seed, v))
        })
        .collect()
}

/// Every method with data but `methods[reference]`, paired with it seed by seed.
fn pair_with(methods: &[MethodSummary], reference: usize, metric: &str, extras: &[String]) -> Vec<Paired> {
    // Per metric: its name, the extra-metric key, and the reference's finals by seed.
    let keys: Vec<(&str, Option<&str>, BTreeMap<u64, f64>)> = std::iter::once((metric, None))
        .chain(extras.iter().map(|e| (e.as_str(), Some(e.as_str()))))
        .map(|(name, extra)| (name, extra, finals_by_seed(&methods[reference], extra)))
        .collect();
    methods
        .iter()
        .enumerate()
        .filter(|(i, m)| *i != reference && m.best.is_some())
        .map(|(_, m)| Paired {
            method: m.name.clone(),
            metrics: keys
                .iter()
                .map(|(name, extra, ours)| {
                    let theirs = finals_by_seed(m, *extra);
                    let diffs: Vec<f64> =
                        ours.iter().filter_map(|(seed, a)| theirs.get(seed).map(|b| a - b)).collect();
                    let reference_higher = diffs.iter().filter(|d| **d > 0.0).count();
                    (name.to_string(), PairedDiff { diff: Stat::of(&diffs), reference_higher })
                })
                .collect(),
        })
        .collect()
}

/// The mean curve over `runs` of `metric`: at each iteration any seed has, the mean and spread
/// of the seeds that have it.
fn mean_curve(runs: &[&RunData], metric: &str) -> Vec<CurvePoint> {
    let mut at: BTreeMap<u64, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for r in runs {
        for p in r.curves.get(metric).into_iter().flatten() {
            let e = at.entry(p.iteration).or_default();
            e.0.push(p.value);
            e.1.extend(p.env_steps);
        }
    }
    at.into_iter()
        .map(|(iteration, (values, steps))| {
            let s = Stat::of(&values);
            CurvePoint {
                iteration,
                env_steps: Stat::of(&steps).mean,
                mean: s.mean.unwrap_or(f64::NAN),
                sd: s.sd.unwrap_or(0.0),
                n: s.n,
            }
        })
        .collect()
}

fn stat_of(runs: &[&RunData], metric: &str) -> Stat {
    Stat::of(&runs.iter().filter_map(|r| r.final_score(metric)).collect::<Vec<_>>())
}

/// Summarises the runs of `file`'s grid (`runs` in grid order, as [`RunData::read`] gives them).
pub fn summarise(file: &ExperimentFile, runs: &[RunData]) -> Report {
    let mut warnings = Vec::new();
    let metric = file.metric.as_str();
    let all_metrics: Vec<&str> =
        std::iter::once(metric).chain(file.extra_metrics.iter().map(String::as_str)).collect();
    let with_records: Vec<&RunData> = runs.iter().filter(|r| !r.fields.is_empty()).collect();
    if !with_records.is_empty() {
        let seen: BTreeSet<&str> =
            with_records.iter().flat_map(|r| r.fields.iter().map(String::as_str)).collect();
        for m in &all_metrics {
            if !seen.contains(m) {
                let known: Vec<&str> = seen.iter().copied().collect();
                warnings.push(format!(
                    "metric `{m}` is in no learner iteration record of any run; the records have: {}",
                    known.join(", ")
                ));
            }
        }
    }
    for r in runs {
        let has_data = r.curves.get(metric).is_some_and(|c| !c.is_empty());
        if r.exists && !r.complete && has_data {
            let of = r.iterations_of.map(|n| n.to_string()).unwrap_or_else(|| "?".into());
            warnings.push(format!(
                "run `{}` is incomplete ({} of {of} iterations): included, and marked * in the tables",
                r.run.name, r.iterations_done
            ));
        }
    }
    let mut methods = Vec::new();
    let mut missing = Vec::new();
    for m in &file.methods {
        let of_method: Vec<&RunData> = runs.iter().filter(|r| r.run.method == m.name).collect();
        // A method without any data is warned about once, below, not once per run.
        let method_has_data = !no_run_has(&of_method, metric);
        // Sweep values in file order, each with its runs (one per seed).
        let mut groups: Vec<(Option<SweepValue>, Vec<&RunData>)> = Vec::new();
        for r in of_method {
            match groups.iter_mut().find(|(v, _)| *v == r.run.sweep) {
                Some((_, g)) => g.push(r),
                None => groups.push((r.run.sweep.clone(), vec![r])),
            }
        }
        let mut values = Vec::new();
        for (v, group) in &groups {
            let value = value_summary(file, v.as_ref(), group);
            if method_has_data {
                for r in group.iter().filter(|r| r.final_score(metric).is_none()) {
                    let why = if r.exists { "" } else { " (no directory: not run)" };
                    warnings.push(format!("run `{}` has no value of `{metric}` yet{why}", r.run.name));
                }
            }
            values.push(value);
        }
        let best = highest(values.iter().map(|v| v.scores.metric.mean));
        let curves = match best {
            Some(b) => all_metrics.iter().map(|m| (m.to_string(), mean_curve(&groups[b].1, m))).collect(),
            None => BTreeMap::new(),
        };
        if best.is_none() {
            missing.push(m.name.clone());
            warnings.push(format!(
                "method `{}` has no value of `{metric}` in any of its runs: listed as missing",
                m.name
            ));
        }
        let at_best = best.map(|b| &values[b]);
        methods.push(MethodSummary {
            name: m.name.clone(),
            sweep_key: m.sweep.as_ref().map(|s| s.key.clone()),
            status: if best.is_some() { "ok" } else { "missing" },
            best_value: at_best.and_then(|v| v.value.clone()),
            best_label: at_best.filter(|v| v.value.is_some()).map(|v| v.label.clone()),
            scores: at_best.map(|v| v.scores.clone()).unwrap_or_else(|| Scores {
                seeds_expected: file.seeds.len(),
                seeds_found: 0,
                seeds_complete: 0,
                metric: Stat::of(&[]),
                speed: Stat::of(&[]),
                extras: BTreeMap::new(),
            }),
            values,
            curves,
            best,
            final_only: m.final_only,
        });
    }
    let lead = leader_index(&methods);
    let paired = lead.map(|l| pair_with(&methods, l, metric, &file.extra_metrics)).unwrap_or_default();
    let reference = lead.map(|l| methods[l].name.clone());
    Report {
        experiment: file.name.clone(),
        metric: file.metric.clone(),
        extra_metrics: file.extra_metrics.clone(),
        final_window: FINAL_WINDOW,
        methods,
        missing,
        reference,
        paired,
        warnings,
    }
}

/// One sweep value of a method: the final scores of its seeds (`group`, one run per seed).
fn value_summary(file: &ExperimentFile, v: Option<&SweepValue>, group: &[&RunData]) -> ValueSummary {
    let metric = file.metric.as_str();
    let found: Vec<&RunData> = group.iter().copied().filter(|r| r.final_score(metric).is_some()).collect();
    let runs = group
        .iter()
        .map(|r| RunSummary {
            name: r.run.name.clone(),
            seed: r.run.seed,
            complete: r.complete,
            iterations_done: r.iterations_done,
            iterations_of: r.iterations_of,
            final_metric: r.final_score(metric),
            final_extras: file.extra_metrics.iter().map(|e| (e.clone(), r.final_score(e))).collect(),
        })
        .collect();
    ValueSummary {
        value: v.map(|v| serde_json::to_value(&v.value).unwrap_or(serde_json::Value::Null)),
        label: v.map(|v| format!("{} = {}", short_key(&v.key), v.label())).unwrap_or_else(|| "–".into()),
        scores: Scores {
            seeds_expected: group.len(),
            seeds_found: found.len(),
            seeds_complete: group.iter().filter(|r| r.complete).count(),
            metric: stat_of(&found, metric),
            speed: Stat::of(&found.iter().filter_map(|r| r.curve_mean(metric)).collect::<Vec<_>>()),
            extras: file.extra_metrics.iter().map(|e| (e.clone(), stat_of(&found, e))).collect(),
        },
        runs,
    }
}

/// The index of the highest of `means`; strictly greater, so the first of equal ones wins (None
/// if none has a value). Picks a method's best sweep value and the report's leader.
fn highest(means: impl IntoIterator<Item = Option<f64>>) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, mean) in means.into_iter().enumerate() {
        if let Some(score) = mean {
            if best.is_none_or(|(_, b)| score > b) {
                best = Some((i, score));
            }
        }
    }
    best.map(|(i, _)| i)
}

/// The index of the leader: the method with the highest mean final score (the first on ties).
fn leader_index(methods: &[MethodSummary]) -> Option<usize> {
    highest(methods.iter().map(|m| m.scores.metric.mean))
}

/// Whether none of `runs` has a value of `metric`.
fn no_run_has(runs: &[&RunData], metric: &str) -> bool {
    runs.iter().all(|r| r.curves.get(metric).is_none_or(|c| c.is_empty()))
}

/// `found/complete`, with `*` when a run counted is incomplete.
fn seeds_text(scores: &Scores, runs: &[RunSummary]) -> String {
    let incomplete = runs.iter().any(|r| r.final_metric.is_some() && !r.complete);
    let Scores { seeds_found: found, seeds_complete: complete, seeds_expected: expected, .. } = scores;
    format!("{found}/{complete} of {expected}{}", if incomplete { " *" } else { "" })
}

impl Report {
    /// The main table: one row per method at its best sweep value.
    pub fn methods_table(&self) -> String {
        let mut s = String::new();
        let mut head = format!(
            "| method | best sweep value | {0} (final, mean ± sd) | {0} (mean over the run) | seeds found/complete |",
            self.metric
        );
        let mut rule = "|---|---|---|---|---|".to_string();
        for e in &self.extra_metrics {
            head.push_str(&format!(" {e} |"));
            rule.push_str("---|");
        }
        let _ = writeln!(s, "{head}\n{rule}");
        for m in &self.methods {
            let best = match (m.status, &m.best_label) {
                ("missing", _) => "missing".to_string(),
                (_, Some(l)) => l.clone(),
                (_, None) => "–".to_string(),
            };
            let runs = m.best.map(|b| m.values[b].runs.as_slice()).unwrap_or(&[]);
            let mut row = format!(
                "| {} | {best} | {} | {} | {} |",
                m.name,
                m.scores.metric.text(),
                m.scores.speed.text(),
                seeds_text(&m.scores, runs)
            );
            for e in &self.extra_metrics {
                row.push_str(&format!(
                    " {} |",
                    m.scores.extras.get(e).map(Stat::text).unwrap_or_else(|| "–".into())
                ));
            }
            let _ = writeln!(s, "{row}");
        }
        s
    }

    /// Every sweep value of every method.
    pub fn values_table(&self) -> String {
        let mut s = format!(
            "| method | sweep value | {} (final, mean ± sd) | seeds found/complete | best |\n",
            self.metric
        );
        s.push_str("|---|---|---|---|---|\n");
        for m in &self.methods {
            for (i, v) in m.values.iter().enumerate() {
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} |",
                    m.name,
                    v.label,
                    v.scores.metric.text(),
                    seeds_text(&v.scores, &v.runs),
                    if m.best == Some(i) { "yes" } else { "" }
                );
            }
        }
        s
    }

    /// The leader's name: the method with the highest mean final score (the first on ties).
    pub fn leader(&self) -> Option<&str> {
        leader_index(&self.methods).map(|i| self.methods[i].name.as_str())
    }

    /// Pairs every method with `method` instead of the leader; an unknown method, or one without
    /// data, is an error naming the methods that have data.
    pub fn pair_against(&mut self, method: &str) -> Result<()> {
        let with_data: Vec<&str> =
            self.methods.iter().filter(|m| m.best.is_some()).map(|m| m.name.as_str()).collect();
        let Some(i) = self.methods.iter().position(|m| m.name == method && m.best.is_some()) else {
            bail!(
                "--against {method}: no method of that name with data; methods with data: {}",
                with_data.join(", ")
            );
        };
        self.reference = Some(method.to_string());
        self.paired = pair_with(&self.methods, i, &self.metric, &self.extra_metrics);
        Ok(())
    }

    /// The reference against every other method, seed by seed (empty without a reference).
    pub fn paired_table(&self) -> String {
        let Some(reference) = &self.reference else { return String::new() };
        let metrics: Vec<&String> = std::iter::once(&self.metric).chain(&self.extra_metrics).collect();
        let mut s = "| method |".to_string();
        for m in &metrics {
            let _ = write!(s, " {m}: {reference} − method, {reference} higher on |");
        }
        let _ = writeln!(s, "\n|---|{}", "---|".repeat(metrics.len()));
        for p in &self.paired {
            let _ = write!(s, "| {} |", p.method);
            for m in &metrics {
                let _ =
                    write!(s, " {} |", p.metrics.get(*m).map(PairedDiff::text).unwrap_or_else(|| "–".into()));
            }
            s.push('\n');
        }
        s
    }

    /// `report.md`: both tables, how the numbers are made, and the warnings.
    pub fn markdown(&self) -> String {
        let mut s = format!("# Experiment `{}`\n\n", self.experiment);
        let _ = writeln!(
            s,
            "A run's final score is the mean of its last {} values of `{}` (learner `iteration` records); \
             its mean over the run, of every value after iteration 0 (how fast it learned). Per method: mean ± sample standard deviation over seeds at its best sweep value, the one \
             with the highest mean final score (the first on ties). Seeds: found (with a value) / \
             complete (every iteration) of those in the grid; `*`: an incomplete run is included.\n",
            self.final_window, self.metric
        );
        s.push_str(&self.methods_table());
        s.push_str("\n## Every sweep value\n\n");
        s.push_str(&self.values_table());
        if let Some(reference) = &self.reference {
            let why = if self.leader() == Some(reference.as_str()) {
                format!("the leader, with the highest mean final `{}`", self.metric)
            } else {
                "chosen with `--against`".to_string()
            };
            let _ = writeln!(
                s,
                "\n## Paired with `{reference}`\n\n`{reference}` is {why}. Runs of one seed meet the same \
                 evaluation goals, so each cell is `{reference}`'s final score minus the method's on the \
                 same seed, both at their best sweep values: mean ± sd over the seeds both have, and on \
                 how many of them `{reference}` is higher (for a metric where lower is better, a negative \
                 difference favours `{reference}`).\n"
            );
            s.push_str(&self.paired_table());
        }
        if !self.missing.is_empty() {
            let _ = writeln!(s, "\nMissing (no data): {}.", self.missing.join(", "));
        }
        if !self.warnings.is_empty() {
            s.push_str("\n## Warnings\n\n");
            for w in &self.warnings {
                let _ = writeln!(s, "- {w}");
            }
        }
        s
    }
}

/// The file name of `metric`'s chart.
fn chart_file(metric: &str) -> String {
    let safe: String = metric
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || "_-.".contains(c) { c } else { '_' })
        .collect();
    format!("{safe}.png")
}

/// The bands of one chart: every method at its best sweep value, mean over seeds ± one sd; a
/// [`MethodSummary::final_only`] method as a level band at its final score, spanning the
/// iterations of the others.
fn chart_bands(report: &Report, metric: &str) -> Vec<Band> {
    // Level lines span the iterations of the methods drawn as curves.
    let curves_end = report
        .methods
        .iter()
        .filter(|m| !m.final_only)
        .filter_map(|m| m.curves.get(metric)?.last().map(|p| p.iteration))
        .max();
    report
        .methods
        .iter()
        .enumerate()
        .filter_map(|(i, m)| {
            let curve = m.curves.get(metric)?;
            let points: Vec<BandPoint> = if m.final_only {
                let stat = if metric == report.metric.as_str() {
                    m.scores.metric
                } else {
                    *m.scores.extras.get(metric)?
                };
                let (y, sd) = (stat.mean?, stat.sd.unwrap_or(0.0));
                let end = curves_end.or(curve.last().map(|p| p.iteration))? as f64;
                [0.0, end].map(|x| BandPoint { x, y, low: y - sd, high: y + sd }).to_vec()
            } else {
                curve
                    .iter()
                    .map(|p| BandPoint {
                        x: p.iteration as f64,
                        y: p.mean,
                        low: p.mean - p.sd,
                        high: p.mean + p.sd,
                    })
                    .collect()
            };
            let seeds = curve.iter().map(|p| p.n).max().unwrap_or(0);
            let at = m.best_label.as_ref().map(|l| format!("{l}, ")).unwrap_or_default();
            let fin = if m.final_only { "final, " } else { "" };
            let name = format!("{} ({fin}{at}{seeds} seed{})", m.name, if seeds == 1 { "" } else { "s" });
            Some(Band { name, colour: PALETTE[i % PALETTE.len()], points })
        })
        .filter(|b| !b.points.is_empty())
        .collect()
}

/// Draws one chart per metric (the main one, then each extra): every method at its best sweep
/// value, mean over seeds with ± one standard deviation shaded. Returns the files written.
fn draw(report: &Report, dir: &Path) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let metrics = std::iter::once(&report.metric).chain(&report.extra_metrics);
    for metric in metrics {
        let bands = chart_bands(report, metric);
        if bands.is_empty() {
            continue;
        }
        // The experiment's name when it fits on the 800 px canvas (the legend names each best value).
        let title = format!("{}: {metric}, mean ± 1 sd over seeds", report.experiment);
        let title =
            if title.chars().count() <= 60 { title } else { format!("{metric}: mean ± 1 sd over seeds") };
        let path = dir.join(chart_file(metric));
        band_chart(&path, &BandChart { title: &title, x_label: "iteration", y_label: metric, lines: &bands })
            .with_context(|| format!("drawing {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

/// Runs `arcrl experiment report`: writes `report/` and prints the methods table.
pub fn run(args: ReportArgs) -> Result<()> {
    let (file, _) = super::load_output(&args.out)?;
    let metrics: Vec<String> =
        std::iter::once(file.metric.clone()).chain(file.extra_metrics.iter().cloned()).collect();
    let runs =
        file.grid().iter().map(|r| RunData::read(&args.out, r, &metrics)).collect::<Result<Vec<_>>>()?;
    let mut report = summarise(&file, &runs);
    if let Some(method) = &args.against {
        report.pair_against(method)?;
    }
    let dir = args.out.join("report");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut written = draw(&report, &dir)?;
    let md = dir.join("report.md");
    std::fs::write(&md, report.markdown())?;
    let json = dir.join("report.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)? + "\n")?;
    written.extend([md, json]);
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    print!("{}", report.methods_table());
    let names: Vec<String> = written.iter().map(|p| p.display().to_string()).collect();
    eprintln!("arcrl experiment report: wrote {}", names.join(", "));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
name = "t"
preset = "nav2d-wall"
seeds = [1, 2, 3]
extra_metrics = ["eval_return_mean"]

[[methods]]
name = "arc"
sweep = { key = "shaping.alpha", values = [1, 4, 16] }

[[methods]]
name = "sparse"

[[methods]]
name = "never"
"#;

    /// A run of the grid with `values` of the metric at iterations 1, 2, …; the extra metric is
    /// ten times the metric.
    fn data(run: &GridRun, values: &[f64], complete: bool) -> RunData {
        let points = |scale: f64| {
            values
                .iter()
                .enumerate()
                .map(|(i, &v)| MetricPoint {
                    iteration: i as u64 + 1,
                    env_steps: Some(100.0 * (i + 1) as f64),
                    value: v * scale,
                })
                .collect::<Vec<_>>()
        };
        RunData {
            run: run.clone(),
            exists: !values.is_empty(),
            complete,
            iterations_done: values.len() as u64,
            iterations_of: Some(5),
            curves: [
                ("eval_success_rate".to_string(), points(1.0)),
                ("eval_return_mean".to_string(), points(10.0)),
            ]
            .into_iter()
            .collect(),
            fields: if values.is_empty() {
                BTreeSet::new()
            } else {
                ["eval_success_rate", "eval_return_mean", "kl"].map(String::from).into()
            },
        }
    }

    #[test]
    fn final_scores_average_the_last_three_values_and_stats_use_the_sample_sd() {
        let file = ExperimentFile::parse(FILE, "t.toml").unwrap();
        let r = data(&file.grid()[0], &[0.0, 9.0, 0.3, 0.6, 0.9], true);
        assert!((r.final_score("eval_success_rate").unwrap() - 0.6).abs() < 1e-12);
        assert_eq!(data(&file.grid()[0], &[0.4], true).final_score("eval_success_rate"), Some(0.4));
        assert_eq!(data(&file.grid()[0], &[], false).final_score("eval_success_rate"), None);
        // The speed averages the whole curve; a starting point at iteration 0 is left out.
        assert!((r.curve_mean("eval_success_rate").unwrap() - 10.8 / 5.0).abs() < 1e-12);
        let mut with_start = r.clone();
        with_start
            .curves
            .get_mut("eval_success_rate")
            .unwrap()
            .insert(0, MetricPoint { iteration: 0, env_steps: Some(0.0), value: 100.0 });
        assert_eq!(with_start.curve_mean("eval_success_rate"), r.curve_mean("eval_success_rate"));
        let s = Stat::of(&[1.0, 2.0, 3.0]);
        assert_eq!((s.mean, s.sd, s.n), (Some(2.0), Some(1.0), 3));
        assert_eq!(Stat::of(&[2.0]).sd, None);
        assert_eq!(Stat::of(&[2.0]).text(), "2.000 (1 seed)");
        assert_eq!(Stat::of(&[]).text(), "–");
    }

    #[test]
    fn the_best_alpha_has_the_highest_mean_final_score_and_is_reported_with_its_spread() {
        let file = ExperimentFile::parse(FILE, "t.toml").unwrap();
        let grid = file.grid();
        // arc: α=1 → 0.5 each seed; α=4 → seeds 0.8, 0.9, 1.0 (mean 0.9, sd 0.1); α=16 → 0.9, 0.9
        // and a seed not run yet (mean 0.9: a tie with α=4, which comes first).
        // sparse: 0.2 and 0.4, the second incomplete. never: nothing.
        let score = |name: &str| -> (Vec<f64>, bool) {
            match name {
                n if n.starts_with("arc-alpha1-") => (vec![0.1, 0.5, 0.5, 0.5], true),
                "arc-alpha4-s1" => (vec![0.0, 0.8, 0.8, 0.8], true),
                "arc-alpha4-s2" => (vec![0.0, 0.9, 0.9, 0.9], true),
                "arc-alpha4-s3" => (vec![0.0, 1.0, 1.0, 1.0], true),
                "arc-alpha16-s3" => (vec![], false),
                n if n.starts_with("arc-alpha16-") => (vec![0.9, 0.9, 0.9], true),
                "sparse-s1" => (vec![0.2, 0.2, 0.2], true),
                "sparse-s2" => (vec![0.4], false),
                _ => (vec![], false),
            }
        };
        let runs: Vec<RunData> = grid
            .iter()
            .map(|r| {
                let (v, c) = score(&r.name);
                data(r, &v, c)
            })
            .collect();
        let report = summarise(&file, &runs);
        let arc = &report.methods[0];
        assert_eq!(arc.best, Some(1), "α = 4 ties with α = 16 at 0.9 and comes first");
        assert_eq!(arc.best_value, Some(serde_json::json!(4)));
        assert_eq!(arc.best_label.as_deref(), Some("alpha = 4"));
        assert!(
            (arc.scores.metric.mean.unwrap() - 0.9).abs() < 1e-12
                && (arc.scores.metric.sd.unwrap() - 0.1).abs() < 1e-12
        );
        assert_eq!((arc.scores.seeds_found, arc.scores.seeds_complete, arc.scores.seeds_expected), (3, 3, 3));
        assert!((arc.scores.extras["eval_return_mean"].mean.unwrap() - 9.0).abs() < 1e-9);
        assert_eq!(arc.values.iter().map(|v| v.scores.metric.mean.unwrap()).collect::<Vec<_>>().len(), 3);
        assert_eq!((arc.values[2].scores.seeds_found, arc.values[2].scores.seeds_complete), (2, 2));
        // The mean curve over the best value's seeds.
        let c = &arc.curves["eval_success_rate"];
        assert_eq!(c.len(), 4);
        assert!((c[1].mean - 0.9).abs() < 1e-12 && (c[1].sd - 0.1).abs() < 1e-12 && c[1].n == 3);
        assert_eq!(c[3].env_steps, Some(400.0));

        let sparse = &report.methods[1];
        assert_eq!((sparse.best_value.clone(), sparse.best_label.clone()), (None, None));
        assert!((sparse.scores.metric.mean.unwrap() - 0.3).abs() < 1e-12);
        assert_eq!((sparse.scores.seeds_found, sparse.scores.seeds_complete), (2, 1));
        assert_eq!(report.missing, ["never"]);
        assert_eq!(report.methods[2].status, "missing");

        let w = report.warnings.join("\n");
        assert!(w.contains("`sparse-s2` is incomplete"), "{w}");
        assert!(w.contains("`arc-alpha16-s3` has no value"), "{w}");
        assert!(w.contains("method `never`"), "{w}");
        assert!(!w.contains("never-s1"), "a missing method is warned about once: {w}");
        let md = report.markdown();
        // The speed column: α = 4's curves average 0.6, 0.675 and 0.75 over iterations 1–4.
        assert!(
            md.contains("| arc | alpha = 4 | 0.900 ± 0.100 | 0.675 ± 0.075 | 3/3 of 3 | 9.000 ± 1.000 |"),
            "{md}"
        );
        assert!(md.contains("| sparse | – | 0.300 ± 0.141 | 0.300 ± 0.141 | 2/1 of 3 * |"), "{md}");
        assert!(md.contains("| never | missing | – | – | 0/0 of 3 |"), "{md}");
        assert!(md.contains("| arc | alpha = 4 | 0.900 ± 0.100 | 3/3 of 3 | yes |"), "{md}");

        let json: serde_json::Value = serde_json::to_value(&report).unwrap();
        assert_eq!(json["methods"][0]["best_value"], 4);
        assert_eq!(json["methods"][0]["values"][2]["runs"][2]["final_metric"], serde_json::Value::Null);

        let tmp = tempfile::tempdir().unwrap();
        let files = draw(&report, tmp.path()).unwrap();
        let names: Vec<String> =
            files.iter().map(|p| p.file_name().unwrap().to_string_lossy().into()).collect();
        assert_eq!(names, ["eval_success_rate.png", "eval_return_mean.png"]);
    }

    #[test]
    fn every_method_is_paired_with_the_leader_on_the_seeds_both_have() {
        let text = "name = \"t\"\npreset = \"nav2d-wall\"\nseeds = [1, 2, 3, 4]\n\
                    extra_metrics = [\"eval_return_mean\"]\n\
                    [[methods]]\nname = \"b\"\n[[methods]]\nname = \"a\"\n[[methods]]\nname = \"none\"\n";
        let file = ExperimentFile::parse(text, "t.toml").unwrap();
        // a: 0.5, 0.6, 0.7 and seed 4 not run (mean 0.6, the leader); b: 0.4, 0.7, 0.3, 0.9.
        let runs: Vec<RunData> = file
            .grid()
            .iter()
            .map(|r| match (r.method.as_str(), r.seed) {
                ("a", 4) | ("none", _) => data(r, &[], false),
                ("a", s) => data(r, &[0.4 + 0.1 * s as f64], true),
                (_, s) => data(r, &[[0.4, 0.7, 0.3, 0.9][s as usize - 1]], true),
            })
            .collect();
        let report = summarise(&file, &runs);
        assert_eq!((report.reference.as_deref(), report.leader()), (Some("a"), Some("a")));
        assert_eq!(report.paired.len(), 1, "the leader and a method without data are not rows");
        let p = &report.paired[0];
        assert_eq!(p.method, "b");
        // Seeds 1–3: 0.1, −0.1, 0.4; seed 4 has no leader run.
        let d = &p.metrics["eval_success_rate"];
        assert_eq!((d.diff.n, d.reference_higher), (3, 2));
        assert!((d.diff.mean.unwrap() - 0.4 / 3.0).abs() < 1e-12);
        let r = &p.metrics["eval_return_mean"];
        assert!((r.diff.mean.unwrap() - 4.0 / 3.0).abs() < 1e-9 && r.reference_higher == 2);
        let md = report.markdown();
        assert!(md.contains("## Paired with `a`") && md.contains("the leader"), "{md}");
        assert!(md.contains("| b | +0.133 ± 0.252, 2 of 3 | +1.333 ± 2.517, 2 of 3 |"), "{md}");
        let json: serde_json::Value = serde_json::to_value(&report).unwrap();
        assert_eq!(json["paired"][0]["metrics"]["eval_success_rate"]["reference_higher"], 2);

        // Against b instead: the signs turn, and a is a row.
        let mut against = report.clone();
        against.pair_against("b").unwrap();
        assert_eq!((against.reference.as_deref(), against.leader()), (Some("b"), Some("a")));
        let d = &against.paired[0].metrics["eval_success_rate"];
        assert_eq!((against.paired[0].method.as_str(), d.reference_higher), ("a", 1));
        assert!((d.diff.mean.unwrap() + 0.4 / 3.0).abs() < 1e-12);
        assert!(against.markdown().contains("chosen with `--against`"));
        // Back to the leader by name: the page says it is the leader again.
        against.pair_against("a").unwrap();
        assert!(against.markdown().contains("the leader"));
        let err = report.clone().pair_against("none").unwrap_err().to_string();
        assert!(err.contains("--against none") && err.contains("with data: b, a"), "{err}");
    }

    #[test]
    fn an_unknown_metric_is_warned_about_naming_the_fields_there_are() {
        let text = FILE
            .replace("extra_metrics = [\"eval_return_mean\"]", "extra_metrics = [\"eval_final_distance\"]");
        let file = ExperimentFile::parse(&text, "t.toml").unwrap();
        let runs: Vec<RunData> = file.grid().iter().map(|r| data(r, &[0.5], true)).collect();
        let report = summarise(&file, &runs);
        let w = report.warnings.join("\n");
        assert!(
            w.contains("`eval_final_distance` is in no learner iteration record") && w.contains("kl"),
            "{w}"
        );
    }

    #[test]
    fn runs_are_read_from_their_metrics_one_record_per_iteration() {
        let file = ExperimentFile::parse(FILE, "t.toml").unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let run = &file.grid()[0];
        let dir = RunDir::new(tmp.path().join(&run.name));
        std::fs::create_dir_all(dir.root()).unwrap();
        let line = |step: u64, v: f64| {
            format!("{{\"process\":\"learner\",\"kind\":\"iteration\",\"step\":{step},\"time\":1.0,\"env_steps\":{},\"eval_success_rate\":{v}}}\n", step * 10)
        };
        // Iteration 2 written twice (a resumed run re-writing it): the later one counts.
        let text = [
            line(1, 0.1),
            line(2, 0.2),
            line(2, 0.3),
            "{\"process\":\"learner\",\"kind\":\"iteration\",\"step\":3,\"time\":1.0}\n".into(),
        ]
        .concat();
        std::fs::write(dir.metrics(), text).unwrap();
        let r = RunData::read(tmp.path(), run, &["eval_success_rate".into()]).unwrap();
        let c = &r.curves["eval_success_rate"];
        assert_eq!(c.iter().map(|p| (p.iteration, p.value)).collect::<Vec<_>>(), [(1, 0.1), (2, 0.3)]);
        assert_eq!(c[1].env_steps, Some(20.0));
        assert_eq!((r.iterations_done, r.complete, r.exists), (3, false, true));
    }

    #[test]
    fn a_final_only_method_is_a_level_band_at_its_final_score_across_the_other_curves() {
        let text = "name = \"t\"\npreset = \"nav2d-wall\"\nseeds = [1, 2]\n\
                    [[methods]]\nname = \"trpo\"\n[[methods]]\nname = \"mpc\"\nfinal_only = true\n";
        let file = ExperimentFile::parse(text, "t.toml").unwrap();
        let grid = file.grid();
        let runs: Vec<RunData> = grid
            .iter()
            .map(|r| match (r.method.as_str(), r.seed) {
                ("trpo", _) => data(r, &[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8], true),
                (_, 1) => data(r, &[0.0, 0.2, 0.2, 0.2], true),
                _ => data(r, &[0.0, 0.4, 0.4, 0.4], true),
            })
            .collect();
        let report = summarise(&file, &runs);
        let bands = chart_bands(&report, "eval_success_rate");
        assert_eq!(bands.len(), 2);
        assert_eq!(bands[0].points.len(), 8, "the TRPO method is its curve");
        let line = &bands[1];
        assert!(line.name.contains("final"), "{}", line.name);
        let xs: Vec<f64> = line.points.iter().map(|p| p.x).collect();
        assert_eq!(xs, [0.0, 8.0], "from the start to the others' last iteration");
        let sd = (0.02f64).sqrt();
        for p in &line.points {
            assert!((p.y - 0.3).abs() < 1e-9 && (p.high - p.low - 2.0 * sd).abs() < 1e-9, "{p:?}");
        }
    }
}
