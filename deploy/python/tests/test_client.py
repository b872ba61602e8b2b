"""The φ client against a live run: a short `arcrl up nav2d-wall` with its own iceoryx2 prefix and
a temporary run directory, whose representation server refits every few versions while the tests
ask it for φ(s) and ψ, follow its versions, and send it bad input."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time

import gymnasium as gym
import numpy as np
import pytest
from conftest import arcrl_executable

import arcrl

REFIT_EVERY = 3
MAX_REQUEST = 100


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    exe = arcrl_executable()
    if exe is None:
        pytest.fail("no arcrl executable: build it (cargo build -p arcrl-tests) or set ARCRL_BIN")
    run_dir = tmp_path_factory.mktemp("live") / "run"
    prefix = f"pytest{os.getpid()}_"
    sets = [
        "iterations=100000",  # stopped by the fixture
        "trajectories_per_iteration=10",
        "eval_every=0",
        f"repr.refit_every_versions={REFIT_EVERY}",
        "repr.steps_per_refit=50",
        "repr.refit_max_steps=0",
        "repr.psi_steps=50",
        f"repr.max_request_states={MAX_REQUEST}",
        f"pipeline.prefix={prefix}",
    ]
    cmd = [str(exe), "up", "nav2d-wall", "--quiet", "--actors", "1", "--run-dir", str(run_dir)]
    for s in sets:
        cmd += ["--set", s]
    log = open(run_dir.parent / "up.log", "w")
    up = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log)
    try:
        deadline = time.time() + 120
        while not (run_dir / "config.toml").exists():
            assert up.poll() is None, f"arcrl up exited: {(run_dir.parent / 'up.log').read_text()}"
            assert time.time() < deadline, "no config.toml after 120 s"
            time.sleep(0.05)
        yield run_dir
    finally:
        up.send_signal(signal.SIGTERM)
        try:
            up.wait(30)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()
        log.close()


@pytest.fixture(scope="module")
def client(live_run):
    c = arcrl.PhiClient(str(live_run), connect_timeout=120)
    yield c
    c.close()


def test_query_returns_embeddings_and_the_version(client):
    states = np.array([[0.1, -0.2], [0.5, 0.5], [-0.9, 0.3]], np.float32)
    z, version = client.query(states)
    assert z.shape == (3, 2) and z.dtype == np.float32 and np.isfinite(z).all()
    assert isinstance(version, int) and client.version == version
    z1, _ = client.query(states[1])
    assert z1.shape == (2,)
    # Requests larger than the server takes are split into several.
    many = np.random.default_rng(0).uniform(-1, 1, (MAX_REQUEST * 2 + 17, 2)).astype(np.float32)
    zm, _ = client.query(many)
    assert zm.shape == (MAX_REQUEST * 2 + 17, 2) and np.isfinite(zm).all()


def test_the_client_follows_new_versions_and_local_phi_matches_the_server(client):
    deadline = time.time() + 180
    first = client.query(np.zeros(2, np.float32))[1]
    states = np.array([[0.3, 0.3], [-0.5, 0.8]], np.float32)
    matched, newer = False, False
    while time.time() < deadline and not (matched and newer):
        client.follow()
        local = client.embed(states)
        local_version = client.local_version
        remote, version = client.query(states)
        if version == local_version:
            np.testing.assert_allclose(local, remote, rtol=1e-5, atol=1e-6)
            matched = True
        newer = newer or local_version > first
        time.sleep(0.2)
    assert matched, "never saw the server's φ and the followed one at the same version"
    assert newer, f"φ stayed at version {first} for 180 s"


def test_bad_input_raises_and_the_server_goes_on(client):
    with pytest.raises(ValueError, match=r"states: shape \(2, 3\), expected \(n, 2\)"):
        client.query(np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match=r"states\[0, 1\] = inf is not finite"):
        client.query(np.array([[0, np.inf]], np.float32))
    with pytest.raises(TypeError, match="dtype bool"):
        client.query(np.zeros((1, 2), bool))
    z, _ = client.query(np.zeros((1, 2), np.float32))
    assert np.isfinite(z).all()


def test_the_decoder_psi_of_the_live_run(live_run):
    with arcrl.PhiClient(str(live_run), decoder=True, connect_timeout=120) as psi:
        assert (psi.kind, psi.input_dim, psi.output_dim) == ("psi", 2, 2)
        states, _ = psi.query(np.array([[0.0, 0.0], [0.5, -0.5]], np.float32))
        assert states.shape == (2, 2) and np.isfinite(states).all()


def test_wrappers_take_a_live_client(client):
    env = arcrl.PhiShaping(gym.make("arcrl/Nav2dWall-v0"), client, alpha=1.0)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, r, *_, info = env.step(env.action_space.sample())
        assert np.isfinite(r) and info["shaping"] <= 0
    env = arcrl.PhiObservation(gym.make("arcrl/Nav2dWall-v0"), client)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2,)


def test_ctrl_c_still_interrupts_python(client):
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)
        time.sleep(1)


def test_a_run_without_a_live_server_is_a_timeout(live_run, tmp_path):
    dead = tmp_path / "dead"
    dead.mkdir()
    config = (live_run / "config.toml").read_text()
    prefix = f"pytest{os.getpid()}_"
    (dead / "config.toml").write_text(config.replace(prefix, f"pytestgone{os.getpid()}_"))
    start = time.time()
    with pytest.raises(TimeoutError, match="no live representation server"):
        arcrl.PhiClient(str(dead), connect_timeout=0.5)
    assert time.time() - start < 5
    assert not [f for f in os.listdir("/dev/shm") if f.startswith(f"pytestgone{os.getpid()}_")]
    with pytest.raises(FileNotFoundError, match="no config.toml"):
        arcrl.PhiClient(str(tmp_path))
    no_server = tmp_path / "noserver"
    shutil.copytree(dead, no_server)
    (no_server / "config.toml").write_text(config.replace("enabled = true", "enabled = false", 1))
    with pytest.raises(ValueError, match="runs no representation server"):
        arcrl.PhiClient(str(no_server))
    with pytest.raises(ValueError, match="timeout must be a finite number"):
        arcrl.PhiClient(str(live_run), timeout=-1)
