"""Random-policy statistics and step throughput of highway-env 1.12.1 (the Python baseline).

Usage: python random_policy_stats.py ENV_ID EPISODES OUT.json
Each episode: reset(seed=i), uniform random actions from action_space (seeded i) until
terminated or truncated. Reports mean/std episode length, crash rate, mean return, and
env.step() throughput (steps/s, timing only step()).
"""
import json
import sys
import time

import gymnasium as gym
import highway_env  # noqa: F401  (registers the ids)
import numpy as np

env_id, episodes, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
env = gym.make(env_id)
lengths, crashes, returns = [], [], []
step_time, steps = 0.0, 0
for ep in range(episodes):
    env.reset(seed=ep)
    env.action_space.seed(ep)
    done, length, ret, crashed = False, 0, 0.0, False
    while not done:
        a = env.action_space.sample()
        t0 = time.perf_counter()
        _, r, term, trunc, info = env.step(a)
        step_time += time.perf_counter() - t0
        steps += 1
        length += 1
        ret += float(r)
        crashed = crashed or bool(info.get("crashed", False))
        done = term or trunc
    lengths.append(length)
    crashes.append(crashed)
    returns.append(ret)
res = {
    "env": env_id,
    "episodes": episodes,
    "mean_length": float(np.mean(lengths)),
    "std_length": float(np.std(lengths)),
    "crash_rate": float(np.mean(crashes)),
    "mean_return": float(np.mean(returns)),
    "std_return": float(np.std(returns)),
    "steps": steps,
    "steps_per_s": steps / step_time,
}
json.dump(res, open(out, "w"), indent=1)
print(json.dumps(res))
