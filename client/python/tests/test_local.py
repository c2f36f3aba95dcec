"""The in-process envs (the native module): Gymnasium's checks, the same trajectories as the
env-server for a seed, the safety-layer calls, refusals, and ``python -m hardline.serve``."""

import os
import signal
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hardline
import hardline.backend
import hardline.gym
from hardline.registration import ENV_IDS


def sample_actions(space, n, t):
    """Deterministic actions for step t: the same for the in-process and remote runs."""
    rng = np.random.default_rng(1000 + t)
    if isinstance(space, gymnasium.spaces.Discrete):
        return rng.integers(0, space.n, size=n).astype(np.float32)
    low = np.maximum(space.low, -3.0)
    high = np.minimum(space.high, 3.0)
    return rng.uniform(low, high, size=(n, *space.shape)).astype(np.float32)


def trajectory(vec, seed, steps):
    out = []
    obs, infos = vec.reset(seed=seed)
    out.append(obs.copy() if not isinstance(obs, dict) else {k: v.copy() for k, v in obs.items()})
    for t in range(steps):
        obs, rewards, term, trunc, infos = vec.step(sample_actions(vec.single_action_space, vec.num_envs, t))
        flat = obs if not isinstance(obs, dict) else np.concatenate([obs[k] for k in sorted(obs)], axis=1)
        finals = infos.get("final_obs")
        final_rows = [] if finals is None else [
            (i, f if not isinstance(f, dict) else np.concatenate([f[k] for k in sorted(f)]))
            for i, f in enumerate(finals) if f is not None
        ]
        out.append((flat.copy(), rewards.copy(), term.copy(), trunc.copy(), infos["cost"].copy(), final_rows))
    return out


def assert_same(a, b):
    np.testing.assert_array_equal(np.asarray(a[0] if not isinstance(a[0], dict) else a[0][sorted(a[0])[0]]),
                                  np.asarray(b[0] if not isinstance(b[0], dict) else b[0][sorted(b[0])[0]]))
    for x, y in zip(a[1:], b[1:]):
        for u, v in zip(x[:5], y[:5]):
            np.testing.assert_array_equal(u, v)
        assert [i for i, _ in x[5]] == [i for i, _ in y[5]]
        for (_, u), (_, v) in zip(x[5], y[5]):
            np.testing.assert_array_equal(u, v)


def test_the_native_module_is_built():
    assert hardline.backend.native_available()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_env_in_process_equals_the_server_for_a_seed(server, env_id):
    local = hardline.gym.make_vec(env_id, 3)
    remote = hardline.gym.make_vec(env_id, 3, server=server)
    assert repr(local.spec_) == repr(remote.spec_)
    assert local.single_observation_space == remote.single_observation_space
    assert_same(trajectory(local, 21, 60), trajectory(remote, 21, 60))
    local.close()
    remote.close()


def test_check_env_passes_in_process_for_every_env():
    for env_id in ENV_IDS:
        env = hardline.gym.make(env_id, render_mode="rgb_array")
        check_env(env, skip_render_check=False)
        frame = env.render()
        assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
        env.close()


def test_gymnasium_make_runs_in_process_by_default():
    env = gymnasium.make("hardline/highway-v0", config={"lanes_count": 3})
    assert isinstance(env.unwrapped.backend, hardline.backend.LocalBackend)
    obs, _ = env.reset(seed=2)
    assert obs.shape == env.observation_space.shape
    env.close()
    envs = gymnasium.make_vec("hardline/cartpole-v1", num_envs=4, seed=3)
    obs, _ = envs.reset(seed=3)
    _, rewards, _, _, _ = envs.step(np.zeros(4, dtype=np.int64))
    assert obs.shape == (4, 4) and rewards.shape == (4,)
    envs.close()


def test_cost_snapshot_restore_render_and_compute_reward_equal_the_server(server):
    local = hardline.gym.make("act-v0", seed=5)
    remote = hardline.gym.make("act-v0", server=server, seed=5)
    for env in (local, remote):
        env.reset()
        for t in range(10):
            env.step(np.array([np.cos(t)], dtype=np.float32))
    candidates = np.linspace(-2, 2, 7, dtype=np.float32).reshape(7, 1)
    (lc, li), (rc, ri) = local.cost(candidates), remote.cost(candidates)
    np.testing.assert_array_equal(lc, rc)
    assert li == ri
    snap = local.snapshot()
    assert snap == remote.snapshot()
    after = [local.step(np.array([1.0], dtype=np.float32))[0] for _ in range(5)]
    local.restore(snap)
    again = [local.step(np.array([1.0], dtype=np.float32))[0] for _ in range(5)]
    np.testing.assert_array_equal(after, again)
    local.close()
    remote.close()
    goals_local = hardline.gym.make("parking-v0")
    goals_remote = hardline.gym.make("parking-v0", server=server)
    rng = np.random.default_rng(0)
    achieved, desired = rng.normal(size=(16, 6)).astype(np.float32), rng.normal(size=(16, 6)).astype(np.float32)
    np.testing.assert_array_equal(goals_local.compute_reward(achieved, desired),
                                  goals_remote.compute_reward(achieved, desired))
    goals_local.close()
    goals_remote.close()


def test_refusals_in_process_carry_the_servers_status_codes():
    with pytest.raises(hardline.HardlineError) as e:
        hardline.gym.make_vec("no-such-env", 2)
    assert e.value.code.name == "NOT_FOUND" and "registered ids" in e.value.message
    with pytest.raises(hardline.HardlineError) as e:
        hardline.gym.make_vec("act-v0", 0)
    assert e.value.code.name == "INVALID_ARGUMENT"
    with pytest.raises(hardline.HardlineError) as e:
        hardline.gym.make("act-v0", config={"n_objects": -3})
    assert e.value.code.name == "INVALID_ARGUMENT" and "n_objects" in e.value.message
    vec = hardline.gym.make_vec("act-v0", 2)
    with pytest.raises(hardline.HardlineError) as e:
        vec.step(np.zeros((2, 1), dtype=np.float32))
    assert e.value.code.name == "FAILED_PRECONDITION", "stepping before reset"
    obs, _ = vec.reset(seed=1)
    with pytest.raises(hardline.HardlineError) as e:
        vec.step(np.full((2, 1), np.nan, dtype=np.float32))
    assert e.value.code.name == "INVALID_ARGUMENT"
    # The refusal changed nothing: the next step is the one an untouched env takes.
    fresh = hardline.gym.make_vec("act-v0", 2)
    fresh.reset(seed=1)
    a = np.full((2, 1), 0.5, dtype=np.float32)
    np.testing.assert_array_equal(vec.step(a)[0], fresh.step(a)[0])
    with pytest.raises(hardline.HardlineError) as e:
        vec.backend.render(0, 0, 10)
    assert e.value.code.name == "INVALID_ARGUMENT"
    vec.close()
    fresh.close()


def test_without_the_native_module_in_process_is_refused_clearly_and_remote_still_works(server, monkeypatch):
    monkeypatch.setattr(hardline.backend, "_native", None)
    with pytest.raises(hardline.HardlineError) as e:
        hardline.gym.make("act-v0")
    assert e.value.code.name == "FAILED_PRECONDITION" and "server=" in e.value.message
    env = hardline.gym.make("act-v0", server=server)
    env.reset(seed=0)
    env.close()


def test_python_m_hardline_serve_serves_the_protocol():
    proc = subprocess.Popen(
        [sys.executable, "-m", "hardline.serve", "--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "RUST_LOG": "warn"},
    )
    try:
        line = proc.stdout.readline()
        addrs = dict(w.split("=", 1) for w in line.split() if "=" in w)
        env = hardline.gym.make("cartpole-v1", server=addrs["grpc"])
        local = hardline.gym.make("cartpole-v1")
        np.testing.assert_array_equal(env.reset(seed=4)[0], local.reset(seed=4)[0])
        env.close()
        local.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    out = subprocess.run([sys.executable, "-m", "hardline.serve", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--grpc-addr" in out.stderr
