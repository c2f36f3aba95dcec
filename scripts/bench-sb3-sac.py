#!/usr/bin/env python3
"""Stable-Baselines3's SAC on Pendulum-v1 at the sizes `agent bench --algo sac` uses, for the
update-speed comparison in BENCHMARKS.md §"Off-policy update speed" (issue 12). Not part of any
test: torch and SB3 are installed only for this measurement, in a venv of their own:

    python3 -m venv /tmp/torch-venv && /tmp/torch-venv/bin/pip install torch stable-baselines3 gymnasium
    /tmp/torch-venv/bin/python scripts/bench-sb3-sac.py [ROUNDS] [GRAD_STEPS]

SB3's SAC defaults are hardline's `[off_policy]` defaults: [256, 256] ReLU actor and twin
critics, batch 256, buffer 1e6, lr 3e-4, τ 0.005, γ 0.99, automatic entropy, one gradient step
per env step. One torch thread, as `agent bench` runs on one core. Two figures, each the median
over ROUNDS rounds:

- `train`: gradient steps per second of `SAC.train` alone on a buffer filled with 2,000
  random-action transitions (sampling, the critics' and actor's losses, backward, Adam, α,
  Polyak) — what `agent bench` reports as gradient steps/s;
- `learn`: env-steps per second of `SAC.learn` end to end (one env step, one gradient step),
  after the warm-up.
"""
import statistics
import sys
import time

import gymnasium as gym
import torch
from stable_baselines3 import SAC

torch.set_num_threads(1)
ROUNDS = int(sys.argv[1]) if len(sys.argv) > 1 else 5
STEPS = int(sys.argv[2]) if len(sys.argv) > 2 else 200


def make():
    return SAC(
        "MlpPolicy",
        gym.make("Pendulum-v1"),
        learning_starts=2000,
        batch_size=256,
        train_freq=1,
        gradient_steps=1,
        seed=0,
        device="cpu",
        verbose=0,
    )


def main():
    model = make()
    # Fill the buffer with the warm-up's random actions (no gradient step is taken before
    # learning_starts).
    model.learn(total_timesteps=2000)
    train, learn = [], []
    for _ in range(ROUNDS):
        start = time.perf_counter()
        model.train(gradient_steps=STEPS, batch_size=256)
        train.append(STEPS / (time.perf_counter() - start))
        start = time.perf_counter()
        model.learn(total_timesteps=STEPS, reset_num_timesteps=False)
        learn.append(STEPS / (time.perf_counter() - start))
    print(f"torch {torch.__version__}, SB3 {__import__('stable_baselines3').__version__}, 1 thread")
    print(f"SB3 SAC train: {statistics.median(train):.1f} gradient steps/s (rounds {', '.join(f'{x:.1f}' for x in train)})")
    print(f"SB3 SAC learn: {statistics.median(learn):.1f} env-steps/s (rounds {', '.join(f'{x:.1f}' for x in learn)})")


if __name__ == "__main__":
    main()
