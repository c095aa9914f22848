"""Record Reacher-v5 demos (observations only) with a crude Jacobian-transpose P-controller.

    python -m examples.zoo.reacher_demos --out demos/reacher-v5.npz --num-demos 10

The controller pushes the fingertip towards the target (``obs[8:10]`` is fingertip minus target) with
damping on the joint velocities; it is an expert for the plumbing, not a tuned one.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

from ads_wrappers.demos import DemoSet

LINKS = (0.1, 0.11)  # Reacher's link lengths


def reacher_expert(obs: np.ndarray, kp: float = 60.0, kd: float = 0.3) -> np.ndarray:
    """Torques ``-kp J^T (fingertip - target) - kd qvel``, clipped to [-1, 1]."""
    q1 = np.arctan2(obs[2], obs[0])
    q12 = q1 + np.arctan2(obs[3], obs[1])
    l1, l2 = LINKS
    s1, c1, s12, c12 = np.sin(q1), np.cos(q1), np.sin(q12), np.cos(q12)
    jac = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
    torque = -kp * jac.T @ obs[8:10] - kd * obs[6:8]
    return np.clip(torque, -1.0, 1.0).astype(np.float32)


def record(num_demos: int, seed: int = 0, env_id: str = "Reacher-v5") -> DemoSet:
    """``num_demos`` expert episodes of ``env_id`` (every episode kept: Reacher reports no success)."""
    env = gym.make(env_id)
    try:
        return DemoSet.from_policy(
            env,
            reacher_expert,
            num_demos,
            require_success=False,
            seed=seed,
            progress=False,
            metadata={"expert": "examples.zoo.reacher_demos.reacher_expert"},
        )
    finally:
        env.close()


def cli(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demos/reacher-v5.npz"))
    parser.add_argument("--num-demos", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print(f"wrote {record(args.num_demos, args.seed).save(args.out)}")


if __name__ == "__main__":
    cli()
