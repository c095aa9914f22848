"""Tests for ads_wrappers.demos: validation, atomic .npz persistence, videos and policy rollouts."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ads_wrappers.demo_checks import DemoValidationError
from ads_wrappers.demos import FORMAT_VERSION, DemoCollectionError, DemoSet


def _demos(lengths=(3, 5), shape=(4,), dtype=np.float32, seed=0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [(rng.random((n, *shape)) * 100).astype(dtype) for n in lengths]


def _assert_same(a: DemoSet, b: DemoSet) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert (a.cost_views is None) == (b.cost_views is None)
    for x, y in zip(a.cost_views or [], b.cost_views or []):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert a.metadata == b.metadata


# ---------------------------------------------------------------------- container and round trip
def test_container_protocol_and_properties():
    arrays = _demos(lengths=(3, 5, 2), shape=(2, 3), dtype=np.uint8)
    demos = DemoSet.from_arrays(arrays, metadata={"task": "hammer"})
    assert len(demos) == 3
    assert demos[1] is arrays[1]
    assert [d.shape[0] for d in demos] == demos.lengths == [3, 5, 2]
    assert demos.obs_shape == (2, 3)
    assert demos.dtype == np.uint8
    text = repr(demos)
    assert "num_demos=3" in text and "hammer" in text and len(text) < 300
    assert demos == demos and demos != DemoSet.from_arrays(arrays)


def test_from_arrays_accepts_stacked_array():
    stacked = np.zeros((3, 4, 2), dtype=np.float32)
    demos = DemoSet.from_arrays(stacked)
    assert demos.lengths == [4, 4, 4] and demos.obs_shape == (2,)


_dtypes = st.sampled_from([np.uint8, np.int16, np.float32, np.float64, np.bool_])
_metadata = st.dictionaries(
    st.text(min_size=1, max_size=8),
    st.one_of(
        st.integers(-1000, 1000),
        st.text(max_size=8),
        st.booleans(),
        st.none(),
        st.lists(st.integers(0, 9), max_size=3),
    ),
    max_size=4,
)


@settings(max_examples=25, deadline=None)
@given(
    lengths=st.lists(st.integers(2, 6), min_size=1, max_size=4),
    shape=st.sampled_from([(1,), (3,), (2, 3), (4, 4, 3)]),
    dtype=_dtypes,
    with_views=st.booleans(),
    compressed=st.booleans(),
    metadata=_metadata,
    seed=st.integers(0, 2**16),
)
def test_save_load_round_trip(lengths, shape, dtype, with_views, compressed, metadata, seed):
    observations = _demos(lengths, shape, dtype, seed)
    views = _demos(lengths, (5, 5, 3), np.uint8, seed + 1) if with_views else None
    demos = DemoSet.from_arrays(observations, views, metadata)
    with tempfile.TemporaryDirectory() as tmp:
        path = demos.save(Path(tmp) / "demos.npz", compressed=compressed)
        loaded = DemoSet.load(path)
    _assert_same(demos, loaded)
    assert loaded.lengths == list(lengths)


def test_save_appends_suffix_creates_dirs_and_converts_numpy_metadata(tmp_path):
    demos = DemoSet.from_arrays(_demos(), metadata={"frame_skip": np.int64(2), "cam": np.array([1, 2])})
    path = demos.save(tmp_path / "a" / "b" / "expert")
    assert path == tmp_path / "a" / "b" / "expert.npz" and path.is_file()
    assert DemoSet.load(path).metadata == {"frame_skip": 2, "cam": [1, 2]}


def test_save_overwrites_existing_file(tmp_path):
    path = tmp_path / "d.npz"
    DemoSet.from_arrays(_demos(seed=1)).save(path)
    new = DemoSet.from_arrays(_demos(lengths=(2, 2, 2), seed=2), metadata={"v": 2})
    new.save(path)
    _assert_same(new, DemoSet.load(path))
    assert os.listdir(tmp_path) == ["d.npz"]


# ---------------------------------------------------------------------- atomicity
def _crashing_savez(file: Any, *args: Any, **kwargs: Any) -> None:
    file.write(b"PK\x03\x04 half of an archive")
    raise OSError("disk full (simulated)")


@pytest.mark.parametrize("compressed", [False, True])
def test_crash_during_write_keeps_old_file_and_leaves_no_temp(tmp_path, monkeypatch, compressed):
    path = tmp_path / "demos.npz"
    old = DemoSet.from_arrays(_demos(seed=3), metadata={"version": "old"})
    old.save(path)
    monkeypatch.setattr(np, "savez", _crashing_savez)
    monkeypatch.setattr(np, "savez_compressed", _crashing_savez)
    new = DemoSet.from_arrays(_demos(lengths=(7,), seed=4), metadata={"version": "new"})
    with pytest.raises(OSError, match="disk full"):
        new.save(path, compressed=compressed)
    assert os.listdir(tmp_path) == ["demos.npz"]
    monkeypatch.undo()
    _assert_same(old, DemoSet.load(path))


def test_crash_during_first_write_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(np, "savez", _crashing_savez)
    with pytest.raises(OSError):
        DemoSet.from_arrays(_demos()).save(tmp_path / "demos.npz")
    assert os.listdir(tmp_path) == []


def test_saved_file_is_readable_by_others(tmp_path):
    path = DemoSet.from_arrays(_demos()).save(tmp_path / "d.npz")
    assert path.stat().st_mode & 0o044 == 0o044


# ---------------------------------------------------------------------- load errors
def test_load_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        DemoSet.load(tmp_path / "nope.npz")


def test_load_not_an_archive(tmp_path):
    path = tmp_path / "garbage.npz"
    path.write_bytes(b"this is not numpy data at all" * 10)
    with pytest.raises(DemoValidationError, match="corrupted or not a DemoSet"):
        DemoSet.load(path)


def test_load_single_npy_array(tmp_path):
    path = tmp_path / "single.npy"
    np.save(path, np.zeros((3, 2)))
    with pytest.raises(DemoValidationError, match="single array"):
        DemoSet.load(path)


def test_load_foreign_npz(tmp_path):
    path = tmp_path / "foreign.npz"
    np.savez(path, x=np.zeros(3))
    with pytest.raises(DemoValidationError, match="not a DemoSet file"):
        DemoSet.load(path)


def test_load_truncated_file(tmp_path):
    path = DemoSet.from_arrays(_demos(lengths=(50, 60), shape=(16,))).save(tmp_path / "d.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DemoValidationError, match="corrupted"):
        DemoSet.load(path)


def test_load_missing_entry(tmp_path):
    path = tmp_path / "d.npz"
    np.savez(
        path,
        obs_0=np.zeros((3, 2)),
        metadata=np.array("{}"),
        format_version=np.array(1),
        num_demos=np.array(2),
        has_cost_views=np.array(False),
    )
    with pytest.raises(DemoValidationError, match="corrupted or incomplete"):
        DemoSet.load(path)


def test_load_newer_format(tmp_path):
    path = tmp_path / "d.npz"
    np.savez(path, format_version=np.array(FORMAT_VERSION + 1))
    with pytest.raises(DemoValidationError, match="newer"):
        DemoSet.load(path)


def test_load_validates_content(tmp_path):
    path = tmp_path / "d.npz"
    np.savez(
        path,
        obs_0=np.full((3, 2), np.nan),
        metadata=np.array("{}"),
        format_version=np.array(1),
        num_demos=np.array(1),
        has_cost_views=np.array(False),
    )
    with pytest.raises(DemoValidationError, match=r"d\.npz.*NaN"):
        DemoSet.load(path)


# ---------------------------------------------------------------------- validation
def _bad(kind: str) -> tuple[list, list | None, dict]:
    ok = _demos()
    cases: dict[str, tuple[list, list | None, dict]] = {
        "empty": ([], None, {}),
        "one_frame": ([np.zeros((1, 4))], None, {}),
        "no_time_axis": ([np.zeros(4)], None, {}),
        "shapes": ([np.zeros((3, 4)), np.zeros((3, 5))], None, {}),
        "dtypes": ([np.zeros((3, 4), np.float32), np.zeros((3, 4), np.float64)], None, {}),
        "object": ([np.array([[None], [None]], dtype=object)], None, {}),
        "nan": ([ok[0], np.where(ok[1] > 50, np.nan, ok[1])], None, {}),
        "inf": ([np.array([[0.0], [np.inf]])], None, {}),
        "view_count": (ok, [np.zeros((3, 2, 2, 3), np.uint8)], {}),
        "view_length": (ok, [np.zeros((3, 2, 2, 3), np.uint8), np.zeros((4, 2, 2, 3), np.uint8)], {}),
        "view_nan": (ok, [np.zeros((3, 2)), np.full((5, 2), np.nan)], {}),
        "metadata": (ok, None, {"fn": object()}),
    }
    return cases[kind]


@pytest.mark.parametrize(
    ("kind", "problem", "fix"),
    [
        ("empty", "empty", "at least one demo"),
        ("one_frame", "1 frame", "at least 2 frames"),
        ("no_time_axis", r"shape \(4,\)", "wrap it in a list"),
        ("shapes", r"shape \(5,\) but", "same observation pipeline"),
        ("dtypes", "dtype float64 but", "astype"),
        ("object", "non-numeric", "np.stack"),
        ("nan", "NaN/inf", "nan_to_num"),
        ("inf", "1 NaN/inf", "re-record"),
        ("view_count", "1 cost views for 2 demos", "one cost view per demo"),
        ("view_length", "has 4 frames but observations", "same steps"),
        ("view_nan", r"cost_views\[1\].*NaN", "nan_to_num"),
        ("metadata", "not JSON-serialisable", "keep only"),
    ],
)
def test_validation_errors_name_problem_and_fix(kind, problem, fix):
    observations, views, metadata = _bad(kind)
    with pytest.raises(DemoValidationError, match=problem) as info:
        DemoSet(observations, views, metadata)
    assert fix in str(info.value)
    assert isinstance(info.value, ValueError)


def test_validate_against_observation_space():
    space = gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)
    good = DemoSet.from_arrays([np.zeros((3, 8, 8, 3), np.uint8)])
    good.validate(space)
    with pytest.raises(DemoValidationError, match=r"shape \(3, 8, 8\).*permuted"):
        DemoSet.from_arrays([np.zeros((3, 3, 8, 8), np.uint8)]).validate(space)
    with pytest.raises(DemoValidationError, match=r"shape \(8, 8, 9\).*frame stack"):
        DemoSet.from_arrays([np.zeros((3, 8, 8, 9), np.uint8)]).validate(space)
    with pytest.raises(DemoValidationError, match="float32 cannot be cast safely.*uint8"):
        DemoSet.from_arrays([np.zeros((3, 8, 8, 3), np.float32)]).validate(space)
    DemoSet.from_arrays([np.full((3, 8, 8, 3), 255, np.int64)]).validate(space)
    with pytest.raises(DemoValidationError, match="int64 cannot be cast"):
        DemoSet.from_arrays([np.full((3, 8, 8, 3), 256, np.int64)]).validate(space)
    with pytest.raises(TypeError, match="Box"):
        good.validate(gym.spaces.Discrete(3))


def test_validate_state_space_accepts_float_precisions():
    space = gym.spaces.Box(-1, 1, (4,), np.float32)
    for dtype in (np.float64, np.float32, np.uint8, np.bool_):
        DemoSet.from_arrays(_demos(dtype=dtype)).validate(space)


# ---------------------------------------------------------------------- videos
def _write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> None:
    height, width = frames[0].shape[:2] if frames else (32, 48)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (width, height))
    assert writer.isOpened()
    for frame in frames:
        writer.write(frame)
    writer.release()


def _bgr(color_rgb: tuple[int, int, int], height: int = 32, width: int = 48) -> np.ndarray:
    return np.full((height, width, 3), color_rgb[::-1], dtype=np.uint8)


def test_from_videos_rgb_order_lengths_and_metadata(tmp_path):
    red, green, blue = (255, 0, 0), (0, 255, 0), (0, 0, 255)
    _write_video(tmp_path / "a.avi", [_bgr(red), _bgr(green), _bgr(blue)])
    _write_video(tmp_path / "b.avi", [_bgr(blue)] * 5)
    demos = DemoSet.from_videos([tmp_path / "a.avi", tmp_path / "b.avi"], metadata={"task": "x"})
    assert demos.lengths == [3, 5] and demos.obs_shape == (32, 48, 3) and demos.dtype == np.uint8
    for frame, color in zip(demos[0], (red, green, blue)):
        np.testing.assert_allclose(frame.reshape(-1, 3).mean(0), color, atol=12)
    assert demos.metadata["source"] == "video" and demos.metadata["task"] == "x"
    assert demos.metadata["fps"] == [pytest.approx(10.0)] * 2


def test_from_videos_resize_and_channels_first(tmp_path):
    frames = [_bgr((200, 10, 10), 48, 64) for _ in range(4)]
    frames[0][:24] = 0  # top half black: checks height/width are not swapped
    _write_video(tmp_path / "v.avi", frames)
    demos = DemoSet.from_videos(tmp_path / "v.avi", size=(24, 32))
    assert demos.obs_shape == (24, 32, 3)
    assert demos[0][0, :10].mean() < 15 and demos[0][0, 14:, :, 0].mean() > 180
    first = DemoSet.from_videos([tmp_path / "v.avi"], size=(24, 32), channels_first=True)
    assert first.obs_shape == (3, 24, 32)
    np.testing.assert_array_equal(first[0], demos[0].transpose(0, 3, 1, 2))


def test_from_videos_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.avi"):
        DemoSet.from_videos([tmp_path / "missing.avi"])
    (tmp_path / "junk.avi").write_bytes(b"\x00\x01 not a video" * 100)
    with pytest.raises(DemoValidationError, match="junk.avi"):
        DemoSet.from_videos([tmp_path / "junk.avi"])
    _write_video(tmp_path / "empty.avi", [])
    with pytest.raises(DemoValidationError, match="empty.avi"):
        DemoSet.from_videos([tmp_path / "empty.avi"])
    _write_video(tmp_path / "one.avi", [_bgr((1, 2, 3))])
    with pytest.raises(DemoValidationError, match="at least 2 frames"):
        DemoSet.from_videos([tmp_path / "one.avi"])


# ---------------------------------------------------------------------- policy rollouts
class LuckyEnv(gym.Env):
    """Episodes of 3 steps; success (on the last step, if action 1) only after a reset with an even seed."""

    def __init__(self, length: int = 3, report_success: bool = True, terminate: bool = True) -> None:
        self.observation_space = gym.spaces.Box(0, 10, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.length, self.report_success, self.terminate = length, report_success, terminate
        self._buffer = np.zeros(2, np.float32)  # returned in place, like some simulators do
        self.t, self.lucky, self.resets = 0, False, 0

    def _obs(self) -> np.ndarray:
        self._buffer[:] = (self.t, self.lucky)
        return self._buffer

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = {"expert_input": f"reset{self.resets}-t{self.t}"}
        return info

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.lucky = 0, seed is not None and seed % 2 == 0
        self.resets += 1
        return self._obs(), self._info()

    def step(self, action):
        self.t += 1
        info = self._info()
        if self.report_success:
            info["success"] = self.lucky and self.t == self.length and action == 1
        terminated = self.terminate and self.t >= self.length
        return self._obs(), 0.0, terminated, False, info


def test_from_policy_keeps_only_successful_episodes():
    env = LuckyEnv()
    demos = DemoSet.from_policy(env, lambda obs: 1, 2, seed=10, progress=False, metadata={"task": "lucky"})
    assert demos.lengths == [4, 4] and env.resets == 3  # seeds 10, 11, 12
    for demo in demos:
        np.testing.assert_array_equal(demo[:, 0], [0, 1, 2, 3])  # frames are copies, not the env's buffer
        assert (demo[:, 1] == 1).all()
    meta = demos.metadata
    assert meta["attempts"] == 3 and meta["success_rate"] == pytest.approx(2 / 3)
    assert meta["source"] == "policy" and meta["seed"] == 10 and meta["task"] == "lucky"
    assert demos.cost_views is None


def test_from_policy_without_success_requirement_keeps_everything():
    demos = DemoSet.from_policy(LuckyEnv(), lambda obs: 0, 3, seed=1, require_success=False, progress=False)
    assert len(demos) == 3 and [d[0, 1] for d in demos] == [0, 1, 0]
    assert demos.metadata["success_rate"] == 0.0


def test_from_policy_policy_obs_key():
    seen = []

    def policy(x):
        seen.append(x)
        return 1

    DemoSet.from_policy(LuckyEnv(), policy, 1, seed=0, policy_obs_key="expert_input", progress=False)
    assert seen == ["reset1-t0", "reset1-t1", "reset1-t2"]
    with pytest.raises(DemoCollectionError, match="'state'.*expert_input"):
        DemoSet.from_policy(LuckyEnv(), policy, 1, seed=0, policy_obs_key="state", progress=False)


def test_from_policy_cost_view():
    def render(env: LuckyEnv) -> np.ndarray:
        return np.full((6, 6, 3), 10 * env.t + env.resets, np.uint8)

    demos = DemoSet.from_policy(LuckyEnv(), lambda obs: 1, 2, seed=0, cost_view=render, progress=False)
    assert demos.cost_views is not None and [len(v) for v in demos.cost_views] == demos.lengths
    np.testing.assert_array_equal(demos.cost_views[0][:, 0, 0, 0], [1, 11, 21, 31])
    np.testing.assert_array_equal(demos.cost_views[1][:, 0, 0, 0], [3, 13, 23, 33])  # 2nd reset failed


def test_from_policy_max_attempts_error_names_success_rate():
    with pytest.raises(DemoCollectionError, match=r"1/3 demos after max_attempts=3.*33\.3%"):
        DemoSet.from_policy(LuckyEnv(), lambda obs: 1, 3, seed=1, max_attempts=3, progress=False)
    env = LuckyEnv()
    with pytest.raises(DemoCollectionError, match=r"max_attempts=10 .*0\.0%"):
        DemoSet.from_policy(env, lambda obs: 1, 2, progress=False)  # no seed: never lucky
    assert env.resets == 10


def test_from_policy_requires_success_key():
    with pytest.raises(DemoCollectionError, match="never reported info\\['success'\\]"):
        DemoSet.from_policy(LuckyEnv(report_success=False), lambda obs: 1, 1, progress=False)
    with pytest.raises(DemoCollectionError, match="is_success"):
        DemoSet.from_policy(LuckyEnv(), lambda obs: 1, 1, success_key="is_success", progress=False)
    demos = DemoSet.from_policy(LuckyEnv(report_success=False), lambda obs: 1, 1, require_success=False, progress=False)
    assert len(demos) == 1


def test_from_policy_max_episode_steps_and_bad_num_demos():
    env = LuckyEnv(terminate=False)
    demos = DemoSet.from_policy(env, lambda obs: 1, 1, require_success=False, max_episode_steps=5, progress=False)
    assert demos.lengths == [6]
    with pytest.raises(ValueError, match="num_demos"):
        DemoSet.from_policy(env, lambda obs: 1, 0)


def test_from_policy_progress_bar(capsys):
    DemoSet.from_policy(LuckyEnv(), lambda obs: 1, 1, seed=0, progress=False)
    assert capsys.readouterr().err == ""
    DemoSet.from_policy(LuckyEnv(), lambda obs: 1, 1, seed=0, progress=True)
    assert "demos" in capsys.readouterr().err


def test_from_policy_checks_observation_space():
    env = LuckyEnv()
    env.observation_space = gym.spaces.Box(0, 10, (3,), np.float32)
    with pytest.raises(DemoValidationError, match="observation space has shape"):
        DemoSet.from_policy(env, lambda obs: 1, 1, seed=0, progress=False)


def test_from_policy_stores_each_demos_return_and_shows_it_without_a_success_flag(capsys):
    """An env without a success flag: the bar shows the demos' mean return (no '0%' success), and every kept
    demo's return is in the metadata; saved and loaded with it."""
    import gymnasium as gym

    env = gym.make("Pendulum-v1", max_episode_steps=5)
    expected = []
    for seed in (3, 4):  # the same episodes by hand: the returns from_policy must record
        env.reset(seed=seed)
        expected.append(sum(float(env.step(np.zeros(1, np.float32))[1]) for _ in range(5)))
    demos = DemoSet.from_policy(env, lambda obs: np.zeros(1, np.float32), 2, seed=3, require_success=False)
    bar = capsys.readouterr().err
    assert "return=" in bar and "success_rate" not in bar
    assert demos.metadata["returns"] == pytest.approx(expected) and demos.metadata["success_rate"] == "unknown"
