//! The paper's figure 4 for `nav2d-wall` and `nav2d-rooms`: states of a run's dataset shown in
//! ARC, VAE and raw-state space, with one number per claim of the paper:
//!
//! - **wall separation** (`nav2d-wall`): among pairs of lower-half states (y < 0, where the wall
//!   has no gap) whose Euclidean distance is in [0.2, 0.4] of the region's half side, the mean
//!   latent distance of pairs on opposite sides of the wall divided by that of pairs on the same
//!   side. Raw states give ≈ 1 by construction; the paper's claim is that ARC puts the two sides
//!   clearly apart (> 1). Also taken on a uniform grid of the free space
//!   (`wall_separation_free_grid`), where no representation is judged on where the GCP went.
//! - **room clustering** (`nav2d-rooms`): the silhouette coefficient of the four rooms in latent
//!   space (1: tight separate clusters, 0: no structure), and the purity of a k-means clustering
//!   (k = 4) of the latent points against their true rooms (1: the clusters are the rooms, about
//!   0.25: unrelated to them), the clusters the paper's hierarchical policy commands. The paper's
//!   claim: the rooms form clusters. Purity is also taken on a uniform grid of the free space
//!   (`room_purity_free_grid`): the held-out states are where the GCP went, and their clumps pull
//!   k-means' centres, while the grid shows the map's rooms wherever the GCP went. The raw state
//!   scores ≈ 1 on the grid by construction (its quadrants are the rooms).
//!
//! The picture (`plots/latent_maps.png`): one panel per representation, every state coloured by
//! its position (x, y) with the same colour in every panel, so a neighbourhood can be followed
//! from the raw-state panel into the latent ones; the walls are drawn as the layout's outlines on
//! the state panel and as their image under each map on the latent panels.

use super::mds::Projection;
use super::{plot_states, write_summary, Encoder, FiguresArgs, Subjects};
use crate::analysis::draw::{
    scatter_panels, LegendEntry, Mark, Polyline, Rgb, ScatterPanel, BLACK_RGB, GREY,
};
use anyhow::{Context, Result};
use arcrl_shared::config::TrainConfig;
use arcrl_shared::env::nav2d::{Layout, Nav2d};
use arcrl_shared::env::quadrant;
use arcrl_shared::kmeans::{kmeans, purity};
use arcrl_shared::repr::Method;
use arcrl_shared::rng::Rng;
use arcrl_shared::run_dir::RunDir;
use serde_json::json;

fn dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt()
}

/// The wall-separation ratio of a latent map `z` (`n × k`) of 2-D `states` in a square of half
/// side `h`.
pub fn wall_separation(states: &[f32], z: &[f32], k: usize, h: f32) -> f32 {
    let n = states.len() / 2;
    let (mut cross, mut same) = ((0.0f64, 0usize), (0.0f64, 0usize));
    for i in 0..n {
        let (xi, yi) = (states[2 * i], states[2 * i + 1]);
        if yi >= 0.0 {
            continue;
        }
        for j in i + 1..n {
            let (xj, yj) = (states[2 * j], states[2 * j + 1]);
            let d = ((xi - xj).powi(2) + (yi - yj).powi(2)).sqrt() / h;
            if yj >= 0.0 || !(0.2..=0.4).contains(&d) {
                continue;
            }
            let dz = dist(&z[i * k..(i + 1) * k], &z[j * k..(j + 1) * k]) as f64;
            let acc = if (xi < 0.0) != (xj < 0.0) { &mut cross } else { &mut same };
            acc.0 += dz;
            acc.1 += 1;
        }
    }
    ((cross.0 / cross.1.max(1) as f64) / (same.0 / same.1.max(1) as f64).max(1e-12)) as f32
}

/// The silhouette coefficient of the four rooms in a latent map `z` (`n × k`) of 2-D `states`.
pub fn room_silhouette(states: &[f32], z: &[f32], k: usize) -> f32 {
    let n = states.len() / 2;
    let labels: Vec<usize> = (0..n).map(|i| quadrant(states[2 * i], states[2 * i + 1])).collect();
    let mut total = 0.0f64;
    for i in 0..n {
        let mut sum = [0.0f64; 4];
        let mut count = [0usize; 4];
        for j in 0..n {
            if i != j {
                sum[labels[j]] += dist(&z[i * k..(i + 1) * k], &z[j * k..(j + 1) * k]) as f64;
                count[labels[j]] += 1;
            }
        }
        let own = labels[i];
        let a = sum[own] / count[own].max(1) as f64;
        let b = (0..4)
            .filter(|&c| c != own && count[c] > 0)
            .map(|c| sum[c] / count[c] as f64)
            .fold(f64::INFINITY, f64::min);
        if b.is_finite() && count[own] > 0 {
            total += (b - a) / a.max(b).max(1e-12);
        }
    }
    (total / n as f64) as f32
}

/// k-means restarts of [`room_purity`]: enough that an unlucky seeding does not decide the number.
const PURITY_RESTARTS: usize = 10;

/// The purity against the true rooms of a k-means clustering (k = 4, `PURITY_RESTARTS`
/// restarts seeded with `seed`) of a latent map `z` (`n × k`) of 2-D `states`.
pub fn room_purity(states: &[f32], z: &[f32], k: usize, seed: u64) -> f32 {
    let rooms: Vec<usize> = states.chunks_exact(2).map(|s| quadrant(s[0], s[1])).collect();
    let clusters = kmeans(z, k, 4, PURITY_RESTARTS, &mut Rng::new(seed));
    purity(&clusters.labels, &rooms, 4, 4)
}

/// Points a side of [`free_grid`]: ~2000 free states, about as many as the held-out sample.
const FREE_GRID_SIDE: usize = 45;

/// A `side × side` grid of cell centres over the region, without those inside a wall (`n × 2`).
pub fn free_grid(env: &Nav2d, side: usize) -> Vec<f32> {
    let h = env.half_side();
    let at = |i: usize| -h + (2 * i + 1) as f32 * h / side as f32;
    (0..side * side)
        .map(|c| (at(c % side), at(c / side)))
        .filter(|&(x, y)| env.is_free(x, y))
        .flat_map(|(x, y)| [x, y])
        .collect()
}

/// Colours of the region's corners, bottom-left, bottom-right, top-left, top-right: hues far
/// apart, so the two sides of the wall (left and right) and the upper and lower halves differ.
const CORNERS: [Rgb; 4] = [[40, 90, 225], [220, 45, 40], [35, 170, 75], [240, 185, 20]];

/// The colour of position (x, y) in `[-h, h]²`: the corner colours blended bilinearly, so
/// nearby states get nearby colours and every state keeps its colour in every panel.
pub fn position_colour(x: f32, y: f32, h: f32) -> Rgb {
    let (u, v) = (((x / h + 1.0) / 2.0).clamp(0.0, 1.0), ((y / h + 1.0) / 2.0).clamp(0.0, 1.0));
    let w = [(1.0 - u) * (1.0 - v), u * (1.0 - v), (1.0 - u) * v, u * v];
    std::array::from_fn(|c| (0..4).map(|i| w[i] * CORNERS[i][c] as f32).sum::<f32>().round() as u8)
}

/// Points every `step` along the outline of the box `[x0, x1] × [y0, y1]`, closed (`n × 2`).
fn outline(x0: f32, x1: f32, y0: f32, y1: f32, step: f32) -> Vec<f32> {
    let corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)];
    let mut out = vec![];
    for w in corners.windows(2) {
        let ((ax, ay), (bx, by)) = (w[0], w[1]);
        let n = (((bx - ax).abs() + (by - ay).abs()) / step).ceil().max(1.0) as usize;
        for i in 0..n {
            let t = i as f32 / n as f32;
            out.extend([ax + t * (bx - ax), ay + t * (by - ay)]);
        }
    }
    out.extend([x0, y0]);
    out
}

/// The wall outlines of the run's layout and the region's border, as state-space polylines with
/// the colour and width each is drawn in.
fn layout_outlines(env: &Nav2d) -> Vec<(Vec<f32>, Rgb, u32)> {
    let h = env.half_side();
    // Dense enough that the image of an outline under φ is a smooth curve.
    let step = h / 150.0;
    let mut lines = vec![(outline(-h, h, -h, h, step), GREY, 1)];
    lines.extend(env.blocks().iter().map(|b| (outline(b.x0, b.x1, b.y0, b.y1, step), BLACK_RGB, 2)));
    lines
}

/// The panel of encoder `e`: states and outlines embedded, drawn in the plane of its first two
/// latent coordinates (or of its top two principal axes when it is not 2-D).
fn panel(
    e: &Encoder,
    z: &[f32],
    outlines: &[(Vec<f32>, Rgb, u32)],
    colours: &[Rgb],
    title: String,
) -> ScatterPanel {
    let k = e.k();
    let plane = Projection::for_drawing(z, k);
    let (x_label, y_label) = match (e.method, k) {
        (Method::State, _) => ("x (m)".to_string(), "y (m)".to_string()),
        (_, 2) => ("latent 1".to_string(), "latent 2".to_string()),
        (_, k) => {
            (format!("principal axis 1 of the {k}-D latent"), format!("principal axis 2 of the {k}-D latent"))
        }
    };
    let lines = outlines
        .iter()
        .map(|(pts, colour, width)| Polyline {
            points: plane.apply(&e.embed(pts)),
            colour: *colour,
            width: *width,
        })
        .collect();
    ScatterPanel {
        title,
        x_label,
        y_label,
        points: plane.apply(z),
        colours: colours.to_vec(),
        lines,
        marked: vec![],
    }
}

/// Figure 4 for a nav2d run: `plots/latent_maps.png` and `plots/figure4.json`.
pub fn figure4(args: &FiguresArgs, run: &RunDir, cfg: &TrainConfig) -> Result<()> {
    let rooms = cfg.env == "nav2d-rooms";
    let env = Nav2d::new(if rooms { Layout::Rooms } else { Layout::Wall }, &cfg.env_config)
        .with_context(|| format!("building {} to draw its walls", cfg.env))?;
    let h = env.half_side();
    let data = arcrl_repserver::dataset::load_run_dataset(run.root(), cfg)?;
    let mut rng = Rng::new(cfg.seed ^ 0xf164);
    let states = plot_states(&data, args.states, &mut rng);
    let n = states.len() / 2;
    eprintln!("arcrl figures: {n} states of {} ({})", cfg.env, cfg.repr.method.name());
    let subjects = Subjects::load(args, run, cfg, &data)?;
    let (metric, metric_title) =
        if rooms { ("room_silhouette", "room silhouette") } else { ("wall_separation", "wall separation") };
    let colours: Vec<Rgb> = states.chunks_exact(2).map(|s| position_colour(s[0], s[1], h)).collect();
    let outlines = layout_outlines(&env);

    let mut summary = json!({"env": cfg.env, "metric": metric, "phi_version": subjects.phi_version, "states": n,
        "vae_from": subjects.vae_origin});
    let (mut panels, mut names) = (vec![], vec![]);
    // The same k-means seed for every representation: only the map differs.
    let kmeans_seed = cfg.seed ^ 0x6b6d;
    let grid = free_grid(&env, FREE_GRID_SIDE);
    for e in subjects.encoders() {
        let z = e.embed(&states);
        let value =
            if rooms { room_silhouette(&states, &z, e.k()) } else { wall_separation(&states, &z, e.k(), h) };
        summary[e.method.name()] = json!(value);
        println!("{metric} {:>8}: {value:.3}", e.method.name());
        let mut title = format!("{}: {metric_title} {value:.2}", e.name);
        let z_grid = e.embed(&grid);
        let (grid_metric, on_grid) = if rooms {
            let p = room_purity(&states, &z, e.k(), kmeans_seed);
            summary["room_purity"][e.method.name()] = json!(p);
            println!("room_purity {:>8}: {p:.3}", e.method.name());
            title += &format!(", k-means purity {p:.2}");
            ("room_purity_free_grid", room_purity(&grid, &z_grid, e.k(), kmeans_seed))
        } else {
            ("wall_separation_free_grid", wall_separation(&grid, &z_grid, e.k(), h))
        };
        summary[grid_metric][e.method.name()] = json!(on_grid);
        println!("{grid_metric} {:>8}: {on_grid:.3}", e.method.name());
        names.push(e.method.name());
        panels.push(panel(&e, &z, &outlines, &colours, title));
    }
    summary["panels"] = json!(names);
    summary["run"] = super::run_summary(run);
    println!("run: {}", summary["run"]);

    std::fs::create_dir_all(run.plots())?;
    let title = format!("Figure 4, {}: {n} held-out states in each representation", cfg.env);
    let legend = [
        LegendEntry::new(
            "state, coloured by its position (x, y) as in the raw-state panel, the same in every panel",
            BLACK_RGB,
            Mark::Dots(CORNERS.to_vec()),
        ),
        LegendEntry::new("wall (and its image under each map)", BLACK_RGB, Mark::Line),
        LegendEntry::new("region border", GREY, Mark::Line),
    ];
    scatter_panels(&run.plot("latent_maps.png"), &title, &panels, &legend)?;
    write_summary(run, "figure4.json", &summary)?;
    eprintln!(
        "arcrl figures: wrote {} (panels left to right: {})",
        run.plot("latent_maps.png").display(),
        names.join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colours_follow_position() {
        assert_eq!(position_colour(-1.0, -1.0, 1.0), CORNERS[0]);
        assert_eq!(position_colour(1.0, 1.0, 1.0), CORNERS[3]);
        // Close states look alike, far ones do not.
        let d = |a: Rgb, b: Rgb| (0..3).map(|c| (a[c] as i32 - b[c] as i32).abs()).sum::<i32>();
        let (a, near, far) = (
            position_colour(-0.5, -0.8, 1.0),
            position_colour(-0.48, -0.8, 1.0),
            position_colour(0.5, -0.8, 1.0),
        );
        assert!(d(a, near) < 10 && d(a, far) > 100, "{a:?} {near:?} {far:?}");
    }

    #[test]
    fn the_free_grid_is_free_space_spread_evenly_over_the_four_rooms() {
        let env = Nav2d::new(Layout::Rooms, &Default::default()).unwrap();
        let grid = free_grid(&env, FREE_GRID_SIDE);
        let n = grid.len() / 2;
        assert!(n > 1500 && n < FREE_GRID_SIDE * FREE_GRID_SIDE, "walls take some cells: {n}");
        let mut per_room = [0usize; 4];
        for s in grid.chunks_exact(2) {
            assert!(env.is_free(s[0], s[1]), "{s:?} is inside a wall");
            per_room[quadrant(s[0], s[1])] += 1;
        }
        assert!(per_room.iter().all(|&r| r.abs_diff(n / 4) <= n / 40), "{per_room:?}");
        // The raw state's quadrants are the rooms: k-means on the grid finds them.
        assert!(room_purity(&grid, &grid, 2, 3) > 0.95);
    }

    #[test]
    fn room_purity_is_high_for_rooms_apart_and_low_for_rooms_folded_together() {
        let mut rng = Rng::new(8);
        let states: Vec<f32> = (0..2 * 800).map(|_| rng.range(-1.0, 1.0)).collect();
        // Rooms pushed apart: the four clusters are the rooms.
        let apart: Vec<f32> = states.iter().map(|&x| x + 0.5 * x.signum()).collect();
        assert_eq!(room_purity(&states, &apart, 2, 1), 1.0);
        // Every room mapped onto the same square: any four clusters mix all rooms.
        let folded: Vec<f32> = states.iter().map(|x| x.abs()).collect();
        let p = room_purity(&states, &folded, 2, 1);
        assert!(p < 0.4, "{p}");
        assert_eq!(p, room_purity(&states, &folded, 2, 1), "a fixed seed");
    }

    #[test]
    fn outlines_are_closed_and_dense() {
        let o = outline(-1.0, 1.0, -0.5, 0.5, 0.1);
        assert_eq!((&o[..2], &o[o.len() - 2..]), (&[-1.0, -0.5][..], &[-1.0, -0.5][..]));
        assert_eq!(o.len() / 2, 60 + 1);
    }
}
