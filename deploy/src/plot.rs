//! `arcrl plot <run-dir>…`: learning-curve PNGs from `metrics.jsonl` into each run's `plots/`:
//! return, success (train and evaluation), KL, entropy, policy lag (min/mean/max) and φ's
//! validation and training loss. Drawn on a small raster with a built-in 5×7 font, so plotting
//! needs no system fonts and no plotting library.

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// Arguments of `arcrl plot`.
#[derive(Args, Debug, Clone)]
pub struct PlotArgs {
    /// Run directories (each gets its own `plots/`).
    #[arg(required = true)]
    pub run_dirs: Vec<PathBuf>,
}

/// Plots every run; a progress bar when there are several.
pub fn run(args: PlotArgs) -> Result<()> {
    let bar = ProgressBar::new(args.run_dirs.len() as u64);
    bar.set_style(ProgressStyle::with_template("{bar:40} {pos}/{len} runs {msg}").expect("a valid template"));
    if args.run_dirs.len() < 2 {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    for dir in &args.run_dirs {
        bar.set_message(dir.display().to_string());
        let written = plot_run(dir)?;
        bar.suspend(|| eprintln!("arcrl plot: {}: {}", dir.display(), written.join(", ")));
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(())
}

/// One curve: a name, a colour and (x, y) points.
struct Curve {
    name: &'static str,
    colour: [u8; 3],
    points: Vec<(f64, f64)>,
}

const BLUE: [u8; 3] = [31, 119, 180];
const ORANGE: [u8; 3] = [255, 127, 14];
const GREEN: [u8; 3] = [44, 160, 44];

/// Writes the learning curves of one run; returns the file names written.
pub fn plot_run(dir: &Path) -> Result<Vec<String>> {
    let path = dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let recs: Vec<Value> = text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    let its: Vec<&Value> =
        recs.iter().filter(|r| r["process"] == "learner" && r["kind"] == "iteration").collect();
    let refits: Vec<&Value> =
        recs.iter().filter(|r| r["process"] == "repserver" && r["kind"] == "refit").collect();
    if its.is_empty() {
        bail!("{}: no learner iterations to plot", path.display());
    }
    let series = |rows: &[&Value], x: &str, y: &str| -> Vec<(f64, f64)> {
        rows.iter().filter_map(|r| Some((r[x].as_f64()?, r[y].as_f64().filter(|v| v.is_finite())?))).collect()
    };
    let curve = |name, colour, points| Curve { name, colour, points };
    let plots_dir = dir.join("plots");
    std::fs::create_dir_all(&plots_dir)?;
    let mut figures = vec![
        (
            "return.png",
            "return per trajectory",
            vec![curve("return", BLUE, series(&its, "step", "return_mean"))],
        ),
        (
            "success.png",
            "success rate",
            vec![
                curve("train", BLUE, series(&its, "step", "success_rate")),
                curve("eval", ORANGE, series(&its, "step", "eval_success_rate")),
            ],
        ),
        ("kl.png", "kl of the trpo step", vec![curve("kl", BLUE, series(&its, "step", "kl"))]),
        ("entropy.png", "policy entropy", vec![curve("entropy", BLUE, series(&its, "step", "entropy"))]),
        (
            "lag.png",
            "policy lag (versions)",
            vec![
                curve("max", ORANGE, series(&its, "step", "lag_max")),
                curve("mean", BLUE, series(&its, "step", "lag_mean")),
                curve("min", GREEN, series(&its, "step", "lag_min")),
            ],
        ),
    ];
    if !refits.is_empty() {
        figures.push((
            "phi_loss.png",
            "phi loss by phi version",
            vec![
                curve("validation", ORANGE, series(&refits, "version", "val_loss")),
                curve("train", BLUE, series(&refits, "version", "train_loss")),
            ],
        ));
    }
    let mut written = vec![];
    for (file, title, curves) in figures {
        if curves.iter().all(|c| c.points.is_empty()) {
            continue;
        }
        let x_label = if file == "phi_loss.png" { "phi version" } else { "iteration" };
        line_plot(&plots_dir.join(file), title, x_label, &curves)?;
        written.push(file.to_string());
    }
    Ok(written)
}

const W: usize = 720;
const H: usize = 420;
const SCALE: usize = 2;
// Margins around the plot area (px).
const LEFT: usize = 96;
const RIGHT: usize = 24;
const TOP: usize = 40;
const BOTTOM: usize = 52;

/// An RGB raster.
struct Canvas {
    px: Vec<u8>,
}

impl Canvas {
    fn new() -> Self {
        Self { px: vec![255; W * H * 3] }
    }

    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < W && (y as usize) < H {
            let i = (y as usize * W + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3], thick: bool) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.set(x, y, c);
            if thick {
                self.set(x + 1, y, c);
                self.set(x, y + 1, c);
            }
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Text with its top-left corner at (x, y); returns the width drawn.
    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3]) -> i64 {
        let mut cx = x;
        for ch in s.chars() {
            let rows = glyph(ch.to_ascii_lowercase());
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0b10000 >> col) != 0 {
                        for dy in 0..SCALE {
                            for dx in 0..SCALE {
                                self.set(cx + (col * SCALE + dx) as i64, y + (r * SCALE + dy) as i64, c);
                            }
                        }
                    }
                }
            }
            cx += (6 * SCALE) as i64;
        }
        cx - x
    }

    fn save(&self, path: &Path) -> Result<()> {
        let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), W as u32, H as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(&self.px)?;
        Ok(())
    }
}

fn text_width(s: &str) -> i64 {
    (s.chars().count() * 6 * SCALE) as i64
}

/// A tick label: short, and in scientific notation for very large or small magnitudes.
fn label(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-2..1e4).contains(&a) {
        format!("{v:.1e}")
    } else if a >= 100.0 || v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// A round tick spacing (1, 2, 2.5 or 5 × 10^k) giving three to six intervals over `range`.
fn nice_step(range: f64) -> f64 {
    let raw = range / 4.0;
    let mag = 10f64.powf(raw.log10().floor());
    let m = [1.0, 2.0, 2.5, 5.0, 10.0].into_iter().find(|&m| m * mag >= raw).unwrap_or(10.0);
    m * mag
}

fn line_plot(path: &Path, title: &str, x_label: &str, curves: &[Curve]) -> Result<()> {
    let pts = curves.iter().flat_map(|c| c.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-12 {
        (y0, y1) = (y0 - 0.5, y1 + 0.5);
    }
    let (x_step, y_step) = (nice_step(x1 - x0), nice_step(y1 - y0));
    (y0, y1) = ((y0 / y_step).floor() * y_step, (y1 / y_step).ceil() * y_step);
    x0 = (x0 / x_step).floor() * x_step;
    x1 = (x1 / x_step).ceil() * x_step;
    let (pw, ph) = ((W - LEFT - RIGHT) as f64, (H - TOP - BOTTOM) as f64);
    let to_px = |x: f64, y: f64| {
        (
            (LEFT as f64 + (x - x0) / (x1 - x0) * pw).round() as i64,
            (TOP as f64 + (1.0 - (y - y0) / (y1 - y0)) * ph).round() as i64,
        )
    };
    let mut cv = Canvas::new();
    let (grey, black, light) = ([110, 110, 110], [0, 0, 0], [228, 228, 228]);
    for i in 0..=((y1 - y0) / y_step).round() as i64 {
        let fy = y0 + y_step * i as f64;
        let (_, py) = to_px(x0, fy);
        cv.line((LEFT as i64, py), ((W - RIGHT) as i64, py), light, false);
        let l = label(fy);
        cv.text(LEFT as i64 - 8 - text_width(&l), py - 7, &l, grey);
    }
    for i in 0..=((x1 - x0) / x_step).round() as i64 {
        let fx = x0 + x_step * i as f64;
        let (px, _) = to_px(fx, y0);
        cv.line((px, TOP as i64), (px, (H - BOTTOM) as i64), light, false);
        let l = label(fx);
        cv.text(px - text_width(&l) / 2, (H - BOTTOM) as i64 + 8, &l, grey);
    }
    let (l, t, r, b) = (LEFT as i64, TOP as i64, (W - RIGHT) as i64, (H - BOTTOM) as i64);
    for (p, q) in [((l, t), (r, t)), ((r, t), (r, b)), ((r, b), (l, b)), ((l, b), (l, t))] {
        cv.line(p, q, black, false);
    }
    for c in curves {
        for w in c.points.windows(2) {
            cv.line(to_px(w[0].0, w[0].1), to_px(w[1].0, w[1].1), c.colour, true);
        }
        if let [(x, y)] = c.points[..] {
            let (px, py) = to_px(x, y);
            cv.line((px - 3, py), (px + 3, py), c.colour, true);
        }
    }
    cv.text(l, 12, title, black);
    cv.text((W as i64 - text_width(x_label)) / 2, H as i64 - 22, x_label, grey);
    // Legend, right-aligned above the plot.
    let mut x = r;
    for c in curves.iter().rev().filter(|c| !c.points.is_empty()) {
        x -= text_width(c.name) + 30;
        cv.line((x, 19), (x + 18, 19), c.colour, true);
        cv.text(x + 24, 12, c.name, c.colour);
    }
    cv.save(path)
}

/// 5×7 glyphs, one row a byte (bit 4 = leftmost column); unknown characters draw as a box.
fn glyph(c: char) -> [u8; 7] {
    let rows: [&str; 7] = match c {
        '0' => ["01110", "10001", "10011", "10101", "11001", "10001", "01110"],
        '1' => ["00100", "01100", "00100", "00100", "00100", "00100", "01110"],
        '2' => ["01110", "10001", "00001", "00010", "00100", "01000", "11111"],
        '3' => ["11110", "00001", "00001", "01110", "00001", "00001", "11110"],
        '4' => ["00010", "00110", "01010", "10010", "11111", "00010", "00010"],
        '5' => ["11111", "10000", "11110", "00001", "00001", "10001", "01110"],
        '6' => ["00110", "01000", "10000", "11110", "10001", "10001", "01110"],
        '7' => ["11111", "00001", "00010", "00100", "01000", "01000", "01000"],
        '8' => ["01110", "10001", "10001", "01110", "10001", "10001", "01110"],
        '9' => ["01110", "10001", "10001", "01111", "00001", "00010", "01100"],
        '.' => ["00000", "00000", "00000", "00000", "00000", "01100", "01100"],
        '-' => ["00000", "00000", "00000", "11111", "00000", "00000", "00000"],
        '+' => ["00000", "00100", "00100", "11111", "00100", "00100", "00000"],
        '_' => ["00000", "00000", "00000", "00000", "00000", "00000", "11111"],
        '/' => ["00001", "00010", "00010", "00100", "01000", "01000", "10000"],
        '(' => ["00010", "00100", "01000", "01000", "01000", "00100", "00010"],
        ')' => ["01000", "00100", "00010", "00010", "00010", "00100", "01000"],
        ':' => ["00000", "01100", "01100", "00000", "01100", "01100", "00000"],
        ' ' => ["00000"; 7],
        'a' => ["00000", "00000", "01110", "00001", "01111", "10001", "01111"],
        'b' => ["10000", "10000", "10110", "11001", "10001", "10001", "11110"],
        'c' => ["00000", "00000", "01110", "10000", "10000", "10001", "01110"],
        'd' => ["00001", "00001", "01101", "10011", "10001", "10001", "01111"],
        'e' => ["00000", "00000", "01110", "10001", "11111", "10000", "01110"],
        'f' => ["00110", "01001", "01000", "11100", "01000", "01000", "01000"],
        'g' => ["00000", "01111", "10001", "10001", "01111", "00001", "01110"],
        'h' => ["10000", "10000", "10110", "11001", "10001", "10001", "10001"],
        'i' => ["00100", "00000", "01100", "00100", "00100", "00100", "01110"],
        'j' => ["00010", "00000", "00110", "00010", "00010", "10010", "01100"],
        'k' => ["10000", "10000", "10010", "10100", "11000", "10100", "10010"],
        'l' => ["01100", "00100", "00100", "00100", "00100", "00100", "01110"],
        'm' => ["00000", "00000", "11010", "10101", "10101", "10001", "10001"],
        'n' => ["00000", "00000", "10110", "11001", "10001", "10001", "10001"],
        'o' => ["00000", "00000", "01110", "10001", "10001", "10001", "01110"],
        'p' => ["00000", "00000", "11110", "10001", "11110", "10000", "10000"],
        'q' => ["00000", "00000", "01101", "10011", "01111", "00001", "00001"],
        'r' => ["00000", "00000", "10110", "11001", "10000", "10000", "10000"],
        's' => ["00000", "00000", "01110", "10000", "01110", "00001", "11110"],
        't' => ["01000", "01000", "11100", "01000", "01000", "01001", "00110"],
        'u' => ["00000", "00000", "10001", "10001", "10001", "10011", "01101"],
        'v' => ["00000", "00000", "10001", "10001", "10001", "01010", "00100"],
        'w' => ["00000", "00000", "10001", "10001", "10101", "10101", "01010"],
        'x' => ["00000", "00000", "10001", "01010", "00100", "01010", "10001"],
        'y' => ["00000", "00000", "10001", "10001", "01111", "00001", "01110"],
        'z' => ["00000", "00000", "11111", "00010", "00100", "01000", "11111"],
        _ => ["11111", "10001", "10001", "10001", "10001", "10001", "11111"],
    };
    rows.map(|r| u8::from_str_radix(r, 2).expect("binary glyph row"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_are_short_and_use_only_drawable_characters() {
        for (v, want) in [(0.0, "0"), (0.25, "0.25"), (150.0, "150"), (1e-5, "1.0e-5"), (2.5e6, "2.5e6")] {
            assert_eq!(label(v), want);
        }
        assert_eq!([nice_step(1.0), nice_step(60.0), nice_step(0.03)], [0.25, 20.0, 0.01]);
        let boxed = glyph('\u{1}');
        for c in "0123456789.-+e_/():abcdefghijklmnopqrstuvwxyz ".chars() {
            assert_ne!(glyph(c), boxed, "{c:?} has no glyph");
        }
    }
}
