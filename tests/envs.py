"""Small hand-made environments shared by the tests (no MuJoCo)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class PointReach(gym.Env):
    """A 2-D point that moves by its (clipped) action towards a goal; success near the goal.

    :param horizon: steps per episode (then ``truncated``)
    :param image: observe a small ``(3, 16, 16)`` uint8 image of the point instead of the state
    """

    metadata = {"render_modes": []}

    def __init__(self, horizon: int = 20, image: bool = False) -> None:
        self.horizon, self.image = horizon, image
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        if image:
            self.observation_space = gym.spaces.Box(0, 255, (3, 16, 16), np.uint8)
        else:
            self.observation_space = gym.spaces.Box(-10.0, 10.0, (4,), np.float32)
        self.goal = np.array([1.0, 1.0], dtype=np.float32)

    def _obs(self):
        if not self.image:
            return np.concatenate([self.pos, self.goal]).astype(np.float32)
        img = np.zeros((3, 16, 16), dtype=np.uint8)
        x, y = np.clip(((self.pos + 2) / 4 * 15).astype(int), 0, 15)
        img[:, y, x] = 255
        return img

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-0.1, 0.1, size=2).astype(np.float32)
        self.t = 0
        return self._obs(), {"success": False}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.1 * np.clip(action, -1, 1), -2, 2).astype(np.float32)
        self.t += 1
        dist = float(np.linalg.norm(self.pos - self.goal))
        info = {"success": dist < 0.2, "state": self._obs() if not self.image else self.pos.copy()}
        return self._obs(), -dist, False, self.t >= self.horizon, info


def expert(obs: np.ndarray) -> np.ndarray:
    """Moves straight to the goal (state observations)."""
    return np.clip((obs[2:] - obs[:2]) * 5, -1, 1).astype(np.float32)


def expert_demos(env: gym.Env, n: int = 4, seed: int = 0) -> list[np.ndarray]:
    demos = []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        frames, done = [obs], False
        while not done:
            obs, _, term, trunc, _ = env.step(expert(frames[-1] if not env.image else _state(env)))
            frames.append(obs)
            done = term or trunc
        demos.append(np.stack(frames))
    return demos


def _state(env: PointReach) -> np.ndarray:
    return np.concatenate([env.pos, env.goal])
