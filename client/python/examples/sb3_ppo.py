"""Stable-Baselines3 PPO on a hardline env, the simulation in env-server.

Tried by hand, not run in CI (torch is too heavy): in a venv with `pip install stable-baselines3
./client/python`, after `cargo build --release -p hardline-server`,

    python client/python/examples/sb3_ppo.py cartpole-v1 50000

Each of SB3's 8 DummyVecEnv members is one `hardline.gym.make` env (its own server handle).
"""
import pathlib
import re
import subprocess
import sys
import time

from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

import hardline.gym

server_binary = pathlib.Path(__file__).resolve().parents[3] / "target" / "release" / "env-server"
srv = subprocess.Popen([str(server_binary), "--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"],
                       stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
for line in srv.stdout:
    m = re.search(r"grpc\S*=\S*?(127\.0\.0\.1:\d+)", line)
    if m:
        addr = m.group(1)
        break
env_id = sys.argv[1] if len(sys.argv) > 1 else "cartpole-v1"
steps = int(sys.argv[2]) if len(sys.argv) > 2 else 50_000
venv = make_vec_env(lambda: hardline.gym.make(env_id, server=addr), n_envs=8, seed=0)
model = PPO("MlpPolicy", venv, seed=0, verbose=0, n_steps=256, batch_size=256, n_epochs=10, gamma=0.98,
            gae_lambda=0.8, learning_rate=1e-3, ent_coef=0.0, device="cpu")
before, _ = evaluate_policy(model, venv, n_eval_episodes=20)
t = time.time()
model.learn(total_timesteps=steps)
after, _ = evaluate_policy(model, venv, n_eval_episodes=20)
print(f"SB3 PPO on hardline {env_id}: mean return {before:.1f} -> {after:.1f} after {steps} steps in {time.time() - t:.0f} s")
venv.close()
srv.terminate()
