"""Steps/s of hardline's envs in this Python process (the native module) against highway-env and
EnvPool, measured back to back in one run (BENCHMARKS.md "Python in process").

Usage::

    target/py-venv/bin/python scripts/bench-python-local.py [--rounds 3] [--other PYTHON]

``--other`` names a Python that has highway-env 1.12.1 (and, optionally, EnvPool): each round
runs every driving id there (``envs/tests/data/driving/throughput.py``: random actions, seeded,
auto-reset, the step call timed) and then here in hardline the same way, through
``hardline.gym.make`` (a ``gymnasium.Env``, one instance); then ``make_vec("cartpole-v1", 64)``
against EnvPool's ``CartPole-v1`` with 64 envs (sync, zero actions, numpy). Medians over rounds;
the table gives each pair's ratio and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import time

import numpy as np

import hardline.gym

ROOT = pathlib.Path(__file__).resolve().parents[1]
THROUGHPUT = ROOT / "envs" / "tests" / "data" / "driving" / "throughput.py"
DRIVING = [("highway-v0", 100), ("highway-fast-v0", 400), ("racetrack-v0", 1000), ("intersection-v0", 300),
           ("parking-v0", 2000)]
ENVPOOL = """
import json, sys, time
import numpy as np
import envpool
n, steps = 64, int(sys.argv[1])
env = envpool.make_gymnasium("CartPole-v1", num_envs=n, seed=0)
env.reset()
a = np.zeros(n, dtype=np.int32)
t0 = time.perf_counter()
for _ in range(steps):
    env.step(a)
print(json.dumps({"steps_per_s": n * steps / (time.perf_counter() - t0)}))
"""


def hardline_single(env_id: str, steps: int) -> float:
    """step()/s of one in-process instance, timed around the step call, as throughput.py does."""
    env = hardline.gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    spent = 0.0
    for _ in range(steps):
        a = env.action_space.sample()
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(a)
        spent += time.perf_counter() - t0
        if term or trunc:
            env.reset()
    env.close()
    return steps / spent


def hardline_cartpole(steps: int) -> float:
    vec = hardline.gym.make_vec("cartpole-v1", 64)
    vec.reset(seed=0)
    a = np.zeros(64, dtype=np.int64)
    t0 = time.perf_counter()
    for _ in range(steps):
        vec.step(a)
    rate = 64 * steps / (time.perf_counter() - t0)
    vec.close()
    return rate


def other(python: str, args: list) -> dict:
    out = subprocess.run([python, *args], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--other", help="a Python with highway-env 1.12.1 (and optionally EnvPool)")
    a = parser.parse_args()
    rates: dict = {}
    has_envpool = a.other is not None and subprocess.run(
        [a.other, "-c", "import envpool"], capture_output=True).returncode == 0
    print(f"load {os.getloadavg()[0]:.2f} before; EnvPool {'found' if has_envpool else 'not installed'}")
    for r in range(a.rounds):
        for env_id, steps in DRIVING:
            if a.other:
                theirs = other(a.other, [str(THROUGHPUT), env_id, str(steps)])["steps_per_s"]
                rates.setdefault((env_id, "highway-env"), []).append(theirs)
            ours = hardline_single(env_id, steps * 20)
            rates.setdefault((env_id, "hardline"), []).append(ours)
        if has_envpool:
            assert a.other is not None
            rates.setdefault(("cartpole-v1 × 64", "EnvPool"), []).append(
                other(a.other, ["-c", ENVPOOL, "5000"])["steps_per_s"])
        rates.setdefault(("cartpole-v1 × 64", "hardline"), []).append(hardline_cartpole(5000))
        print(f"round {r + 1} done, load {os.getloadavg()[0]:.2f}", flush=True)
    print()
    print("| env | other | other steps/s | hardline in process steps/s | ratio |")
    print("|---|---|---:|---:|---:|")
    for env_id, _ in [*DRIVING, ("cartpole-v1 × 64", 0)]:
        ours = statistics.median(rates[(env_id, "hardline")])
        name = "EnvPool" if env_id.startswith("cartpole") else "highway-env"
        theirs_list = rates.get((env_id, name))
        if theirs_list:
            theirs = statistics.median(theirs_list)
            print(f"| {env_id} | {name} | {theirs:,.1f} | {ours:,.0f} | {ours / theirs:,.0f}× |")
        else:
            print(f"| {env_id} | {name} | — | {ours:,.0f} | — |")
    print(f"\nload {os.getloadavg()[0]:.2f} after")


if __name__ == "__main__":
    main()
