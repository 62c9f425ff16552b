"""The logic of the benchmark scripts that their figures rest on (the timings are not tested)."""

import importlib.util
import subprocess
from pathlib import Path

import pytest
import torch

from agv_torchrl.config import compose_config
from agv_torchrl.training import Trainer

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"benchmarks_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_train_speeds_projection_counts_the_updates_the_trainer_does(tiny_config, tmp_path):
    # learning from the second batch on, an update_every that leaves remainders across batches
    cfg = tiny_config(train={"episodes": 12, "learning_starts": 150, "update_every": 30})
    summary = Trainer(cfg, tmp_path).train()
    frames, updates = _script("train_speed").default_schedule(cfg, cfg.train.episodes)
    assert (frames, updates) == (summary["frames"], summary["updates"])
    assert updates == 6  # batches 2 and 3: 100 + 110 transitions, 30 per update


def test_update_floors_plain_losses_are_the_trainers_losses(tmp_path):
    """The plain-torch update of update_floor.py computes what the default loss computes."""
    floor = _script("update_floor")
    cfg = compose_config(
        ["train.num_envs=4", "train.batch_size=64", "buffer.capacity=2000", "logger=none"]
    )
    trainer = Trainer(cfg, tmp_path)
    batches = iter(trainer.collector)
    while len(trainer.buffer) < 200:
        trainer._ingest(next(batches))
    for _ in range(3):  # the target networks move away from the online ones
        trainer._learn(trainer.buffer.sample())
    batch = trainer.buffer.sample()
    params = [
        p for o in (trainer.optim_critic, trainer.optim_actor) for p in o.param_groups[0]["params"]
    ]

    def losses_and_grads(compute):
        for p in params:
            p.grad = None
        torch.manual_seed(7)  # the same Gumbel noise for both
        loss_value, loss_actor = compute()
        (loss_value + loss_actor).backward()
        return loss_value.detach(), loss_actor.detach(), [p.grad.clone() for p in params]

    def trainers():
        out = trainer.loss(batch.clone())
        return out["loss_value"], out["loss_actor"]

    def plain():
        return floor.plain_losses(
            trainer.loss, batch.clone(), gamma=cfg.algo.gamma, temperature=cfg.algo.temperature
        )

    want, got = losses_and_grads(trainers), losses_and_grads(plain)
    torch.testing.assert_close(got[0], want[0])
    torch.testing.assert_close(got[1], want[1])
    for g, w in zip(got[2], want[2], strict=True):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-6)
    # a loss it does not write out is refused
    trainer.loss.actor_update = "joint"
    with pytest.raises(ValueError, match="actor_update"):
        floor._check_default_loss(trainer.loss)


def test_buffer_reads_compares_storages_that_hold_the_same_rows():
    reads = _script("buffer_reads")
    rows = reads.default_rows(["train.num_envs=3"])
    assert ("agents", "observation") in rows.keys(True, True) and rows.ndim == 1
    storages = reads.filled_storages(rows, 2 * rows.shape[0] + 5)  # repeated, cut
    index = torch.tensor([0, rows.shape[0], 2 * rows.shape[0] + 4, 1])
    reads.check_same_reads(storages, index)
    times = reads.measure(storages, batch=8, rounds=2, per_round=2, seed=0)
    assert {name: len(t) for name, t in times.items()} == {name: 4 for name in storages}
    # a storage that reads other values is caught
    lazy = storages["LazyTensorStorage (TorchRL)"]
    lazy._storage["agents", "observation"][1] += 1.0
    with pytest.raises(AssertionError, match="observation"):
        reads.check_same_reads(storages, index)


def test_rays_compares_the_warehouse_geometry_with_its_pairwise_forms_on_a_step():
    rays = _script("rays")
    env, _ = rays.warehouse_env(8, worlds=4)
    args, kwargs = rays.ray_inputs(env)
    assert args[1].shape == (4, 8, env.n_rays) and kwargs["rectangles"].shape[:2] == (4, 8)
    points = rays.gap_points(env)
    assert points.shape[:2] == (4, 8) and points.shape[-1] == 2 and points.dim() > 3  # the arcs
    rays.check_same_readings(args, kwargs)  # the same distances as the code before
    rays.check_same_gaps(env.floor, points)  # the same bits
    times = rays.measure(8, worlds=4, rounds=1, per_round=1)
    kinds = ("rays", "gap", "step", "planner")
    assert set(times) == {f"{w} {f}" for w in kinds for f in ("new", "pairwise")}
    from agv_torchrl.baselines import planner as planner_module
    from agv_torchrl.envs.shield import safe_action_masks

    assert planner_module.safe_action_masks is safe_action_masks  # undone too
    assert "static_gap" not in vars(env.floor)  # the patches are undone
    # forms that compute other values are caught
    shifted = dict(kwargs, max_range=kwargs["max_range"] + 1.0)
    original_rays, original_gap = rays.pairwise_cast_rays, rays.pairwise_static_gap
    original_shield = rays.shield_per_distance
    try:
        rays.pairwise_cast_rays = lambda *a, **k: original_rays(*a, **shifted)
        with pytest.raises(AssertionError, match="differ"):
            rays.check_same_readings(args, kwargs)
        rays.pairwise_static_gap = lambda floor, p: original_gap(floor, p) * (1 + 1e-6)
        with pytest.raises(AssertionError, match="differ"):
            rays.check_same_gaps(env.floor, points)
        rays.shield_per_distance = lambda **k: [~m for m in safe_action_masks(**k)]
        with pytest.raises(AssertionError, match="actions differ"):
            rays.check_same_plans(rays.PlannerPolicy(env), env.reset())
    finally:
        rays.pairwise_cast_rays, rays.pairwise_static_gap = original_rays, original_gap
        rays.shield_per_distance = original_shield


def test_shared_routes_steps_both_planners_through_the_same_states():
    shared_routes = _script("shared_routes")
    sides = shared_routes.pair(8, worlds=2)
    (env, planner, _), (other_env, own, _) = sides
    assert planner.routes is env.routes and own.routes is not other_env.routes
    shared_routes.check_same_actions(sides, steps=3)
    assert torch.equal(
        sides[0][2]["agents", "info", "position"], sides[1][2]["agents", "info", "position"]
    )
    assert all(ms > 0 for ms in shared_routes.run(sides, steps=2))
    # a planner that acts otherwise is caught
    sides[1][1].keep_right = 5.0
    with pytest.raises(SystemExit, match="act differently"):
        shared_routes.check_same_actions(sides, steps=30)


def test_eval_gif_checks_the_gif_and_the_frames_against_the_code_before(tmp_path):
    eval_gif = _script("eval_gif")
    rollout, env = eval_gif.eval_rollout("warehouse_8", episodes=1)
    from agv_torchrl.envs import rendering

    frames, draw, write = eval_gif.draw_and_write(
        rendering, rollout[:, :6], env, 1, tmp_path / "a.gif"
    )
    assert len(frames) == 7 and draw > 0 and write > 0
    eval_gif.check(frames, frames, tmp_path / "a.gif")
    # a frame drawn otherwise outside the text, or a GIF that is not its frames, is caught
    moved = [f.copy() for f in frames]
    moved[3][100:110, 100:110] = 0
    with pytest.raises(SystemExit, match="frame 3: drawn otherwise"):
        eval_gif.check(frames, moved, tmp_path / "a.gif")
    with pytest.raises(SystemExit, match="does not read back"):
        eval_gif.check(moved, moved, tmp_path / "a.gif")


def test_revisions_loads_a_module_as_it_was_at_a_commit():
    revisions = _script("revisions")
    before = revisions.module_at("HEAD", "agv_torchrl/envs/rendering.py")
    from agv_torchrl.envs import rendering

    assert before.__name__ == "rendering_before" and before is not rendering
    assert before.TRAIL_STEPS == rendering.TRAIL_STEPS
    with pytest.raises(subprocess.CalledProcessError):
        revisions.module_at("HEAD", "agv_torchrl/no_such_module.py")
