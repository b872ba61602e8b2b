"""Gymnasium wrappers that put a representation φ to use, the two ways the paper does: as the
policy's features, and as a shaped reward. ``phi`` is anything callable on float32 rows of states
with ``input_dim`` and ``output_dim``: a :class:`arcrl.PhiNet` from :func:`arcrl.load_phi` (a
frozen φ) or a :class:`arcrl.PhiClient` of a live run (the newest φ it follows)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


def _state_space(env: gym.Env) -> spaces.Box:
    space = env.observation_space
    if isinstance(space, spaces.Dict):
        space = space["observation"]
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"{env}: φ reads a flat Box of states, the observation space is {env.observation_space}")
    return space


def _state(obs) -> np.ndarray:
    return obs["observation"] if isinstance(obs, dict) else obs


def _check_phi(env: gym.Env, phi) -> int:
    width = _state_space(env).shape[0]
    for attr in ("input_dim", "output_dim"):
        if not hasattr(phi, attr):
            raise TypeError(f"{phi!r} has no `{attr}`: pass arcrl.load_phi(...) or arcrl.PhiClient(...)")
    if phi.input_dim != width:
        raise ValueError(f"φ reads states of {phi.input_dim}, the environment's have {width}")
    return width


class PhiObservation(gym.ObservationWrapper):
    """The policy sees φ(s) instead of the state (the paper's "φ as policy features").

    With ``with_goal=True`` on a goal ``Dict`` observation, it sees ``concat(φ(s), φ(g))``.
    """

    def __init__(self, env: gym.Env, phi, with_goal: bool = False):
        super().__init__(env)
        _check_phi(env, phi)
        if with_goal and not isinstance(env.observation_space, spaces.Dict):
            raise ValueError(f"{env}: with_goal needs a goal Dict observation")
        self.phi = phi
        self.with_goal = with_goal
        width = phi.output_dim * (2 if with_goal else 1)
        self.observation_space = spaces.Box(-np.inf, np.inf, (width,), np.float32)

    def observation(self, observation):
        if self.with_goal:
            both = self.phi(np.stack([observation["observation"], observation["desired_goal"]]))
            return both.reshape(-1)
        return self.phi(_state(observation))


class PhiShaping(gym.Wrapper):
    """The reward r − α‖φ(s′) − φ(g)‖ (the paper's shaping): g is the goal of the observation's
    ``desired_goal``, or the task's fixed goal (reach-while-avoid) where the observation is the
    state alone. ``info["task_reward"]`` keeps r and ``info["shaping"]`` the added term; φ(g) is
    evaluated with s′ at every step, so a followed φ moves both at once.
    """

    def __init__(self, env: gym.Env, phi, alpha: float = 1.0):
        super().__init__(env)
        _check_phi(env, phi)
        if not (np.isfinite(alpha) and alpha >= 0):
            raise ValueError(f"alpha must be a finite number ≥ 0, got {alpha}")
        if not isinstance(env.observation_space, spaces.Dict) and not hasattr(env.unwrapped, "goal"):
            raise ValueError(f"{env}: PhiShaping needs a goal (a Dict observation, or the task's fixed goal)")
        self.phi = phi
        self.alpha = float(alpha)
        self._goal: np.ndarray | None = None

    def _goal_of(self, obs) -> np.ndarray:
        if isinstance(obs, dict):
            return np.asarray(obs["desired_goal"], np.float32)
        return np.asarray(self.env.unwrapped.goal, np.float32)

    def reset(self, **kwargs) -> tuple[Any, dict]:
        obs, info = self.env.reset(**kwargs)
        self._goal = self._goal_of(obs)
        if self._goal.shape != (self.phi.input_dim,):
            raise ValueError(f"goal of shape {self._goal.shape}, φ reads ({self.phi.input_dim},)")
        return obs, info

    def step(self, action):
        if self._goal is None:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        z = self.phi(np.stack([np.asarray(_state(obs), np.float32), self._goal]))
        shaping = -self.alpha * float(np.linalg.norm(z[0] - z[1]))
        info = dict(info, task_reward=reward, shaping=shaping)
        return obs, reward + shaping, terminated, truncated, info
