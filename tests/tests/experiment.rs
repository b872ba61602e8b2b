//! `arcrl experiment`: a tiny real grid through real `arcrl up` processes: dry run, run, rerun
//! (everything skipped), report; and a grid stopped by SIGTERM that the same command resumes.

use arcrl_shared::metrics::{read_records, Record};
use arcrl_shared::run_dir::RunDir;
use arcrl_tests::{arcrl, exists, learner_iterations, Start};
use std::path::Path;
use std::process::{Output, Stdio};
use std::time::{Duration, Instant};

/// Small and fast: 20 trajectories an iteration, one actor, no representation server.
const SET: &[&str] = &[
    "iterations=4",
    "trajectories_per_iteration=20",
    "eval_every=2",
    "eval_episodes=10",
    "eval_blocked_episodes=10",
    "repr.enabled=false",
    "pipeline.actors=1",
];

/// An experiment file named `name` with the common `SET` (then `more`) and `methods` (TOML).
fn experiment(name: &str, more: &[&str], methods: &str) -> String {
    let set: Vec<String> = SET.iter().chain(more).map(|s| format!("{s:?}")).collect();
    format!(
        "name = \"{name}\"\npreset = \"nav2d-wall\"\nseeds = [1]\nset = [{}]\n\n{methods}",
        set.join(", ")
    )
}

const METHODS: &str = r#"
[[methods]]
name = "a"
set = ["trpo.max_kl=0.01"]

[[methods]]
name = "b"
sweep = { key = "trpo.max_kl", values = [0.005, 0.02] }
"#;

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs `arcrl experiment <args>` to the end.
fn experiment_cmd(args: &[&str], paths: &[&Path]) -> Output {
    let mut c = arcrl();
    c.arg("experiment").args(args);
    for p in paths {
        c.arg(p);
    }
    c.output().expect("running arcrl experiment")
}

fn assert_ok(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed:\n{}\n{}",
        stdout(out),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The learner iteration steps of the run in `dir`.
fn steps(dir: &Path) -> Vec<u64> {
    learner_iterations(&read_records(&RunDir::new(dir).metrics())).iter().map(|r| r.step).collect()
}

/// The iceoryx2 prefix the run in `dir` used (its resolved config).
fn prefix_of(dir: &Path) -> String {
    let config = RunDir::new(dir).config().display().to_string();
    arcrl_shared::config::load(&config, &[]).expect("the run's config.toml").pipeline.prefix
}

#[test]
fn a_grid_runs_every_run_skips_them_on_a_rerun_and_reports_the_best_sweep_value() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("grid.toml");
    std::fs::write(&file, experiment("tiny", &[], METHODS)).unwrap();
    let out = tmp.path().join("out");
    let names = ["a-s1", "b-max_kl0.005-s1", "b-max_kl0.02-s1"];

    // A dry run says what it would do and does nothing.
    let dry = experiment_cmd(&["run", "--dry-run", "--out"], &[&out, &file]);
    assert_ok(&dry, "the dry run");
    let text = stdout(&dry);
    for n in names {
        assert!(text.contains(&format!("{n}: start")), "{n} not planned:\n{text}");
        assert!(
            text.contains(&format!("--run-dir {}", out.join(n).display())),
            "{n}'s command line:\n{text}"
        );
    }
    assert!(text.contains("--set trpo.max_kl=0.02") && text.contains("--set seed=1"), "{text}");
    assert!(!out.exists(), "the dry run created {}", out.display());

    // The grid, two runs at a time: each complete, each in its own shared-memory prefix, nothing left.
    let run = experiment_cmd(&["run", "--jobs", "2", "--out"], &[&out, &file]);
    assert_ok(&run, "the grid");
    let text = stdout(&run);
    for n in names {
        assert!(text.contains(&format!("{n} done in")) && text.contains("(ok)"), "{n}:\n{text}");
        assert_eq!(steps(&out.join(n)), [1, 2, 3, 4], "{n}'s iterations");
        assert!(RunDir::new(out.join(n)).log("up").exists(), "{n} has no logs/up.log");
    }
    let prefixes: std::collections::HashSet<String> = names.iter().map(|n| prefix_of(&out.join(n))).collect();
    assert_eq!(prefixes.len(), 3, "runs shared a prefix: {prefixes:?}");
    for p in &prefixes {
        let left = arcrl_deploy::launch::shm::leftover_files(p);
        assert!(left.is_empty(), "left behind: {left:?}");
    }
    assert_eq!(
        std::fs::read_to_string(out.join("experiment.toml")).unwrap(),
        std::fs::read_to_string(&file).unwrap()
    );

    // The same command again: every run is complete, nothing runs.
    let again = experiment_cmd(&["run", "--jobs", "2", "--out"], &[&out, &file]);
    assert_ok(&again, "the rerun");
    let text = stdout(&again);
    assert_eq!(text.matches("skipped (complete, 4 iterations)").count(), 3, "{text}");
    assert!(!text.contains("started"), "{text}");
    for n in names {
        assert_eq!(steps(&out.join(n)), [1, 2, 3, 4], "{n} ran again");
    }

    // The file changed under finished runs: refused, naming the run and the key, nothing runs.
    let changed = tmp.path().join("changed.toml");
    std::fs::write(&changed, std::fs::read_to_string(&file).unwrap().replace("0.01", "0.03")).unwrap();
    let refused = experiment_cmd(&["run", "--out"], &[&out, &changed]);
    assert!(!refused.status.success(), "a changed file ran:\n{}", stdout(&refused));
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(why.contains("a-s1") && why.contains("trpo.max_kl 0.01 then, 0.03 now"), "{why}");
    assert_eq!(steps(&out.join("a-s1")), [1, 2, 3, 4], "a-s1 ran again");

    // The report: both methods, b's best value one of its values, one seed each, the chart.
    let rep = experiment_cmd(&["report"], &[&out]);
    assert_ok(&rep, "the report");
    let table = stdout(&rep);
    assert!(table.contains("| a |") && table.contains("| b | max_kl = 0.0"), "{table}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/report.json")).unwrap()).unwrap();
    let methods = json["methods"].as_array().unwrap();
    assert_eq!(methods.iter().map(|m| m["name"].as_str().unwrap()).collect::<Vec<_>>(), ["a", "b"]);
    let best = methods[1]["best_value"].as_f64().expect("b has a best value");
    assert!([0.005, 0.02].iter().any(|v| (v - best).abs() < 1e-12), "best max_kl {best}");
    assert!(methods[0]["best_value"].is_null(), "a has no sweep");
    for m in methods {
        assert_eq!(m["status"], "ok", "{m}");
        assert_eq!((m["seeds_found"].as_u64(), m["seeds_complete"].as_u64()), (Some(1), Some(1)), "{m}");
        let mean = m["metric"]["mean"].as_f64().expect("a final score");
        assert!((0.0..=1.0).contains(&mean), "{mean}");
        assert_eq!(m["curves"]["eval_success_rate"].as_array().unwrap().len(), 2, "evaluations at 2 and 4");
    }
    assert_eq!(methods[1]["values"].as_array().unwrap().len(), 2);
    assert!(std::fs::read_to_string(out.join("report/report.md")).unwrap().contains("## Every sweep value"));
    let png = out.join("report/eval_success_rate.png");
    let decoder = png::Decoder::new(std::fs::File::open(&png).unwrap());
    let info = decoder.read_info().unwrap().info().clone();
    assert!(info.width >= 400 && info.height >= 300, "{}: {}×{}", png.display(), info.width, info.height);
}

#[test]
fn a_grid_stopped_by_sigterm_resumes_where_it_stopped() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("grid.toml");
    let methods = "[[methods]]\nname = \"long\"\n";
    std::fs::write(&file, experiment("stop", &["iterations=30", "eval_every=10"], methods)).unwrap();
    let out = tmp.path().join("out");
    let dir = out.join("long-s1");

    let mut runner = arcrl()
        .args(["experiment", "run", "--out"])
        .arg(&out)
        .arg(&file)
        .stderr(Stdio::null())
        .start("arcrl experiment run");
    let deadline = Instant::now() + Duration::from_secs(120);
    while steps(&dir).len() < 2 {
        assert!(Instant::now() < deadline, "the run never reached iteration 2");
        assert!(runner.try_wait().unwrap().is_none(), "the runner exited early");
        std::thread::sleep(Duration::from_millis(20));
    }
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(runner.id() as i32, libc::SIGTERM);
    }
    let status = runner.wait().unwrap();
    assert!(!status.success(), "an interrupted grid reports failure");
    let recs = read_records(&RunDir::new(&dir).metrics());
    let learner_pid = recs
        .iter()
        .rfind(|r: &&Record| r.is("up", "spawn") && r.str("name") == Some("learner"))
        .and_then(|r| r.get("pid").as_i64())
        .expect("the learner's spawn record") as i32;
    assert!(!exists(learner_pid), "the learner outlived the runner");
    let stopped_at = steps(&dir).len();
    assert!(stopped_at < 30, "the run finished before it was stopped");
    assert!(RunDir::new(&dir).learner_state().exists());
    let left = arcrl_deploy::launch::shm::leftover_files(&prefix_of(&dir));
    assert!(left.is_empty(), "left behind: {left:?}");

    // The same command continues the run from its checkpoint: every iteration exactly once.
    let again = experiment_cmd(&["run", "--out"], &[&out, &file]);
    assert_ok(&again, "the resumed grid");
    let text = stdout(&again);
    assert!(text.contains("started (resume at iteration"), "{text}");
    assert_eq!(steps(&dir), (1..=30).collect::<Vec<u64>>(), "stopped at {stopped_at}");
    let recs = read_records(&RunDir::new(&dir).metrics());
    assert!(recs.iter().any(|r| r.is("learner", "resume")), "no resume record");
}
