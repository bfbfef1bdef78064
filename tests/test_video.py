"""Videos that explain themselves: frames tell CAVs (by objective) from HDVs and mark
collisions and wrong-lane exits; ``evaluate.py --video`` writes an MP4 and ``train.py
--video-every`` writes clips into the run folder and TensorBoard."""

from __future__ import annotations

import imageio.v2 as imageio
import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from test_training import run_train

from envs.highway import render as rd
from envs.highway.config import HighwayConfig
from sb3_diffrew.cli import evaluate
from sb3_diffrew.video import TITLE_PX


def _has(img: np.ndarray, colour) -> bool:
    return bool((img.reshape(-1, 3) == np.array(colour, dtype=np.uint8)).all(axis=1).any())


def test_a_frame_tells_cavs_by_objective_from_hdvs_and_marks_events():
    cfg = HighwayConfig()
    scene = rd.Scene(cfg.road_length, cfg.n_lanes, cfg.target_lanes,
                     x=np.array([50.0, 120.0, 200.0]), lane=np.array([0, 1, 3]),
                     is_cav=np.array([True, False, True]), goal=np.array([0, 1, 2]),
                     time_s=3.2, step=32, outcomes={"success": 2},
                     events=[("collision", 80.0, 2, 0), ("wrong_lane", 250.0, 0, 3)])
    img = rd.draw_scene(scene)
    assert img.shape[0] % 16 == 0 and img.shape[1] % 16 == 0 and img.dtype == np.uint8
    for colour in (*rd.GOAL_COLOURS, rd.HDV_COLOUR, rd.COLLISION, rd.WRONG_LANE):
        assert _has(img, colour), colour
    quiet = rd.draw_scene(rd.Scene(cfg.road_length, cfg.n_lanes, cfg.target_lanes, x=np.array([50.0]),
                                   lane=np.array([0]), is_cav=np.array([False]), goal=np.array([0])))
    road = quiet[rd.HEADER:rd.HEADER + cfg.n_lanes * rd.LANE_PX, : rd.LEFT + 1000]
    assert not _has(road, rd.COLLISION) and not _has(road, rd.WRONG_LANE)  # the legend has them


def test_env_frames_count_this_episodes_outcomes(tmp_path):
    from envs import highway_v0

    env = highway_v0.parallel_env(render_mode="rgb_array", penetration=1.0)
    obs, infos = env.reset(seed=1)
    exits = 0
    for _ in range(120):
        obs, _, terms, _, infos = env.step({a: 5 for a in env.agents})  # accelerate, hold lane
        exits += sum(terms.values())
    assert exits > 0 and sum(env.unwrapped._frame_outcomes.values()) == exits
    env.close()


def test_evaluate_writes_an_mp4_video_and_train_writes_clips_to_the_run_and_tensorboard(tmp_path):
    run = run_train(tmp_path, "ippo", "dr", episodes=2, extra=["--video-every", "1"])
    clips = sorted((run / "videos").glob("ep_*.mp4"))
    assert [c.name for c in clips] == ["ep_0000001.mp4", "ep_0000002.mp4"]
    events = EventAccumulator(str(run / "tb"), size_guidance={"images": 0})
    events.Reload()
    assert len(events.Images("eval/drive")) == 2
    video = tmp_path / "drive.mp4"
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "1", "--video", str(video),
                          "--no-progress", "--no-reference"]) == 0
    frames = imageio.mimread(video, memtest=False)
    assert len(frames) == HighwayConfig().episode_steps and frames[0].shape[2] == 3
    assert frames[0].shape[0] % 16 == 0 and frames[0].shape[1] % 16 == 0  # what encoders want
    band = frames[0][:TITLE_PX].astype(int)
    assert (band.sum(axis=2) < 300).any()  # the title line's dark text on its white band


def test_an_evaluation_video_plays_in_real_time_with_the_decision_interval(tmp_path):
    """A decision every 0.5 s is one frame per 0.5 s: the clip's frame rate is 2, and 30 s of
    driving is 60 frames."""
    run = run_train(tmp_path, "ippo", "dr", episodes=1, extra=["--decision-interval", "5"])
    video = tmp_path / "drive.mp4"
    assert evaluate.main([str(run), "--trials", "1", "--episodes", "2", "--video", str(video),
                          "--no-progress", "--no-reference"]) == 0  # 36 s of driving, 30 s kept
    reader = imageio.get_reader(video)
    assert reader.get_meta_data()["fps"] == 2
    assert len(imageio.mimread(video, memtest=False)) == 30 / 0.5


@pytest.mark.parametrize("name", ["drive.avi", "no/such/folder/drive.mp4"])
def test_a_bad_video_path_exits_2_before_evaluating(tmp_path, capsys, name):
    run = run_train(tmp_path, "ippo", "dr", episodes=1)
    with pytest.raises(SystemExit) as err:
        evaluate.main([str(run), "--video", str(tmp_path / name), "--no-progress"])
    assert err.value.code == 2 and "--video" in capsys.readouterr().err
    assert not (run / "eval").exists()
