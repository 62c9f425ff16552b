"""``train.compile``: the update's loss under torch.compile, against the eager loss."""

import pytest
import torch

from agv_torchrl.config import TrainConfig
from agv_torchrl.training import Trainer


@pytest.mark.filterwarnings("ignore::FutureWarning")  # from inside torch._inductor
class TestCompiledUpdate:
    def test_the_config_names_a_bad_mode(self):
        with pytest.raises(ValueError, match="train.compile_mode='fast'"):
            TrainConfig(compile=True, compile_mode="fast")
        with pytest.raises(ValueError, match="train.compile=false"):
            TrainConfig(compile_mode="reduce-overhead")
        assert TrainConfig(compile=True, compile_mode="max-autotune").compile_mode

    def test_the_compiled_loss_matches_the_eager_one_on_a_fixed_batch(self, tiny_config, tmp_path):
        # the same losses and gradients within float rounding, the same random
        # draws (fallback_random), and the checkpoint format of the eager loss
        trainer = Trainer(tiny_config(train={"compile": True}), tmp_path)
        assert trainer._loss_step is not trainer.loss
        assert trainer._loss_step._orig_mod is trainer.loss
        batches = iter(trainer.collector)
        while len(trainer.buffer) < 2 * trainer.cfg.train.batch_size:
            trainer._ingest(next(batches))
        batch = trainer.buffer.sample()
        params = [p for p in trainer.loss.parameters() if p.requires_grad]
        results = {}
        for name, loss_fn in (("eager", trainer.loss), ("compiled", trainer._loss_step)):
            torch.manual_seed(3)
            losses = loss_fn(batch.clone())
            for p in params:
                p.grad = None
            (losses["loss_value"] + losses["loss_actor"]).backward()
            results[name] = (
                {k: losses[k].detach().clone() for k in ("loss_value", "loss_actor")},
                [p.grad.clone() if p.grad is not None else None for p in params],
                torch.rand(1),  # the generator's state after the update
            )
        (eager, eager_grads, eager_next), (compiled, compiled_grads, compiled_next) = (
            results["eager"],
            results["compiled"],
        )
        for key in eager:
            torch.testing.assert_close(compiled[key], eager[key], rtol=1e-4, atol=1e-5)
        assert any(g is not None and g.abs().sum() > 0 for g in eager_grads)
        for a, b in zip(eager_grads, compiled_grads, strict=True):
            assert (a is None) == (b is None)
            if a is not None:
                torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-5)
        assert torch.equal(eager_next, compiled_next)  # the same draws were consumed
        # a whole update through the trainer, and a checkpoint of the eager loss's keys
        before = {k: v.clone() for k, v in trainer.loss.state_dict().items()}
        out = trainer._learn(batch)
        assert all(torch.isfinite(torch.tensor(v)) for v in out.values())
        state = trainer.state_dict()["loss"]
        assert state.keys() == before.keys()
        assert not any("_orig_mod" in k for k in state)
        assert any(not torch.equal(before[k], state[k]) for k in before)

    def test_a_compiled_run_resumes_exactly(self, tiny_config, tmp_path):
        # 16 episodes at once against 8, a checkpoint, and 8 more (both compiled)
        train = {"compile": True}
        full = Trainer(tiny_config(train={**train, "episodes": 16}), tmp_path / "full")
        full.train()
        half = Trainer(tiny_config(train={**train, "episodes": 8}), tmp_path / "half")
        half.train()
        cfg = tiny_config(train={**train, "episodes": 16})
        cfg.resume = str(tmp_path / "half" / "checkpoints" / "last.pt")
        resumed = Trainer(cfg, tmp_path / "half")
        assert resumed.counters.episode == 8
        resumed.train()
        assert resumed.counters.updates == full.counters.updates > 0
        a, b = full.loss.state_dict(), resumed.loss.state_dict()
        assert a.keys() == b.keys()
        for key in a:
            assert torch.equal(a[key], b[key]), key
