"""scikit-learn's estimator checks on every learner with the multi-class model.

``MultiClass`` takes scikit-learn's inputs (a 2-D feature matrix, 1-D labels),
so its learners must pass scikit-learn's own contract: validation messages,
``n_features_in_``, cloning, idempotent fits, pickling. ``C=0.1`` and a loose
``tol`` keep the suite fast: the checks fit features around 100, where
``C * ||x||^2`` at the default ``C=1`` makes the cutting-plane QPs slow.
"""

import numpy as np
import pytest
from sklearn.utils import get_tags
from sklearn.utils.estimator_checks import parametrize_with_checks

from structpose.learners import (DualCoordinateSSVM, FrankWolfeSSVM, NSlackSSVM, OneSlackSSVM,
                                 SubgradientSSVM)
from structpose.models import MultiClass, PictorialStructure

MODEL = MultiClass(n_classes=3)
LEARNERS = [
    NSlackSSVM(MODEL, C=0.1, max_iter=50, tol=1e-2),
    OneSlackSSVM(MODEL, C=0.1, max_iter=50, tol=1e-2),
    DualCoordinateSSVM(MODEL, C=0.1, max_iter=20, tol=1e-2, random_state=0),
    FrankWolfeSSVM(MODEL, C=0.1, max_iter=20, tol=1e-2, random_state=0),
    SubgradientSSVM(MODEL, C=0.1, max_iter=20, tol=1e-2, random_state=0),
]


def _expected_failed_checks(learner):
    return {
        "check_dtype_object": "the check fits 4 classes and MultiClass(n_classes=3) fixes 3 "
                              "(object-dtype inputs are tested in "
                              "test_object_dtype_inputs_are_converted_or_refused)",
    }


@parametrize_with_checks(LEARNERS, expected_failed_checks=_expected_failed_checks)
@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_learners_pass_the_sklearn_estimator_checks(estimator, check):
    check(estimator)


@pytest.mark.parametrize("learner", LEARNERS, ids=lambda e: type(e).__name__)
@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_object_dtype_inputs_are_converted_or_refused(learner):
    rng = np.random.RandomState(0)
    X = rng.uniform(size=(30, 4))
    y = np.arange(30) % 3
    numeric = learner.fit(X, y).coef_
    fitted = learner.fit(X.astype(object), y.astype(object))
    np.testing.assert_allclose(fitted.coef_, numeric)
    assert fitted.predict(X.astype(object)).shape == (30,)
    X_bad = X.astype(object)
    X_bad[0, 0] = {"foo": "bar"}
    with pytest.raises(TypeError, match="argument must be"):
        learner.fit(X_bad, y)
    with pytest.raises(ValueError, match="integer class labels"):
        learner.fit(X, np.array(["a", "b", "c"] * 10, dtype=object))


def test_sparse_input_is_refused_with_a_type_error():
    sp = pytest.importorskip("scipy.sparse")
    X = sp.random(20, 4, density=0.5, format="csr", random_state=0)
    with pytest.raises(TypeError, match="Sparse data was passed for X, but dense data"):
        OneSlackSSVM(MODEL).fit(X, np.arange(20) % 3)


def test_tags_come_from_the_model():
    assert get_tags(OneSlackSSVM(MODEL)).input_tags.two_d_array
    assert not get_tags(OneSlackSSVM(MODEL)).input_tags.sparse
    assert get_tags(OneSlackSSVM(MODEL)).target_tags.required
    assert not get_tags(OneSlackSSVM(PictorialStructure())).input_tags.two_d_array
