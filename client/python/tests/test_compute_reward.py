"""ComputeReward: the rewards of goal pairs of a goal env (HER's relabelling) over gRPC."""

import grpc
import numpy as np
import pytest

import hardline
from hardline import HardlineError


def _pairs(rng, n, dim, draw):
    """n goal pairs: a third reach their goal, a third miss it by one value, a third are fresh."""
    achieved = draw((n, dim))
    desired = draw((n, dim))
    same = rng.random(n) < 1 / 3
    desired[same] = achieved[same]
    near = ~same & (rng.random(n) < 0.5)
    desired[near] = achieved[near]
    desired[near, 0] = 1.0 - desired[near, 0]
    return achieved, desired


def test_compute_reward_answers_bitflip_and_parking_goals(server):
    rng = np.random.default_rng(3)
    with hardline.Client(server) as c:
        h = c.make("bitflip-v0", {"n_bits": 6}, num_envs=2, seed=1)
        assert {name for name, _ in h.spec.observation_space.parts} == {"observation", "achieved_goal", "desired_goal"}
        achieved, desired = _pairs(rng, 300, 6, lambda s: rng.integers(0, 2, s).astype(np.float32))
        r = c.compute_reward(h, achieved, desired)
        assert r.shape == (300,) and r.dtype == np.float32
        # SB3's BitFlippingEnv: 0 where every bit matches, else -1.
        np.testing.assert_array_equal(r, np.where((achieved == desired).all(axis=1), 0.0, -1.0).astype(np.float32))
        assert (r == 0).any() and (r == -1).any()
        np.testing.assert_array_equal(c.compute_reward(h, achieved.ravel(), desired.ravel()), r)
        assert c.compute_reward(h, np.zeros((0, 6)), np.zeros((0, 6))).shape == (0,)

        weights = {env_id: config for env_id, _, config, _ in c.list_envs()}["parking-v0"]["reward_weights"]
        p = c.make("parking-v0")
        achieved, desired = _pairs(rng, 200, 6, lambda s: rng.uniform(-1, 1, s).astype(np.float32))
        r = c.compute_reward(p, achieved, desired)
        # highway-env's ParkingEnv: -(sum_i w_i |a_i - g_i|) ** 0.5, in float64, sent as float32.
        want = -np.sqrt(np.abs(achieved.astype(np.float64) - desired.astype(np.float64)) @ np.array(weights))
        np.testing.assert_allclose(r, want.astype(np.float32), rtol=1e-6)
        assert (r[(achieved == desired).all(axis=1)] == 0).all()


def test_compute_reward_refusals_change_nothing(server):
    with hardline.Client(server) as c:
        h = c.make("cartpole-v1", num_envs=1, seed=2)
        c.reset(h)
        before = c.snapshot(h)
        with pytest.raises(HardlineError) as e:
            c.compute_reward(h, [[0.0]], [[0.0]])
        assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT and "not a goal env" in e.value.message
        assert c.snapshot(h) == before

        b = c.make("bitflip-v0", {"n_bits": 6})
        for achieved, desired in [(np.zeros((2, 6)), np.zeros((1, 6))),
                                  (np.zeros((2, 5)), np.zeros((2, 5))),
                                  (np.zeros((1, 6)), np.full((1, 6), np.nan))]:
            with pytest.raises(HardlineError) as e:
                c.compute_reward(b, achieved, desired)
            assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT, e.value
        unknown = hardline.Handle("0123456789abcdef" * 2, b.spec, 1)
        with pytest.raises(HardlineError) as e:
            c.compute_reward(unknown, np.zeros((1, 6)), np.zeros((1, 6)))
        assert e.value.code == grpc.StatusCode.NOT_FOUND


def test_the_gym_env_answers_compute_reward_as_a_goal_env(server):
    import hardline.gym

    env = hardline.gym.make("bitflip-v0", server=server, config={"n_bits": 4})
    try:
        obs, _ = env.reset(seed=0)
        assert env.compute_reward(obs["desired_goal"], obs["desired_goal"], {}) == 0.0
        batch = np.array([[0, 0, 0, 0], [1, 0, 0, 0]], dtype=np.float32)
        np.testing.assert_array_equal(env.compute_reward(batch, np.zeros((2, 4)), [{}, {}]), [0.0, -1.0])
    finally:
        env.close()
