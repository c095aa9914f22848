"""The per-run video (last_eval.gif, gamma_k.png), the cost timers (eval.csv relabel_s / recognizer_s) and
their report side."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from benchmarks import report
from benchmarks.bench_cost import segment_costs
from examples.common import EVAL_FIELDS, read_eval_csv
from examples.plot import plot_run
from examples.train import main as train_main
from examples.video import CAPTION_HEIGHT, VIDEO_FILE, compose, demo_frames, matched_demo, read_gif

TASK = "door-unlock-v3"  # 63 agent steps per episode: 64 frames with the reset frame
TINY = [
    "--task", TASK, "--obs", "state", "--method", "ot-ads", "--eval-episodes", "1", "--num-demos", "2",
    "--batch-size", "32", "--buffer-size", "2000", "--hidden", "32,32", "--learning-starts", "64",
    "--no-progress", "--torch-threads", "1", "--frames", "128", "--eval-freq", "128", "--checkpoint-freq", "0",
]  # fmt: skip


@pytest.fixture(scope="module")
def video_run(tmp_path_factory):
    """A tiny state run whose only (hence final) evaluation is at 128 frames."""
    tmp = tmp_path_factory.mktemp("video_run")
    directory = train_main([*TINY, "--demo-dir", str(tmp / "demos"), "--logdir", str(tmp / "runs")])
    return tmp, directory


def test_final_evaluation_gif_has_one_frame_per_step_and_two_panels(video_run):
    _, directory = video_run
    frames = read_gif(directory / VIDEO_FILE)
    assert frames.shape == (64, 128 + CAPTION_HEIGHT, 2 * 128, 3)  # reset + 63 steps; agent | demo
    agent, demo = frames[:, :128, :128].astype(int), frames[:, :128, 128:].astype(int)
    assert agent.std() > 10 and demo.std() > 10  # rendered scenes, not blank panels
    assert np.abs(agent[-1] - demo[-1]).mean() > 1  # an untrained agent does not end where the expert does
    assert np.abs(demo[0] - demo[-1]).mean() > 1  # the demo side moves
    assert frames[:, 128:].max() > 200  # the caption's white text


def test_gamma_k_png_and_cost_timers_in_eval_csv(video_run):
    _, directory = video_run
    assert (directory / "gamma_k.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = read_eval_csv(directory / "eval.csv")
    assert len(rows) == 1
    row = rows[0]
    assert 0 < row["relabel_s"] < row["wall_time_s"]  # two episodes relabelled (a training and an eval one)
    assert 0 < row["recognizer_s"] < row["wall_time_s"]  # the eval-mode recognizer updated once
    with open(directory / "progress.csv", newline="") as f:
        logged = [r for r in csv.DictReader(f) if r.get("time/relabel_s")]
    assert logged and float(logged[-1]["time/relabel_s"]) > 0


def test_no_video_flag_writes_no_gif(tmp_path, video_run):
    demos = video_run[0] / "demos"
    directory = train_main([*TINY, "--no-video", "--demo-dir", str(demos), "--logdir", str(tmp_path / "runs")])
    assert not (directory / VIDEO_FILE).exists()
    assert (directory / "gamma_k.png").is_file()
    assert len(read_eval_csv(directory / "eval.csv")) == 1


def test_demo_replay_reproduces_the_recorded_demo(video_run):
    from ads_wrappers.demos import DemoSet

    demos = DemoSet.load(video_run[0] / "demos" / f"{TASK}-state.npz")
    frames, how = demo_frames(demos, 1, size=32)
    assert how.startswith("replayed from reset seed") and "diverges" not in how
    assert frames.shape == (demos.lengths[1], 32, 32, 3) and frames.dtype == np.uint8
    # metadata that cannot say how the demo was made: no frames, and why
    demos.metadata.pop("seed")
    frames, how = demo_frames(demos, 1, size=32)
    assert frames is None and "seed" in how


def test_matched_demo_is_the_payload_index_or_the_ot_match_of_a_scoreless_payload():
    t = np.linspace(0.0, 1.0, 6)
    costs = np.stack([np.abs(t[:, None] - t[None, :]), np.abs(t[:, None] - t[::-1][None, :])])  # demo 0 is the match
    payload = {"demo_index": 1, "demo_scores": np.array([-3.0, -1.0]), "costs": costs, "demo_lengths": np.array([6, 6])}
    assert matched_demo(payload) == 1  # the wrapper's own choice
    assert matched_demo({**payload, "demo_index": 0, "demo_scores": np.zeros(2)}) == 0
    assert matched_demo({**payload, "demo_index": 1, "demo_scores": np.zeros(2)}) == 0  # "none" source: OT decides
    assert matched_demo(None) is None


def test_compose_without_demo_is_the_agent_panel_alone():
    agent = [np.full((8, 8, 3), 50, np.uint8)] * 3
    one = compose(agent, [False, True, False], None, 2)
    two = compose(agent, [False, True, False], np.zeros((2, 8, 8, 3), np.uint8), 2)
    assert len(one) == len(two) == 3
    assert one[0].shape == (8 + CAPTION_HEIGHT, 8, 3) and two[0].shape == (8 + CAPTION_HEIGHT, 16, 3)


def test_old_eval_csv_without_timers_still_reads_plots_and_reports(tmp_path):
    old_fields = [f for f in EVAL_FIELDS if f not in ("relabel_s", "recognizer_s")]
    directory = tmp_path / "study" / "task-v3" / "ot" / "seed1"
    directory.mkdir(parents=True)
    lines = [",".join(old_fields)]
    for i in (1, 2, 3):
        values = {"frames": 1000 * i, "agent_steps": 500 * i, "success_rate": 0.1 * i, "gamma": 0.99, "k": i,
                  "wall_time_s": 10.0 * i}  # fmt: skip
        lines.append(",".join(str(values.get(f, "")) for f in old_fields))
    (directory / "eval.csv").write_text("\n".join(lines) + "\n")
    rows = read_eval_csv(directory / "eval.csv")
    assert rows[-1].get("relabel_s") is None and rows[-1]["k"] == 3
    assert plot_run(rows, directory / "gamma_k.png").is_file()
    summary = report.main([str(tmp_path / "study"), "--reps", "50"])
    assert summary["cost_shares"] == []  # no timers in old files: no share table
    text = (tmp_path / "study" / "report.md").read_text()
    assert "relabelling" not in text and "[gamma and k](task-v3/ot/seed1/gamma_k.png)" in text


def test_report_embeds_gifs_and_cost_shares(tmp_path, video_run):
    import shutil

    study = tmp_path / "study"
    shutil.copytree(video_run[1], study / TASK / "ot-ads" / "seed1")
    summary = report.main([str(study), "--reps", "50"])
    (share,) = summary["cost_shares"]
    assert 0 < share["relabel_share"] < 1 and 0 < share["recognizer_share"] < 1
    text = (study / "report.md").read_text()
    assert f"![{TASK} ot-ads seed 1]({TASK}/ot-ads/seed1/last_eval.gif)" in text
    assert "relabelling" in text


def test_segment_costs_uses_the_steady_state_evaluations():
    rows = [
        {"frames": f, "wall_time_s": w, "relabel_s": r, "recognizer_s": c}
        for f, w, r, c in [(2000, 5.0, 0.1, 0.0), (4000, 10.0, 0.2, 0.01), (6000, 30.0, 1.2, 0.11),
                           (8000, 50.0, 2.2, 0.21), (10000, 70.0, 3.2, 0.31)]
    ]  # fmt: skip
    out = segment_costs(rows, learning_starts_frames=4000, eval_freq=2000)
    assert (out["from_frames"], out["to_frames"]) == (6000, 10000)
    assert out["wall_per_100k_frames_s"] == pytest.approx(40.0 / 4000 * 1e5)
    assert out["relabel_share"] == pytest.approx(2.0 / 40.0)
    assert out["recognizer_share"] == pytest.approx(0.2 / 40.0)
    with pytest.raises(ValueError, match="two evaluations"):
        segment_costs(rows[:3], learning_starts_frames=4000, eval_freq=2000)


@pytest.mark.slow
def test_bench_cost_quick_run_writes_the_table(tmp_path, video_run):
    from benchmarks import bench_cost

    out = tmp_path / "bench_cost.json"
    argv = [
        "--quick",
        "--methods",
        "ot",
        "--num-demos",
        "2",
        "--demo-dir",
        str(video_run[0] / "demos"),
        "--out",
        str(out),
    ]
    payload = bench_cost.main(argv)
    (result,) = payload["results"]
    steady = result["steady"]
    assert result["method"] == "ot" and (steady["from_frames"], steady["to_frames"]) == (1000, 1500)
    assert 0 < steady["relabel_share"] < 1 and 0 <= steady["recognizer_share"] < 1
    assert steady["wall_per_100k_frames_s"] > 0 and out.is_file()


def test_callback_timers_survive_a_state_dict_round_trip():
    from sb3_integration.callback import ADSCallback

    callback = ADSCallback(recognizer_kwargs={"rule": "paper"})
    callback.discount.recognizer_seconds = 1.5
    callback._relabel_offset = 2.5
    state = callback.state_dict()
    assert state["relabel_s"] == 2.5 and state["recognizer_s"] == 1.5
    restored = ADSCallback.from_state_dict(state)
    assert restored.relabel_seconds() == 2.5 and restored.discount.recognizer_seconds == 1.5
    older = {k: v for k, v in state.items() if k not in ("relabel_s", "recognizer_s")}
    assert ADSCallback.from_state_dict(older).relabel_seconds() == 0.0


def test_wrapper_counts_relabel_time_per_episode():
    import gymnasium as gym

    from ads_wrappers import ADSRewardWrapper

    demos = [np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.0, 1.0, 0.0]])] * 2
    env = ADSRewardWrapper(gym.make("Pendulum-v1", max_episode_steps=3), demos, on_unclaimed="ignore")
    assert env.relabel_seconds == 0.0
    env.reset(seed=0)
    for _ in range(2):
        env.step(np.zeros(1, dtype=np.float32))
    assert env.relabel_seconds == 0.0  # nothing relabelled mid-episode
    env.step(np.zeros(1, dtype=np.float32))
    first = env.relabel_seconds
    assert first > 0
    env.reset()
    for _ in range(3):
        env.step(np.zeros(1, dtype=np.float32))
    assert env.relabel_seconds > first


def test_final_policy_gif_of_a_saved_run(video_run, tmp_path, capsys):
    """``python -m examples.video RUN`` plays the saved policy beside its matched demo (runs without a GIF)."""
    from examples.video import FINAL_POLICY_FILE
    from examples.video import main as video_main

    _, directory = video_run
    path = video_main([str(directory), "--size", "64"])
    assert path == directory / FINAL_POLICY_FILE
    frames = read_gif(path)
    assert frames.shape == (64, 64 + CAPTION_HEIGHT, 2 * 64, 3)  # reset + 63 steps; agent | demo
    assert frames[:, :64, 64:].astype(int).std() > 10  # the demo panel is rendered
    with pytest.raises(SystemExit):
        video_main([str(tmp_path)])  # no config.json: a usage error
    assert "config.json not found" in capsys.readouterr().err


def test_a_run_stopped_by_stop_at_success_writes_the_gif_of_its_last_evaluation(tmp_path, video_run):
    """Under ``--stop-at-success`` any evaluation can be the last: the one that stops the run writes the GIF."""
    demos = video_run[0] / "demos"
    argv = [*TINY, "--demo-dir", str(demos), "--logdir", str(tmp_path / "runs"), "--stop-at-success", "0"]
    argv[argv.index("--frames") + 1] = "384"  # evaluations at 128, 256, 384: the first stops it
    directory = train_main(argv)
    assert [r["frames"] for r in read_eval_csv(directory / "eval.csv")] == [128]
    assert read_gif(directory / VIDEO_FILE).shape == (64, 128 + CAPTION_HEIGHT, 2 * 128, 3)


def test_a_level_never_reached_writes_the_gif_at_the_final_evaluation_only(tmp_path, video_run, monkeypatch):
    from examples import video

    written: list[int] = []
    original = video.FinalEvalVideo.write

    def counting(self):
        written.append(int(self.model.num_timesteps))
        return original(self)

    monkeypatch.setattr(video.FinalEvalVideo, "write", counting)
    demos = video_run[0] / "demos"
    argv = [*TINY, "--demo-dir", str(demos), "--logdir", str(tmp_path / "runs"), "--stop-at-success", "1"]
    argv[argv.index("--frames") + 1] = "256"
    directory = train_main(argv)
    rows = read_eval_csv(directory / "eval.csv")
    assert [r["frames"] for r in rows] == [128, 256] and all(r["success_rate"] < 1 for r in rows)
    assert written == [128]  # agent steps of the final evaluation (action repeat 2); the first was discarded
    assert read_gif(directory / VIDEO_FILE).shape[0] == 64


def test_a_renderer_that_cannot_draw_turns_the_video_off_not_the_run(tmp_path, video_run, monkeypatch, capsys):
    from examples import video

    def no_gl(self):
        raise RuntimeError("gladLoadGL error")

    monkeypatch.setattr(video.EpisodeRecorder, "render_now", no_gl)
    demos = video_run[0] / "demos"
    argv = [*TINY, "--demo-dir", str(demos), "--logdir", str(tmp_path / "runs"), "--stop-at-success", "1"]
    argv[argv.index("--frames") + 1] = "256"
    directory = train_main(argv)
    assert [r["frames"] for r in read_eval_csv(directory / "eval.csv")] == [128, 256]
    assert not (directory / VIDEO_FILE).exists()
    assert capsys.readouterr().err.count("not recorded: RuntimeError: gladLoadGL error") == 1  # then off
