"""The batched oracle scales out on a process-based dask cluster with unchanged results."""

import os
import warnings

import joblib
import numpy as np
import pytest
from sklearn.datasets import make_classification

from structpose.learners import NSlackSSVM
from structpose.models import MultiClass

distributed = pytest.importorskip("distributed")

pytestmark = pytest.mark.dask


@pytest.fixture(scope="module")
def client():
    # two worker processes, one thread each: the oracle chunks must be pickled
    # to other interpreters, unlike the threads of n_jobs=2 or processes=False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)      # e.g. a busy dashboard port
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                           dashboard_address=None)
    with cluster, distributed.Client(cluster) as client:
        yield client


def test_fit_on_two_worker_processes_matches_one_job(client):
    X, y = make_classification(n_samples=60, n_features=5, n_informative=4, n_redundant=0,
                               n_classes=3, n_clusters_per_class=1, flip_y=0.1,
                               random_state=0)
    # no label cache: every round is one oracle pass, split into two chunks
    learner = NSlackSSVM(MultiClass(3), C=0.1, tol=1e-6, cache_size=0)
    local = learner.set_params(n_jobs=1).fit(X, y)
    local_coef, local_calls, local_iter = local.coef_.copy(), local.n_oracle_calls_, local.n_iter_
    assert local.converged_ and local_iter >= 3

    with distributed.get_task_stream(client) as stream, joblib.parallel_config(backend="dask"):
        remote = NSlackSSVM(MultiClass(3), C=0.1, tol=1e-6, cache_size=0, n_jobs=2).fit(X, y)

    np.testing.assert_allclose(remote.coef_, local_coef, rtol=1e-12, atol=1e-12)
    assert remote.n_iter_ == local_iter
    assert remote.n_oracle_calls_ == local_calls
    # the chunks really ran on the workers, in other processes: one oracle
    # pass per round, two chunks per pass, both workers used
    tasks = [t for t in stream.data if "_oracle_chunk" in t["key"]]
    assert len(tasks) == 2 * local_iter
    workers = {t["worker"] for t in tasks}
    assert workers == set(client.scheduler_info()["workers"])
    assert os.getpid() not in client.run(os.getpid).values()
