"""Sub-goal predicates: thresholds either way, plain flags as before, per-episode "ever on", specs that round-trip."""

import json

import numpy as np
import pytest

from ads_wrappers.contract import make_payload
from ads_wrappers.episodes import EpisodeAccumulator
from ads_wrappers.subgoals import SubGoal, as_subgoal, as_subgoals


def test_thresholds_flags_and_missing_keys():
    near = SubGoal("reach", "dist", 0.05, above=False)
    lifted = SubGoal("grasp", "height", 0.1)
    assert near.reached({"dist": 0.05}) and not near.reached({"dist": 0.051})
    assert lifted.reached({"height": 0.1}) and not lifted.reached({"height": 0.09})
    assert near.reached({}) is None
    flag = as_subgoal("near_object")  # truthy, as Meta-World's flags were always counted
    assert flag.reached({"near_object": 0.3}) and not flag.reached({"near_object": 0.0})
    assert (near.column, flag.column) == ("subgoal_reach_rate", "near_object_rate")


def test_bad_subgoals_are_refused():
    with pytest.raises(ValueError, match="finite"):
        SubGoal("reach", "dist", float("nan"))
    with pytest.raises(ValueError, match="name and an info key"):
        SubGoal("", "dist", 0.1)
    with pytest.raises(ValueError, match="distinct"):
        as_subgoals([SubGoal("reach", "a", 1.0), SubGoal("reach", "b", 1.0)])
    with pytest.raises(TypeError, match="SubGoal"):
        as_subgoal(3)


def test_specs_round_trip_through_json():
    goals = [SubGoal("move", "in_place_reward", 0.3, reason="why"), as_subgoal("grasp_success")]
    specs = json.loads(json.dumps([g.spec() for g in goals]))
    assert specs[1] == "grasp_success"
    assert as_subgoals(specs) == tuple(goals)


def test_accumulator_records_ever_on_per_episode():
    payload = make_payload(np.ones(3), 0, np.zeros(1), np.zeros((1, 4, 4)), np.array([4]))
    goals = [SubGoal("reach", "dist", 0.05, above=False), "near_object"]
    acc = EpisodeAccumulator(n_envs=1, subgoal_keys=goals, success_min_steps=0)
    acc.step(0, {"dist": 0.2, "near_object": 0.0}, done=False)
    acc.step(0, {"dist": 0.01, "near_object": 0.0}, done=False)  # on once: the episode reached it
    record = acc.step(0, {"dist": 0.3, "near_object": 0.0, "ads": payload}, done=True)
    assert record.subgoals == {"reach": 1.0, "near_object": 0.0}
    record = acc.step(0, {"dist": 0.3, "ads": payload}, done=True)  # a fresh episode; near_object not reported
    assert record.subgoals == {"reach": 0.0}
