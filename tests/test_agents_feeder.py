"""Every learner on a feeder with hundreds of monitored phases (the 123-bus feeder, 275):
a short training run improves the return and leaves a policy that acts on the state.

Slow (about three minutes per algorithm on two cores): run with ``-m slow``. 10,000 steps, since
DDPG and robust DDPG get worse before they get better over the first few thousand.
"""

import jax
import numpy as np
import pytest

from agents import ALGORITHMS, TrainConfig, fit, get_config, make_agent, make_trainer, rollout
from agents.diagnostics import policy_behaviour
from jaxvvo.cli.train import build_setup
from jaxvvo.env.core import observation, reset_state

pytestmark = pytest.mark.slow

STEPS = 10000


# robust DDPG's return after 10,000 steps is still below its first 500 steps' (-567 against -390
# per step, seed 0): it improves only later, and not on every seed (docs/results/learners.md)
_KNOWN = {"robust_ddpg": "robust DDPG's return has not recovered its start after 10,000 steps"}


@pytest.mark.parametrize(
    "algo",
    [
        pytest.param(a, marks=pytest.mark.xfail(strict=True, reason=_KNOWN[a]))
        if a in _KNOWN
        else a
        for a in ALGORITHMS
    ],
)
def test_short_training_on_ieee123_improves_and_acts_on_the_state(algo, tmp_path):
    setup = build_setup("ieee123", algo=algo, progress=False)
    spec = setup.env.action_spec
    cfg = get_config(algo, "ieee123", n_devices=spec.n_devices)
    agent = make_agent(algo, spec, setup.env.obs_dim, cfg)
    trainer = make_trainer(setup.env, agent, cfg, TrainConfig(total_steps=STEPS, chunk_steps=1000))
    result = fit(
        trainer, jax.random.split(jax.random.PRNGKey(0), 1), setup.params, tmp_path,
        history=setup.history, progress=False,
    )  # fmt: skip
    reward = result.logs["reward"][0]
    first, last = reward[:500].mean(), reward[-1000:].mean()
    # improves by at least a tenth of the starting cost
    assert last > first + 0.1 * abs(first), (first, last)
    # two test days with the deterministic policy: the settings change and q is not pinned
    env, params = setup.eval_env("test")
    start = reset_state(env, None, params, start=params.series.starts[0])
    state = jax.tree_util.tree_map(lambda x: x[0], result.state.agent)
    record = jax.jit(
        lambda s: rollout(
            env, params, agent, s, jax.random.PRNGKey(1), 96,
            init=(observation(env, params, start), start),
        )
    )(state)  # fmt: skip
    behaviour = policy_behaviour(record["taps"], record["caps"], record["q"])
    assert bool(behaviour["acts_on_state"]), {k: np.asarray(v) for k, v in behaviour.items()}
