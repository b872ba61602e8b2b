"""Many arcrl environments of one preset stepped together in Rust (EnvPool's idea): one call steps
them all, on the calling thread or across threads where the work pays, and returns numpy arrays
that Rust filled in place."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _arcrl
from .envs import goal_observation_default, preset_of, seeds_for, spaces_of


class ArcrlVectorEnv(VectorEnv):
    """``num_envs`` environments of ``preset`` (an id of :data:`arcrl.ENVIRONMENTS`, a preset or a
    config file) as one gymnasium ``VectorEnv``.

    All environments share the horizon and never terminate, so their episodes end together:
    autoreset is gymnasium's ``SAME_STEP``, the step that truncates returns the next episode's
    first observation, with the last one in ``infos["final_obs"]`` (a batched array, or dict of
    arrays, ``infos["_final_obs"]`` the mask). Environment i is seeded with ``seed + i``, as
    gymnasium seeds its vector environments, so it replays ``gymnasium.make(id)`` reset with
    ``seed + i``. ``threads`` bounds the stepping threads (None: every core, used only when a
    step's work is large enough to pay for them).
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        preset: str,
        num_envs: int = 1,
        seed: int | Sequence[int] | None = None,
        overrides: Sequence[str] = (),
        goal_observation: bool | None = None,
        strict_actions: bool = False,
        threads: int | None = None,
        render_mode: str | None = None,
    ):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: arcrl's environments do not render")
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer ≥ 1, got {num_envs!r}")
        self._core = _arcrl.EnvCore(preset_of(preset), list(overrides), int(num_envs), strict_actions, True, threads)
        self.arcrl_spec: dict = self._core.spec
        self.num_envs = int(num_envs)
        self.goal_observation = goal_observation_default(self.arcrl_spec) if goal_observation is None else goal_observation
        if self.goal_observation and self.arcrl_spec["goal_dim"] == 0:
            raise ValueError(f"{self.arcrl_spec['name']}: goal_observation=True, but the task has no goal")
        self.single_observation_space, self.single_action_space = spaces_of(self.arcrl_spec, self.goal_observation)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._initial_seed = seed
        self._seeded = False
        self._discrete = self.arcrl_spec["choices"] is not None

    @property
    def parallel(self) -> bool | None:
        """Whether steps run across threads (None until the first steps were timed)."""
        return self._core.parallel

    def _observe(self, states: np.ndarray, goals: np.ndarray):
        if self.goal_observation:
            return {"observation": states, "desired_goal": goals, "achieved_goal": states.copy()}
        return states

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        """New episodes in every environment; see the class for the seeds."""
        super().reset(seed=seed if isinstance(seed, (int, np.integer)) else None)
        if seed is None and not self._seeded:
            seed = self._initial_seed
            if seed is None:
                seed = int(self.np_random.integers(2**63))
        if seed is not None:
            self._core.seed(seeds_for(seed, self.num_envs))
        self._seeded = True
        states, goals = self._core.reset()
        return self._observe(states, goals), {}

    def step(self, actions):
        if self._discrete:
            a = np.asarray(actions)
            if a.shape != (self.num_envs,) or a.dtype.kind not in "iu" or a.min() < 0 or a.max() >= self.single_action_space.n:
                raise ValueError(f"{self.arcrl_spec['name']}: actions must be {self.num_envs} integer choices in [0, {self.single_action_space.n})")
            actions = a.astype(np.float32).reshape(-1, 1)
        states, goals, rewards, success, truncated, final_states, final_goals, forbidden = self._core.step(actions)
        terminated = np.zeros(self.num_envs, bool)
        infos: dict[str, Any] = {}
        if self.arcrl_spec["goal_dim"] > 0:
            infos["is_success"] = success
            infos["_is_success"] = np.ones(self.num_envs, bool)
        if forbidden is not None:
            infos["in_forbidden"] = forbidden
            infos["_in_forbidden"] = np.ones(self.num_envs, bool)
        if final_states is not None:
            infos["final_obs"] = self._observe(final_states, final_goals)
            infos["_final_obs"] = truncated.copy()
        return self._observe(states, goals), rewards, terminated, truncated, infos

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray:
        """The goal reward of rows of achieved states and desired goals (see
        :meth:`arcrl.ArcrlEnv.compute_reward`)."""
        return self._core.goal_reward(achieved_goal, desired_goal)


def vector_env(name: str, num_envs: int, seed: int | Sequence[int] | None = None, **kwargs) -> ArcrlVectorEnv:
    """``num_envs`` environments of ``name`` (an id such as ``"arcrl/AntGoal-v0"``, a preset, or a
    config file) stepped together in Rust; keyword arguments as :class:`ArcrlVectorEnv`'s."""
    return ArcrlVectorEnv(name, num_envs, seed, **kwargs)
