#!/usr/bin/env python3
"""Record reference rollouts of the original ACT gym for `envs/tests/act_original.rs`.

The original is `gym-act/gym_act/envs/act_env.py` of PhilippeW83440/CS234_Project (commit
3e15edc7109a2ea87b6c883ad35ccfb2cb56ea58; sha256 85f5d809...f253c9). It is not part of this
repository: pass its path on the command line. It runs unmodified with Python 3.11, numpy 1.23.5
and gym 0.9.1 (installed with --no-deps, plus requests and six, which gym imports at load time)
and opencv-python-headless (imported at module level, used only for rendering); see
`docs/act-original.md` section 10.

    python gen_act_original_traces.py /path/to/act_env.py [envs/tests/data/act_original_traces.json]
    python gen_act_original_traces.py /path/to/act_env.py /tmp/big.json --sampled 100

With `--sampled N` it writes, instead of the committed cases, N episodes for each of nobjs 2, 4
and 10 and drivers CV and IDM, from the original's own seeded `reset` and random action
sequences: too large to commit, replayed by the ignored test of `act_original.rs` with
`ACT_ORIGINAL_TRACES=/tmp/big.json cargo test -p hardline-envs --test act_original -- --ignored`.

Each case fixes an explicit initial state with integer car states, as the original's `reset`
samples them (right-hand cars with a zero vy draw carry -0.0), writes it into `env.s` after
`reset()`, and steps a fixed sequence of float64 actions that are exact in float32 (multiples of
0.25 in [-2, 2], stored as quarter units) until done or 300 steps. Basic drivers are left out:
their draws come from numpy's global RNG.

Per step it records the post-step state `env.s`, the reward, done, the original's
`get_smallest_TTC` of the post-step state (value and car index) and `env.dist_nearest_obj`.
Floats are written as Python `repr` strings ('inf' for infinity) so that a reader that parses
them with a correctly rounded parser (Rust `str::parse::<f64>`) gets the exact bits back.
"""

import contextlib
import hashlib
import importlib.util
import json
import platform
import sys
import warnings

import numpy as np

MAX_STEPS = 300


def load_original(path):
    spec = importlib.util.spec_from_file_location("act_env_original", path)
    module = importlib.util.module_from_spec(spec)
    with contextlib.redirect_stdout(sys.stderr):
        spec.loader.exec_module(module)
    return module


def f(v):
    return repr(float(v))


def right(x, y, vx, vy):
    """A right-hand car as the original samples it: vx = -draw, vy = -draw (so 0 gives -0.0)."""
    return [float(x), float(y), -float(vx), -float(vy)]


def left(x, y, vx, vy):
    return [float(x), float(y), float(vx), float(vy)]


def sampled(act, nobjs, driver, seed):
    """The integer initial cars that the original's own `reset` draws for `seed`."""
    with contextlib.redirect_stdout(sys.stderr):
        env = act.ActEnv(nobjs=nobjs, driver_model=driver)
        env.seed(seed)
        env.reset()
    s = env.s
    return [[float(v) for v in s[4 + 4 * n: 8 + 4 * n]] for n in range(nobjs)]


def pattern(seed, n=MAX_STEPS):
    return [int(k) for k in np.random.RandomState(seed).randint(-8, 9, size=n)]


def cases(act):
    const0 = [0] * MAX_STEPS
    brake = [-8] * MAX_STEPS
    return [
        # The ego reaches the goal (reward 999) at step 50; both cars pass far away.
        dict(name="cv2_goal", nobjs=2, driver="cv",
             cars=[left(10, 30, 10, 2), right(160, 170, 12, 1)], actions=const0),
        # Car 0 crosses the ego's path at y = 80 on step 20: collision (-1001).
        dict(name="cv2_collision", nobjs=2, driver="cv",
             cars=[left(40, 80, 15, 0), right(180, 150, 20, 0)], actions=const0),
        # Car 0 passes about 12 m from the ego: 10 m < distance < 15 m on several steps, where
        # the original reports the discs' separation time (overlap quirk), then the goal.
        dict(name="cv2_near_miss_overlap", nobjs=2, driver="cv",
             cars=[left(40, 100, 15, 0), right(190, 40, 10, 3)], actions=const0),
        # The same near miss with reward shaping: -10*(10 - TTC) on every step with TTC <= 10.
        dict(name="cv2_near_miss_shaping", nobjs=2, driver="cv", reward_shaping=True,
             cars=[left(40, 100, 15, 0), right(190, 40, 10, 3)], actions=const0),
        # Full braking: the ego stops near y = 100 and its vy turns negative on step 51
        # (backward, -1001). IDM's +3 along +x speeds car 0 up and reverses car 1.
        dict(name="idm2_backward", nobjs=2, driver="idm",
             cars=[left(5, 30, 10, 0), right(170, 185, 14, 0)], actions=brake),
        # Brake 50 steps, then hold 0: vy stays at a tiny positive value, the ego never moves
        # again and nothing terminates, so the replay runs into the 300-step cap.
        dict(name="cv2_standstill_cap", nobjs=2, driver="cv",
             cars=[left(0, 30, 10, 0), right(199, 189, 10, 0)],
             actions=[-8] * 50 + [0] * (MAX_STEPS - 50)),
        # A slower ego (scenario ego_speed) and varying actions among 4 IDM cars, one of them on a
        # near-miss course.
        dict(name="idm4_mixed", nobjs=4, driver="idm", ego_speed=15.0,
             cars=[left(20, 70, 12, 0), left(0, 150, 20, 4), right(195, 60, 24, 2),
                   right(150, 120, 18, 0)],
             actions=pattern(4)),
        dict(name="idm4_sampled", nobjs=4, driver="idm",
             cars=sampled(act, 4, "idm", 7), actions=pattern(7)),
        dict(name="cv10_sampled", nobjs=10, driver="cv",
             cars=sampled(act, 10, "cv", 3), actions=pattern(3)),
        dict(name="idm10_sampled", nobjs=10, driver="idm",
             cars=sampled(act, 10, "idm", 11), actions=pattern(11)),
        dict(name="idm10_sampled_accelerate", nobjs=10, driver="idm",
             cars=sampled(act, 10, "idm", 5), actions=[8] * MAX_STEPS),
    ]


def sampled_cases(act, per_combo):
    out = []
    for nobjs in (2, 4, 10):
        for driver in ("cv", "idm"):
            for i in range(per_combo):
                seed = 1000 * nobjs + i
                out.append(dict(name=f"{driver}{nobjs}_seed{seed}", nobjs=nobjs, driver=driver,
                                reward_shaping=i % 2 == 1, cars=sampled(act, nobjs, driver, seed),
                                actions=pattern(seed)))
    return out


def run_case(act, case):
    nobjs = case["nobjs"]
    ego_speed = case.get("ego_speed", 20.0)
    with contextlib.redirect_stdout(sys.stderr):
        env = act.ActEnv(nobjs=nobjs, driver_model=case["driver"],
                         reward_shaping=case.get("reward_shaping", False))
        env.seed(0)
        env.reset()
    init = [100.0, 0.0, 0.0, ego_speed] + [v for car in case["cars"] for v in car]
    env.s = np.array(init, dtype=float)
    steps = []
    for k in case["actions"]:
        _, reward, done, info = env.step(np.array([k / 4.0], dtype=np.float64))
        assert info == {}
        ttc, ttc_car = act.get_smallest_TTC(env.s)
        assert ttc == env.smallest_TTC or (np.isnan(ttc) and np.isnan(env.smallest_TTC))
        steps.append(dict(s=[f(v) for v in env.s], r=f(reward), done=bool(done), ttc=f(ttc),
                          ttc_car=int(ttc_car), dist=f(env.dist_nearest_obj)))
        if done:
            break
    out = dict(name=case["name"], nobjs=nobjs, driver=case["driver"],
               reward_shaping=case.get("reward_shaping", False), ego_speed=f(ego_speed),
               cars=[[f(v) for v in car] for car in case["cars"]],
               init=[f(v) for v in init], actions_quarters=case["actions"][:len(steps)],
               steps=steps)
    return out


def summary(case):
    steps = case["steps"]
    last = steps[-1]
    dists = [float(s["dist"]) for s in steps]
    overlap = sum(10.0 < d < 15.0 for d in dists)
    vy_min = min(float(s["s"][3]) for s in steps)
    return (f"{case['name']:28s} steps={len(steps):3d} done={last['done']} r_last={last['r']} "
            f"min_dist={min(dists):.3f} overlap_steps={overlap} min_vy={vy_min:.3g}")


def main():
    # numpy 1.23 warns about the ragged np.array([0.0, action]) on every step (act_env.py L504).
    warnings.simplefilter("ignore")
    args = sys.argv[1:]
    per_combo = None
    if "--sampled" in args:
        i = args.index("--sampled")
        per_combo = int(args[i + 1])
        del args[i:i + 2]
    if not args:
        sys.exit(__doc__)
    path = args[0]
    out_path = args[1] if len(args) > 1 else "act_original_traces.json"
    act = load_original(path)
    chosen = cases(act) if per_combo is None else sampled_cases(act, per_combo)
    with open(path, "rb") as fh:
        sha = hashlib.sha256(fh.read()).hexdigest()
    result = dict(
        source=dict(repo="PhilippeW83440/CS234_Project",
                    path="gym-act/gym_act/envs/act_env.py",
                    commit="3e15edc7109a2ea87b6c883ad35ccfb2cb56ea58", sha256=sha),
        generator=dict(python=platform.python_version(), numpy=np.__version__,
                       gym=__import__("gym").__version__, libc=" ".join(platform.libc_ver()),
                       machine=platform.machine()),
        cases=[run_case(act, c) for c in chosen],
    )
    if per_combo is None:
        for c in result["cases"]:
            print(summary(c), file=sys.stderr)
    else:
        steps = sum(len(c["steps"]) for c in result["cases"])
        print(f"{len(result['cases'])} episodes, {steps} steps", file=sys.stderr)
    with open(out_path, "w") as fh:
        json.dump(result, fh, separators=(",", ":"))
        fh.write("\n")


if __name__ == "__main__":
    main()
