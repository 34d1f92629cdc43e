"""The Table II configs (the action maps are the environment's, tested in test_env_spaces)."""

import dataclasses

import pytest

from agents import uses_robust_obs
from agents.config import (
    ALGORITHMS,
    ALL_ALGORITHMS,
    PAPER_ALGORITHMS,
    VARIANTS,
    DDPGConfig,
    DQNConfig,
    SACConfig,
    base_algorithm,
    get_config,
    parse_overrides,
    table_column,
)


def test_table_two_values_per_feeder():
    col13, col123, col8500 = (get_config("ddpg", f) for f in ("ieee13", "ieee123", "ieee8500"))
    assert (col13.hidden, col123.hidden, col8500.hidden) == ((30, 40, 80), (40, 60, 80), (120, 120))
    assert (col13.gamma, col123.gamma, col8500.gamma) == (0.95, 0.95, 0.99)
    assert (col13.noise, col123.noise, col8500.noise) == (0.07, 0.05, 0.1)
    assert col8500.hidden_activations == ("relu", "relu")
    for c in (col13, col8500):
        assert (c.actor_lr, c.critic_lr, c.tau, c.batch_size) == (1e-3, 1e-3, 0.005, 64)
        assert (c.buffer_size, c.pretrain_steps, c.reward_scale) == (3000, 500, 5.0)
    robust = get_config("robust_ddpg", "ieee13")
    assert robust.robust and robust.confidence == 0.95 and not col13.robust
    sac = get_config("sac", "123")
    assert isinstance(sac, SACConfig) and sac.hidden == (40, 60, 80)
    assert sac.hidden_activations == ("tanh", "relu", "relu")
    assert (sac.actor_lr, sac.critic_lr, sac.alpha, sac.rho) == (5e-4, 5e-4, 0.2, 0.99)
    assert sac.tau == pytest.approx(0.01)
    dqn = get_config("dqn", "ieee13")
    assert isinstance(dqn, DQNConfig) and dqn.hidden_activations == ("tanh",) * 3
    assert (dqn.lr, dqn.copy_steps, dqn.epsilon_length) == (5e-4, 30, 500)
    assert (dqn.epsilon_max, dqn.epsilon_min, dqn.q_options) == (1.0, 0.02, 100)
    with pytest.raises(dataclasses.FrozenInstanceError):
        col13.gamma = 0.5


def test_config_selection_errors_and_fallback():
    with pytest.raises(ValueError, match="unknown algorithm 'ppo'"):
        get_config("ppo")
    with pytest.raises(ValueError, match="no Table II column"):
        table_column("ieee34")
    assert table_column("ieee34", n_devices=9) == 0
    assert table_column("ckt5", n_devices=40) == 2
    assert get_config("ddpg", "ieee13", batch_size=8).batch_size == 8
    with pytest.raises(TypeError):
        get_config("ddpg", "ieee13", not_a_field=1)
    with pytest.raises(ValueError, match="hidden layers need as many"):
        DDPGConfig(hidden=(8, 8, 8, 8), gamma=0.9, noise=0.1)


def test_paper_names_turn_off_the_projects_readings():
    for algo in ("ddpg", "robust_ddpg", "sac", "dqn"):
        ours, paper = get_config(algo, "ieee123"), get_config(f"{algo}_paper", "ieee123")
        # SAC's temperature is relative to the reward's scale: not normalised
        assert ours.normalize_rewards == (algo != "sac") and not paper.normalize_rewards
        assert (ours.episode_starts, paper.episode_starts) == ("history", "compiled")
        # tap commands for the DDPG learners; every paper learner sets tap positions
        assert ours.tap_step == (2 if "ddpg" in algo else 0) and paper.tap_step == 0
        assert base_algorithm(f"{algo}_paper") == algo and base_algorithm(algo) == algo
        # Table II is the same
        assert (ours.hidden, ours.gamma, ours.batch_size) == (paper.hidden, paper.gamma, 64)
    ddpg, paper = get_config("ddpg"), get_config("ddpg_paper")
    assert ddpg.straight_through and ddpg.rounded_target
    assert not (paper.straight_through or paper.rounded_target)
    assert get_config("robust_ddpg_paper").robust
    assert set(ALL_ALGORITHMS) == set(ALGORITHMS) | set(PAPER_ALGORITHMS) | set(VARIANTS)
    with pytest.raises(ValueError, match="unknown algorithm 'sac_pape'"):
        base_algorithm("sac_pape")


def test_overrides_from_text_take_the_fields_types():
    got = parse_overrides(
        "ddpg", ["twin_critics=true", "policy_delay=2", "target-noise=0.2", "hidden=64,64",
                 "pretrain_actor=bc", "activations=relu,relu"],
    )  # fmt: skip
    assert got == {
        "twin_critics": True,
        "policy_delay": 2,
        "target_noise": 0.2,
        "hidden": (64, 64),
        "pretrain_actor": "bc",
        "activations": ("relu", "relu"),
    }
    assert get_config("ddpg", "ieee13", **got).hidden == (64, 64)
    assert parse_overrides("sac", []) == {}
    with pytest.raises(ValueError, match="write it as field=value"):
        parse_overrides("ddpg", ["twin_critics"])
    with pytest.raises(ValueError, match="SACConfig has no field 'noise'"):
        parse_overrides("sac", ["noise=0.1"])
    with pytest.raises(ValueError, match="is not a boolean"):
        parse_overrides("ddpg", ["twin_critics=maybe"])
    with pytest.raises(ValueError, match="is not of type int"):
        parse_overrides("ddpg", ["policy_delay=two"])
    with pytest.raises(ValueError, match="actor objective 'imitate'"):
        parse_overrides("dqn", ["pretrain_actor=imitate"])
    with pytest.raises(ValueError, match="episode_starts 'dawn'"):
        parse_overrides("dqn", ["episode_starts=dawn"])
    with pytest.raises(ValueError, match="policy_delay must be >= 1"):
        parse_overrides("ddpg", ["policy_delay=0"])


def test_a_variant_is_its_learner_with_its_fields():
    for name, (learner, fields) in VARIANTS.items():
        assert "robust" in name and base_algorithm(name) == learner
        cfg = get_config(name, "ieee123")
        plain = get_config(learner, "ieee123")
        assert type(cfg) is type(plain)
        assert {k: getattr(cfg, k) for k in fields} == fields
        assert dataclasses.replace(plain, **fields) == cfg  # nothing else differs
        assert uses_robust_obs(name) == cfg.robust
        assert get_config(name, "ieee123", batch_size=32).batch_size == 32
