"""The one conversion between environment frames and agent steps (the action repeat).

An agent step repeats its action for ``action_repeat`` environment steps; the reference code (DrQ-v2, ROT)
and every budget, frequency and ``eval.csv`` row here count those environment steps as **frames**:
``frames = agent steps * action_repeat``. Going back, a number of frames becomes agent steps **rounded up**:
the fewest agent steps whose frames reach the given frames (a budget of 5 frames at action repeat 2 is 3
agent steps, 6 frames; an episode of 125 environment steps is 63 agent steps, the last one shorter). So the
round trip from steps is exact, and from frames it never loses frames and adds fewer than one agent step's.

>>> frames_to_steps(500_000, 2), frames_to_steps(125, 2), steps_to_frames(63, 2)
(250000, 63, 126)
"""

from __future__ import annotations

import operator

__all__ = ["frames_to_steps", "steps_to_frames"]


def _check(count: int, action_repeat: int, name: str) -> tuple[int, int]:
    count, action_repeat = operator.index(count), operator.index(action_repeat)  # integers only, no floats
    if action_repeat < 1:
        raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
    if count < 0:
        raise ValueError(f"{name} must be >= 0, got {count}")
    return count, action_repeat


def frames_to_steps(frames: int, action_repeat: int) -> int:
    """Agent steps that cover ``frames`` environment frames: ``ceil(frames / action_repeat)``, exactly.

    :raises ValueError: for negative ``frames`` or ``action_repeat < 1``
    :raises TypeError: for a non-integer (a float budget would round twice)
    """
    frames, action_repeat = _check(frames, action_repeat, "frames")
    return -(-frames // action_repeat)


def steps_to_frames(steps: int, action_repeat: int) -> int:
    """Environment frames of ``steps`` agent steps: ``steps * action_repeat``.

    :raises ValueError: for negative ``steps`` or ``action_repeat < 1``
    :raises TypeError: for a non-integer
    """
    steps, action_repeat = _check(steps, action_repeat, "steps")
    return steps * action_repeat
