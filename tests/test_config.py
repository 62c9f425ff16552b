import re
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from agv_torchrl.config import (
    AlgoConfig,
    Config,
    EnvConfig,
    check_override_keys,
    config_dir,
    config_from_dict,
    config_groups,
    register_configs,
    to_config,
)

CONF = Path(config_dir())
GROUPS = {
    g: sorted(p.stem for p in (CONF / g).glob("*.yaml"))
    for g in ("env", "algo", "buffer", "logger")
}


def _compose(*overrides):
    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


class TestPresets:
    @pytest.mark.parametrize("group,option", [(g, o) for g, opts in GROUPS.items() for o in opts])
    def test_every_preset_composes_and_validates(self, group, option):
        cfg = to_config(_compose(f"{group}={option}"))
        assert isinstance(cfg, Config)
        preset = OmegaConf.load(CONF / group / f"{option}.yaml")
        node = getattr(cfg, group)
        for key, value in preset.items():
            if key != "defaults":
                assert getattr(node, key) == value, (group, option, key)

    @pytest.mark.parametrize(
        "algo,sampler,reduction,centralised",
        [
            ("ddpg", "uniform", "max", False),
            ("ddpg_per", "rank", "agent0", False),
            ("maddpg", "uniform", "max", True),
            ("maddpg_per", "rank", "max", True),
        ],
    )
    def test_each_algo_picks_its_buffer(self, algo, sampler, reduction, centralised):
        cfg = to_config(_compose(f"algo={algo}"))
        assert (cfg.buffer.sampler, cfg.buffer.reduction) == (sampler, reduction)
        assert cfg.algo.centralised is centralised and cfg.algo.name == algo

    def test_command_line_buffer_wins_over_the_algo_default(self):
        assert to_config(_compose("algo=maddpg_per", "buffer=proportional")).buffer.sampler == (
            "proportional"
        )

    @pytest.mark.parametrize(
        "experiment", sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))
    )
    def test_experiments_compose(self, experiment):
        assert isinstance(to_config(_compose(f"+experiment={experiment}")), Config)

    def test_defaults_are_dual_maddpg_per(self):
        cfg = to_config(_compose())
        assert cfg.env.n_agents == 2 and cfg.algo.name == "maddpg_per"
        assert (cfg.algo.lr_actor, cfg.train.batch_size, cfg.buffer.capacity, cfg.algo.gamma) == (
            0.01,
            1024,
            1_000_000,
            0.95,
        )
        assert cfg.train.start_after == 1024 * 25

    def test_round_trip_through_a_dict(self):
        cfg = to_config(_compose("algo=ddpg", "env=single_agv"))
        assert config_from_dict(cfg.to_dict()) == cfg


class TestRulesOfTheWorld:
    """The default run uses the safe rules; the paper presets keep AGVEnv's (the paper's)."""

    @pytest.mark.parametrize("preset", ["paper_single", "paper_dual", "paper_quad"])
    def test_paper_presets_keep_the_papers_env(self, preset):
        env = to_config(_compose(f"+experiment={preset}")).env
        scenario = OmegaConf.load(CONF / "env" / f"{preset.replace('paper_', '')}_agv.yaml")
        papers = EnvConfig(**{k: v for k, v in scenario.items() if k != "defaults"})
        assert env == papers

    @pytest.mark.parametrize("scenario", ["dual_agv", "quad_agv", "single_agv"])
    def test_the_default_run_uses_the_safe_rules(self, scenario):
        env = to_config(_compose(f"env={scenario}")).env
        safe = OmegaConf.load(CONF / "env_rules" / "safe.yaml")
        assert safe and all(getattr(env, key) == value for key, value in safe.items())
        assert env.collision_response != EnvConfig().collision_response  # not the paper's

    def test_the_shield_rules(self):
        env = to_config(_compose("env_rules=shield")).env
        assert (env.collision_response, env.proximity_weight, env.action_mask) == ("none", 1, True)

    def test_continuous_actions_under_the_shield_say_how_to_train_them(self):
        with pytest.raises(ValueError, match="env.action_mask=false"):
            to_config(_compose("env_rules=shield", "env.continuous_actions=true", "teacher=none"))
        # the default rules' clearance reading and teacher need table rows: each names the fix
        with pytest.raises(ValueError, match="teacher=none env_rules=stop"):
            to_config(_compose("env.continuous_actions=true"))
        with pytest.raises(
            ValueError, match="env.clearance_horizon=6.*env_rules=stop teacher=none"
        ):
            to_config(_compose("teacher=none", "env.continuous_actions=true"))
        with pytest.raises(ValueError, match="algo.teacher='potential_field'.*teacher=none"):
            to_config(_compose("env_rules=stop", "env.continuous_actions=true"))
        assert to_config(_compose("env_rules=stop", "teacher=none", "env.continuous_actions=true"))

    def test_the_default_run_is_taught_and_the_paper_presets_are_not(self):
        algo = to_config(_compose()).algo
        assert (algo.teacher, algo.imitation, algo.teacher_share) == ("potential_field", 10, 0.25)
        assert algo.share_params  # one actor and one critic for all AGVs
        assert to_config(_compose("algo=ddpg")).algo.share_params  # whatever the algorithm
        assert not to_config(_compose("algo.share_params=false")).algo.share_params
        for preset in ("paper_single", "paper_dual", "paper_quad"):
            cfg = to_config(_compose(f"+experiment={preset}"))
            assert (cfg.algo.teacher, cfg.algo.imitation, cfg.algo.teacher_share) == ("none", 0, 0)
            assert cfg.algo == AlgoConfig(name=cfg.algo.name, centralised=cfg.algo.centralised)

    def test_the_default_run_updates_twice_as_often_and_delivers_last_pt(self):
        cfg = to_config(_compose())
        assert (cfg.train.update_every, cfg.checkpoint.best) == (50, "none")
        for preset, every in (("paper_single", 25), ("paper_dual", 100), ("paper_quad", 100)):
            assert to_config(_compose(f"+experiment={preset}")).train.update_every == every
        wh = to_config(_compose("+experiment=warehouse"))
        assert (wh.train.update_every, wh.eval.interval) == (25, 32)
        assert wh.checkpoint.best == "throughput"
        assert to_config(_compose("checkpoint.best=coverage")).checkpoint.best == "coverage"

    def test_the_bicycle_is_not_taught_by_a_unicycle_teacher(self):
        with pytest.raises(
            ValueError, match="env.kinematics='bicycle'.*teacher=none env_rules=stop"
        ):
            to_config(_compose("env_rules=stop", "env.kinematics=bicycle"))
        cfg = to_config(_compose("env_rules=stop", "teacher=none", "env.kinematics=bicycle"))
        assert cfg.env.kinematics == "bicycle"

    def test_the_neighbour_critic_is_refused_before_any_work_off_a_layout(self):
        with pytest.raises(ValueError, match="algo.critic='neighbours' .* algo.critic=mlp"):
            to_config(_compose("algo.critic=neighbours"))
        assert to_config(_compose("env=warehouse_8", "algo.critic=neighbours"))

    def test_the_planner_teaches_only_on_a_layout(self):
        with pytest.raises(ValueError, match="algo.teacher='planner' plans on a layout"):
            to_config(_compose("teacher=planner"))
        assert to_config(_compose("env=warehouse_8", "teacher=planner")).algo.teacher == "planner"

    def test_a_user_override_wins_over_the_rules(self):
        env = to_config(_compose("env.collision_response=terminate")).env
        assert env.collision_response == "terminate"


class TestValidation:
    @pytest.mark.parametrize(
        "override,message",
        [
            ("env.n_agents=0", "env.n_agents=0"),
            ("algo.lr_actor=-1", "algo.lr_actor=-1"),
            ("buffer.offset=2", "buffer.offset=2"),
            ("env.kinematics=tank", "env.kinematics='tank'"),
            ("env.collision_response=halt", "env.collision_response='halt'.*'stop', 'terminate'"),
            ("train.episodes=101", "train.episodes=101"),
            ("buffer=proportional", "agent0"),
            ("logger.backend=mlflow", "logger.backend='mlflow'"),
            ("device=tpu", "device='tpu'"),
            ("env.goal_radius=-1", "env.goal_radius=-1.0"),  # AGVEnv's own check
            ("env.wheelbase=0", "env.wheelbase=0"),
            ("buffer.eps=-1", "buffer.eps=-1.0"),
            ("buffer.alpha=nan", "buffer.alpha=nan"),
            ("eval.seed=-3", "eval.seed=-3"),
            ("logger.wandb_mode=offine", "logger.wandb_mode='offine'"),
        ],
    )
    def test_bad_values_fail_before_any_work(self, override, message):
        extra = (
            ["algo=ddpg_per", "buffer.sampler=proportional"]
            if override == "buffer=proportional"
            else [override]
        )
        with pytest.raises(ValueError, match=message.replace("(", r"\(")):
            to_config(_compose(*extra))

    def test_unknown_algo_lists_the_options(self):
        from hydra.errors import MissingConfigException

        with pytest.raises(MissingConfigException, match="algo/nope"):
            _compose("algo=nope")


class TestSchemaMatchesComponents:
    def test_env_config_fields_are_agv_env_arguments_with_the_same_defaults(self):
        import dataclasses
        import inspect

        from agv_torchrl.config import EnvConfig
        from agv_torchrl.envs import AGVEnv

        params = inspect.signature(AGVEnv.__init__).parameters
        for f in dataclasses.fields(EnvConfig):
            assert f.name in params, f.name
            if f.name != "n_agents":  # the presets choose it; AGVEnv defaults to 1
                assert params[f.name].default == f.default, f.name

    def test_buffer_config_fields_are_factory_arguments(self):
        import dataclasses
        import inspect

        from agv_torchrl.config import BufferConfig
        from agv_torchrl.data import make_replay_buffer

        params = inspect.signature(make_replay_buffer).parameters
        schedule = {"beta_end", "beta_anneal_episodes"}  # the trainer's, not the buffer's
        for f in dataclasses.fields(BufferConfig):
            if f.name not in schedule:
                assert f.name in params, f.name


class TestRecordedAlgorithm:
    def test_deleting_the_algo_group_trains_what_the_recorded_name_says(self):
        # `agv-train '~algo'` falls back to the schema's algo section (maddpg_per):
        # its buffer must be maddpg_per's rank replay, not config.yaml's placeholder
        from agv_torchrl.config import AlgoConfig, BufferConfig

        cfg = to_config(_compose("~algo"))
        taught = dict(teacher="potential_field", imitation=10.0, teacher_share=0.25)  # teacher=
        shared = dict(share_params=True)  # config.yaml's algo section
        assert cfg.algo == AlgoConfig(**taught, **shared) and cfg.algo.name == "maddpg_per"
        assert cfg.buffer == BufferConfig() and cfg.buffer.sampler == "rank"

    @pytest.mark.parametrize(
        "overrides,message",
        [
            (("algo=maddpg", "algo.centralised=false"), "algo.centralised=False: expected True"),
            (("algo=ddpg_per", "algo.centralised=true"), "algo.centralised=True: expected False"),
            (("~algo", "algo.centralised=false"), "algo.name='maddpg_per'"),
        ],
    )
    def test_a_critic_that_contradicts_the_name_is_refused(self, overrides, message):
        with pytest.raises(ValueError, match=re.escape(message)):
            to_config(_compose(*overrides))

    @pytest.mark.parametrize(
        "overrides",
        [("algo=maddpg", "buffer=rank"), ("algo=ddpg", "buffer=proportional")],
    )
    def test_any_algorithm_still_takes_any_buffer(self, overrides):
        # documented (docs/algorithms.md); agv-report gives such runs rows of their own
        assert isinstance(to_config(_compose(*overrides)), Config)


class TestNonsenseIsRefused:
    @pytest.mark.parametrize(
        "overrides,message",
        [
            (
                ("buffer.capacity=3000", "train.batch_size=4096"),
                "train.batch_size=4096: expected at most buffer.capacity=3000",
            ),
            (
                ("buffer.capacity=2000",),  # one batch: 100 worlds x 25 steps
                "buffer.capacity=2000: expected at least train.num_envs * env.max_steps = 100 * 25 = 2500",
            ),
            (("+train.num_env=8",), "train.num_env=8: not a key of train.*; did you mean "),
            (("+env.n_agent=3",), "env.n_agent=3: not a key of env.*; did you mean env.n_agents?"),
            (("+seeds=3",), "seeds=3: not a key of the config; did you mean seed?"),
            (("env.arena_size=0.1",), "env.arena_size=0.1: expected"),
            (
                ("algo=maddpg", "buffer.reduction=agent0"),
                "buffer.reduction='agent0': expected 'max' with buffer.sampler='uniform'",
            ),
            (
                ("algo=ddpg_per", "buffer.sampler=uniform"),
                "buffer.reduction='agent0': expected 'max' with buffer.sampler='uniform'",
            ),
        ],
    )
    def test_refused_before_any_work(self, overrides, message):
        with pytest.raises(ValueError, match=re.escape(message)):
            to_config(_compose(*overrides))

    @pytest.mark.parametrize(
        "overrides,message",
        [
            (
                ["train.num_env=8"],
                "train.num_env=8: not a key of train.*; did you mean train.num_envs?",
            ),
            (["seed=1", "sed=2"], "sed=2: not a key of the config; did you mean seed?"),
            (["envv=dual_agv"], "envv=dual_agv: not a key of the config; did you mean env?"),
            (["env.n_agent=3"], "env.n_agent=3: not a key of env.*; did you mean env.n_agents?"),
        ],
    )
    def test_a_command_line_typo_names_the_key_meant(self, overrides, message):
        with pytest.raises(ValueError, match=re.escape(message)):
            check_override_keys(overrides, Config, config_groups())

    def test_what_the_command_line_check_leaves_to_hydra(self):
        # group choices, added and deleted keys, Hydra's own keys, flags, deeper keys
        check_override_keys(
            [
                "env=warehouse_8",
                "+experiment=warehouse",
                "+train.extra=1",
                "++seed=3",
                "~logger",
                "hydra.run.dir=x",
                "hydra/launcher=joblib",
                "-m",
                "--cfg",
                "job",
                "algo.critic=mlp",
                "env.layout.x=1",
            ],
            Config,
            config_groups(),
        )
        # what each of those choices composes to is Hydra's to check
        for overrides in (["env=warehouse_8"], ["algo.critic=mlp"], ["++seed=3"]):
            assert to_config(_compose(*overrides))

    def test_the_unknown_key_message_names_the_close_match(self):
        with pytest.raises(ValueError) as err:
            to_config(_compose("+train.num_env=8"))
        assert "did you mean train.num_envs?" in str(err.value)

    def test_arena_message_names_the_values(self):
        with pytest.raises(ValueError) as err:
            to_config(_compose("env.arena_size=0.1"))
        text = str(err.value)
        assert "min_target_distance=0.3" in text and "min_separation=0.2" in text

    def test_limits_are_inclusive(self):
        cfg = to_config(
            _compose("buffer.capacity=2500", "train.batch_size=2500", "train.learning_starts=0")
        )
        assert cfg.buffer.capacity == 2500


class TestSizesThatCannotFit:
    def test_a_fleet_too_large_for_memory_is_refused_before_allocating(self):
        with pytest.raises(ValueError, match=r"env.n_agents=1000000 AGVs .* GB available"):
            to_config(_compose("env.n_agents=1000000"))


def test_the_config_knows_the_run_files_of_the_run_directory():
    from agv_torchrl.config import _RUN_FILES
    from agv_torchrl.training.run_dir import RUN_FILES

    assert _RUN_FILES == RUN_FILES


def _sweep_config(task, subdir="${hydra.job.override_dirname}", params=None):
    from omegaconf import OmegaConf

    return OmegaConf.create(
        {
            "hydra": {
                "overrides": {"task": task},
                "sweep": {"subdir": subdir},
                "sweeper": {"params": params},
                "job": {
                    "config": {
                        "override_dirname": {
                            "exclude_keys": [
                                "env",
                                "algo",
                                "experiment",
                                "train.batch_size",
                                "logger",
                            ]
                        }
                    }
                },
            }
        }
    )


@pytest.mark.parametrize(
    ("task", "subdir", "params", "expected"),
    [
        (["train.batch_size=32,64"], None, None, ["train.batch_size"]),
        (["train.batch_size=range(32,65,32)"], None, None, ["train.batch_size"]),
        (["logger=glob(*)", "seed=0,1"], None, None, ["logger"]),
        (["train.batch_size=32", "seed=0,1"], None, None, []),  # fixed, not swept
        (["env=a,b", "algo=x,y"], None, None, []),  # in the default path
        (["+experiment=paper_single,paper_dual"], None, None, []),  # each names its env
        ([], None, {"train.batch_size": "choice(32, 64)"}, ["train.batch_size"]),  # Optuna's
        (["train.batch_size=32,64"], "${hydra.job.num}", None, []),
        (["train.batch_size=32,64"], "${hydra.job.override_dirname}_${train.batch_size}", None, []),
    ],
)
def test_a_multirun_names_the_swept_keys_its_directories_leave_out(task, subdir, params, expected):
    from agv_torchrl.callbacks import unnamed_sweeps

    cfg = _sweep_config(task, **({"subdir": subdir} if subdir else {}), params=params)
    assert unnamed_sweeps(cfg) == expected
