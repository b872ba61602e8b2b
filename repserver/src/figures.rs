//! The paper's figure 4 for `nav2d-wall` and `nav2d-rooms`: states of a run's dataset shown in
//! ARC, VAE and raw-state space, with one number per claim of the paper:
//!
//! - **wall separation** (`nav2d-wall`): among pairs of lower-half states (y < 0, where the wall
//!   has no gap) whose Euclidean distance is in [0.2, 0.4] of the region's half side, the mean
//!   latent distance of pairs on opposite sides of the wall divided by that of pairs on the same
//!   side. Raw states give ≈ 1 by construction; the paper's claim is that ARC puts the two sides
//!   clearly apart (> 1).
//! - **room clustering** (`nav2d-rooms`): the silhouette coefficient of the four rooms in latent
//!   space (1: tight separate clusters, 0: no structure). The paper's claim: the rooms form clusters.
//!
//! Every latent map is a PNG panel (states coloured by room or wall side, brighter upwards); the
//! three panels sit side by side in `plots/latent_maps.png`.

use crate::dataset::{Dataset, Split};
use crate::methods::{self, Representation};
use arcrl_shared::nn::{InferScratch, Mlp};
use arcrl_shared::repr::{Method, ReprConfig};
use arcrl_shared::rng::Rng;
use std::path::Path;

/// One representation's latent map of a set of states.
pub struct LatentMap {
    /// Method name.
    pub method: Method,
    /// `n × k` embeddings.
    pub z: Vec<f32>,
    /// Latent width.
    pub k: usize,
}

/// Embeds `states` (`n × 2`) with `net`.
pub fn embed(net: &Mlp, params: &[f32], states: &[f32]) -> Vec<f32> {
    let mut z = vec![0.0; states.len() / net.input_dim() * net.output_dim()];
    net.infer(params, states, &mut z, &mut InferScratch::default());
    z
}

/// Fits a baseline on `data` for `steps` Adam steps (in refits of `cfg.steps_per_refit`) and
/// returns it, with a progress line per refit on stderr.
pub fn fit_offline(
    method: Method,
    data: &Dataset,
    cfg: &ReprConfig,
    steps: usize,
    seed: u64,
    on_refit: &mut dyn FnMut(usize, usize, &methods::RefitReport),
) -> Box<dyn Representation> {
    let cfg = ReprConfig { method, ..cfg.clone() };
    let mut rng = Rng::new(seed);
    let mut repr = methods::make(data.state_dim, data.act_dim, &cfg, &mut rng);
    let rounds = steps.div_ceil(cfg.steps_per_refit.max(1));
    for r in 0..rounds {
        let rep = repr.refit(data, None, &mut rng);
        on_refit(r + 1, rounds, &rep);
    }
    repr
}

fn dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt()
}

/// The wall-separation ratio of a latent map of 2-D `states` in a square of half side `h`.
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

/// The room (quadrant) of a 2-D state.
fn room(x: f32, y: f32) -> usize {
    (x >= 0.0) as usize + 2 * (y >= 0.0) as usize
}

/// The silhouette coefficient of the four rooms in a latent map of 2-D `states`.
pub fn room_silhouette(states: &[f32], z: &[f32], k: usize) -> f32 {
    let n = states.len() / 2;
    let labels: Vec<usize> = (0..n).map(|i| room(states[2 * i], states[2 * i + 1])).collect();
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

/// The colour of a state: its room or wall side picks the hue, its height the brightness.
fn colour(x: f32, y: f32, rooms: bool, h: f32) -> [u8; 3] {
    const PALETTE: [[f32; 3]; 4] =
        [[0.15, 0.35, 0.85], [0.90, 0.45, 0.10], [0.10, 0.65, 0.30], [0.75, 0.15, 0.55]];
    let c = if rooms { PALETTE[room(x, y)] } else { PALETTE[(x >= 0.0) as usize] };
    let light = 0.55 + 0.45 * ((y / h + 1.0) / 2.0).clamp(0.0, 1.0);
    c.map(|v| ((v * light).clamp(0.0, 1.0) * 255.0) as u8)
}

/// Side of one square panel in pixels.
const PANEL: usize = 400;
/// Gap between panels.
const GAP: usize = 12;

/// The colour of nav2d state `i` of `states` (`n × 2`) for figure 4.
pub fn position_colour(states: &[f32], rooms: bool, h: f32) -> impl Fn(usize) -> [u8; 3] + '_ {
    move |i| colour(states[2 * i], states[2 * i + 1], rooms, h)
}

/// Draws the first two latent coordinates of each map's `n` points as one panel, point `i` in
/// `colour_of(i)`; writes an RGB PNG.
pub fn write_maps(
    path: &Path,
    n: usize,
    maps: &[LatentMap],
    colour_of: &dyn Fn(usize) -> [u8; 3],
) -> std::io::Result<()> {
    let (w, ht) = (maps.len() * PANEL + (maps.len() + 1) * GAP, PANEL + 2 * GAP);
    let mut img = vec![255u8; w * ht * 3];
    for (p, m) in maps.iter().enumerate() {
        let x0 = GAP + p * (PANEL + GAP);
        // Frame.
        for t in 0..PANEL {
            for (px, py) in
                [(x0 + t, GAP), (x0 + t, GAP + PANEL - 1), (x0, GAP + t), (x0 + PANEL - 1, GAP + t)]
            {
                img[(py * w + px) * 3..(py * w + px) * 3 + 3].copy_from_slice(&[120, 120, 120]);
            }
        }
        let coord = |i: usize, c: usize| if c < m.k { m.z[i * m.k + c] } else { 0.0 };
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for i in 0..n {
            for c in 0..2 {
                lo[c] = lo[c].min(coord(i, c));
                hi[c] = hi[c].max(coord(i, c));
            }
        }
        // Same scale on both axes, so distances in the picture are distances in latent space.
        let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-9);
        let mid = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        let inner = (PANEL - 20) as f32;
        for i in 0..n {
            let u = ((coord(i, 0) - mid[0]) / span * inner + PANEL as f32 / 2.0) as isize;
            let v = (PANEL as f32 / 2.0 - (coord(i, 1) - mid[1]) / span * inner) as isize;
            let col = colour_of(i);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (px, py) = (x0 as isize + u + dx, GAP as isize + v + dy);
                    if px > x0 as isize
                        && py > GAP as isize
                        && (px as usize) < x0 + PANEL - 1
                        && (py as usize) < GAP + PANEL - 1
                    {
                        let o = (py as usize * w + px as usize) * 3;
                        img[o..o + 3].copy_from_slice(&col);
                    }
                }
            }
        }
    }
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(file, w as u32, ht as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(std::io::Error::other)?;
    writer.write_image_data(&img).map_err(std::io::Error::other)?;
    Ok(())
}

/// Up to `n` states of the held-out trajectories (the maps show data no method trained on).
pub fn plot_states(data: &Dataset, n: usize, rng: &mut Rng) -> Vec<f32> {
    let split = if data.has(Split::HeldOut) { Split::HeldOut } else { Split::Train };
    data.sample_states(split, n, rng)
}
