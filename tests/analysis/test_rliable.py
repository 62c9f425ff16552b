"""The rliable statistics and the marl-eval export, on a synthetic sweep with known scores.

The sweep is written by hand (no training): each run has a ``.hydra/config.yaml``,
two rows of ``metrics.csv`` and a final ``eval.json`` whose coverage is picked
below, so that every estimate can be computed by hand.
"""

import csv
import json
import sys

import numpy as np
import pytest

from agv_torchrl.analysis.marl_eval import marl_eval_data
from agv_torchrl.analysis.report import find_runs, write_report
from agv_torchrl.analysis.rliable_stats import compute_stats, rliable_unavailable
from agv_torchrl.report import main
from agv_torchrl.training.run_dir import RunDir

needs_rliable = pytest.mark.skipif(
    rliable_unavailable() is not None, reason=f"rliable unusable: {rliable_unavailable()}"
)
REPS = 100  # bootstrap resamples in these tests (the report's default is 2000)

#: the final held-out coverage of seeds 0-4, two AGVs
COVERAGE = {
    "maddpg_per": [0.90, 0.95, 0.80, 0.85, 0.99],  # above every maddpg run
    "maddpg": [0.60, 0.70, 0.10, 0.65, 0.75],
    "ddpg_per": [0.50, 0.55, 0.52, 0.58, 0.20],
    "ddpg": [0.30, 0.40, 0.35, 0.45, 0.05],
}
#: one AGV, two algorithms of three seeds
COVERAGE_1AGV = {"maddpg": [0.9, 0.8, 1.0], "ddpg": [0.7, 0.9, 0.6]}
PRESETS = {  # centralised critic, buffer sampler and reduction of each algo preset
    "maddpg_per": (True, "rank", "max"),
    "maddpg": (True, "uniform", "max"),
    "ddpg_per": (False, "rank", "agent0"),
    "ddpg": (False, "uniform", "max"),
}


def reward_of(coverage: float) -> float:
    return round(200 * coverage - 20, 6)


def periodic(seed: int, episode: int) -> tuple[float, float, float]:
    """The periodic evaluation written at ``episode``: (reward, coverage, collision rate)."""
    coverage = round(0.1 * seed + episode / 100, 6)
    return reward_of(coverage), coverage, round(0.01 * (seed + 1), 6)


def write_sweep(root, tiny_config):
    """The synthetic sweep: 4 algorithms x 5 seeds on 2 AGVs, 2 x 3 on 1 AGV."""
    from omegaconf import OmegaConf

    for n, table in ((2, COVERAGE), (1, COVERAGE_1AGV)):
        for algo, coverages in table.items():
            centralised, sampler, reduction = PRESETS[algo]
            for seed, coverage in enumerate(coverages):
                cfg = tiny_config(
                    algo={"name": algo, "centralised": centralised},
                    buffer={"sampler": sampler, "reduction": reduction},
                    env={"n_agents": n},
                )
                cfg.seed = seed
                run = RunDir(root / f"{n}agv" / algo / f"seed={seed}")
                (run.root / ".hydra").mkdir(parents=True)
                OmegaConf.save(OmegaConf.structured(cfg), run.hydra_config)
                for episode in (4, 8):
                    reward, cov, collisions = periodic(seed, episode)
                    run.append_metrics(
                        {
                            "episode": episode,
                            "reward": 1.0 + episode,
                            "coverage": 0.5,
                            "collision_rate": 0.01,
                            "eval_reward": reward,
                            "eval_coverage": cov,
                            "eval_collision_rate": collisions,
                        }
                    )
                final = {
                    "reward": reward_of(coverage),
                    "coverage": coverage,
                    "collision_rate": 0.001 * (seed + 1),
                    "episodes": cfg.eval.final_episodes,
                    "seed": cfg.eval.final_seed,
                    "train_episodes": cfg.train.episodes,
                    "algo": algo,
                    "n_agents": n,
                }
                run.final_eval.write_text(json.dumps(final))
    return root


@pytest.fixture
def sweep(tmp_path, tiny_config):
    return write_sweep(tmp_path / "sweep", tiny_config)


@pytest.fixture(scope="module")
def reported(tmp_path_factory, tiny_config):
    """The synthetic sweep after ``write_report`` (REPS resamples): its folder."""
    root = write_sweep(tmp_path_factory.mktemp("reported") / "sweep", tiny_config)
    write_report(root, window=4, bootstrap_reps=REPS)
    return root


def iqm_by_hand(values):
    """The interquartile mean of rliable (scipy's trim_mean at 25%): int(n/4) cut at each end."""
    ordered = sorted(values)
    cut = len(ordered) // 4
    kept = ordered[cut : len(ordered) - cut]
    return sum(kept) / len(kept)


def p_improvement_by_hand(x, y):
    """P(X > Y) over all pairs of runs, ties counting one half."""
    wins = sum((a > b) + 0.5 * (a == b) for a in x for b in y)
    return wins / (len(x) * len(y))


@needs_rliable
class TestStatistics:
    @pytest.fixture(scope="class")
    def stats(self, reported):
        runs = [r for r in find_runs(reported) if r.final_eval is not None]
        assert len(runs) == 26
        return {s.n_agents: s for s in compute_stats(runs, reps=REPS, seed=3)}

    def test_iqm_and_mean_are_the_hand_computed_ones(self, stats):
        assert iqm_by_hand(COVERAGE["maddpg_per"]) == pytest.approx(0.90)  # (0.85+0.9+0.95)/3
        assert iqm_by_hand(COVERAGE["maddpg"]) == pytest.approx(0.65)  # (0.6+0.65+0.7)/3
        for n, table in ((2, COVERAGE), (1, COVERAGE_1AGV)):
            assert list(stats[n].iqm["coverage"]) == list(table)  # the paper's order
            for algo, values in table.items():
                iqm, mean = stats[n].iqm["coverage"][algo], stats[n].mean["coverage"][algo]
                assert iqm.value == pytest.approx(iqm_by_hand(values))
                assert mean.value == pytest.approx(sum(values) / len(values))
                rewards = [reward_of(v) for v in values]
                assert stats[n].iqm["reward"][algo].value == pytest.approx(iqm_by_hand(rewards))
                assert stats[n].mean["reward"][algo].value == pytest.approx(np.mean(rewards))
                for e in (iqm, mean, stats[n].iqm["reward"][algo], stats[n].mean["reward"][algo]):
                    assert e.low <= e.value <= e.high
                # a bootstrap interval of the mean lies within the range of the runs
                assert min(values) <= mean.low and mean.high <= max(values)

    def test_probability_of_improvement(self, stats):
        poi = stats[2].improvement["coverage"]
        assert list(poi) == [
            ("maddpg_per", "maddpg"),
            ("ddpg_per", "ddpg"),
            ("maddpg", "ddpg"),
            ("maddpg_per", "ddpg_per"),
        ]
        dominating = poi[("maddpg_per", "maddpg")]  # every run above every run
        assert (dominating.value, dominating.low, dominating.high) == (1.0, 1.0, 1.0)
        for (x, y), e in poi.items():
            assert e.value == pytest.approx(p_improvement_by_hand(COVERAGE[x], COVERAGE[y]))
            assert e.low <= e.value <= e.high
        assert poi[("maddpg", "ddpg")].value == pytest.approx(21 / 25)
        assert list(stats[1].improvement["coverage"]) == [("maddpg", "ddpg")]  # only that pair

    def test_performance_profile(self, stats):
        st = stats[2]
        frac, low, high = st.profiles["maddpg"]
        assert len(frac) == len(st.taus) == 101 and st.taus[0] == 0 and st.taus[-1] == 1
        assert frac[50] == pytest.approx(4 / 5)  # four of five maddpg runs above 0.5
        assert frac[0] == 1.0 and frac[-1] == 0.0
        assert np.all(np.diff(frac) <= 0) and np.all(low <= frac) and np.all(frac <= high)

    def test_seeded_and_the_global_generator_restored(self, sweep):
        runs = find_runs(sweep)

        def two_agvs(runs, seed=3):
            (stats,) = [s for s in compute_stats(runs, reps=REPS, seed=seed) if s.n_agents == 2]
            return stats

        np.random.seed(123)
        expected_next = np.random.random()
        np.random.seed(123)
        a = two_agvs(runs)
        assert np.random.random() == expected_next  # the caller's generator is left as it was
        b = two_agvs(runs)
        without_ddpg = two_agvs([r for r in runs if r.variant != "ddpg"])
        assert "ddpg" not in without_ddpg.iqm["coverage"]
        for other in (b, without_ddpg):  # the same numbers, whichever algorithms are beside
            assert other.iqm["coverage"]["maddpg"] == a.iqm["coverage"]["maddpg"]
            assert other.mean["reward"]["ddpg_per"] == a.mean["reward"]["ddpg_per"]
            assert other.profiles["maddpg"][1].tolist() == a.profiles["maddpg"][1].tolist()
        assert two_agvs(runs, seed=4).iqm["coverage"]["maddpg"] != a.iqm["coverage"]["maddpg"]

    def test_reps_must_be_positive(self, sweep):
        with pytest.raises(ValueError, match="reps"):
            compute_stats(find_runs(sweep), reps=0)


@needs_rliable
class TestReportSection:
    def test_section_tables_csv_and_figures(self, reported):
        sweep = reported
        text = (sweep / "report.md").read_text()
        assert "## Table 4" in text  # the Student-t tables stay
        section = text.split("## Robust statistics (rliable)")[1].split("\n## Figures")[0]
        assert f"{REPS} resamples, seed 0" in section
        row = next(line for line in section.splitlines() if line.startswith("| 2 | maddpg_per |"))
        assert row.startswith("| 2 | maddpg_per | 5 | 0.900 [")
        poi = next(line for line in section.splitlines() if "| maddpg_per | maddpg |" in line)
        assert poi.startswith("| 2 | PER vs uniform | maddpg_per | maddpg | 1.000 [1.000, 1.000]")
        figures = [
            f"rliable_{kind}_{n}agv.png"
            for n in (1, 2)
            for kind in ("intervals", "profile", "improvement")
        ]
        for name in figures:
            assert f"]({name})" in section
            data = (sweep / name).read_bytes()
            assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 1000
        rows = list(csv.DictReader((sweep / "rliable.csv").open()))
        iqm = next(
            r
            for r in rows
            if (r["n_agents"], r["score"], r["statistic"], r["algo"])
            == ("2", "coverage", "iqm", "maddpg")
        )
        assert float(iqm["value"]) == pytest.approx(0.65) and iqm["runs"] == "5"
        assert float(iqm["ci_low"]) <= 0.65 <= float(iqm["ci_high"])
        poi = [r for r in rows if r["statistic"] == "probability_of_improvement"]
        assert {
            (r["n_agents"], r["algo"], r["versus"]) for r in poi if r["score"] == "coverage"
        } == {
            ("2", "maddpg_per", "maddpg"),
            ("2", "ddpg_per", "ddpg"),
            ("2", "maddpg", "ddpg"),
            ("2", "maddpg_per", "ddpg_per"),
            ("1", "maddpg", "ddpg"),
        }
        summary = json.loads((sweep / "rliable.json").read_text())
        assert summary["bootstrap"]["reps"] == REPS
        two = next(s for s in summary["scenarios"] if s["n_agents"] == 2)
        assert two["scores"]["coverage"]["maddpg"] == COVERAGE["maddpg"]  # seed order
        assert two["coverage_profile"]["maddpg"]["fraction"][50] == pytest.approx(0.8)

    def test_cli_bootstrap_options(self, sweep, capsys):
        main([str(sweep), "--window", "4", "--bootstrap-reps", "20", "--bootstrap-seed", "7"])
        assert "20 resamples, seed 7" in (sweep / "report.md").read_text()
        with pytest.raises(SystemExit) as exit_info:
            main([str(sweep), "--bootstrap-reps", "0"])
        assert exit_info.value.code == 2 and "--bootstrap-reps" in capsys.readouterr().err


def test_without_rliable_the_report_says_how_to_get_it(sweep, monkeypatch):
    for name in ("rliable", "rliable.library", "rliable.metrics"):
        monkeypatch.setitem(sys.modules, name, None)  # import rliable... raises ImportError
    assert "rliable" in rliable_unavailable()
    text = write_report(sweep, window=4).read_text()
    section = text.split("## Robust statistics (rliable)")[1].split("\n## Figures")[0]
    assert (
        "pip install -e '.[rliable]' in the agv_torchrl checkout" in section
        and "Not computed" in section
    )
    assert "## Table 3" in text and "## Table 4" in text and "## Figures" in text
    assert not list(sweep.glob("rliable*"))
    assert (sweep / "marl_eval.json").is_file()  # the export does not need rliable


class TestMarlEvalExport:
    def test_structure_and_values(self, reported):
        data = json.loads((reported / "marl_eval.json").read_text())
        assert list(data) == ["agv_torchrl"]
        assert list(data["agv_torchrl"]) == ["1agv", "2agv"]
        assert list(data["agv_torchrl"]["2agv"]) == ["maddpg_per", "maddpg", "ddpg_per", "ddpg"]
        assert list(data["agv_torchrl"]["1agv"]) == ["maddpg", "ddpg"]
        for task, table in (("2agv", COVERAGE), ("1agv", COVERAGE_1AGV)):
            for algo, coverages in table.items():
                runs = data["agv_torchrl"][task][algo]
                assert list(runs) == [f"seed_{s}" for s in range(len(coverages))]
                for seed, coverage in enumerate(coverages):
                    expected = {}
                    for i, episode in enumerate((4, 8)):
                        reward, cov, collisions = periodic(seed, episode)
                        expected[f"step_{i}"] = {
                            "step_count": episode,
                            "return": [reward],
                            "coverage": [cov],
                            "collision_rate": [collisions],
                        }
                    expected["absolute_metrics"] = {
                        "return": [reward_of(coverage)],
                        "coverage": [coverage],
                        "collision_rate": [0.001 * (seed + 1)],
                    }
                    run = runs[f"seed_{seed}"]
                    assert run == expected
                    assert list(run) == ["step_0", "step_1", "absolute_metrics"]  # absolute last
                    assert isinstance(run["step_0"]["step_count"], int)

    def test_incomplete_and_other_buffer_runs(self, sweep):
        runs = find_runs(sweep)
        unfinished = next(r for r in runs if (r.variant, r.n_agents, r.seed) == ("ddpg", 2, 4))
        unfinished.final_eval = None  # as find_runs leaves a run without eval.json
        other = next(r for r in runs if r.variant == "maddpg" and r.n_agents == 1)
        other.buffer = ("rank", "max")  # the same algorithm with another buffer
        data = marl_eval_data(runs)["agv_torchrl"]
        assert list(data["2agv"]["ddpg"]) == ["seed_0", "seed_1", "seed_2", "seed_3"]
        assert "maddpg_buffer=rank_max" in data["1agv"]  # no comma: marl-eval refuses them
        assert list(data["1agv"]["maddpg"]) == ["seed_1", "seed_2"]


def test_a_broken_rliable_install_is_said_not_raised(monkeypatch, tmp_path):
    import builtins

    from agv_torchrl.analysis.rliable_stats import rliable_report

    real_import = builtins.__import__

    def arch_under_pandas_3(name, *args, **kwargs):
        if name.startswith("rliable"):  # what arch 7 raises when imported under pandas 3
            raise TypeError("deprecate_kwarg() missing 1 required positional argument")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", arch_under_pandas_3)
    assert rliable_unavailable().startswith("TypeError: deprecate_kwarg()")
    section = "\n".join(rliable_report([], tmp_path))
    assert (
        "TypeError" in section
        and "pip install -e '.[rliable]' in the agv_torchrl checkout" in section
    )
    assert list(tmp_path.iterdir()) == []
