//! The paper's figure 5, perturbation analysis: from one state of a run's dataset, perturb the
//! factor that matters for control (the car's position, the ant's torso position, the pushed
//! block's position) and, separately, a secondary factor (the car's heading, the ant's joint
//! angles, the end-effector's position); embed both clouds with each representation and project
//! them together to 2-D with classical MDS.
//!
//! The number for the paper's claim, per representation: the **secondary/important spread ratio**,
//! the mean latent distance of the secondary-perturbed states from the unperturbed one divided by
//! that of the important-perturbed states. An actionable representation should move little when
//! only the secondary factor changes, so the claim is that ARC's ratio is the smallest; the raw
//! state's ratio only reflects the perturbation sizes chosen below.
//!
//! The picture (`plots/perturbation_mds.png`): one panel per representation, the two clouds in
//! two colours and the unperturbed state marked, in the representation's classical MDS plane.

use super::mds::classical_mds;
use super::{plot_states, write_summary, FiguresArgs, Subjects};
use crate::analysis::draw::{scatter_panels, LegendEntry, Mark, Rgb, ScatterPanel, BLACK_RGB, BLUE, ORANGE};
use anyhow::Result;
use arcrl_shared::config::TrainConfig;
use arcrl_shared::env::ant::joint_limits;
use arcrl_shared::rng::Rng;
use arcrl_shared::run_dir::RunDir;
use serde_json::json;

/// The two clouds around one base state.
#[derive(Debug, Clone)]
pub struct Perturbations {
    /// The unperturbed state.
    pub base: Vec<f32>,
    /// `n × state_dim`: the important factor perturbed.
    pub important: Vec<f32>,
    /// `n × state_dim`: the secondary factor perturbed.
    pub secondary: Vec<f32>,
    /// What the important factor is.
    pub important_factor: &'static str,
    /// What the secondary factor is.
    pub secondary_factor: &'static str,
}

impl Perturbations {
    /// Base, then the important cloud, then the secondary cloud (`(1 + 2n) × state_dim`).
    pub fn stacked(&self) -> Vec<f32> {
        [self.base.as_slice(), &self.important, &self.secondary].concat()
    }
}

/// `n` perturbations of each factor of `base` for environment `env`. Sizes: the success
/// threshold ε of the task for positions (the scale at which the GCP's goals differ), ±90° of
/// heading for the car, ±0.3 rad per ant joint (within its limits), ±0.3 m of end-effector.
pub fn perturb(env: &str, base: &[f32], n: usize, rng: &mut Rng) -> Result<Perturbations, String> {
    let sd = base.len();
    let mut important = Vec::with_capacity(n * sd);
    let mut secondary = Vec::with_capacity(n * sd);
    // Each factor's perturbation of a copy of the base state.
    type Perturb = fn(&mut [f32], &mut Rng);
    let (imp, sec, perturb_important, perturb_secondary): (&'static str, &'static str, Perturb, Perturb) =
        match (env, sd) {
            ("wheeled" | "wheeled-rooms", 6) => (
                "position (x, y)",
                "heading θ",
                |s, rng| {
                    s[0] = (s[0] + rng.range(-0.5, 0.5)).clamp(-1.5, 1.5);
                    s[1] = (s[1] + rng.range(-0.5, 0.5)).clamp(-1.5, 1.5);
                },
                |s, rng| {
                    let t = s[3].atan2(s[2])
                        + rng.range(-std::f32::consts::FRAC_PI_2, std::f32::consts::FRAC_PI_2);
                    (s[2], s[3]) = (t.cos(), t.sin());
                },
            ),
            ("ant", 15) => (
                "torso position (x, y)",
                "joint angles",
                |s, rng| {
                    s[0] += rng.range(-1.0, 1.0);
                    s[1] += rng.range(-1.0, 1.0);
                },
                |s, rng| {
                    for k in 0..8 {
                        let (lo, hi) = joint_limits(k);
                        s[7 + k] = (s[7 + k] + rng.range(-0.3, 0.3)).clamp(lo, hi);
                    }
                },
            ),
            ("pusher", 6) => (
                "block position (x, y)",
                "end-effector position",
                |s, rng| {
                    s[3] += rng.range(-0.3, 0.3);
                    s[4] += rng.range(-0.3, 0.3);
                },
                |s, rng| {
                    for v in &mut s[..3] {
                        *v += rng.range(-0.3, 0.3);
                    }
                    s[2] = s[2].max(0.0);
                },
            ),
            _ => {
                return Err(format!(
                    "figure 5 is defined for wheeled, ant and pusher states, not {env} ({sd}-D)"
                ))
            }
        };
    // One important then one secondary perturbation per round: the random stream's order.
    for _ in 0..n {
        for (cloud, perturb) in [(&mut important, perturb_important), (&mut secondary, perturb_secondary)] {
            let mut s = base.to_vec();
            perturb(&mut s, rng);
            cloud.extend_from_slice(&s);
        }
    }
    Ok(Perturbations {
        base: base.to_vec(),
        important,
        secondary,
        important_factor: imp,
        secondary_factor: sec,
    })
}

fn dist(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>().sqrt()
}

/// The secondary/important spread ratio of embeddings `z` (`(1 + 2n) × k`, rows as in
/// [`Perturbations::stacked`]).
pub fn spread_ratio(z: &[f32], k: usize, n: usize) -> f32 {
    let base = &z[..k];
    let mean =
        |from: usize| (from..from + n).map(|i| dist(&z[i * k..(i + 1) * k], base)).sum::<f64>() / n as f64;
    (mean(1 + n) / mean(1).max(1e-12)) as f32
}

/// Figure 5 for a wheeled, ant or pusher run: `plots/perturbation_mds.png` and `plots/figure5.json`.
pub fn figure5(args: &FiguresArgs, run: &RunDir, cfg: &TrainConfig) -> Result<()> {
    let data = arcrl_repserver::dataset::load_run_dataset(run.root(), cfg)?;
    let mut rng = Rng::new(cfg.seed ^ 0xf165);
    let base = plot_states(&data, 1, &mut rng);
    let n = args.perturbations;
    let p = perturb(&cfg.env, &base, n, &mut rng).map_err(anyhow::Error::msg)?;
    let points = p.stacked();
    eprintln!(
        "arcrl figures: figure 5 for {}: {n} perturbations of {} and of {} ({})",
        cfg.env,
        p.important_factor,
        p.secondary_factor,
        cfg.repr.method.name()
    );
    let subjects = Subjects::load(args, run, cfg, &data)?;
    let mut summary = json!({"env": cfg.env, "metric": "secondary_important_spread_ratio",
        "phi_version": subjects.phi_version, "perturbations": n, "important": p.important_factor,
        "secondary": p.secondary_factor, "base_state": base, "vae_from": subjects.vae_origin});
    // Rows as in `Perturbations::stacked`: the base, the important cloud, the secondary cloud.
    let colours: Vec<Rgb> = std::iter::repeat_n(BLUE, n).chain(std::iter::repeat_n(ORANGE, n)).collect();
    // wheeled-rooms: do the rooms cluster in each map? Its state also holds heading and
    // velocities, so raw-state clusters need not follow the rooms (the k-means the hierarchical
    // tasks use, scored against each held-out state's true room).
    let held_out =
        if cfg.env == "wheeled-rooms" { plot_states(&data, args.states, &mut rng) } else { vec![] };
    let positions: Vec<f32> = held_out.chunks_exact(6).flat_map(|s| [s[0], s[1]]).collect();
    let (mut panels, mut names) = (vec![], vec![]);
    for e in subjects.encoders() {
        let z = e.embed(&points);
        let ratio = spread_ratio(&z, e.k(), n);
        summary[e.method.name()] = json!(ratio);
        println!("secondary/important spread ratio {:>8}: {ratio:.3}", e.method.name());
        if !held_out.is_empty() {
            let purity = super::fig4::room_purity(&positions, &e.embed(&held_out), e.k(), cfg.seed ^ 0x6b6d);
            summary["room_purity"][e.method.name()] = json!(purity);
            println!("room_purity {:>8}: {purity:.3}", e.method.name());
        }
        names.push(e.method.name());
        let plane = classical_mds(&z, e.k());
        panels.push(ScatterPanel {
            title: format!("{}: secondary/important spread {ratio:.2}", e.name),
            x_label: "MDS axis 1".into(),
            y_label: "MDS axis 2".into(),
            points: plane[1..].to_vec(),
            colours: colours.clone(),
            lines: vec![],
            marked: vec![plane[0]],
        });
    }
    summary["panels"] = json!(names);
    summary["run"] = super::run_summary(run);

    std::fs::create_dir_all(run.plots())?;
    let title = format!(
        "Figure 5, {}: one state perturbed {n}× per factor, in each representation's classical MDS plane",
        cfg.env
    );
    let legend = [
        LegendEntry::new(format!("{} perturbed (important)", p.important_factor), BLUE, Mark::Dot),
        LegendEntry::new(format!("{} perturbed (secondary)", p.secondary_factor), ORANGE, Mark::Dot),
        LegendEntry::new("unperturbed state", BLACK_RGB, Mark::Cross),
    ];
    let path = run.plot("perturbation_mds.png");
    scatter_panels(&path, &title, &panels, &legend)?;
    write_summary(run, "figure5.json", &summary)?;
    eprintln!("arcrl figures: wrote {} (panels left to right: {})", path.display(), names.join(", "));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perturbations_change_only_their_factor() {
        let mut rng = Rng::new(1);
        let base = [0.2, -0.3, 1.0, 0.0, 0.1, 0.0];
        let p = perturb("wheeled", &base, 10, &mut rng).unwrap();
        for i in 0..10 {
            let (imp, sec) = (&p.important[i * 6..(i + 1) * 6], &p.secondary[i * 6..(i + 1) * 6]);
            assert_eq!(&imp[2..], &base[2..], "position perturbation moved something else");
            assert_eq!(
                (&sec[..2], &sec[4..]),
                (&base[..2], &base[4..]),
                "heading perturbation moved something else"
            );
            assert!((sec[2].hypot(sec[3]) - 1.0).abs() < 1e-5, "heading stays a unit vector");
        }
        // Equal spreads give ratio 1.
        let z = [0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
        assert!((spread_ratio(&z, 2, 1) - 1.0).abs() < 1e-6);
        assert!(perturb("nav2d-wall", &[0.0, 0.0], 3, &mut rng).is_err());
    }
}
