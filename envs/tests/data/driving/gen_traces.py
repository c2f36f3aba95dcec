"""Generates the scene-replay traces the Rust tests compare against (highway-env 1.12.1).

Usage: python gen_traces.py OUT_DIR
For each case: make the env with the case's config, reset(seed), dump the complete initial scene
(every vehicle's class, pose, speed, target speed and lane, IDM delta, lane-change timer, route)
in hardline's `scene` config format, then step a fixed action sequence and record per step the
observation, reward, flags, info and every vehicle's pose and speed.
"""
import json
import sys

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle

out_dir = sys.argv[1]


def lane(li):
    return [str(li[0]), str(li[1]), int(li[2])]


def dump_vehicle(v):
    d = {"position": [float(v.position[0]), float(v.position[1])], "heading": float(v.heading),
         "speed": float(v.speed), "check_collisions": bool(v.check_collisions), "crashed": bool(v.crashed)}
    if isinstance(v, MDPVehicle):
        d["kind"] = "mdp"
    elif isinstance(v, IDMVehicle):
        d["kind"] = "idm"
        d["delta"] = float(v.DELTA)
        d["timer"] = float(v.timer)
        d["enable_lane_change"] = bool(v.enable_lane_change)
    elif isinstance(v, ControlledVehicle):
        d["kind"] = "controlled"
    else:
        d["kind"] = "vehicle"
    if getattr(v, "is_yielding", False):
        d["yielding"] = True
    if isinstance(v, ControlledVehicle):
        d["target_speed"] = float(v.target_speed)
        d["target_lane_index"] = lane(v.target_lane_index)
        d["route"] = [[str(r[0]), str(r[1]), None if r[2] is None else int(r[2])] for r in (v.route or [])]
    return d


def state(env):
    return [[float(v.position[0]), float(v.position[1]), float(v.heading), float(v.speed), bool(v.crashed)]
            for v in env.unwrapped.road.vehicles]


CASES = [
    # name, env id, config overrides, seed, actions
    ("highway_meta", "highway-v0", {}, 3, [1, 3, 3, 0, 1, 2, 4, 1, 3, 1, 0, 0]),
    ("highway_meta_long", "highway-v0", {}, [0, 1, 2, 4, 6, 7, 8, 9, 10, 12],
     [1, 1, 3, 1, 2, 1, 1, 4, 1, 0, 1, 1, 1, 2, 1]),
    ("highway_fast_meta", "highway-fast-v0", {}, 11, [3, 3, 2, 1, 0, 3, 1, 4, 1, 2, 3, 3, 1, 1]),
    ("highway_fast_long", "highway-fast-v0", {}, [1, 2, 3, 4, 5, 6, 7, 8, 9, 10],
     [1, 1, 4, 1, 2, 1, 1, 1, 0, 1, 1, 1, 3, 1, 1, 1, 1, 1, 1, 1]),
    ("highway_ttc", "highway-v0", {"observation": {"type": "TimeToCollision", "horizon": 5}}, [0, 1, 2, 3, 4, 5, 6],
     [1, 3, 1, 2, 1, 4, 0, 1]),
    ("highway_fast_grid", "highway-fast-v0", {"observation": {"type": "OccupancyGrid"}}, [0, 1, 2, 3, 4, 5],
     [1, 3, 1, 2, 1, 4, 0, 1]),
    ("highway_lidar", "highway-v0", {"observation": {"type": "LidarObservation"}}, [0, 1, 2, 3, 4, 5],
     [1, 3, 1, 2, 1, 4, 0, 1]),
    ("highway_continuous", "highway-v0",
     {"action": {"type": "ContinuousAction"},
      "observation": {"type": "Kinematics", "vehicles_count": 7,
                      "features": ["presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h",
                                   "cos_d", "sin_d", "long_off", "lat_off", "ang_off"]}},
     5, [[0.3, 0.02], [0.8, -0.05], [-0.2, 0.0], [1.0, 0.1], [0.5, -0.1], [0.0, 0.0], [-1.0, 0.3], [0.2, -0.3]]),
    ("parking", "parking-v0", {"vehicles_count": 4}, 2,
     [[1.0, 0.3], [1.0, 0.3], [0.5, 0.8], [0.2, -0.5], [-0.3, 0.1], [1.0, 1.0], [0.9, -1.0], [0.4, 0.0],
      [1.0, 0.2], [1.0, -0.2], [0.7, 0.5], [-1.0, 0.0], [0.0, 0.0], [1.0, 0.6], [1.0, 0.6], [1.0, -0.6],
      [0.8, 0.0], [0.8, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]),
    # Steering that follows the first bend for a while, then drifts off the road.
    ("racetrack", "racetrack-v0", {}, 4, "track:60"),
    # Spawning off (spawn_probability 0) so the trace is deterministic after the pinned start;
    # the initial traffic and the 3 s warm-up are highway-env's.
    ("intersection", "intersection-v0", {"spawn_probability": 0}, [0, 1, 2, 3, 4, 5],
     [1, 1, 2, 1, 0, 1, 2, 2, 1, 1, 1, 1, 1]),
    ("intersection_slow", "intersection-v0", {"spawn_probability": 0}, 8,
     [0, 0, 1, 0, 0, 1, 2, 2, 2, 2, 2, 2, 2]),
    ("racetrack_kinematics", "racetrack-v0",
     {"observation": {"type": "Kinematics", "features": ["presence", "x", "y", "vx", "vy", "lat_off", "ang_off"]},
      "other_vehicles": 3},
     7, "track:25"),
]


def flat_obs(obs):
    if isinstance(obs, dict):
        return np.concatenate([np.asarray(obs[k], dtype=np.float64).ravel() for k in sorted(obs)]).tolist()
    return np.asarray(obs, dtype=np.float64).ravel().tolist()

def run(env_id, cfg, seed, actions):
    env = gym.make(env_id, config=cfg)
    obs, info = env.reset(seed=seed)
    u = env.unwrapped
    scene = {"vehicles": [dump_vehicle(v) for v in u.road.vehicles]}
    if hasattr(u.road, "steps"):
        scene["road_steps"] = int(u.road.steps)
    scene["ego"] = u.road.vehicles.index(u.vehicle)
    goal = getattr(u.vehicle, "goal", None)
    if goal is not None:
        scene["goal"] = {"position": [float(goal.position[0]), float(goal.position[1])],
                         "heading": float(goal.heading), "length": float(goal.LENGTH), "width": float(goal.WIDTH)}
    steps = []
    if isinstance(actions, str):
        # "track:N": N steps of a lane-keeping steering controller, recorded as float32 actions.
        n = int(actions.split(":")[1])
        actions = []
        for _ in range(n):
            v = u.vehicle
            s_, lat = v.lane.local_coordinates(v.position)
            ang = v.lane.local_angle(v.heading, s_)
            steer = np.clip(-0.15 * lat - 1.2 * ang, -np.pi / 4, np.pi / 4)
            actions.append([float(np.float32(steer / (np.pi / 4)))])
            obs2, r, term, trunc, inf = env.step(np.array(actions[-1], dtype=np.float32))
            steps.append(record(env, obs2, r, term, trunc, inf))
            if term or trunc:
                break
        return env, obs, scene, steps, actions
    for a in actions:
        act = np.array(a, dtype=np.float32) if isinstance(a, list) else a
        obs2, r, term, trunc, inf = env.step(act)
        steps.append(record(env, obs2, r, term, trunc, inf))
        if term or trunc:
            break
    return env, obs, scene, steps, actions


def record(env, obs2, r, term, trunc, inf):
    return {"obs": flat_obs(obs2), "reward": float(r), "is_success": bool(inf.get("is_success", False)),
            "terminated": bool(term), "truncated": bool(trunc), "speed": float(inf["speed"]),
            "crashed": bool(inf["crashed"]),
            "rewards": {k: float(v) for k, v in inf.get("rewards", {}).items()},
            "vehicles": state(env), "arrived": bool(getattr(env.unwrapped, "has_arrived", lambda v: False)(env.unwrapped.vehicle))}


for name, env_id, cfg, seeds, actions in CASES:
    # A list of seeds: the first whose episode runs the whole action sequence without a crash.
    for seed in (seeds if isinstance(seeds, list) else [seeds]):
        env, obs, scene, steps, acts = run(env_id, cfg, seed, actions)
        if not isinstance(seeds, list) or (len(steps) == len(actions) and not steps[-1]["crashed"]):
            break
    data = {"env": env_id, "config": cfg, "seed": seed, "scene": scene,
            "reset_obs": flat_obs(obs),
            "actions": acts[:len(steps)], "steps": steps}
    with open(f"{out_dir}/{name}.json", "w") as f:
        json.dump(data, f, separators=(",", ":"))
    print(name, len(steps), "steps, crashed:", steps[-1]["crashed"])
