"""Types of the native module (client/python/native/src/lib.rs)."""

from typing import Optional

import numpy as np
import numpy.typing as npt

class NativeError(Exception):
    """args: (code, message), code as gRPC names it."""

class VecEnv:
    num_envs: int
    def __init__(self, env_id: str, config_json: str, num_envs: int) -> None: ...
    def spec(self) -> bytes: ...
    def reset(self, seed: Optional[int], obs: npt.NDArray[np.float32], info: npt.NDArray[np.float32]) -> None: ...
    def step(
        self,
        actions: npt.NDArray[np.float32],
        obs: npt.NDArray[np.float32],
        rewards: npt.NDArray[np.float32],
        costs: npt.NDArray[np.float32],
        terminated: npt.NDArray[np.bool_],
        truncated: npt.NDArray[np.bool_],
        info: npt.NDArray[np.float32],
        has_final: npt.NDArray[np.bool_],
        final_obs: npt.NDArray[np.float32],
        final_info: npt.NDArray[np.float32],
    ) -> int: ...
    def cost(
        self, index: int, actions: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
    def snapshot(self, index: int) -> bytes: ...
    def restore(self, index: int, snapshot: bytes) -> None: ...
    def render(self, index: int, width: int, height: int) -> npt.NDArray[np.uint8]: ...
    def compute_reward(
        self, achieved: npt.NDArray[np.float32], desired: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.float32]: ...

def serve(argv: list[str]) -> None: ...
def env_ids() -> list[str]: ...
