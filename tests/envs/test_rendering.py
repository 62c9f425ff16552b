"""Frames and GIFs drawn from rollouts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image, ImageSequence
from tensordict import TensorDict

from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.rendering import _COLORS, render_frames, render_state, write_gif

BACKGROUND = (250, 250, 250)


def scripted_rollout() -> TensorDict:
    """A ``[T=6]`` one-AGV rollout: episode 1 runs along y = +0.5 and ends at t = 2,
    episode 2 runs along y = -0.5."""
    xs = torch.tensor([-0.6, -0.4, -0.2, -0.6, -0.4, -0.2, 0.0])  # states 0..6
    ys = torch.tensor([0.5, 0.5, 0.5, -0.5, -0.5, -0.5, -0.5])
    pos = torch.stack((xs, ys), -1).unsqueeze(1)  # [7, 1, 2]
    target = torch.where(ys.unsqueeze(-1) > 0, torch.tensor([0.8, 0.5]), torch.tensor([0.8, -0.5]))

    def state(t):
        return TensorDict(
            {
                "agents": TensorDict(
                    {
                        "info": TensorDict(
                            {
                                "position": pos[t],
                                "heading": torch.zeros(len(t), 1),
                                "target": target[t].unsqueeze(1),
                                "reached": torch.zeros(len(t), 1, dtype=torch.bool),
                            },
                            batch_size=(len(t), 1),
                        )
                    },
                    batch_size=(len(t), 1),
                ),
                "obstacles": TensorDict({"position": torch.zeros(len(t), 0, 2)}, (len(t), 0)),
            },
            batch_size=(len(t),),
        )

    # state 3 is the reset state of episode 2, seen only as the root of t = 3
    root, nxt = state(torch.tensor([0, 1, 2, 3, 4, 5])), state(torch.tensor([1, 2, 2, 4, 5, 6]))
    nxt["agents", "info", "position"][2] = pos[2] + torch.tensor([0.2, 0.0])  # episode 1's end
    nxt.set("done", torch.tensor([0, 0, 1, 0, 0, 0], dtype=torch.bool).unsqueeze(-1))
    root.set("next", nxt)
    return root


def colored(frame: np.ndarray, color) -> np.ndarray:
    return (frame == np.array(color, dtype=np.uint8)).all(-1)


class TestRenderFrames:
    @pytest.mark.parametrize("num_envs", [1, 3])
    @pytest.mark.parametrize("n_agents", [1, 2])
    def test_frame_shape_and_dtype(self, num_envs, n_agents):
        env = AGVEnv(num_envs=num_envs, n_agents=n_agents, seed=0)
        td = env.rollout(5, break_when_any_done=False)
        frames = render_frames(td, world=num_envs - 1, size=96)
        assert len(frames) == 6
        assert all(f.shape == (96, 96, 3) and f.dtype == np.uint8 for f in frames)
        assert not all(np.array_equal(frames[0], f) for f in frames[1:])  # things move

    def test_a_single_stream(self):
        env = AGVEnv(num_envs=2, seed=0)
        frames = render_frames(env.rollout(4, break_when_any_done=False)[1], size=32)
        assert len(frames) == 5

    def test_bad_batch_size(self):
        env = AGVEnv(num_envs=2, seed=0)
        td = env.rollout(2, break_when_any_done=False)
        with pytest.raises(ValueError, match=r"batch size \(2, 1, 2\)"):
            render_frames(td.unsqueeze(1))

    def test_trails_reset_between_episodes(self):
        frames = render_frames(scripted_rollout(), size=100)
        assert len(frames) == 7
        color = _COLORS[0]
        upper, lower = slice(0, 50), slice(50, 100)  # y = +0.5 is drawn at row 25
        # frame 3 ends episode 1: its trail runs along y = +0.5
        assert colored(frames[3][upper], color).sum() > colored(frames[1][upper], color).sum()
        # from frame 4 on, nothing of episode 1 is left
        for f in frames[4:]:
            assert not colored(f[upper], color).any()
            assert colored(f[lower], color).any()
        # and episode 2's own trail grows
        assert colored(frames[6][lower], color).sum() > colored(frames[4][lower], color).sum()

    def test_parked_agv_is_drawn_green(self):
        data = scripted_rollout()
        data["next", "agents", "info", "reached"][1] = True
        frames = render_frames(data, size=100)
        assert colored(frames[2], (0, 200, 0)).any()
        assert not colored(frames[1], (0, 200, 0)).any()


class TestRenderState:
    def test_one_state_is_the_matching_frame_without_its_trail(self):
        data = scripted_rollout()
        frame = render_state(data[0], size=100)  # the first state: no trail in either
        np.testing.assert_array_equal(frame, render_frames(data, size=100)[0])

    def test_world_dimension_and_bad_batch_size(self):
        env = AGVEnv(num_envs=3, n_agents=2, seed=0)
        td = env.reset()
        np.testing.assert_array_equal(render_state(td, world=2), render_state(td[2]))
        with pytest.raises(ValueError, match=r"batch size \(3, 1\)"):
            render_state(td.unsqueeze(1))


class TestEnvRender:
    """``AGVEnv.render``, VMAS's signature: the current state of one world."""

    def test_frame_of_the_current_state(self):
        env = AGVEnv(num_envs=3, n_agents=2, seed=0)
        td = env.reset()
        frame = env.render(mode="rgb_array", env_index=1, agent_index_focus=None)
        assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
        np.testing.assert_array_equal(frame, render_state(td, world=1, **env.render_options))
        assert not np.array_equal(frame, env.render(env_index=0))  # another world
        env.step(env.rand_action(td))
        assert not np.array_equal(frame, env.render(env_index=1))  # the AGVs moved
        assert env.render(size=64, agent_index_focus=1).shape == (64, 64, 3)

    def test_parked_agv_is_green(self):
        env = AGVEnv(num_envs=1, seed=0)
        env.reset()
        assert not colored(env.render(), (0, 200, 0)).any()
        env._world.reached = torch.ones(1, 1, dtype=torch.bool)  # test-only: a new tensor
        assert colored(env.render(), (0, 200, 0)).any()

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            ({"mode": "human"}, "mode='human': expected 'rgb_array'"),
            ({"env_index": 2}, r"env_index=2: expected 0 <= env_index < 2"),
            ({"env_index": -1}, "env_index=-1"),
            ({"env_index": 0.5}, "env_index=0.5: expected an integer"),
            ({"agent_index_focus": 3}, "agent_index_focus=3"),
        ],
    )
    def test_bad_arguments(self, kwargs, match):
        env = AGVEnv(num_envs=2, n_agents=3, seed=0)
        env.reset()
        with pytest.raises(ValueError, match=match):
            env.render(**kwargs)


class TestWriteGif:
    def test_gif_is_readable(self, tmp_path):
        env = AGVEnv(num_envs=1, n_agents=2, seed=0)
        # seeded random actions: a step too short to move a pixel would let the GIF
        # writer merge two frames (at 256 px every step moves something visibly)
        torch.manual_seed(0)
        frames = render_frames(env.rollout(6, break_when_any_done=False), size=256)
        path = write_gif(frames, tmp_path / "sub" / "run.gif", fps=5)
        assert path.exists()
        with Image.open(path) as gif:
            assert gif.format == "GIF" and gif.size == (256, 256)
            assert gif.n_frames == 7
            assert gif.info["duration"] == 200

    def test_no_frames(self, tmp_path):
        with pytest.raises(ValueError, match="frames is empty"):
            write_gif([], tmp_path / "x.gif")

    @staticmethod
    def read_back(path):
        with Image.open(path) as gif:
            return [np.asarray(frame.convert("RGB")) for frame in ImageSequence.Iterator(gif)]

    def test_drawn_frames_come_back_pixel_for_pixel(self, tmp_path):
        # a warehouse floor: shelves, stations, trails, text; fewer than 256 colours
        env = AGVEnv(
            num_envs=1,
            n_agents=4,
            n_obstacles=0,
            n_moving_obstacles=0,
            layout="warehouse_small",
            tasks="lifelong",
            seed=0,
        )
        torch.manual_seed(0)
        frames = render_frames(env.rollout(12, break_when_any_done=False), **env.render_options)
        # drawn in a handful of colours (text without antialiasing): one palette for all
        assert len(np.unique(np.stack(frames).reshape(-1, 3), axis=0)) <= 256
        back = self.read_back(write_gif(frames, tmp_path / "floor.gif"))
        assert len(back) == len(frames)
        for frame, read in zip(frames, back, strict=True):
            np.testing.assert_array_equal(read, frame)

    def test_frames_of_many_colours_are_quantised_by_pillow(self, tmp_path):
        gen = np.random.default_rng(0)
        frames = [gen.integers(0, 256, (24, 32, 3), dtype=np.uint8) for _ in range(3)]
        back = self.read_back(write_gif(frames, tmp_path / "noise.gif"))
        assert len(back) == 3 and back[0].shape == (24, 32, 3)
        # frames of different sizes take the same way
        sizes = [np.zeros((8, 8, 3), np.uint8), np.full((8, 12, 3), 255, np.uint8)]
        assert write_gif(sizes, tmp_path / "sizes.gif").exists()

    @pytest.mark.parametrize(
        "frame",
        [
            np.zeros((8, 8, 3), np.float32),
            np.zeros((8, 8), np.uint8),
            np.zeros((8, 8, 4), np.uint8),
        ],
    )
    def test_frames_that_are_not_uint8_rgb_are_refused(self, tmp_path, frame):
        with pytest.raises(ValueError, match=r"frames\[1\].*expected uint8 RGB"):
            write_gif([np.zeros((8, 8, 3), np.uint8), frame], tmp_path / "x.gif")
