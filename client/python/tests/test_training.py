"""A Python learner consumes the API: cross-entropy policy search with numpy improves act-v0."""

import numpy as np

import hardline.gym

ENVS, SEEDS_PER_EVAL = 16, 16


def evaluate(vec, w, seed):
    """Mean return of the linear policy a = clip(obs·w[:-1] + w[-1]) over one episode per instance,
    on fixed seeds (common random numbers make candidates comparable)."""
    obs, _ = vec.reset(seed=seed)
    returns = np.zeros(vec.num_envs)
    finished = np.zeros(vec.num_envs, dtype=bool)
    while not finished.all():
        x = np.asarray(obs) / 100.0
        actions = np.clip(x @ w[:-1] + w[-1], -2.0, 2.0).astype(np.float32)[:, None]
        obs, rewards, term, trunc, _ = vec.step(actions)
        returns += np.where(finished, 0.0, rewards)
        finished |= term | trunc
    return returns.mean()


def test_cross_entropy_search_improves_the_return(server):
    vec = hardline.gym.make_vec("act-v0", ENVS, server=server)
    dim = vec.single_observation_space.shape[0] + 1
    rng = np.random.default_rng(0)
    mean, std = np.zeros(dim), np.full(dim, 1.0)
    start = evaluate(vec, mean, seed=1000)
    history = [start]
    for iteration in range(6):
        candidates = mean + std * rng.standard_normal((12, dim))
        scores = np.array([evaluate(vec, w, seed=1000 + iteration) for w in candidates])
        elite = candidates[np.argsort(scores)[-3:]]
        mean, std = elite.mean(axis=0), elite.std(axis=0) + 0.05
        history.append(evaluate(vec, mean, seed=1000))
    vec.close()
    print("mean return by iteration:", [round(h, 1) for h in history])
    assert max(history[-3:]) > start + 100.0, history
