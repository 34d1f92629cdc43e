"""``jaxvvo train`` / ``evaluate`` with training stubbed, for the CLI tests: ``fit()`` reduced to
its ``run.json`` bookkeeping (:func:`agents.run.check_run`) and a setup that records the keyword
arguments it is given."""

import types
from pathlib import Path

import jaxvvo.cli.train as tc
from agents.run import check_run


class Stop(Exception):
    """Raised by the stub setup on its second call (the evaluation), after recording it."""


def stub_training(monkeypatch):
    """Patch the training out of :mod:`jaxvvo.cli.train`; returns ``(setup, calls)``.

    ``setup`` is a setup function (``setup_fn``) that appends its extra keyword arguments to
    ``calls`` and raises :class:`Stop` from its second call on, unless called with
    ``stop=False``.
    """
    calls = []

    def fit(trainer, keys, env_params, out, *, run_info=None, **kw):
        check_run(Path(out), {**run_info, "n_seeds": len(keys)})
        return types.SimpleNamespace(finished=False, logs={})

    def setup(case, *, algo, history_path=None, progress=True, **kw):
        stop = kw.pop("stop", True)
        calls.append(kw)
        if len(calls) > 1 and stop:
            raise Stop
        return tc.Setup("ieee13", types.SimpleNamespace(obs_dim=3), None, None, None)

    monkeypatch.setattr(tc, "fit", fit)  # the name train_run calls

    def trainer(setup, algo, steps, chunk, pretrain, overrides=None, cfg=None):
        # the real config, recorded in run.json as train_run records it
        return None, None, cfg or tc.get_config(algo, "ieee13", **(overrides or {}))

    monkeypatch.setattr(tc, "_trainer", trainer)
    return setup, calls
