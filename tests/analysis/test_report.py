import csv
import json
import math
import shutil

import numpy as np
import pytest

from agv_torchrl.analysis.plotting import moving_average
from agv_torchrl.analysis.report import convergence, mean_ci, write_report
from agv_torchrl.report import main
from agv_torchrl.training import Trainer


class TestConvergenceRule:
    def test_step_curve_converges_at_the_step(self):
        ep = list(range(50, 5050, 50))
        reward = [0.0 if e < 2000 else 10.0 for e in ep]
        episode, value = convergence(ep, reward, window=50, band=0.05, final_fraction=0.2)
        assert episode == 2000 and value == 10.0

    def test_noisy_exponential_converges_where_it_enters_the_band(self):
        rng = np.random.default_rng(0)
        ep = np.arange(100, 30_100, 100)
        clean = 100 * (1 - np.exp(-ep / 4000))
        episode, value = convergence(
            list(ep),
            list(clean + rng.normal(0, 1, ep.size)),
            window=1000,
            band=0.05,
            final_fraction=0.2,
        )
        # the clean curve is within 5 of its plateau (~99.9) from about episode 12000 on
        assert 9000 <= episode <= 16000
        assert 95 < value < 101

    def test_flat_curve_converges_at_once(self):
        assert (
            convergence([1, 2, 3], [5.0, 5.0, 5.0], window=1, band=0.1, final_fraction=0.5)[0] == 1
        )

    def test_bad_arguments(self):
        with pytest.raises(ValueError, match="band"):
            convergence([1, 2], [1.0, 2.0], window=1, band=0.0, final_fraction=0.5)

    def test_helpers(self):
        assert np.allclose(moving_average(np.array([1.0, 3.0, 5.0]), 2), [1.0, 2.0, 4.0])
        m, h = mean_ci([1.0])
        assert m == 1.0 and math.isnan(h)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory, tiny_config):
    """A tiny sweep: 2 algorithms x 2 seeds on 1 AGV, plus a crashed run."""
    from omegaconf import OmegaConf

    root = tmp_path_factory.mktemp("sweep")
    for algo, centralised, sampler in (("ddpg", False, "uniform"), ("maddpg_per", True, "rank")):
        for seed in (0, 1):
            cfg = tiny_config(
                algo={"name": algo, "centralised": centralised},
                buffer={"sampler": sampler},
                env={"n_agents": 1},
                train={"episodes": 12},
            )
            cfg.seed = seed
            run = root / "single_agv" / algo / f"seed{seed}"
            (run / ".hydra").mkdir(parents=True)
            OmegaConf.save(OmegaConf.structured(cfg), run / ".hydra" / "config.yaml")
            Trainer(cfg, run).train()
    # the same algorithm with another buffer: a row of its own
    cfg = tiny_config(
        algo={"name": "ddpg", "centralised": False},
        buffer={"sampler": "rank"},
        env={"n_agents": 1},
        train={"episodes": 12},
    )
    run = root / "single_agv" / "ddpg" / "buffer=rank,seed=0"
    (run / ".hydra").mkdir(parents=True)
    OmegaConf.save(OmegaConf.structured(cfg), run / ".hydra" / "config.yaml")
    Trainer(cfg, run).train()
    # a run still going (or killed): metrics but no final evaluation
    unfinished = root / "single_agv" / "maddpg_per" / "seed=9"
    (unfinished / ".hydra").mkdir(parents=True)
    cfg = tiny_config(algo={"name": "maddpg_per"}, env={"n_agents": 1})
    OmegaConf.save(OmegaConf.structured(cfg), unfinished / ".hydra" / "config.yaml")
    shutil.copy(root / "single_agv" / "maddpg_per" / "seed0" / "metrics.csv", unfinished)
    crashed = root / "single_agv" / "maddpg" / "seed0"
    (crashed / ".hydra").mkdir(parents=True)
    cfg = tiny_config(algo={"name": "maddpg"})
    OmegaConf.save(OmegaConf.structured(cfg), crashed / ".hydra" / "config.yaml")
    return root


class TestReport:
    def test_tables_figures_and_missing_runs(self, sweep):
        report = write_report(sweep, window=4, band=0.1, final_fraction=0.3)
        text = report.read_text()
        assert "Table 3" in text and "Table 4" in text
        assert "maddpg/seed0" in text and "no metrics.csv" in text  # the crashed run is listed
        assert "maddpg_per/seed=9" in text and "no eval.json" in text  # so is the unfinished one
        rows3 = list(csv.DictReader((sweep / "table3.csv").open()))
        assert {(r["algo"], r["seeds"]) for r in rows3} == {
            ("ddpg", "2"),
            ("maddpg_per", "2"),
            ("ddpg (buffer=rank, max)", "1"),
        }
        assert float(next(r for r in rows3 if r["algo"] == "ddpg")["paper_reward"]) == 151.52
        rows4 = list(csv.DictReader((sweep / "table4.csv").open()))
        evals = [
            json.loads(p.read_text())["coverage"]
            for p in (sweep / "single_agv" / "ddpg").glob("seed*/eval.json")
        ]
        ddpg = next(r for r in rows4 if r["algo"] == "ddpg")
        assert float(ddpg["coverage_final"]) == pytest.approx(sum(evals) / len(evals))
        assert (sweep / "figure_1agv.png").stat().st_size > 0

    def test_cli_refuses_an_empty_folder(self, tmp_path, capsys):
        with pytest.raises(SystemExit) as exit_info:
            main([str(tmp_path)])
        assert exit_info.value.code == 2
        assert "no runs" in capsys.readouterr().err

    @pytest.mark.parametrize(
        ("args", "said"),
        [
            (
                ["FILE"],
                "is a file: expected the directory of a multirun",
            ),  # before: "does not exist"
            (["DIR", "--bootstrap-seed", "-1"], "--bootstrap-seed -1: expected an integer in"),
        ],
    )
    def test_cli_names_a_bad_argument(self, tmp_path, capsys, args, said):
        (tmp_path / "file").write_text("")
        paths = {"FILE": str(tmp_path / "file"), "DIR": str(tmp_path)}
        with pytest.raises(SystemExit) as exit_info:
            main([paths.get(a, a) for a in args])
        assert exit_info.value.code == 2
        assert said in capsys.readouterr().err

    def test_an_eval_json_from_another_evaluation_is_not_table_4(self, sweep, tmp_path):
        copy = tmp_path / "sweep"
        shutil.copytree(sweep / "single_agv" / "ddpg" / "seed0", copy / "ddpg" / "seed0")
        final = copy / "ddpg" / "seed0" / "eval.json"
        summary = json.loads(final.read_text())
        final.write_text(json.dumps(summary | {"episodes": 16, "seed": 7}))  # agv-eval's, say
        with pytest.raises(ValueError, match="none is complete .*not the run's final evaluation"):
            write_report(copy, window=4)


class TestBrokenRunFiles:
    """One bad file makes its run broken (listed), never the whole report."""

    @staticmethod
    def _copy(sweep, tmp_path):
        copy = tmp_path / "sweep"
        for algo in ("ddpg", "maddpg_per"):
            shutil.copytree(sweep / "single_agv" / algo / "seed0", copy / algo / "seed0")
        return copy

    def test_an_unparseable_config_is_listed_and_the_rest_reported(self, sweep, tmp_path):
        copy = self._copy(sweep, tmp_path)
        bad = copy / "maddpg" / "seed3"
        shutil.copytree(sweep / "single_agv" / "ddpg" / "seed1", bad)
        (bad / ".hydra" / "config.yaml").write_text("algo: {name: [maddpg\nseed: 3\n")
        text = write_report(copy, window=4).read_text()
        rows = list(csv.DictReader((copy / "table3.csv").open()))
        assert {(r["algo"], r["seeds"]) for r in rows} == {("ddpg", "1"), ("maddpg_per", "1")}
        section = text.split("## Missing or incomplete runs")[1]
        assert "`maddpg/seed3`" in section and ".hydra/config.yaml cannot be read" in section

    def test_a_config_without_the_needed_keys_is_listed(self, sweep, tmp_path):
        copy = self._copy(sweep, tmp_path)
        bad = copy / "maddpg" / "seed4"
        shutil.copytree(sweep / "single_agv" / "ddpg" / "seed1", bad)
        (bad / ".hydra" / "config.yaml").write_text("seed: 4\n")
        text = write_report(copy, window=4).read_text()
        assert "`maddpg/seed4`" in text.split("## Missing or incomplete runs")[1]

    def test_a_metrics_row_cut_mid_write_is_dropped_and_said(self, sweep, tmp_path):
        from agv_torchrl.analysis.report import find_runs

        copy = self._copy(sweep, tmp_path)
        metrics = copy / "ddpg" / "seed0" / "metrics.csv"
        lines = metrics.read_text().splitlines()
        complete = len(lines) - 1
        cut = ",".join(lines[-1].split(",")[:3])  # a crash while writing the next row
        metrics.write_text("\r\n".join(lines) + "\r\n" + cut)
        run = next(r for r in find_runs(copy) if r.algo == "ddpg")
        assert len(run.metrics["episode"]) == complete  # the complete rows, all of them
        assert run.metrics["reward"][-1] == run.metrics["reward"][-1]  # not NaN
        (problem,) = run.problems
        assert "last row" in problem and "cut" in problem and "dropped" in problem
        text = write_report(copy, window=4).read_text()
        assert "`ddpg/seed0`" in text.split("## Missing or incomplete runs")[1]
        rows = list(csv.DictReader((copy / "table3.csv").open()))
        assert ("ddpg", "1") in {(r["algo"], r["seeds"]) for r in rows}  # still counted

    def test_a_last_row_without_its_line_end_is_cut_too(self, sweep, tmp_path):
        from agv_torchrl.analysis.report import find_runs

        copy = self._copy(sweep, tmp_path)
        metrics = copy / "ddpg" / "seed0" / "metrics.csv"
        lines = metrics.read_text().splitlines()
        metrics.write_text("\r\n".join(lines[:-1]) + "\r\n" + lines[-1][:-1])  # cut in a cell
        run = next(r for r in find_runs(copy) if r.algo == "ddpg")
        assert len(run.metrics["episode"]) == len(lines) - 2
        assert "no line end" in run.problems[0]

    def test_a_short_row_before_the_last_makes_the_run_broken(self, sweep, tmp_path):
        from agv_torchrl.analysis.report import find_runs

        copy = self._copy(sweep, tmp_path)
        metrics = copy / "ddpg" / "seed0" / "metrics.csv"
        lines = metrics.read_text().splitlines()
        lines[1] = ",".join(lines[1].split(",")[:2])
        metrics.write_text("\r\n".join(lines) + "\r\n")
        run = next(r for r in find_runs(copy) if r.algo == "ddpg")
        assert run.metrics is None and "line 2 has 2 cells" in run.problems[0]

    def test_an_unreadable_eval_json_is_listed(self, sweep, tmp_path):
        copy = self._copy(sweep, tmp_path)
        (copy / "ddpg" / "seed0" / "eval.json").write_text('{"coverage": 0.5,')
        text = write_report(copy, window=4).read_text()
        section = text.split("## Missing or incomplete runs")[1]
        assert "`ddpg/seed0`" in section and "eval.json cannot be read" in section


class TestWarehouseFleets:
    def test_the_fleet_section_sets_the_scripted_controllers_beside_the_learned(
        self, tmp_path, tiny_config
    ):
        from omegaconf import OmegaConf

        warehouse = dict(
            n_agents=4, n_obstacles=0, n_moving_obstacles=0, layout="warehouse_small",
            tasks="lifelong", max_steps=20,
        )  # fmt: skip
        for seed in (0, 1):
            cfg = tiny_config(
                env=warehouse, algo={"critic": "neighbours", "share_params": True},
                eval={"final_episodes": 4},
            )  # fmt: skip
            cfg.seed = seed
            run = tmp_path / "warehouse_8" / "maddpg_per" / f"seed={seed}"
            (run / ".hydra").mkdir(parents=True)
            OmegaConf.save(OmegaConf.structured(cfg), run / ".hydra" / "config.yaml")
            Trainer(cfg, run).train()
        text = write_report(tmp_path, window=4, band=0.1, final_fraction=0.3).read_text()
        assert "## Warehouse fleets" in text
        rows = list(csv.DictReader((tmp_path / "fleet.csv").open()))
        assert [r["policy"] for r in rows] == [
            "maddpg_per",
            "planner (scripted)",
            "potential field (scripted)",
        ]
        learned = [
            json.loads(p.read_text())["throughput"] for p in tmp_path.rglob("seed=*/eval.json")
        ]
        assert float(rows[0]["throughput"]) == pytest.approx(sum(learned) / 2)
        assert rows[0]["seeds"] == "2" and rows[1]["worlds"] == "4"
        assert (tmp_path / "fleet.png").stat().st_size > 0
        # without the scripted controllers: the learned rows only, nothing simulated
        write_report(tmp_path, window=4, band=0.1, final_fraction=0.3, baselines=False)
        rows = list(csv.DictReader((tmp_path / "fleet.csv").open()))
        assert [r["policy"] for r in rows] == ["maddpg_per"]

    def test_an_arena_sweep_has_no_fleet_section(self, sweep):
        text = write_report(sweep, window=4, band=0.1, final_fraction=0.3).read_text()
        assert "Warehouse fleets" not in text
