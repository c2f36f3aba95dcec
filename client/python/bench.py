"""Python client throughput beside the Rust client, against one env-server, in one run.

    cargo build --release -p hardline-server -p hardline-tests
    target/py-venv/bin/python client/python/bench.py [--seconds 2] [--runs 3] [--same-core CPU]

Starts target/release/env-server on free ports, measures the Python client (single env: steps/s
and p50/p99 of `step`; vector env: env-steps/s at 16 and 64 instances), then runs
target/release/env-bench against the same server, and prints both tables.
"""

import argparse
import os
import pathlib
import subprocess
import time

import numpy as np

import hardline.gym

ROOT = pathlib.Path(__file__).resolve().parents[2]


def single(server, seconds):
    env = hardline.gym.make("act-v0", server=server)
    env.reset(seed=0)
    actions = [np.array([((t * 7) % 17) / 4.0 - 2.0], dtype=np.float32) for t in range(17)]
    latencies, t, start = [], 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        before = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(actions[t % 17])
        latencies.append(time.perf_counter() - before)
        if terminated or truncated:
            env.reset()
        t += 1
    rate = t / (time.perf_counter() - start)
    env.close()
    return rate, latencies


def vector(server, n, seconds):
    vec = hardline.gym.make_vec("act-v0", n, server=server)
    vec.reset(seed=0)
    actions = [np.full((n, 1), ((t * 7) % 17) / 4.0 - 2.0, dtype=np.float32) for t in range(17)]
    t, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        vec.step(actions[t % 17])
        t += 1
    rate = t * n / (time.perf_counter() - start)
    vec.close()
    return rate


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--same-core", type=int, metavar="CPU", default=None,
                   help="run this process, the env-server and env-bench on one CPU (Linux)")
    args = p.parse_args()
    if args.same_core is not None:
        # Children inherit the mask. On a small VM a round trip between two vCPUs pays for
        # waking a halted vCPU; on one CPU the hand-off is a local context switch.
        os.sched_setaffinity(0, {args.same_core})
    release = ROOT / "target" / "release"
    server = subprocess.Popen([release / "env-server", "--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"],
                              stdout=subprocess.PIPE, text=True)
    try:
        addrs = dict(w.split("=", 1) for w in server.stdout.readline().split() if "=" in w)
        grpc_addr, http_addr = addrs["grpc"], addrs["http"]
        rows = []
        runs = [single(grpc_addr, args.seconds) for _ in range(args.runs)]
        runs.sort(key=lambda r: r[0])
        lat = np.sort(np.concatenate([np.array(r[1]) for r in runs])) * 1e6
        rows.append(("Python gymnasium.Env step", 1, runs[len(runs) // 2][0], np.percentile(lat, 50), np.percentile(lat, 99)))
        for n in (16, 64):
            rates = sorted(vector(grpc_addr, n, args.seconds) for _ in range(args.runs))
            rows.append(("Python VectorEnv step", n, rates[len(rates) // 2], None, None))
        print("| client | instances / call | env-steps/s | p50 µs | p99 µs |")
        print("|---|---:|---:|---:|---:|")
        def f(v):
            return "—" if v is None else f"{v:.0f}"

        for name, n, rate, p50, p99 in rows:
            print(f"| {name} | {n} | {rate:,.0f} | {f(p50)} | {f(p99)} |")
        print()
        print("Rust client, same server:")
        subprocess.run([release / "env-bench", "--grpc", grpc_addr, "--http", http_addr,
                        "--seconds", str(args.seconds), "--runs", str(args.runs)], check=True)
    finally:
        server.terminate()
        server.wait(timeout=10)


if __name__ == "__main__":
    main()
