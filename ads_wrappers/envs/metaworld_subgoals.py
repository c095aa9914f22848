"""Real early sub-goals of Meta-World v3 tasks, read from each env's ``evaluate_state`` / ``compute_reward``.

Meta-World's info carries ``near_object`` and ``grasp_success`` on every task, but what they compute
differs per task and on several tasks they mean nothing: ``grasp_success`` is ``float(tcp_open > 0)`` (the
fingers are apart, which they always are) on door-lock, door-unlock, button-press, button-press-topdown
and drawer-open, ``1.0`` on reach and ``action[3] >= 0`` (the gripper *command*) on door-open;
``near_object`` is the wrench's / hammer's orientation reward (about 0.93-1.0 from the first step) on
assembly and hammer, a distance on reach, a continuous reward on door-open (both truthy at every step), and
on door-lock the hand starts within its 0.05 radius in most episodes. :data:`BY_CONSTRUCTION` lists those flags;
:data:`METAWORLD_SUBGOALS` gives each task the stages its info can express honestly, earliest first:

* ``reach``: the hand at the object;
* ``grasp``: the object held, lifted or its handle engaged;
* ``move``: the object moved part of the way to its goal. Where ``in_place_reward`` is a long-tail
  ``tolerance(dist, bounds=(0, r), margin=m)`` with ``m`` the initial distance (less ``r`` on stick-push), its
  value is ``1 / (9 d^2 + 1)`` with ``d = (dist - r) / m``, so ``in_place_reward >= 0.3`` means ``d <= 0.51``: the
  distance beyond the goal radius about halved. Elsewhere the threshold is an absolute distance between the
  initial value and the success radius (both measured, see ``docs/subgoals.md``).

Each :class:`~ads_wrappers.subgoals.SubGoal` is on at a step when its info key passes the threshold; its
``reason`` quotes the source: ``metaworld/envs/sawyer_*_v3.py`` of Meta-World 3.1.2 (line numbers of the
installed files; ``sawyer_xyz_env.py`` is ``metaworld/sawyer_xyz_env.py``). Every sub-goal is checked
(``tests/test_metaworld_subgoals.py``, ``benchmarks/measure_subgoals.py``): a seeded uniform random policy
turns it on in at most half of 10 episodes and the scripted expert reaches it in at least half of its
episodes. Plain data: importing this module imports neither Meta-World nor MuJoCo.

>>> [g.name for g in subgoals_for("basketball-v3")]
['reach', 'grasp', 'move']
>>> subgoals_for("door-lock-v3")[0].describe(), BY_CONSTRUCTION["door-lock-v3"]
('obj_to_target <= 0.05', ('near_object', 'grasp_success'))
>>> subgoals_for("not-a-task-v3")
()
"""

from __future__ import annotations

from ads_wrappers.subgoals import SubGoal

__all__ = ["BY_CONSTRUCTION", "METAWORLD_SUBGOALS", "subgoals_for"]

_NEAR = "near_object"
_GRASP = "grasp_success"


def _reach_flag(file: str, line: int, radius: float, what: str = "tcp_to_obj") -> SubGoal:
    """``near_object >= 0.5`` where the env computes ``near_object = float(<what> <= radius)``."""
    reason = f"{file}:L{line} evaluate_state: near_object = float({what} <= {radius:g}), the hand at the object"
    return SubGoal("reach", _NEAR, 0.5, reason=reason)


def _grasp_flag(file: str, line: int, lift: float) -> SubGoal:
    """``grasp_success >= 0.5`` where the env computes it from contact (or the fingers) and a lift."""
    reason = (
        f"{file}:L{line} evaluate_state: grasp_success needs the object lifted more than {lift:g} m above "
        "its initial height with the fingers apart (tcp_open > 0)"
    )
    return SubGoal("grasp", _GRASP, 0.5, reason=reason)


def _halfway(file: str, line: int, what: str, margin: str = "the initial distance") -> SubGoal:
    """``in_place_reward >= 0.3``: a long-tail tolerance of ``what`` whose margin is ``margin``."""
    reason = (
        f"{file}:L{line} compute_reward: in_place_reward = tolerance({what}, long_tail, margin = {margin}), "
        ">= 0.3 when the distance beyond the goal radius is at most 0.51 of that margin"
    )
    return SubGoal("move", "in_place_reward", 0.3, reason=reason)


METAWORLD_SUBGOALS: dict[str, tuple[SubGoal, ...]] = {
    "assembly-v3": (
        SubGoal(
            "reach",
            "grasp_reward",
            0.4,
            reason="sawyer_assembly_peg_v3.py:L212-220 compute_reward: grasp_reward is the medium-density caging "
            "reward (caging-and-gripping + reach to the handle) / 2, >= 0.4 with the gripper open only when the "
            "hand is within about 0.01 + 0.17 x its initial distance of the wrench handle",
        ),
        SubGoal(
            "grasp",
            "grasp_reward",
            0.6,
            reason="sawyer_assembly_peg_v3.py:L212-220 and sawyer_xyz_env.py:L831-856: grasp_reward > 0.5 needs "
            "the gripping term, which is non-zero only when the handle is caged (caging > 0.97) and the gripper "
            "closing",
        ),
        SubGoal(
            "move",
            "in_place_reward",
            0.3,
            reason="sawyer_assembly_peg_v3.py:L180-186 _reward_pos: in_place_reward = 0.1 x lifted + 0.9 x "
            "tolerance(scaled wrench-to-peg error, margin 0.4), >= 0.3 when that error is at most 0.27 (0.49 "
            "at rest)",
        ),
    ),
    "hammer-v3": (
        SubGoal(
            "reach",
            "grasp_reward",
            0.3,
            reason="sawyer_hammer_v3.py:L188-196 compute_reward: grasp_reward is the high-density caging reward "
            "(caging-and-gripping + caging) / 2, >= 0.3 with the gripper open only when caging >= 0.6 (the "
            "fingers around the handle)",
        ),
        SubGoal(
            "grasp",
            "grasp_reward",
            0.75,
            reason="sawyer_hammer_v3.py:L188-196 and sawyer_xyz_env.py:L831-841: with the handle caged, "
            "grasp_reward = (gripper effort + 1) / 2, >= 0.75 when the gripper closes with effort >= 0.5",
        ),
        SubGoal(
            "move",
            "in_place_reward",
            0.5,
            reason="sawyer_hammer_v3.py:L154-167 _reward_pos: in_place_reward = 0.1 x lifted + 0.9 x "
            "tolerance(hammer head to nail, margin 0.2), >= 0.5 when the head is within 0.095 m of the nail",
        ),
    ),
    "basketball-v3": (
        _reach_flag("sawyer_basketball_v3.py", 88, 0.05),
        SubGoal(
            "grasp",
            _GRASP,
            0.5,
            reason="sawyer_basketball_v3.py:L89-91 evaluate_state: grasp_success = tcp_open > 0 and the ball "
            "more than 0.03 m above its initial height",
        ),
        _halfway("sawyer_basketball_v3.py", 160, "ball to the hoop, z weighted x2"),
    ),
    "door-unlock-v3": (
        SubGoal(
            "reach",
            _NEAR,
            0.5,
            reason="sawyer_door_unlock_v3.py:L77 evaluate_state: near_object = float(tcp_to_obj <= 0.05), "
            "tcp_to_obj the scaled shoulder-to-lock distance (L138-141, L166)",
        ),
        SubGoal(
            "move",
            "obj_to_target",
            0.06,
            above=False,
            reason="sawyer_door_unlock_v3.py:L154 compute_reward: obj_to_target = abs(target x - lock x), 0.11 at "
            "rest, success at <= 0.02 (L76): the lock pushed about half way",
        ),
    ),
    "lever-pull-v3": (
        SubGoal(
            "reach",
            "grasp_reward",
            0.75,
            reason="sawyer_lever_pull_v3.py:L95, L155-160: grasp_reward = ready_to_lift, a tolerance of the "
            "scaled shoulder-to-lever distance (the legacy grasp_success is ready_to_lift > 0.9, L94: a reach, "
            "not a grasp)",
        ),
        SubGoal(
            "move",
            "in_place_reward",
            0.3,
            reason="sawyer_lever_pull_v3.py:L96, L173-178: in_place_reward = lever_engagement = "
            "tolerance(abs(lever angle - 90 deg), bounds pi/48, margin 75 deg), >= 0.3 once the lever is raised "
            "48 deg",
        ),
    ),
    "stick-push-v3": (
        _reach_flag("sawyer_stick_push_v3.py", 83, 0.03, "tcp_to_stick"),
        SubGoal(
            "grasp",
            _GRASP,
            0.5,
            reason="sawyer_stick_push_v3.py:L84-88 evaluate_state: grasp_success = the pads touch the stick, "
            "tcp_open > 0 and the stick more than 0.01 m above its initial height",
        ),
        _halfway("sawyer_stick_push_v3.py", 299, "stick to target, bounds 0.12", "initial distance - 0.12"),
    ),
    "door-lock-v3": (
        SubGoal(
            "move",
            "obj_to_target",
            0.05,
            above=False,
            reason="sawyer_door_lock_v3.py:L138 compute_reward: obj_to_target = abs(target z - lock z), 0.11 at "
            "rest, success at <= 0.02 (L78): the lock pressed more than half way",
        ),
    ),
    "pick-place-wall-v3": (
        _reach_flag("sawyer_pick_place_wall_v3.py", 99, 0.03),
        _grasp_flag("sawyer_pick_place_wall_v3.py", 101, 0.02),
        _halfway("sawyer_pick_place_wall_v3.py", 209, "obj to target, bounds 0.05"),
    ),
    "door-open-v3": (
        SubGoal(
            "reach",
            _NEAR,
            0.95,
            reason="sawyer_door_v3.py:L83, L148-165: near_object = ready_to_open = hamacher(above_floor, "
            "tolerance(hand to handle, bounds 0.06, margin 0.5)), >= 0.95 within 0.098 m of the handle",
        ),
        SubGoal(
            "move",
            "in_place_reward",
            0.3,
            reason="sawyer_door_v3.py:L86, L168-176: in_place_reward = 0.2 x (door open > 2 deg) + 0.8 x "
            "tolerance(120 deg - angle, bounds 0.5, margin 60 deg), >= 0.3 once the door is 38 deg open",
        ),
    ),
    "button-press-v3": (
        SubGoal(
            "reach",
            "grasp_reward",
            0.6,
            reason="sawyer_button_press_v3.py:L77, L142-147: grasp_reward = near_button = tolerance(tcp_to_obj, "
            "bounds 0.05, margin = initial distance), >= 0.6 within 0.05 + 0.27 x that distance of the button",
        ),
        SubGoal(
            "move",
            "obj_to_target",
            0.05,
            above=False,
            reason="sawyer_button_press_v3.py:L139 compute_reward: obj_to_target = abs(target y - button y), 0.094 "
            "at rest, success at <= 0.02 (L74): the button pressed about half way",
        ),
    ),
    "button-press-topdown-v3": (
        _reach_flag("sawyer_button_press_topdown_v3.py", 75, 0.05),
        SubGoal(
            "move",
            "obj_to_target",
            0.05,
            above=False,
            reason="sawyer_button_press_topdown_v3.py:L135 compute_reward: obj_to_target = abs(target z - "
            "button z), 0.093 at rest, success at <= 0.024 (L74): the button pressed about half way",
        ),
    ),
    "reach-v3": (
        SubGoal(
            "move",
            "in_place_reward",
            0.5,
            reason="sawyer_reach_v3.py:L93, L154-160: in_place_reward = tolerance(hand to goal, bounds 0.05, "
            "margin = initial distance), >= 0.5 when the distance beyond 0.05 is at most a third of it",
        ),
    ),
    "push-v3": (
        _reach_flag("sawyer_push_v3.py", 102, 0.03),
        SubGoal(
            "grasp",
            "grasp_reward",
            0.7,
            reason="sawyer_push_v3.py:L108, L191-199: grasp_reward is the high-density caging reward, with the "
            "puck caged (gripper effort + 1) / 2, >= 0.7 when the gripper closes on it",
        ),
        _halfway("sawyer_push_v3.py", 184, "puck to target, bounds 0.05"),
    ),
    "pick-place-v3": (
        _reach_flag("sawyer_pick_place_v3.py", 99, 0.03),
        _grasp_flag("sawyer_pick_place_v3.py", 101, 0.02),
        _halfway("sawyer_pick_place_v3.py", 265, "obj to target, bounds 0.05"),
    ),
    "drawer-open-v3": (
        _reach_flag("sawyer_drawer_open_v3.py", 80, 0.03, "norm(handle - hand)"),
        SubGoal(
            "move",
            "obj_to_target",
            0.1,
            above=False,
            reason="sawyer_drawer_open_v3.py:L84, L125: obj_to_target = handle to its open position, 0.19 at "
            "rest, success at <= 0.03 (L79): the drawer more than half open",
        ),
    ),
}
"""Task -> its sub-goals, earliest stage first (none for a stage its info cannot express honestly)."""

BY_CONSTRUCTION: dict[str, tuple[str, ...]] = {
    "assembly-v3": (_NEAR,),  # near_object = the wrench's orientation reward, ~1.0 lying flat (L83, L230-236)
    "hammer-v3": (_NEAR,),  # near_object = the hammer's orientation reward, ~0.93 at rest (L78, L208-214)
    "door-unlock-v3": (_GRASP,),  # grasp_success = float(obs[3] > 0) (L78, L167)
    "door-lock-v3": (_NEAR, _GRASP),  # the hand starts within near_object's radius (L79); grasp as above (L80)
    "door-open-v3": (_NEAR, _GRASP),  # near_object > 0 always (L83); grasp_success = action[3] >= 0 (L84, L132)
    "button-press-v3": (_GRASP,),  # grasp_success = float(obs[3] > 0) (L76, L162)
    "button-press-topdown-v3": (_GRASP,),  # grasp_success = float(obs[3] > 0) (L76, L158)
    "reach-v3": (_NEAR, _GRASP),  # near_object = the distance to the goal (> 0); grasp_success = 1.0 (L90-91)
    "drawer-open-v3": (_GRASP,),  # grasp_success = float(obs[3] > 0) (L81, L154)
}
"""Task -> the legacy flags (``near_object``, ``grasp_success``) that are meaningless on it: truthy by
construction, or truthy for a uniform random policy in more than half of its episodes (the legacy rule of
:class:`~ads_wrappers.episodes.EpisodeAccumulator`: a flag is on at a step when ``bool(info[key])``)."""


def subgoals_for(task: str) -> tuple[SubGoal, ...]:
    """The sub-goals of ``task`` (earliest stage first); an empty tuple for a task not in the table."""
    return METAWORLD_SUBGOALS.get(task, ())
