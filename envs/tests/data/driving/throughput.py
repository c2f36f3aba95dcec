"""highway-env 1.12.1 step throughput, for the ratio against hardline's driving envs.

Usage: python throughput.py ENV_ID STEPS
Random actions (seeded), auto-reset. Prints step()/s by wall clock (step only), and steps per
wall second and per CPU second (process_time) including resets.
"""
import json
import sys
import time

import gymnasium as gym
import highway_env  # noqa: F401

env_id, n = sys.argv[1], int(sys.argv[2])
env = gym.make(env_id)
env.reset(seed=0)
env.action_space.seed(0)
step_wall = 0.0
w0, c0 = time.perf_counter(), time.process_time()
for i in range(n):
    a = env.action_space.sample()
    t0 = time.perf_counter()
    _, _, term, trunc, _ = env.step(a)
    step_wall += time.perf_counter() - t0
    if term or trunc:
        env.reset()
wall, cpu = time.perf_counter() - w0, time.process_time() - c0
print(json.dumps({"env": env_id, "steps": n, "steps_per_s": n / step_wall,
                  "steps_per_wall_s_incl_resets": n / wall, "steps_per_cpu_s_incl_resets": n / cpu}))
