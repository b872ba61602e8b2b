//! Drawing a rendering: the top-down panel (obstacles, border, goals, paths, headings, bodies,
//! commanded goals), the legend column, the PNG and the GIF's frames.

use super::episodes::BODY_FRAMES;
use super::scene::Shape;
use super::{frame_steps, Scene, FRAME_DELAY_MS};
use crate::analysis::draw::{
    bounding_box, colour, decimal_ticks, equal_aspect_chart, register_font, text, titled_canvas, Frame, Mesh,
    Rgb, BLACK_RGB, GREY, PALETTE,
};
use anyhow::Result;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::ops::Range;
use std::path::Path;

/// Size of the PNG (px): the square panel and the legend column beside it.
pub(super) const PNG_SIZE: (u32, u32) = (1080, 760);
/// Width of the PNG's legend column (px).
const LEGEND_WIDTH: u32 = 340;
/// Size of the GIF (px): the panel alone, under a one-line title.
const GIF_SIZE: (u32, u32) = (480, 480);

/// Episode colours: the charts' palette without its grey (the region border's colour).
fn episode_colours() -> impl Iterator<Item = Rgb> + Clone {
    PALETTE.into_iter().filter(|c| *c != [127, 127, 127])
}

/// Colour of episode `i`.
fn episode_colour(i: usize) -> Rgb {
    episode_colours().cycle().nth(i).expect("a non-empty palette")
}

/// Sizes of one panel's parts, for the large PNG or the small GIF.
struct Sizes {
    tick_font: u32,
    axis_font: u32,
    x_label_area: u32,
    y_label_area: u32,
    line: u32,
    dot: i32,
}

const PNG_SIZES: Sizes =
    Sizes { tick_font: 14, axis_font: 16, x_label_area: 44, y_label_area: 56, line: 2, dot: 6 };
const GIF_SIZES: Sizes =
    Sizes { tick_font: 11, axis_font: 12, x_label_area: 32, y_label_area: 40, line: 2, dot: 4 };

/// The box the panel shows: the border, every obstacle, path and goal box, padded by 4 %.
fn extent(scene: &Scene) -> (Range<f64>, Range<f64>) {
    let eps = scene.view.goal_radius.unwrap_or(scene.spec.epsilon) as f64;
    let mut pts: Vec<(f64, f64)> = vec![];
    if let Some((h, _)) = scene.view.border {
        pts.extend([(-h as f64, -h as f64), (h as f64, h as f64)]);
    }
    for s in &scene.view.obstacles {
        match *s {
            Shape::Block { x0, x1, y0, y1 } => pts.extend([(x0 as f64, y0 as f64), (x1 as f64, y1 as f64)]),
            Shape::Disc { x, y, r } => {
                pts.extend([((x - r) as f64, (y - r) as f64), ((x + r) as f64, (y + r) as f64)])
            }
        }
    }
    for e in &scene.episodes {
        pts.extend(e.path.iter().copied());
        if let Some((gx, gy)) = e.goal {
            pts.extend([(gx - eps, gy - eps), (gx + eps, gy + eps)]);
        }
    }
    let (x0, x1, y0, y1) = bounding_box(pts.into_iter()).unwrap_or((-1.0, 1.0, -1.0, 1.0));
    let pad = |lo: f64, hi: f64| {
        let m = 0.04 * (hi - lo).max(1e-3);
        lo - m..hi + m
    };
    (pad(x0, x1), pad(y0, y1))
}

/// A closed polygon approximating the circle of radius `r` about `(x, y)`, in metres.
fn circle_points(x: f64, y: f64, r: f64) -> Vec<(f64, f64)> {
    (0..=64)
        .map(|k| {
            let a = k as f64 / 64.0 * std::f64::consts::TAU;
            (x + r * a.cos(), y + r * a.sin())
        })
        .collect()
}

/// The outline of the box of half side `h` about `(x, y)`, closed.
fn box_points(x: f64, y: f64, h: f64) -> Vec<(f64, f64)> {
    vec![(x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h), (x - h, y - h)]
}

/// Draws the scene on `area` as it stands after step `upto`: obstacles, border, goal boxes (filled
/// once reached), paths up to `upto` with the heading ticks passed, starts, and the agents'
/// positions at `upto` (a ring at the end of a finished episode, a dot while it runs).
fn draw_panel(
    area: &DrawingArea<BitMapBackend, Shift>,
    scene: &Scene,
    upto: usize,
    sizes: &Sizes,
) -> Result<()> {
    let frame = Frame {
        margin: 8,
        margin_right: 16,
        x_label_area: sizes.x_label_area,
        y_label_area: sizes.y_label_area,
    };
    let mut ctx = equal_aspect_chart(area, frame, extent(scene))?;
    draw_mesh(&mut ctx, sizes)?;
    let eps = scene.spec.epsilon as f64;
    let final_step = upto >= scene.spec.horizon;
    for s in &scene.view.obstacles {
        match *s {
            Shape::Block { x0, x1, y0, y1 } => {
                let corners = [(x0 as f64, y0 as f64), (x1 as f64, y1 as f64)];
                ctx.draw_series(std::iter::once(Rectangle::new(corners, BLACK.filled())))?;
            }
            Shape::Disc { x, y, r } => {
                let pts = circle_points(x as f64, y as f64, r as f64);
                ctx.draw_series(std::iter::once(Polygon::new(pts, RGBColor(70, 70, 70).filled())))?;
            }
        }
    }
    if let Some((h, _)) = scene.view.border {
        let style = colour(GREY).stroke_width(2);
        ctx.draw_series(std::iter::once(PathElement::new(box_points(0.0, 0.0, h as f64), style)))?;
    }
    for l in &scene.landmarks {
        if let Some(r) = l.radius {
            let ring = PathElement::new(circle_points(l.at.0, l.at.1, r), colour(GREY).stroke_width(2));
            ctx.draw_series(std::iter::once(ring))?;
        }
        let label = text(if l.radius.is_some() { 13 } else { 18 }).pos(Pos::new(HPos::Center, VPos::Center));
        ctx.draw_series(std::iter::once(Text::new(l.label.clone(), l.at, label)))?;
    }
    for (i, e) in scene.episodes.iter().enumerate() {
        let c = colour(episode_colour(i));
        let given = e.subgoals.iter().filter(|(t, _)| *t <= upto);
        ctx.draw_series(given.map(|(_, g)| Cross::new(*g, sizes.dot + 1, c.stroke_width(2))))?;
    }
    for (i, e) in scene.episodes.iter().enumerate() {
        let c = colour(episode_colour(i));
        if let Some((gx, gy)) = e.goal {
            let reached = e.reached_after.is_some_and(|t| t <= upto);
            let outline = match scene.view.goal_radius {
                Some(r) => circle_points(gx, gy, r as f64),
                None => box_points(gx, gy, eps),
            };
            if reached {
                ctx.draw_series(std::iter::once(Polygon::new(outline.clone(), c.mix(0.3).filled())))?;
            }
            ctx.draw_series(std::iter::once(PathElement::new(outline, c.stroke_width(2))))?;
            ctx.draw_series(std::iter::once(Cross::new((gx, gy), sizes.dot, c.stroke_width(2))))?;
            if let Some((hc, hs)) = e.goal_heading {
                let len = 1.8 * tick_length(scene);
                let nose =
                    PathElement::new(vec![(gx, gy), (gx + len * hc, gy + len * hs)], c.stroke_width(2));
                ctx.draw_series(std::iter::once(nose))?;
            }
        }
    }
    for (i, e) in scene.episodes.iter().enumerate() {
        let c = colour(episode_colour(i));
        let now = upto.min(e.path.len() - 1);
        ctx.draw_series(LineSeries::new(e.path[..=now].iter().copied(), c.stroke_width(sizes.line)))?;
        for (_, limbs) in e.bodies.iter().filter(|(t, _)| *t <= upto) {
            for [a, b] in limbs {
                let seg = vec![(a[0] as f64, a[1] as f64), (b[0] as f64, b[1] as f64)];
                ctx.draw_series(std::iter::once(PathElement::new(seg, c.mix(0.8).stroke_width(2))))?;
            }
        }
        if !e.heading.is_empty() {
            let len = tick_length(scene);
            let ticks = (0..=now).step_by(scene.tick_every).map(|t| {
                let ((x, y), (hc, hs)) = (e.path[t], e.heading[t]);
                PathElement::new(vec![(x, y), (x + len * hc, y + len * hs)], c.stroke_width(2))
            });
            ctx.draw_series(ticks)?;
        }
    }
    for (i, e) in scene.episodes.iter().enumerate() {
        let c = colour(episode_colour(i));
        let now = upto.min(e.path.len() - 1);
        ctx.draw_series(std::iter::once(Circle::new(e.path[0], sizes.dot, c.filled())))?;
        let p = e.path[now];
        if final_step {
            ctx.draw_series(std::iter::once(Circle::new(p, sizes.dot + 1, c.stroke_width(2))))?;
        } else {
            ctx.draw_series(std::iter::once(Circle::new(p, sizes.dot + 1, c.filled())))?;
            ctx.draw_series(std::iter::once(Circle::new(p, sizes.dot + 1, BLACK.stroke_width(1))))?;
            if !e.heading.is_empty() {
                let (len, (hc, hs)) = (1.8 * tick_length(scene), e.heading[now]);
                let nose = PathElement::new(vec![p, (p.0 + len * hc, p.1 + len * hs)], BLACK.stroke_width(2));
                ctx.draw_series(std::iter::once(nose))?;
            }
        }
    }
    Ok(())
}

/// Length (m) of a heading tick: 5 % of the border's side (or of the view's width without one).
fn tick_length(scene: &Scene) -> f64 {
    match scene.view.border {
        Some((h, _)) => 0.1 * h as f64,
        None => {
            let (xs, _) = extent(scene);
            0.05 * (xs.end - xs.start)
        }
    }
}

/// Grid, ticks and axis names (metres).
fn draw_mesh(
    ctx: &mut ChartContext<BitMapBackend, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    sizes: &Sizes,
) -> Result<()> {
    let (x_tick, y_tick) = (decimal_ticks(&ctx.x_range()), decimal_ticks(&ctx.y_range()));
    let mesh = Mesh {
        x_label: "x (m)",
        y_label: "y (m)",
        ticks: 7,
        font: (sizes.tick_font, sizes.axis_font),
        grey: (230, Some(245)),
    };
    mesh.draw(ctx, &x_tick, &y_tick)
}

/// How a legend row is marked.
enum Key {
    Line(Rgb),
    Dot,
    Ring,
    GoalBox,
    Wall,
    Disc,
    Border,
    Tick,
    Limbs,
    Subgoal,
    /// No mark: the row continues the one above.
    Continued,
}

/// The legend column: one row per episode (its colour and outcome), then what the marks mean.
fn draw_legend(area: &DrawingArea<BitMapBackend, Shift>, scene: &Scene) -> Result<()> {
    const ROW: i32 = 24;
    const MAX_EPISODE_ROWS: usize = 14;
    let mut rows: Vec<(Key, String)> = vec![];
    for (i, e) in scene.episodes.iter().enumerate().take(MAX_EPISODE_ROWS) {
        rows.push((Key::Line(episode_colour(i)), format!("{}: {}", i + 1, e.outcome())));
    }
    if scene.episodes.len() > MAX_EPISODE_ROWS {
        let rest = &scene.episodes[MAX_EPISODE_ROWS..];
        let reached = rest.iter().filter(|e| e.reached_after.is_some()).count();
        rows.push((
            Key::Line(GREY),
            format!("{}–{}: {reached} reached", MAX_EPISODE_ROWS + 1, scene.episodes.len()),
        ));
    }
    let eps = scene.spec.epsilon;
    let mut key: Vec<(Key, String)> = vec![(Key::Dot, "start".into()), (Key::Ring, "end".into())];
    if let (Some(r), true) = (scene.view.goal_radius, scene.episodes.iter().any(|e| e.goal.is_some())) {
        key.push((Key::GoalBox, format!("goal, reached within {r:.2} m")));
        key.push((Key::Continued, "(filled once reached)".into()));
    } else if scene.episodes.iter().any(|e| e.goal.is_some()) {
        key.push((Key::GoalBox, format!("goal, box |x − gx|, |y − gy| < ε = {eps}")));
        if scene.spec.state_dim > 2 {
            key.push((Key::Continued, "(reached: all of ‖s − g‖∞ < ε)".into()));
        } else {
            key.push((Key::Continued, "(filled once reached)".into()));
        }
    }
    if scene.view.obstacles.iter().any(|s| matches!(s, Shape::Block { .. })) {
        key.push((Key::Wall, "wall".into()));
    }
    if scene.view.obstacles.iter().any(|s| matches!(s, Shape::Disc { .. })) {
        let what =
            if scene.view.goal_radius.is_some() { "disc to avoid (−4 a step inside)" } else { "obstacle" };
        key.push((Key::Disc, what.into()));
    }
    if let Some((h, what)) = scene.view.border {
        key.push((Key::Border, format!("{what}, ±{h} m")));
    }
    if scene.heading_drawn() {
        key.push((Key::Tick, format!("heading, every {} steps (and the goal's)", scene.tick_every)));
    }
    if scene.episodes.iter().any(|e| !e.bodies.is_empty()) {
        key.push((Key::Limbs, format!("episode 1's legs, at the start and every 1/{BODY_FRAMES}")));
    }
    if scene.episodes.iter().any(|e| !e.subgoals.is_empty()) {
        key.push((Key::Subgoal, "goal the high level commanded".into()));
        key.push((Key::Continued, "(the GCP then acts for a meta-step)".into()));
    }
    if !scene.landmarks.is_empty() {
        let what = if scene.landmarks.iter().any(|l| l.radius.is_some()) {
            "waypoint k (reached in its circle)"
        } else {
            "checkpoints k of each room"
        };
        key.push((Key::Continued, format!("numbers: {what}")));
    }
    let style = text(15);
    let mut y = 22;
    area.draw_text("episodes (mean action)", &text(16).pos(Pos::new(HPos::Left, VPos::Center)), (8, y))?;
    y += ROW;
    let draw_row = |y: i32, k: &Key, label: &str| -> Result<()> {
        let (x, m) = (14, 22);
        let black = colour(BLACK_RGB);
        match k {
            Key::Line(c) => {
                area.draw(&PathElement::new(vec![(x, y), (x + m, y)], colour(*c).stroke_width(3)))?
            }
            Key::Dot => area.draw(&Circle::new((x + m / 2, y), 5, black.filled()))?,
            Key::Ring => area.draw(&Circle::new((x + m / 2, y), 6, black.stroke_width(2)))?,
            Key::GoalBox => {
                area.draw(&Rectangle::new([(x + 3, y - 8), (x + m - 3, y + 8)], black.stroke_width(2)))?;
                area.draw(&Cross::new((x + m / 2, y), 4, black.stroke_width(2)))?
            }
            Key::Continued => {}
            Key::Subgoal => area.draw(&Cross::new((x + m / 2, y), 6, black.stroke_width(2)))?,
            Key::Wall => area.draw(&Rectangle::new([(x, y - 5), (x + m, y + 5)], black.filled()))?,
            Key::Disc => area.draw(&Circle::new((x + m / 2, y), 8, RGBColor(70, 70, 70).filled()))?,
            Key::Border => {
                area.draw(&PathElement::new(vec![(x, y), (x + m, y)], colour(GREY).stroke_width(2)))?
            }
            Key::Limbs => {
                for (dx, dy) in [(-8, -6), (8, -6), (-8, 6), (8, 6)] {
                    let c = (x + m / 2, y);
                    area.draw(&PathElement::new(vec![c, (c.0 + dx, c.1 + dy)], black.stroke_width(2)))?;
                }
            }
            Key::Tick => {
                area.draw(&PathElement::new(vec![(x, y + 6), (x + m, y + 6)], black.stroke_width(1)))?;
                for dx in [3, 11, 19] {
                    area.draw(&PathElement::new(
                        vec![(x + dx, y + 6), (x + dx + 4, y - 6)],
                        black.stroke_width(2),
                    ))?;
                }
            }
        }
        area.draw_text(label, &style.pos(Pos::new(HPos::Left, VPos::Center)), (x + m + 10, y))?;
        Ok(())
    };
    for (k, label) in &rows {
        draw_row(y, k, label)?;
        y += ROW;
    }
    y += ROW / 2;
    area.draw_text("key", &text(16).pos(Pos::new(HPos::Left, VPos::Center)), (8, y))?;
    y += ROW;
    for (k, label) in &key {
        draw_row(y, k, label)?;
        y += ROW;
    }
    Ok(())
}

/// The PNG: title, the panel at the end of the episodes, the legend column.
pub(super) fn draw_png(path: &Path, scene: &Scene) -> Result<()> {
    let (root, body) = titled_canvas(path, PNG_SIZE, &scene.title, 20)?;
    let (panel, legend) = body.split_horizontally(PNG_SIZE.0 - LEGEND_WIDTH);
    draw_panel(&panel, scene, scene.spec.horizon, &PNG_SIZES)?;
    draw_legend(&legend.margin(30, 0, 0, 0), scene)?;
    root.present()?;
    Ok(())
}

/// The GIF: one frame per step of [`frame_steps`](super::frame_steps), each the panel after that step under a line
/// saying which step it is and how many episodes have reached their goal; returns the frame count.
pub(super) fn draw_gif(path: &Path, scene: &Scene, every: usize) -> Result<usize> {
    register_font()?;
    let root = BitMapBackend::gif(path, GIF_SIZE, FRAME_DELAY_MS)?.into_drawing_area();
    let steps = frame_steps(scene.spec.horizon, every);
    for &t in &steps {
        draw_frame(&root, scene, t)?;
        root.present()?;
    }
    Ok(steps.len())
}

/// One GIF frame on `root`: the panel after step `t` under a line saying which step it is and how
/// many episodes have reached their goal by then.
fn draw_frame(root: &DrawingArea<BitMapBackend, Shift>, scene: &Scene, t: usize) -> Result<()> {
    root.fill(&WHITE)?;
    let name = scene.title.split(':').next().unwrap_or_default();
    let reached = scene.episodes.iter().filter(|e| e.reached_after.is_some_and(|r| r <= t)).count();
    let line = format!("{name}: step {t}/{}, {reached}/{} reached", scene.spec.horizon, scene.episodes.len());
    let body = root.margin(4, 2, 2, 2).titled(&line, text(13))?;
    draw_panel(&body, scene, t, &GIF_SIZES)
}
