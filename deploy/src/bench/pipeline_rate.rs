//! `arcrl bench pipeline`: environment steps per second of `arcrl up` against the in-process
//! trainer, and of ARC interleaved against the GCP alone.

use super::mean_sd;
use anyhow::Result;
use arcrl_shared::env::make_env;
use std::time::Instant;

/// What one `arcrl up` run of the pipeline bench measured.
struct UpRun {
    steps_per_sec: f64,
    learner_clock_steps_per_sec: f64,
    wall_s: f64,
    batches: usize,
    /// φ refits the representation server published during the run.
    refits: usize,
}

/// One `arcrl up` of `preset` with `overrides` in a fresh directory under `tmp`.
fn up_run(preset: &str, actors: usize, overrides: &[String], dir: &std::path::Path) -> Result<UpRun> {
    use arcrl_shared::metrics::read_records;
    use arcrl_shared::run_dir::RunDir;
    let args = crate::launch::up::UpArgs {
        preset: Some(preset.into()),
        resume: None,
        actors: Some(actors),
        phi_from: None,
        overrides: overrides.to_vec(),
        listen: None,
        run_dir: Some(dir.to_path_buf()),
        verify_zero_copy: false,
        quiet: true,
        check: false,
    };
    let cfg_up = crate::launch::up::resolve(&args)?;
    let t = Instant::now();
    crate::launch::up::run_resolved(cfg_up, dir, false, true)?;
    let wall_s = t.elapsed().as_secs_f64();
    let recs = read_records(&RunDir::new(dir).metrics());
    let last = recs.iter().rev().find(|r| r.is("learner", "iteration"));
    let learner_s = last.and_then(|r| r.f64("elapsed_s")).unwrap_or(f64::NAN);
    let steps = last.and_then(|r| r.f64("env_steps")).unwrap_or(f64::NAN);
    Ok(UpRun {
        steps_per_sec: steps / wall_s,
        learner_clock_steps_per_sec: steps / learner_s,
        wall_s,
        batches: recs.iter().filter(|r| r.kind == "batch").count(),
        refits: recs.iter().filter(|r| r.is("repserver", "refit")).count(),
    })
}

pub(super) fn run(
    json: bool,
    preset: &str,
    actors: usize,
    iterations: usize,
    repeats: usize,
    mut overrides: Vec<String>,
) -> Result<()> {
    use arcrl_learner::trainer::Trainer;
    overrides.extend([
        format!("iterations={iterations}"),
        "eval_every=0".into(),
        format!("pipeline.actors={actors}"),
    ]);
    let cfg = arcrl_shared::config::load(preset, &overrides)?;
    let interleaved = cfg.repr.enabled;
    let mut gcp_only = overrides.clone();
    gcp_only.push("repr.enabled=false".into());
    let spec = make_env(&cfg.env, &cfg.env_config)?.spec().clone();
    let steps = (iterations * cfg.trajectories_per_iteration * spec.horizon) as f64;
    let (mut pipeline_ratio, mut repserver_ratio, mut repserver_learner_ratio) = (vec![], vec![], vec![]);
    let mut refits = vec![];
    let (mut inproc_sps, mut pipe_sps, mut with_sps) = (vec![], vec![], vec![]);
    let mut last = None;
    for round in 0..repeats {
        let tmp = tempfile::tempdir()?;
        let t = Instant::now();
        // The in-process trainer has no representation server: GCP-only in every case.
        let inproc_cfg = arcrl_shared::config::load(preset, &gcp_only)?;
        Trainer::new(inproc_cfg)?.run(&tmp.path().join("inproc"), |_| {})?;
        let inproc = steps / t.elapsed().as_secs_f64();
        let pipe = up_run(preset, actors, &gcp_only, &tmp.path().join("up"))?;
        pipeline_ratio.push(pipe.steps_per_sec / inproc);
        inproc_sps.push(inproc);
        pipe_sps.push(pipe.steps_per_sec);
        if interleaved {
            let with = up_run(preset, actors, &overrides, &tmp.path().join("up-arc"))?;
            repserver_ratio.push(with.steps_per_sec / pipe.steps_per_sec);
            // The GCP's own rate: env steps over the learner's clock, without start-up and the
            // wait for the final refit after the last iteration.
            repserver_learner_ratio.push(with.learner_clock_steps_per_sec / pipe.learner_clock_steps_per_sec);
            refits.push(with.refits as f64);
            with_sps.push(with.steps_per_sec);
        }
        if !json {
            let arc = repserver_ratio
                .last()
                .zip(repserver_learner_ratio.last())
                .map(|(r, l)| {
                    format!(
                        ", with ARC refits / GCP-only {r:.3} (learner clock {l:.3}, {} refits)",
                        refits[round]
                    )
                })
                .unwrap_or_default();
            eprintln!(
                "round {}/{repeats}: pipeline / in-process {:.3}{arc}",
                round + 1,
                pipeline_ratio[round]
            );
        }
        last = Some(pipe);
    }
    let pipe = last.expect("at least one round");
    let layout = arcrl_shared::rollout::RolloutLayout::for_spec(&spec, cfg.envs_per_actor());
    let bytes = pipe.batches as f64 * (layout.len() * 4) as f64;
    let (ratio, ratio_sd) = mean_sd(&pipeline_ratio);
    let with_ratio = (!repserver_ratio.is_empty()).then(|| mean_sd(&repserver_ratio));
    let with_learner_ratio = (!repserver_learner_ratio.is_empty()).then(|| mean_sd(&repserver_learner_ratio));
    let out = serde_json::json!({
        "preset": preset, "actors": actors, "iterations": iterations, "repeats": repeats,
        "inprocess_steps_per_sec": mean_sd(&inproc_sps).0, "pipeline_steps_per_sec": mean_sd(&pipe_sps).0,
        "ratio": ratio, "ratio_sd": ratio_sd, "ratios": pipeline_ratio,
        "interleaved_steps_per_sec": (!with_sps.is_empty()).then(|| mean_sd(&with_sps).0),
        "interleaved_over_gcp_only": with_ratio.map(|r| r.0), "interleaved_over_gcp_only_sd": with_ratio.map(|r| r.1),
        "interleaved_ratios": repserver_ratio,
        "interleaved_over_gcp_only_learner_clock": with_learner_ratio.map(|r| r.0),
        "interleaved_over_gcp_only_learner_clock_sd": with_learner_ratio.map(|r| r.1),
        "interleaved_refits": refits,
        "pipeline_steps_per_sec_learner_clock": pipe.learner_clock_steps_per_sec,
        "pipeline_wall_s": pipe.wall_s,
        "rollout_messages_per_sec": pipe.batches as f64 / pipe.wall_s, "rollout_bytes_per_sec": bytes / pipe.wall_s,
        "message_bytes": layout.len() * 4,
    });
    if json {
        println!("{out}");
    } else {
        let arc = with_ratio
            .zip(with_learner_ratio)
            .map(|((m, sd), (lm, lsd))| {
                format!(
                    "; with the representation server refitting beside it {:.0} steps/s, {m:.3} ± {sd:.3} of GCP-only \
                     (learner clock {lm:.3} ± {lsd:.3}; {:.1} refits a run)",
                    mean_sd(&with_sps).0,
                    mean_sd(&refits).0
                )
            })
            .unwrap_or_default();
        println!(
            "{preset}: in-process {:.0} steps/s, pipeline ({actors} actors, GCP only) {:.0} steps/s, ratio {ratio:.3} ± {ratio_sd:.3} over {repeats}{arc}; rollouts {:.1} msg/s, {:.1} MB/s",
            mean_sd(&inproc_sps).0,
            mean_sd(&pipe_sps).0,
            pipe.batches as f64 / pipe.wall_s,
            bytes / pipe.wall_s / 1e6
        );
    }
    Ok(())
}
