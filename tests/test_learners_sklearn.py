"""DistalTeacher follows scikit-learn's conventions (issue 13, item 5), and bounds its batches.

With scikit-learn installed (the ``sklearn`` extra; the ``dev`` extra has it):
``sklearn.base.clone``, ``get_params``/``set_params``, ``check_is_fitted`` and
the HTML repr work, and hyperparameters are checked at ``fit``, not in
``__init__``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from mentaltrack.learners import (
    DistalTeacher,
    ExperienceConfig,
    StopRule,
    World,
    generate_experience,
)
from mentaltrack.tasks import ThreeCupsScene

sklearn = pytest.importorskip("sklearn")
from sklearn.base import clone  # noqa: E402
from sklearn.exceptions import NotFittedError  # noqa: E402
from sklearn.utils.validation import check_is_fitted  # noqa: E402

MODEL = ThreeCupsScene().robot_model()
TINY = ExperienceConfig(n_episodes=2, n_steps=100)


def _quick(**kw):
    return DistalTeacher(forward_stop=StopRule(max_steps=20), inverse_stop=StopRule(max_steps=10),
                         **kw)


def test_clone_gives_an_unfitted_copy_with_the_same_hyperparameters():
    t = _quick(hidden=7, batch_size=4, betas=(0.8, 0.99)).fit(
        generate_experience(MODEL, 3, [0], TINY))
    c = clone(t)
    assert c is not t and type(c) is DistalTeacher
    assert c.get_params() == t.get_params()
    assert not hasattr(c, "pairs_")
    with pytest.raises(NotFittedError):
        check_is_fitted(c)
    check_is_fitted(t)  # fitted: no error


def test_set_params_is_sklearns_and_fit_checks_what_was_set():
    t = DistalTeacher()
    assert t.set_params(hidden=3, optimizer="rmsprop") is t
    assert t.hidden == 3 and t.optimizer == "rmsprop"
    with pytest.raises(ValueError, match="optimizer"):
        t.fit(generate_experience(MODEL, 3, [0], TINY))
    with pytest.raises(ValueError, match="colour"):
        t.set_params(colour="red")
    # every __init__ parameter is a hyperparameter, and the other way round
    import inspect

    assert list(inspect.signature(DistalTeacher).parameters) == list(DistalTeacher._PARAMS)


def test_repr_and_html_repr():
    t = DistalTeacher.preset("paper")
    text = repr(t)
    assert text.startswith("DistalTeacher(") and "optimizer='sgd'" in text
    assert "hidden" not in text  # unchanged defaults are left out, as scikit-learn does
    html = t._repr_html_()  # scikit-learn's estimator diagram (ids differ from call to call)
    assert "sk-top-container" in html and "DistalTeacher(" in html and "optimizer=" in html
    assert "sk-top-container" in sklearn.utils.estimator_html_repr(t)


# ------------------------------------------------- issue 12: bounded batches
def test_a_huge_batch_is_refused_at_once_naming_batch_size():
    """On main this allocated runs x 1024 x B integers: B = 1e6 hung on 7.6 GiB."""
    exp = generate_experience(MODEL, 3, [0, 1], TINY)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="batch_size"):
        DistalTeacher(batch_size=10**6).fit(exp)
    assert time.perf_counter() - t0 < 5.0
    with pytest.raises(ValueError, match="batch_size"):
        DistalTeacher(batch_size=150).fit(exp)  # more than the frames of a run
    with pytest.raises(ValueError, match="replay|batch_size"):
        DistalTeacher(batch_size=10**6, scaling="limits").fit(World(MODEL, 3, [0]))


def test_the_index_memory_is_bounded_too():
    exp = generate_experience(MODEL, 3, list(range(40)), ExperienceConfig(n_episodes=64,
                                                                          n_steps=500))
    with pytest.raises(ValueError, match="batch_size.*GiB"):
        DistalTeacher(batch_size=4000).fit(exp)  # 40 x 1024 x 4000 x 8 bytes = 1.2 GiB
    with pytest.raises(ValueError, match="replay.*GiB"):
        DistalTeacher(batch_size=2, replay=10**7,
                      forward_stop=StopRule(max_steps=10**7)).fit(World(MODEL, 3, [0, 1]))
    assert np.isfinite(1.0)
