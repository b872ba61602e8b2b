//! 2-D point navigation: `nav2d-wall` (a divider wall with a gap) and `nav2d-rooms` (four rooms
//! joined by doorways), with exact analytic wall collision.
//!
//! Markov choice: the state is the 2-D position and the control is a velocity. Each step moves the
//! point by `action · max_step` and the velocity is fully damped at the end of the step, so the
//! position alone is Markov and the paper's 2-D goal space (goal = position) is kept.
//!
//! Collision is resolved exactly by a continuous sweep: the point moves along its straight
//! segment, stops at the first wall face it meets, and slides along that face with the rest of the
//! move (normal component removed). It cannot tunnel through a wall of any thickness. The layout scales with the region side, so the same code
//! trains in a 2 m square and tests in an 8 m square.

use super::{apply_common, check_state, region_side, Env, EnvConfig, EnvError, EnvSpec};
use crate::rng::Rng;

/// Which wall layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// A vertical wall through the middle with one gap in its upper half.
    Wall,
    /// Walls along both axes making four rooms, one doorway in the middle of each wall half.
    Rooms,
}

/// An axis-aligned wall block `[x0, x1] × [y0, y1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Block {
    /// Left face.
    pub x0: f32,
    /// Right face.
    pub x1: f32,
    /// Bottom face.
    pub y0: f32,
    /// Top face.
    pub y1: f32,
}

impl Block {
    /// Strict interior: a point resting on a face (where sliding leaves it) is in free space.
    fn contains(&self, x: f32, y: f32) -> bool {
        x > self.x0 && x < self.x1 && y > self.y0 && y < self.y1
    }
}

/// Region side length (m) when the config does not set one.
pub const DEFAULT_REGION: f32 = 2.0;
/// Wall thickness as a fraction of the region side.
pub const WALL_THICKNESS: f32 = 0.05;
/// Gap / doorway width as a fraction of the region side.
pub const GAP_WIDTH: f32 = 0.2;
/// Largest displacement per step as a fraction of the region side (0.1 m in the 2 m square).
pub const MAX_STEP: f32 = 0.05;

/// The wall blocks of `layout` in a square of half-side `h`, with blocks inflated by `radius`
/// (0 for a point; the rapier cross-check uses a small ball).
pub fn layout_blocks(layout: Layout, h: f32, radius: f32) -> Vec<Block> {
    let side = 2.0 * h;
    let t = WALL_THICKNESS * side / 2.0 + radius;
    let d = GAP_WIDTH * side / 2.0 - radius;
    match layout {
        Layout::Wall => {
            // Gap centred at y = h/2: the lower corners of the two halves are far apart to an agent.
            let (g0, g1) = (h / 2.0 - d, h / 2.0 + d);
            vec![Block { x0: -t, x1: t, y0: -h, y1: g0 }, Block { x0: -t, x1: t, y0: g1, y1: h }]
        }
        Layout::Rooms => {
            let c = h / 2.0; // doorway centres at ±h/2 on each axis
            let spans = [(-h, -c - d), (-c + d, c - d), (c + d, h)];
            let mut v = Vec::new();
            for &(a, b) in &spans {
                v.push(Block { x0: -t, x1: t, y0: a, y1: b });
                v.push(Block { x0: a, x1: b, y0: -t, y1: t });
            }
            v
        }
    }
}

/// The 2-D point-navigation environment.
pub struct Nav2d {
    spec: EnvSpec,
    layout: Layout,
    half: f32,
    max_step: f32,
    /// The walls as drawn: inside the region.
    blocks: Vec<Block>,
    /// The walls as they act: `blocks` run on through the border where they meet it.
    solid: Vec<Block>,
    /// `solid` plus four slabs just outside the region, so the boundary is a wall like any other.
    obstacles: Vec<Block>,
    pos: [f32; 2],
    blocked_goal_fraction: f32,
    blocked_goal_detour: f32,
}

impl Nav2d {
    /// Builds the layout in the configured region (default 2 m square, ε = 0.1, 50 steps).
    pub fn new(layout: Layout, config: &EnvConfig) -> Result<Self, EnvError> {
        Self::with_radius(layout, config, 0.0)
    }

    /// The same for a disc of `radius` instead of a point: walls grow and the region shrinks by it.
    pub fn with_radius(layout: Layout, config: &EnvConfig, radius: f32) -> Result<Self, EnvError> {
        let name = match layout {
            Layout::Wall => "nav2d-wall",
            Layout::Rooms => "nav2d-rooms",
        };
        let side = region_side(name, config, DEFAULT_REGION)?;
        let mut spec = EnvSpec {
            name,
            state_dim: 2,
            action_dim: 2,
            goal_dim: 2,
            action_low: vec![-1.0; 2],
            action_high: vec![1.0; 2],
            horizon: 50,
            epsilon: 0.1,
            choices: None,
        };
        apply_common(&mut spec, config)?;
        let half = side / 2.0;
        let blocks = layout_blocks(layout, half, radius);
        let (h, w) = (half - radius, side);
        // Walls that meet the border run on through it. Otherwise a wall's end face and the
        // border slab's face lie on one line and a point sliding along the border passes between
        // them (interiors are open): measured, (−0.5, −0.9) pushed by (1, −1) went under the wall.
        let solid: Vec<Block> = blocks
            .iter()
            .map(|b| Block {
                x0: if b.x0 <= -h { -h - w } else { b.x0 },
                x1: if b.x1 >= h { h + w } else { b.x1 },
                y0: if b.y0 <= -h { -h - w } else { b.y0 },
                y1: if b.y1 >= h { h + w } else { b.y1 },
            })
            .collect();
        let mut obstacles = solid.clone();
        obstacles.extend([
            Block { x0: -h - w, x1: -h, y0: -h - w, y1: h + w },
            Block { x0: h, x1: h + w, y0: -h - w, y1: h + w },
            Block { x0: -h - w, x1: h + w, y0: -h - w, y1: -h },
            Block { x0: -h - w, x1: h + w, y0: h, y1: h + w },
        ]);
        let blocked_goal_fraction = config.blocked_goal_fraction.unwrap_or(0.0);
        if !(0.0..=1.0).contains(&blocked_goal_fraction) {
            return Err(EnvError::Config {
                env: name,
                key: "blocked_goal_fraction",
                reason: format!("must be in [0, 1], got {blocked_goal_fraction}"),
            });
        }
        let blocked_goal_detour = config.blocked_goal_detour.unwrap_or(BLOCKED_DETOUR);
        if !(blocked_goal_detour.is_finite() && blocked_goal_detour >= 1.0) {
            return Err(EnvError::Config {
                env: name,
                key: "blocked_goal_detour",
                reason: format!("must be a finite ratio ≥ 1, got {blocked_goal_detour}"),
            });
        }
        let max_step = config.step_length.unwrap_or(MAX_STEP * side);
        if !(max_step.is_finite() && max_step > 0.0) {
            return Err(EnvError::Config {
                env: name,
                key: "step_length",
                reason: format!("must be a finite length > 0 m, got {max_step}"),
            });
        }
        Ok(Self {
            spec,
            layout,
            half: h,
            max_step,
            blocks,
            solid,
            obstacles,
            pos: [0.0; 2],
            blocked_goal_fraction,
            blocked_goal_detour,
        })
    }

    /// The layout.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// Half the region side: the region is `[-h, h]²`.
    pub fn half_side(&self) -> f32 {
        self.half
    }

    /// Largest displacement per step (m).
    pub fn max_step(&self) -> f32 {
        self.max_step
    }

    /// The wall blocks.
    pub fn blocks(&self) -> &[Block] {
        &self.blocks
    }

    /// Whether `(x, y)` is free space (inside the region, outside every wall).
    pub fn is_free(&self, x: f32, y: f32) -> bool {
        x.abs() <= self.half && y.abs() <= self.half && !self.solid.iter().any(|b| b.contains(x, y))
    }

    fn sample_free(&self, rng: &mut Rng, out: &mut [f32]) {
        loop {
            let x = rng.range(-self.half, self.half);
            let y = rng.range(-self.half, self.half);
            if self.is_free(x, y) {
                out[0] = x;
                out[1] = y;
                return;
            }
        }
    }
}

/// Start/goal pairs whose shortest free path is at least this many times their straight-line
/// distance are "blocked": a wall stands between them and the policy must go around it.
pub const BLOCKED_DETOUR: f32 = 1.3;

impl Nav2d {
    /// Length of the shortest path from `a` to `b` through free space (walls and the region's
    /// border are obstacles). Exact for a point among axis-aligned boxes: the shortest path is a
    /// polyline through box corners, so Dijkstra on the visibility graph of the corners finds it.
    pub fn geodesic(&self, a: [f32; 2], b: [f32; 2]) -> f32 {
        // Corners pushed a hair outwards, so a path may pass them without touching the interior.
        let eps = 1e-4 * self.half;
        let mut nodes = vec![a, b];
        for blk in &self.solid {
            for (x, y) in [
                (blk.x0 - eps, blk.y0 - eps),
                (blk.x1 + eps, blk.y0 - eps),
                (blk.x0 - eps, blk.y1 + eps),
                (blk.x1 + eps, blk.y1 + eps),
            ] {
                if self.is_free(x, y) {
                    nodes.push([x, y]);
                }
            }
        }
        let n = nodes.len();
        let mut dist = vec![f32::INFINITY; n];
        let mut done = vec![false; n];
        dist[0] = 0.0;
        for _ in 0..n {
            let Some(u) = (0..n)
                .filter(|&i| !done[i] && dist[i].is_finite())
                .min_by(|&i, &j| dist[i].total_cmp(&dist[j]))
            else {
                break;
            };
            if u == 1 {
                break;
            }
            done[u] = true;
            for v in 0..n {
                if !done[v] && self.visible(nodes[u], nodes[v]) {
                    let d = dist[u]
                        + ((nodes[u][0] - nodes[v][0]).powi(2) + (nodes[u][1] - nodes[v][1]).powi(2)).sqrt();
                    dist[v] = dist[v].min(d);
                }
            }
        }
        dist[1]
    }

    /// Whether the straight segment `a → b` stays out of every wall's interior.
    fn visible(&self, a: [f32; 2], b: [f32; 2]) -> bool {
        let d = [b[0] - a[0], b[1] - a[1]];
        !self.solid.iter().any(|blk| segment_enters(a, d, blk))
    }
}

/// Whether the segment `p + t·d`, t ∈ [0, 1], passes through the open interior of `b`.
fn segment_enters(p: [f32; 2], d: [f32; 2], b: &Block) -> bool {
    let (lo, hi) = ([b.x0, b.y0], [b.x1, b.y1]);
    let (mut t0, mut t1) = (0.0f32, 1.0f32);
    for k in 0..2 {
        if d[k] == 0.0 {
            if !(p[k] > lo[k] && p[k] < hi[k]) {
                return false;
            }
            continue;
        }
        let (mut a, mut c) = ((lo[k] - p[k]) / d[k], (hi[k] - p[k]) / d[k]);
        if a > c {
            std::mem::swap(&mut a, &mut c);
        }
        t0 = t0.max(a);
        t1 = t1.min(c);
    }
    t0 < t1
}

/// Earliest contact of the point moving from `p` by `d` with block `b`: the fraction of the move
/// at which it touches, and the axis of the face it touches. Touching a face it is leaving, or
/// sliding along a face it lies on, is not a contact.
fn first_contact(p: [f32; 2], d: [f32; 2], b: &Block) -> Option<(f32, usize)> {
    let lo = [b.x0, b.y0];
    let hi = [b.x1, b.y1];
    let (mut t_enter, mut t_exit, mut axis) = (f32::NEG_INFINITY, f32::INFINITY, 0);
    for k in 0..2 {
        if d[k] == 0.0 {
            if !(p[k] > lo[k] && p[k] < hi[k]) {
                return None;
            }
            continue;
        }
        let (mut t0, mut t1) = ((lo[k] - p[k]) / d[k], (hi[k] - p[k]) / d[k]);
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
        }
        if t0 > t_enter {
            t_enter = t0;
            axis = k;
        }
        t_exit = t_exit.min(t1);
    }
    // Entering means crossing into the open interior: the entry must precede the exit strictly.
    ((0.0..1.0).contains(&t_enter) && t_enter < t_exit).then_some((t_enter, axis))
}

/// Moves the point by `d`, stopping at the first wall face it meets and sliding along it with the
/// rest of the move (the normal component is removed, as a fully damped contact would).
fn sweep(p: &mut [f32; 2], mut d: [f32; 2], blocks: &[Block]) {
    for _ in 0..3 {
        let hit = blocks
            .iter()
            .filter_map(|b| first_contact(*p, d, b).map(|(t, axis)| (t, axis, b)))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let Some((t, axis, b)) = hit else {
            p[0] += d[0];
            p[1] += d[1];
            return;
        };
        let face = if d[axis] > 0.0 { [b.x0, b.y0][axis] } else { [b.x1, b.y1][axis] };
        let other = 1 - axis;
        p[other] += t * d[other];
        p[axis] = face; // exactly on the face, no drift into the wall
        d[other] *= 1.0 - t;
        d[axis] = 0.0;
    }
}

impl Env for Nav2d {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The point itself.
    fn com_dims(&self) -> Option<[usize; 2]> {
        Some([0, 1])
    }

    /// The quadrant, in the four-rooms layout.
    fn room_of(&self, state: &[f32]) -> Option<usize> {
        (self.layout == Layout::Rooms).then(|| super::quadrant(state[0], state[1]))
    }

    fn reset(&mut self, rng: &mut Rng, state: &mut [f32]) {
        self.sample_free(rng, state);
        self.pos = [state[0], state[1]];
    }

    fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError> {
        check_state(&self.spec, state)?;
        if !self.is_free(state[0], state[1]) {
            return Err(EnvError::InvalidState {
                env: self.spec.name,
                reason: format!("({}, {}) is outside the region or inside a wall", state[0], state[1]),
            });
        }
        self.pos = [state[0], state[1]];
        Ok(())
    }

    fn state(&self, out: &mut [f32]) {
        out[..2].copy_from_slice(&self.pos);
    }

    fn advance(&mut self, action: &[f32], next_state: &mut [f32]) -> f32 {
        let d = [action[0] * self.max_step, action[1] * self.max_step];
        sweep(&mut self.pos, d, &self.obstacles);
        next_state[..2].copy_from_slice(&self.pos);
        0.0
    }

    fn sample_goal(&mut self, rng: &mut Rng, goal: &mut [f32]) {
        self.sample_free(rng, goal);
        if self.blocked_goal_fraction > 0.0 && rng.uniform() < self.blocked_goal_fraction as f64 {
            // Bounded: a start from which nothing is blocked keeps its last uniform goal.
            for _ in 0..100 {
                if self.detour_ratio(&self.pos, goal).is_some_and(|r| r >= self.blocked_goal_detour) {
                    break;
                }
                self.sample_free(rng, goal);
            }
        }
    }

    fn detour_ratio(&self, start: &[f32], goal: &[f32]) -> Option<f32> {
        let (a, b) = ([start[0], start[1]], [goal[0], goal[1]]);
        let straight = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        (straight > 0.0).then(|| self.geodesic(a, b) / straight)
    }
}

/// The same layouts simulated by rapier3d, to cross-check the analytic collision.
pub mod rapier_check {
    use super::{layout_blocks, Layout, MAX_STEP};
    use rapier3d::prelude::*;

    /// A small ball in a planar rapier world whose velocity is set each step and then damped.
    pub struct Nav2dRapier {
        world: PhysicsWorld,
        ball: RigidBodyHandle,
        max_step: f32,
    }

    impl Nav2dRapier {
        /// Ball radius (m); the analytic side inflates its walls by the same amount.
        pub const RADIUS: f32 = 0.01;
        /// Physics steps per control step: fine enough that contacts resolve within 1 mm.
        const SUBSTEPS: usize = 4;

        /// The layout in a square of side `side`.
        pub fn new(layout: Layout, side: f32) -> Self {
            let half = side / 2.0;
            let mut world = PhysicsWorld::new();
            world.gravity = Vector::ZERO;
            world.integration_parameters.dt = 0.05 / Self::SUBSTEPS as f32;
            let mut blocks = layout_blocks(layout, half, 0.0);
            let w = 0.5;
            blocks.push(super::Block { x0: -half - w, x1: -half, y0: -half - w, y1: half + w });
            blocks.push(super::Block { x0: half, x1: half + w, y0: -half - w, y1: half + w });
            blocks.push(super::Block { x0: -half, x1: half, y0: -half - w, y1: -half });
            blocks.push(super::Block { x0: -half, x1: half, y0: half, y1: half + w });
            for b in blocks {
                world.insert(
                    RigidBodyBuilder::fixed().translation(Vector::new(
                        (b.x0 + b.x1) / 2.0,
                        (b.y0 + b.y1) / 2.0,
                        0.0,
                    )),
                    ColliderBuilder::cuboid((b.x1 - b.x0) / 2.0, (b.y1 - b.y0) / 2.0, 0.5)
                        .friction(0.0)
                        .restitution(0.0),
                );
            }
            let (ball, _) = world.insert(
                RigidBodyBuilder::dynamic()
                    .locked_axes(LockedAxes::TRANSLATION_LOCKED_Z | LockedAxes::ROTATION_LOCKED)
                    .ccd_enabled(true)
                    .can_sleep(false),
                ColliderBuilder::ball(Self::RADIUS).friction(0.0).restitution(0.0),
            );
            Self { world, ball, max_step: MAX_STEP * side }
        }

        /// Puts the ball at rest at `p`.
        pub fn reset_to(&mut self, p: &[f32]) {
            let b = &mut self.world.bodies[self.ball];
            b.set_translation(Vector::new(p[0], p[1], 0.0), true);
            b.set_linvel(Vector::ZERO, true);
        }

        /// Moves with velocity `a · max_step / 0.05 s` for one control step, then stops.
        pub fn step(&mut self, a: &[f32; 2]) -> [f32; 2] {
            let v = Vector::new(a[0], a[1], 0.0) * (self.max_step / 0.05);
            for _ in 0..Self::SUBSTEPS {
                self.world.bodies[self.ball].set_linvel(v, true);
                self.world.step();
            }
            let b = &mut self.world.bodies[self.ball];
            b.set_linvel(Vector::ZERO, true);
            let t = b.translation();
            [t.x, t.y]
        }
    }
}
