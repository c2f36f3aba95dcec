#!/usr/bin/env python3
"""Single-process `env.step` throughput of the original ACT gym, for a baseline against act-v0.

    python bench_act_original.py /path/to/act_env.py [steps]

For nobjs 2 and 10 and drivers CV and IDM it steps a zero float64 action `steps` times (default
20000), resetting on done, and prints steps/s. The timed loop includes the resets (as the Rust
criterion bench does). Same environment as gen_act_original_traces.py.
"""

import contextlib
import importlib.util
import sys
import time
import warnings

import numpy as np


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 20000
    # numpy 1.23 warns about the ragged np.array([0.0, action]) on every step (act_env.py L504).
    warnings.simplefilter("ignore")
    spec = importlib.util.spec_from_file_location("act_env_original", sys.argv[1])
    act = importlib.util.module_from_spec(spec)
    with contextlib.redirect_stdout(sys.stderr):
        spec.loader.exec_module(act)
    action = np.array([0.0])
    for nobjs in (2, 10):
        for driver in ("cv", "idm"):
            with contextlib.redirect_stdout(sys.stderr):
                env = act.ActEnv(nobjs=nobjs, driver_model=driver)
                env.seed(0)
            env.reset()
            episodes = 0
            start = time.perf_counter()
            for _ in range(steps):
                _, _, done, _ = env.step(action)
                if done:
                    env.reset()
                    episodes += 1
            elapsed = time.perf_counter() - start
            print(f"nobjs={nobjs:2d} driver={driver:3s} steps={steps} episodes={episodes} "
                  f"{steps / elapsed:9.0f} steps/s ({1e6 * elapsed / steps:.1f} us/step)")


if __name__ == "__main__":
    main()
