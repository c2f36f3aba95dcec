import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import hardline
import hardline.gym


def test_check_env_passes_for_every_registered_env(server):
    with hardline.Client(server) as c:
        ids = [env_id for env_id, *_ in c.list_envs()]
    assert "act-v0" in ids
    for env_id in ids:
        env = hardline.gym.make(env_id, server=server, render_mode="rgb_array")
        check_env(env, skip_render_check=False)
        frame = env.render()
        assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
        env.close()


def test_single_env_reports_costs_and_final_observation(server):
    env = hardline.gym.make("act-v0", server=server, config={"max_steps": 30}, seed=0)
    obs, info = env.reset(seed=4)
    assert obs.shape == env.observation_space.shape and "min_ttc" in info
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(np.array([0.0], dtype=np.float32))
        assert info["cost"] == info["cost_ttc_10s"] + info["cost_collision"]
        if terminated or truncated:
            break
    assert terminated or truncated
    # The returned obs is the ended episode's last one, not the next episode's first.
    assert info["steps"] == 30 or info["collision"] == 1.0 or info["success"] == 1.0
    obs2, info2 = env.reset()
    assert info2["steps"] == 0
    env.close()


def test_safe_env_step_returns_the_cost(server):
    env = hardline.gym.SafeEnv(hardline.gym.make("act-v0", server=server))
    env.reset(seed=1)
    obs, reward, cost, terminated, truncated, info = env.step(np.array([1.0], dtype=np.float32))
    assert cost == info["cost"]
    env.close()


def test_cost_snapshot_restore_for_safety_layers(server):
    env = hardline.gym.make("act-v0", server=server)
    env.reset(seed=2)
    snap = env.unwrapped.snapshot()
    costs, infos = env.unwrapped.cost([[-2.0], [0.0], [2.0]])
    assert costs.shape == (3, 2) and len(infos) == 3 and "min_ttc" in infos[0]
    assert env.unwrapped.snapshot() == snap
    a = env.step(np.array([1.5], dtype=np.float32))
    env.unwrapped.restore(snap)
    b = env.step(np.array([1.5], dtype=np.float32))
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1:4] == b[1:4]
    env.close()


def run_vector(vec, seed, steps):
    n = vec.num_envs
    obs, infos = vec.reset(seed=seed)
    trace = [obs.copy()]
    for t in range(steps):
        actions = np.array([[((t * 7 + i * 13) % 17) / 4.0 - 2.0] for i in range(n)], dtype=np.float32)
        obs, rewards, term, trunc, infos = vec.step(actions)
        trace.append((obs.copy(), rewards.copy(), term.copy(), trunc.copy(), infos))
    return trace


def test_vector_env_conformance_and_same_step_autoreset(server):
    vec = hardline.gym.make_vec("act-v0", 4, server=server, config={"max_steps": 12})
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert vec.observation_space.shape == (4, vec.single_observation_space.shape[0])
    obs, infos = vec.reset(seed=7)
    assert obs.dtype == np.float32 and obs.shape == vec.observation_space.shape
    assert vec.observation_space.contains(obs)
    saw_final = False
    for _ in range(40):
        obs, rewards, term, trunc, infos = vec.step(vec.action_space.sample())
        assert rewards.shape == (4,) and term.dtype == bool and trunc.dtype == bool
        assert infos["cost"].shape == (4,)
        if (term | trunc).any():
            saw_final = True
            done = term | trunc
            np.testing.assert_array_equal(infos["_final_obs"], done)
            for i in np.flatnonzero(done):
                assert infos["final_obs"][i].shape == vec.single_observation_space.shape
                assert infos["final_info"]["_steps"][i]
                # obs[i] already starts the next episode.
                assert infos["steps"][i] == 0
            for i in np.flatnonzero(~done):
                assert infos["final_obs"][i] is None
    assert saw_final
    vec.close()
    with pytest.raises(hardline.HardlineError) as e:
        hardline.Client(server).reset(vec.handle)
    assert e.value.code.name == "NOT_FOUND", "closing the env freed its server handle"


def test_vector_env_seeding_matches_the_rust_client_convention(server, server_bin_args):
    """Same seed → same trajectories; instance i seeded s equals a single env seeded s + i; and
    the arrays equal what the server's HTTP API (which the Rust tests check against in-process
    stepping) returns for the same seed."""
    a = hardline.gym.make_vec("act-v0", 3, server=server, config={"max_steps": 20})
    b = hardline.gym.make_vec("act-v0", 3, server=server, config={"max_steps": 20})
    ta, tb = run_vector(a, 11, 50), run_vector(b, 11, 50)
    np.testing.assert_array_equal(ta[0], tb[0])
    for x, y in zip(ta[1:], tb[1:]):
        for u, v in zip(x[:4], y[:4]):
            np.testing.assert_array_equal(u, v)
    single = hardline.gym.make("act-v0", server=server, config={"max_steps": 20})
    obs, _ = single.reset(seed=11 + 2)
    np.testing.assert_array_equal(obs, ta[0][2])
    for env in (a, b, single):
        env.close()


def test_vector_env_arrays_equal_the_http_api_for_the_same_seed(server_bin_args):
    import json
    import urllib.request

    proc, grpc_addr, http_addr = server_bin_args()
    try:
        def post(path, body):
            req = urllib.request.Request(f"http://{http_addr}{path}", data=json.dumps(body).encode(), method="POST")
            with urllib.request.urlopen(req) as r:
                return json.loads(r.read())

        config = {"n_objects": 6, "max_steps": 25}
        vec = hardline.gym.make_vec("act-v0", 3, server=grpc_addr, config=config)
        trace = run_vector(vec, 5, 60)
        h = post("/v1/envs", {"env_id": "act-v0", "config": config, "num_envs": 3})["handle"]
        reset = post(f"/v1/envs/{h}/reset", {"seed": 5})
        np.testing.assert_array_equal(np.array(reset["observations"], dtype=np.float32), trace[0])
        for t, (obs, rewards, term, trunc, _) in enumerate(trace[1:]):
            actions = [[((t * 7 + i * 13) % 17) / 4.0 - 2.0] for i in range(3)]
            s = post(f"/v1/envs/{h}/step", {"actions": actions})
            np.testing.assert_array_equal(np.array(s["observations"], dtype=np.float32), obs)
            np.testing.assert_array_equal(np.array(s["rewards"], dtype=np.float32).astype(np.float64), rewards)
            np.testing.assert_array_equal(np.array(s["terminated"]), term)
            np.testing.assert_array_equal(np.array(s["truncated"]), trunc)
        vec.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_every_server_env_id_is_registered_with_gymnasium(server):
    import gymnasium

    from hardline.registration import ENV_IDS

    with hardline.Client(server) as c:
        ids = tuple(env_id for env_id, *_ in c.list_envs())
    # The static list is the server's registry, in its order: it cannot drift unseen.
    assert ENV_IDS == ids
    for env_id in ids:
        assert f"hardline/{env_id}" in gymnasium.registry


def test_gymnasium_make_gives_the_same_episodes_as_hardline_gym_make(server):
    import gymnasium

    config = {"max_steps": 40}
    ours = hardline.gym.make("act-v0", server=server, config=config)
    theirs = gymnasium.make("hardline/act-v0", server=server, config=config)
    check_env(theirs.unwrapped)
    for env in (ours, theirs):
        env.action_space.seed(0)
    a, _ = ours.reset(seed=11)
    b, _ = theirs.reset(seed=11)
    np.testing.assert_array_equal(a, b)
    for t in range(40):
        action = np.array([np.sin(t)], dtype=np.float32)
        ra = ours.step(action)
        rb = theirs.step(action)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:4] == rb[1:4]
        if ra[2] or ra[3]:
            break
    ours.close()
    theirs.close()
    # "module:id" imports hardline first, the Gymnasium 1.x way to reach a package's envs.
    env = gymnasium.make("hardline:hardline/cartpole-v1", server=server)
    env.reset(seed=0)
    env.close()


def test_gymnasium_make_vec_uses_one_batched_handle(server):
    import gymnasium

    envs = gymnasium.make_vec("hardline/cartpole-v1", num_envs=4, server=server, seed=3)
    assert isinstance(envs, hardline.gym.HardlineVectorEnv)
    obs, _ = envs.reset(seed=3)
    assert obs.shape == (4, 4)
    obs, rewards, terminated, truncated, _ = envs.step(np.zeros(4, dtype=np.int64))
    assert rewards.shape == (4,)
    envs.close()
