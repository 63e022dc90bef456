"""StructPose end to end on tiny data: API contract, cascade rounds, persistence."""

import subprocess
import sys
import warnings

import joblib
import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning, NotFittedError
from sklearn.model_selection import GridSearchCV

from structpose.appearance import PartAppearance
from structpose.datasets import make_depth_poses
from structpose.estimators import StructPose
from structpose.metrics import average_pdj_score, pdj_scorer
from structpose.proposals import PartProposer


def tiny_model(**params):
    return StructPose(PartProposer(n_epochs=1, random_state=0),
                      PartAppearance(n_templates=2, n_epochs=1, n_pairs=400, random_state=0),
                      max_iter=3, max_cccp_iter=1, random_state=0, **params)


@pytest.fixture(scope="module")
def data():
    X, y = make_depth_poses(24, random_state=0)
    return X, y


@pytest.fixture(scope="module")
def fitted(data):
    X, y = data
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return tiny_model().fit(X, y)


def test_fit_predict_score(data, fitted):
    X, y = data
    joints = fitted.predict(X[:5])
    assert joints.shape == (5, 19, 3)
    assert np.isfinite(joints).all() and (joints[..., 2] > 0).all()
    assert fitted.score(X, y) == pytest.approx(average_pdj_score(y, fitted.predict(X)))
    assert len(fitted.structures_) == 1 and fitted.image_shape_ == X.shape[1:]


def test_cascade_rounds_recentre_the_windows(data):
    X, y = data
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = tiny_model(n_rounds=2).fit(X, y)
    assert len(model.structures_) == 2
    first = model.structures_[0].predict(
        model.appearance_.transform(model.proposer_.transform(X[:4])))
    recentred = model.proposer_.transform(X[:4], centres=first)
    # every window is centred on the first round's estimate (up to border clipping)
    centre = recentred.positions[:, :, recentred.n_candidates // 2, :2]
    inside = (first[..., 0] > 20) & (first[..., 0] < X.shape[2] - 20) & \
             (first[..., 1] > 20) & (first[..., 1] < X.shape[1] - 20)
    np.testing.assert_array_equal(centre[inside], np.rint(first[..., :2])[inside])
    expected = model.structures_[1].predict(model.appearance_.transform(recentred))
    np.testing.assert_array_equal(model.predict(X[:4]), expected)


def test_nested_params_and_clone(fitted):
    params = fitted.get_params(deep=True)
    assert params["proposer__n_epochs"] == 1 and params["appearance__n_templates"] == 2
    other = clone(fitted).set_params(proposer__n_epochs=3, C=0.5)
    assert other.proposer.n_epochs == 3 and other.C == 0.5
    assert fitted.proposer.n_epochs == 1
    assert not hasattr(clone(fitted), "structures_")


def test_structured_stage_parameters_reach_the_structured_stage(fitted):
    stage = fitted.structures_[0].get_params()
    assert (stage["max_iter"], stage["max_cccp_iter"]) == (3, 1)
    assert (fitted.structures_[0].unary_coef_[:, 0] >= fitted.min_heat_weight).all()
    flat = {"C": 0.5, "loss_dims": 3, "min_deformation": 0.02, "min_heat_weight": 0.2,
            "refine": False, "pairwise": False, "inference": "matrix"}
    stage = clone(fitted).set_params(**flat)._structure().get_params()
    assert {name: stage[name] for name in flat} == flat


@pytest.mark.slow  # covered by test_nested_params_and_clone + the PictorialStructureSVM grid search
def test_grid_search_over_C():
    X, y = make_depth_poses(48, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        search = GridSearchCV(tiny_model(), {"C": [0.01, 1.0]}, scoring=pdj_scorer, cv=2).fit(X, y)
    assert search.best_params_["C"] in (0.01, 1.0)
    assert np.isfinite(search.cv_results_["mean_test_score"]).all()


def test_saved_model_predicts_identically_in_another_process(data, fitted, tmp_path):
    X, _ = data
    path = tmp_path / "model.joblib"
    joblib.dump(fitted, path)
    np.save(tmp_path / "X.npy", X[:3])
    code = ("import joblib, numpy as np, sys; m = joblib.load(sys.argv[1]); "
            "np.save(sys.argv[3], m.predict(np.load(sys.argv[2])))")
    subprocess.run([sys.executable, "-c", code, str(path), str(tmp_path / "X.npy"),
                    str(tmp_path / "out.npy")], check=True)
    np.testing.assert_array_equal(np.load(tmp_path / "out.npy"), fitted.predict(X[:3]))


def test_bad_input(data, fitted):
    X, y = data
    with pytest.raises(NotFittedError):
        StructPose().predict(X)
    with pytest.raises(ValueError, match="trained on"):
        fitted.predict(X[:, :100, :100])
    with pytest.raises(ValueError, match="inconsistent numbers of samples"):
        tiny_model().fit(X, y[:3])
    with pytest.raises(ValueError, match=r"y must have shape \(n_samples, 19, 3\)"):
        tiny_model().fit(X, y[:, :4])
    with pytest.raises(ValueError, match="n_rounds must be > 0"):
        tiny_model(n_rounds=0).fit(X, y)
    with pytest.raises(ValueError, match="X must have shape"):
        fitted.predict(X[0])
