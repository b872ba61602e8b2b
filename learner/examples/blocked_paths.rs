//! Where a trained GCP's deterministic rollouts on blocked pairs end: reached, stuck against the
//! wall, or elsewhere. `cargo run --release -p arcrl-learner --example blocked_paths -- <run-dir>`.

use arcrl_learner::update::blocked_pairs;
use arcrl_shared::config;
use arcrl_shared::env::{linf_distance, make_env};
use arcrl_shared::nn::checkpoint::load_policy;
use arcrl_shared::nn::Dense;
use arcrl_shared::nn::MlpWork;

fn main() -> anyhow::Result<()> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).expect("run dir"));
    let cfg = config::load(&dir.join("config.toml").display().to_string(), &[])?;
    let (policy, params, _) = load_policy(&dir.join("checkpoints/policy.safetensors"))?;
    let (starts, goals) = blocked_pairs(&cfg, 200)?.expect("walls");
    let mut env = make_env(&cfg.env, &cfg.env_config)?;
    let (mut reached, mut near_wall) = (0, 0);
    let mut work = MlpWork::default();
    for i in 0..200 {
        let (s0, g) = (&starts[2 * i..2 * i + 2], &goals[2 * i..2 * i + 2]);
        env.reset_to(s0)?;
        let mut s = s0.to_vec();
        let mut ok = false;
        let mut path = vec![];
        for _ in 0..cfg_horizon(&cfg) {
            let x = [s[0], s[1], g[0], g[1]];
            let mut a = [0.0f32; 2];
            policy.forward_rows(&params, &Dense::new(&x, 4), &mut work, &mut a);
            let r = env.step(&a, g, &mut s)?;
            ok |= r.success;
            path.push((s[0], s[1]));
        }
        if ok {
            reached += 1;
        } else if s[0].abs() < 0.1 {
            near_wall += 1;
        }
        if i < 12 {
            let p: Vec<String> = path.iter().step_by(5).map(|(x, y)| format!("({x:.2},{y:.2})")).collect();
            println!(
                "{} start ({:.2},{:.2}) goal ({:.2},{:.2}) end dist {:.2}: {}",
                if ok { "OK  " } else { "FAIL" },
                s0[0],
                s0[1],
                g[0],
                g[1],
                linf_distance(&s, g),
                p.join(" ")
            );
        }
    }
    println!("reached {reached}/200, failed ending within 0.1 of x=0: {near_wall}");
    Ok(())
}

fn cfg_horizon(cfg: &arcrl_shared::config::TrainConfig) -> usize {
    cfg.env_config.horizon.unwrap_or(50)
}
