"""φ and ψ offline from the shipped sources, checked against a numpy forward pass of the same
files, and the wrappers that use them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import PRETRAINED, numpy_mlp

import arcrl

METHODS = ["arc", "vae", "slowness", "predictive", "inverse"]


@pytest.mark.parametrize("method", METHODS)
def test_phi_of_every_method_matches_a_numpy_forward_pass(method, rng):
    phi = arcrl.load_phi(str(PRETRAINED / "nav2d-wall"), method)
    assert phi.source == str(PRETRAINED / "nav2d-wall")
    path = PRETRAINED / "nav2d-wall" / "checkpoints" / ("phi.safetensors" if method == "arc" else f"phi-{method}.safetensors")
    assert phi.path == str(path)
    forward, version, sizes = numpy_mlp(path)
    assert (phi.version, phi.layers, phi.method, phi.kind) == (version, sizes, method, "phi")
    states = rng.uniform(-1, 1, (300, 2)).astype(np.float32)
    z = phi(states)
    assert z.shape == (300, sizes[-1]) and z.dtype == np.float32
    np.testing.assert_allclose(z, forward(states), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(phi(states[7]), z[7], rtol=1e-5, atol=1e-6)  # one row in, one row out


def test_psi_decodes_latents_and_is_the_file_beside_phi(rng):
    psi = arcrl.load_psi("nav2d-rooms", "arc")  # a bare name: a shipped source
    forward, version, sizes = numpy_mlp(PRETRAINED / "nav2d-rooms" / "checkpoints" / "psi.safetensors")
    assert (psi.kind, psi.input_dim, psi.output_dim, psi.version) == ("psi", sizes[0], 2, version)
    latents = rng.normal(size=(50, psi.input_dim)).astype(np.float32)
    np.testing.assert_allclose(psi(latents), forward(latents), rtol=1e-4, atol=1e-5)


def test_the_state_method_is_the_identity():
    phi = arcrl.load_phi("ant", "state")
    s = np.arange(30, dtype=np.float32).reshape(2, 15)
    assert phi.path is None and phi.output_dim == 15
    np.testing.assert_array_equal(phi(s), s)


def test_large_batches_across_threads_give_the_rows_one_at_a_time(rng):
    phi = arcrl.load_phi("ant", "arc")
    states = rng.normal(size=(9000, 15)).astype(np.float32)
    z = phi(states)
    for i in [0, 2047, 2048, 4500, 8999]:
        np.testing.assert_allclose(z[i], phi(states[i]), rtol=1e-5, atol=1e-6)


def test_bad_sources_methods_and_states_raise_naming_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="no ψ for `arc`"):
        arcrl.load_psi("ant-5m", "arc")  # the 5 m Ant's source ships no ψ
    with pytest.raises(ValueError, match="unknown representation method `pca`"):
        arcrl.load_phi("ant", "pca")
    with pytest.raises(FileNotFoundError, match="not a run directory or source"):
        arcrl.load_phi(str(tmp_path / "nothing"), "arc")
    phi = arcrl.load_phi("nav2d-wall")
    with pytest.raises(ValueError, match=r"states: shape \(4, 3\), expected \(n, 2\) or \(2,\)"):
        phi(np.zeros((4, 3), np.float32))
    with pytest.raises(ValueError, match=r"states\[1, 0\] = NaN is not finite"):
        phi(np.array([[0, 0], [np.nan, 0]], np.float32))
    with pytest.raises(TypeError, match="dtype int64"):
        phi(np.zeros((2, 2), np.int64))
    # A damaged file is refused, not read.
    broken = tmp_path / "src"
    (broken / "checkpoints").mkdir(parents=True)
    (broken / "config.toml").write_text((PRETRAINED / "nav2d-wall" / "config.toml").read_text())
    (broken / "checkpoints" / "phi.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json")
    with pytest.raises(ValueError, match="not a valid safetensors file"):
        arcrl.load_phi(str(broken), "arc")


def test_phi_observation_gives_the_policy_phi_of_the_state():
    phi = arcrl.load_phi("ant", "arc")
    env = arcrl.PhiObservation(gym.make("arcrl/AntReachAvoid-v0"), phi)
    assert env.observation_space.shape == (phi.output_dim,)
    obs, _ = env.reset(seed=0)
    raw, _ = gym.make("arcrl/AntReachAvoid-v0").reset(seed=0)
    np.testing.assert_array_equal(obs, phi(raw))
    obs, *_ = env.step(env.action_space.sample())
    assert obs.shape == (phi.output_dim,) and env.observation_space.contains(obs)
    goal_env = arcrl.PhiObservation(gym.make("arcrl/Nav2dWall-v0"), arcrl.load_phi("nav2d-wall"), with_goal=True)
    obs, _ = goal_env.reset(seed=0)
    assert obs.shape == (4,)
    with pytest.raises(ValueError, match="φ reads states of 15, the environment's have 2"):
        arcrl.PhiObservation(gym.make("arcrl/Nav2dWall-v0"), phi)


@pytest.mark.parametrize("env_id, source", [("arcrl/Nav2dWallLarge-v0", "nav2d-wall"), ("arcrl/AntReachAvoid-v0", "ant")])
def test_phi_shaping_subtracts_alpha_times_the_latent_distance_to_the_goal(env_id, source):
    phi = arcrl.load_phi(source, "arc")
    env = arcrl.PhiShaping(gym.make(env_id), phi, alpha=4.0)
    plain = gym.make(env_id)
    obs, _ = env.reset(seed=2)
    plain.reset(seed=2)
    goal = obs["desired_goal"] if isinstance(obs, dict) else env.unwrapped.goal
    for _ in range(5):
        a = env.action_space.sample()
        obs, r, *_, info = env.step(a)
        _, r_plain, *_ = plain.step(a)
        s = obs["observation"] if isinstance(obs, dict) else obs
        expected = r_plain - 4.0 * np.linalg.norm(phi(s) - phi(goal))
        assert info["task_reward"] == r_plain
        assert np.isclose(r, expected, rtol=1e-5), (r, expected)
    with pytest.raises(ValueError, match="alpha"):
        arcrl.PhiShaping(gym.make(env_id), phi, alpha=-1)
