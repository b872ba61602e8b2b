"""arcrl's environments and downstream tasks as gymnasium environments.

Each registered id is one of arcrl's presets: the environment and task its ``[env_config]``
describes, exactly as ``arcrl up <preset>`` trains on it. Goal-reaching environments (a new goal
every episode) observe a ``Dict`` of ``observation``, ``desired_goal`` and ``achieved_goal`` as
gymnasium-robotics does; the others (reach-while-avoid with its one fixed goal, the sequence tasks,
the pendulum) a ``Box`` of the state.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _arcrl


class Registered(NamedTuple):
    """One gymnasium id: the arcrl preset it is, and what it is."""

    id: str
    preset: str
    what: str


#: Every id ``import arcrl`` registers with gymnasium, in the order of docs/python.md.
ENVIRONMENTS: tuple[Registered, ...] = (
    Registered("arcrl/Nav2dWall-v0", "nav2d-wall", "2-D point, wall with a gap, 2 m square"),
    Registered("arcrl/Nav2dRooms-v0", "nav2d-rooms", "2-D point, four rooms, 2 m square"),
    Registered("arcrl/Nav2dWallLarge-v0", "shaping-nav2d-wall", "the wall in an 8 m square (shaping task)"),
    Registered("arcrl/Wheeled-v0", "wheeled", "differential-drive car, 3 m square"),
    Registered("arcrl/WheeledRooms-v0", "wheeled-rooms", "the car in four rooms"),
    Registered("arcrl/WheeledLarge-v0", "shaping-wheeled", "the car in an 8 m square (shaping task)"),
    Registered("arcrl/AntGoal-v0", "ant", "quadruped, start and goal in a 2 m square (the paper's)"),
    Registered("arcrl/AntGoal5m-v0", "ant-5m", "the Ant, goals in a 5 m square, starts at the origin"),
    Registered("arcrl/AntLarge-v0", "shaping-ant", "the Ant in an 8 m square (shaping task)"),
    Registered("arcrl/Pusher-v0", "pusher", "end-effector pushing a block, shaped reward"),
    Registered("arcrl/Pendulum-v0", "pendulum", "gymnasium's Pendulum-v1 dynamics, no goal"),
    Registered("arcrl/WheeledReachAvoid-v0", "features-wheeled", "reach-while-avoid on the car"),
    Registered("arcrl/AntReachAvoid-v0", "features-ant", "reach-while-avoid on the Ant (the paper's)"),
    Registered("arcrl/Nav2dWallWaypoints-v0", "hrl-nav2d-wall", "50 waypoints in turn, 2-D point"),
    Registered("arcrl/Nav2dRoomSequence-v0", "hrl-nav2d-rooms", "50 rooms in turn, 2-D point"),
    Registered("arcrl/WheeledWaypoints-v0", "hrl-wheeled", "50 waypoints in turn, the car"),
    Registered("arcrl/WheeledRoomSequence-v0", "hrl-wheeled-rooms", "50 rooms in turn, the car"),
    Registered("arcrl/AntWaypoints-v0", "hrl-ant", "50 waypoints in turn, the Ant (5 m)"),
)


def preset_of(name: str) -> str:
    """The preset behind a gymnasium id (with or without ``arcrl/``), or ``name`` itself (a preset
    name or a config file)."""
    for e in ENVIRONMENTS:
        if name in (e.id, e.id.split("/", 1)[1]):
            return e.preset
    return name


def seeds_for(seed: Any, n: int) -> list[int]:
    """Gymnasium's rule for ``n`` environments: an int seeds environment i with ``seed + i``, a
    list gives each its own; every seed an int in [0, 2**64)."""
    seeds = [seed + i for i in range(n)] if isinstance(seed, (int, np.integer)) else list(seed)
    if len(seeds) != n:
        raise ValueError(f"{len(seeds)} seeds for {n} environments")
    for s in seeds:
        if not isinstance(s, (int, np.integer)) or isinstance(s, bool) or not 0 <= int(s) < 2**64:
            raise ValueError(f"seed {s!r} is not an integer in [0, 2**64)")
    return [int(s) for s in seeds]


def spaces_of(spec: dict, goal_observation: bool) -> tuple[spaces.Space, spaces.Space]:
    """The single environment's observation and action spaces."""
    state = spaces.Box(-np.inf, np.inf, (spec["state_dim"],), np.float32)
    if goal_observation:
        goal = spaces.Box(-np.inf, np.inf, (spec["goal_dim"],), np.float32)
        observation: spaces.Space = spaces.Dict(
            {"observation": state, "desired_goal": goal, "achieved_goal": state}
        )
    else:
        observation = state
    if spec["choices"] is not None:
        action: spaces.Space = spaces.Discrete(spec["choices"])
    else:
        low = np.asarray(spec["action_low"], np.float32)
        high = np.asarray(spec["action_high"], np.float32)
        action = spaces.Box(low, high, dtype=np.float32)
    return observation, action


def goal_observation_default(spec: dict) -> bool:
    """Whether an environment observes a goal ``Dict``: it draws a goal every episode (not
    reach-while-avoid's single fixed goal, nor the goal-less tasks)."""
    return spec["goal_dim"] > 0 and spec["task"] != "reach-avoid"


class ArcrlEnv(gym.Env):
    """One arcrl environment (``gymnasium.make("arcrl/...")``), stepped in Rust.

    ``preset`` is an arcrl preset or config file, ``overrides`` ``key=value`` strings as
    ``arcrl up --set`` takes them (``env_config.horizon=50``). Actions outside the box are
    clipped, as arcrl's learners rely on; ``strict_actions=True`` raises ``ValueError`` instead.
    Episodes run the whole horizon: ``truncated`` at the last step, never ``terminated``.
    ``info["is_success"]`` is the goal test (‖s − g‖∞ < ε; reach-while-avoid: within its radius)
    where the task has a goal, ``info["in_forbidden"]`` whether the state is inside the task's
    region to stay out of (reach-while-avoid's disc).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        preset: str,
        overrides: Sequence[str] = (),
        goal_observation: bool | None = None,
        strict_actions: bool = False,
        render_mode: str | None = None,
    ):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: arcrl's environments do not render (`arcrl render` draws runs)")
        self._core = _arcrl.EnvCore(preset_of(preset), list(overrides), 1, strict_actions, False, 1)
        self.arcrl_spec: dict = self._core.spec
        self.goal_observation = goal_observation_default(self.arcrl_spec) if goal_observation is None else goal_observation
        if self.goal_observation and self.arcrl_spec["goal_dim"] == 0:
            raise ValueError(f"{self.arcrl_spec['name']}: goal_observation=True, but the task has no goal")
        self.observation_space, self.action_space = spaces_of(self.arcrl_spec, self.goal_observation)
        self.render_mode = None
        self._goal = np.zeros(self.arcrl_spec["goal_dim"], np.float32)
        self._state = np.zeros(self.arcrl_spec["state_dim"], np.float32)
        self._seeded = False
        self._discrete = self.arcrl_spec["choices"] is not None
        self._action_shape = (self.arcrl_spec["action_dim"],)

    @property
    def goal(self) -> np.ndarray:
        """The current episode's goal state (a copy); reach-while-avoid's fixed goal too."""
        return self._goal.copy()

    @property
    def state(self) -> np.ndarray:
        """The current state (a copy), whatever a wrapper makes of the observation."""
        return self._state.copy()

    @property
    def horizon(self) -> int:
        """Steps per episode."""
        return self.arcrl_spec["horizon"]

    def _observe(self, state: np.ndarray, goal: np.ndarray):
        if self.goal_observation:
            return {"observation": state, "desired_goal": goal, "achieved_goal": state.copy()}
        return state

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new episode; ``reset(seed=s)`` starts the random stream ``s`` (the same episodes
        every time), ``reset()`` continues the current stream (seeded from entropy the first
        time)."""
        super().reset(seed=seed)
        if seed is not None:
            self._core.seed(seeds_for(seed, 1))
        elif not self._seeded:
            self._core.seed([int(self.np_random.integers(2**63))])
        self._seeded = True
        states, goals = self._core.reset()
        self._goal, self._state = goals[0], states[0]
        return self._observe(states[0], goals[0].copy()), {}

    def step(self, action):
        if self._discrete:
            if not (np.ndim(action) == 0 and self.action_space.contains(int(action)) and float(action) == int(action)):
                raise ValueError(f"{self.arcrl_spec['name']}: action {action!r} is not a choice in [0, {self.action_space.n})")
            a = np.full((1, 1), int(action), np.float32)
        else:
            a = np.asarray(action)
            if a.shape != self._action_shape:
                raise ValueError(f"{self.arcrl_spec['name']}: action of shape {a.shape}, expected {self._action_shape}")
            a = a.reshape(1, -1)
        states, goals, rewards, success, truncated, _, _, forbidden = self._core.step(a)
        self._state = states[0]
        info = {"is_success": bool(success[0])} if self.arcrl_spec["goal_dim"] > 0 else {}
        if forbidden is not None:
            info["in_forbidden"] = bool(forbidden[0])
        return self._observe(states[0], goals[0]), float(rewards[0]), False, bool(truncated[0]), info

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        """The goal reward ε − ‖a − d‖∞ inside the ε-box, else 0 (gymnasium-robotics' signature,
        for hindsight relabelling): a step's reward where the environment has none of its own,
        which is all but the pusher's shaped reward."""
        r = self._core.goal_reward(achieved_goal, desired_goal)
        return float(r[0]) if np.ndim(achieved_goal) == 1 else r

    def compute_terminated(self, achieved_goal, desired_goal, info=None):
        """Never: episodes run the whole horizon."""
        return False if np.ndim(achieved_goal) == 1 else np.zeros(len(achieved_goal), bool)

    def compute_truncated(self, achieved_goal, desired_goal, info=None):
        """Not from the goals: truncation is the horizon's."""
        return False if np.ndim(achieved_goal) == 1 else np.zeros(len(achieved_goal), bool)

    def goal_success(self, achieved_goal, desired_goal) -> np.ndarray:
        """Whether each achieved state reaches its desired goal (‖a − d‖∞ < ε)."""
        return self._core.goal_success(achieved_goal, desired_goal)


def register_all() -> None:
    """Registers every id of :data:`ENVIRONMENTS` (``import arcrl`` does)."""
    for e in ENVIRONMENTS:
        if e.id in gym.registry:
            continue
        gym.register(
            id=e.id,
            entry_point="arcrl.envs:ArcrlEnv",
            vector_entry_point="arcrl.vector:ArcrlVectorEnv",
            kwargs={"preset": e.preset},
        )
