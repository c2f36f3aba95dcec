#!/usr/bin/env python3
"""PyTorch CPU on the same networks and batches as `algos/examples/netbench.rs`, for the
comparison in BENCHMARKS.md §"Networks". Not part of any test: torch is installed only for this
measurement, in a venv of its own:

    python3 -m venv /tmp/torch-venv && /tmp/torch-venv/bin/pip install torch
    /tmp/torch-venv/bin/python scripts/bench-torch.py [ROUNDS]

The sizes are act-v0's (10 observations, a 1-D Gaussian action, a reward critic and 2 cost
critics), OnPolicyConfig's defaults (64×64 tanh, minibatch 64, Adam lr 3e-4, gradients clipped
to 40, critic weight norm 1e-3, PPO clip 0.2), one thread, as the Rust side runs
(`set_threads(1)`). Paths: `step` — critics' loss, backward, clip, Adam; then the actor's
clipped surrogate, backward, clip, Adam; `fwd16` — the actor's forward and a Gaussian sample
with its log-prob on 16 rows (no autograd); `fwd4000` — the actor's forward on 4,000 rows (no
autograd). Each is timed as the median over ROUNDS rounds of the mean of N calls.
"""
import math
import sys
import time

import torch

torch.set_num_threads(1)
OBS, ACT, COSTS, HIDDEN, MB = 10, 1, 2, 64, 64


def mlp(out):
    return torch.nn.Sequential(
        torch.nn.Linear(OBS, HIDDEN), torch.nn.Tanh(),
        torch.nn.Linear(HIDDEN, HIDDEN), torch.nn.Tanh(),
        torch.nn.Linear(HIDDEN, out),
    )


actor = mlp(ACT)
log_std = torch.nn.Parameter(torch.full((ACT,), -0.5))
critics = [mlp(1) for _ in range(1 + COSTS)]
actor_params = list(actor.parameters()) + [log_std]
critic_params = [p for c in critics for p in c.parameters()]
actor_opt = torch.optim.Adam(actor_params, lr=3e-4)
critic_opt = torch.optim.Adam(critic_params, lr=3e-4)

g = torch.Generator().manual_seed(0)
N = 4000
obs = torch.rand(N, OBS, generator=g) * 2 - 1
with torch.no_grad():
    mu = actor(obs)
    act = mu + torch.randn(N, ACT, generator=g) * log_std.exp()
    logp_old = (-0.5 * ((act - mu) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
adv = torch.rand(N, generator=g) * 2 - 1
ret = torch.rand(N, generator=g)
cost_ret = ret.unsqueeze(1).repeat(1, COSTS)
order = torch.randperm(N, generator=g)
at = 0


def step():
    global at
    idx = order[at * MB:(at + 1) * MB]
    at = (at + 1) % (N // MB)
    o, a, lo, ad = obs[idx], act[idx], logp_old[idx], adv[idx]
    # Critics: MSE of each, plus the weights' L2 norm.
    targets = [ret[idx]] + [cost_ret[idx, c] for c in range(COSTS)]
    loss = sum(((c(o).squeeze(1) - t) ** 2).mean() for c, t in zip(critics, targets))
    loss = loss + 1e-3 * sum((p ** 2).sum() for p in critic_params if p.dim() == 2)
    critic_opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(critic_params, 40.0)
    critic_opt.step()
    # Actor: the clipped surrogate.
    m = actor(o)
    logp = (-0.5 * ((a - m) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    ratio = (logp - lo).exp()
    surr = torch.min(ratio * ad, ratio.clamp(0.8, 1.2) * ad)
    aloss = -surr.mean()
    actor_opt.zero_grad()
    aloss.backward()
    torch.nn.utils.clip_grad_norm_(actor_params, 40.0)
    actor_opt.step()


o16 = obs[:16].clone()


def fwd16():
    with torch.no_grad():
        m = actor(o16)
        z = torch.randn(16, ACT)
        a = m + z * log_std.exp()
        lp = (-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        return a, lp


def fwd4000():
    with torch.no_grad():
        return actor(obs)


def timed(f, n):
    t = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t) / n


rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 7
print(f"torch {torch.__version__}, {torch.get_num_threads()} thread")
print("| path | torch µs |")
print("|---|---:|")
for name, f, n in [("step", step, 200), ("fwd16", fwd16, 2000), ("fwd4000", fwd4000, 20)]:
    f()
    ts = sorted(timed(f, n) for _ in range(rounds))
    print(f"| {name} | {ts[len(ts) // 2] * 1e6:.1f} |")
