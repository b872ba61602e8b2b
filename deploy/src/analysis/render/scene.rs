//! The scene geometry of a rendering: what the run's environment looks like from above (its
//! walls, the task's disc, the region's border) and which state coordinates are drawn.

use anyhow::{bail, Result};
use arcrl_learner::update::eval_env_config;
use arcrl_shared::config::TrainConfig;
use arcrl_shared::env::nav2d::{layout_blocks, Layout, Nav2d};
use arcrl_shared::env::reach_avoid::Geometry;
use arcrl_shared::env::Task;
use arcrl_shared::env::{ant, make_env, wheeled};

/// Something the agent cannot pass, in metres: what [`obstacles`] returns and the panel draws.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// An axis-aligned wall block `[x0, x1] × [y0, y1]`, drawn filled black.
    Block {
        /// Left face.
        x0: f32,
        /// Right face.
        x1: f32,
        /// Bottom face.
        y0: f32,
        /// Top face.
        y1: f32,
    },
    /// A disc obstacle (e.g. reach-while-avoid's disc of radius 1 m at the origin), drawn filled.
    Disc {
        /// Centre x.
        x: f32,
        /// Centre y.
        y: f32,
        /// Radius.
        r: f32,
    },
}

/// The obstacles of the run's environment, as its own layout defines them: nav2d's wall blocks,
/// wheeled-rooms' inner walls (the nav2d rooms layout in the car's region), none for the open
/// environments. The one place a new obstacle (a disc, another layout) is added to the drawing.
pub fn obstacles(cfg: &TrainConfig) -> Result<Vec<Shape>> {
    let block = |b: &arcrl_shared::env::nav2d::Block| Shape::Block { x0: b.x0, x1: b.x1, y0: b.y0, y1: b.y1 };
    let layout_shapes: Vec<Shape> = match cfg.env.as_str() {
        "nav2d-wall" | "nav2d-rooms" => {
            let layout = if cfg.env == "nav2d-rooms" { Layout::Rooms } else { Layout::Wall };
            Nav2d::new(layout, &eval_env_config(cfg))?.blocks().iter().map(block).collect()
        }
        "wheeled-rooms" => layout_blocks(Layout::Rooms, wheeled_half(cfg), 0.0).iter().map(block).collect(),
        _ => vec![],
    };
    Ok(layout_shapes.into_iter().chain(task_disc(cfg)?).collect())
}

/// Reach-while-avoid's layout, for runs of that task.
fn task_geometry(cfg: &TrainConfig) -> Result<Option<Geometry>> {
    match cfg.env_config.task {
        Some(Task::ReachAvoid) => Ok(Some(Geometry::for_env(&cfg.env, cfg.env_config.region)?)),
        Some(Task::Waypoints | Task::RoomSequence) | None => Ok(None),
    }
}

/// Reach-while-avoid's disc, for runs of that task.
fn task_disc(cfg: &TrainConfig) -> Result<Option<Shape>> {
    Ok(task_geometry(cfg)?.map(|g| Shape::Disc {
        x: g.disc_centre[0],
        y: g.disc_centre[1],
        r: g.disc_radius,
    }))
}

/// Half side of the wheeled car's region (its boundary walls stand just outside it).
fn wheeled_half(cfg: &TrainConfig) -> f32 {
    cfg.env_config.region.unwrap_or(wheeled::DEFAULT_REGION) / 2.0
}

/// How an environment is seen from above.
#[derive(Debug, Clone)]
pub(super) struct View {
    /// State (and goal) coordinates of the position drawn: the body's centre of mass.
    pub(super) pos: [usize; 2],
    /// State coordinates of (cos θ, sin θ), for bodies with a heading worth drawing.
    pub(super) heading: Option<[usize; 2]>,
    /// Half side of the square border drawn in grey, and what it is.
    pub(super) border: Option<(f32, &'static str)>,
    /// Walls and other obstacles.
    pub(super) obstacles: Vec<Shape>,
    /// Tasks whose success is a position test (reach-while-avoid): the radius around the goal
    /// position that counts as reached, drawn as a circle instead of the ε box.
    pub(super) goal_radius: Option<f32>,
}

/// The top-down view of the run's environment; refuses environments with no plane to draw.
pub(super) fn view(cfg: &TrainConfig) -> Result<View> {
    let env = make_env(&cfg.env, &eval_env_config(cfg))?;
    let Some(pos) = env.com_dims() else {
        bail!("render draws planar navigation (nav2d-wall, nav2d-rooms, wheeled, wheeled-rooms, ant); {} has no position in a plane", cfg.env);
    };
    let (heading, border) = match cfg.env.as_str() {
        "nav2d-wall" | "nav2d-rooms" => {
            let layout = if cfg.env == "nav2d-rooms" { Layout::Rooms } else { Layout::Wall };
            (None, Some((Nav2d::new(layout, &eval_env_config(cfg))?.half_side(), "region border (a wall)")))
        }
        "wheeled" | "wheeled-rooms" => (Some([2, 3]), Some((wheeled_half(cfg), "region border (a wall)"))),
        "ant" => {
            let half = cfg.env_config.region.unwrap_or(ant::REGION_SIDE) / 2.0;
            (None, Some((half, "area goals are drawn from")))
        }
        _ => (None, None),
    };
    let goal_radius = task_geometry(cfg)?.map(|g| g.success_radius);
    Ok(View { pos, heading, border, obstacles: obstacles(cfg)?, goal_radius })
}
