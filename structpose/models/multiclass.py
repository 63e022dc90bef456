"""Multi-class classification as a structured model (Crammer & Singer)."""


import numpy as np
from sklearn.base import clone

from ..utils.validation import check_positive
from .base import StructuredModel

__all__ = ["MultiClass"]


class MultiClass(StructuredModel):
    """Crammer-Singer multi-class SVM written as a structured model.

    ``x`` is a feature vector of length ``n_features``; ``y`` an int class in
    ``[0, n_classes)``. ``psi(x, y)`` places ``x`` in the ``y``-th block of a
    ``n_classes * n_features`` vector, so ``w.reshape(n_classes, n_features)``
    is the matrix of per-class weights (the layout of
    ``LinearSVC(multi_class="crammer_singer").coef_``). The loss is 0/1.

    Parameters
    ----------
    n_classes : int
        Number of classes (>= 2).
    n_features : int, default=None
        Input dimension; None binds it from the data in :meth:`initialize`.

    Notes
    -----
    Datasets: ``X`` ndarray of shape (n_samples, n_features), ``Y`` int
    ndarray of shape (n_samples,).
    """

    def __init__(self, n_classes, n_features=None):
        self.n_classes = n_classes
        self.n_features = n_features

    @property
    def size_joint_feature(self):
        if self.n_features is None:
            raise ValueError("n_features is unknown: call initialize(X, Y) or set n_features")
        return self.n_classes * self.n_features

    def _check_params(self):
        check_positive(self.n_classes, "n_classes", integer=True)
        if self.n_classes < 2:
            raise ValueError(f"n_classes must be >= 2, got {self.n_classes!r}")

    def initialize(self, X, Y):
        """Copy of the model with ``n_features`` taken from ``X`` (validated)."""
        self._check_params()
        X = np.asarray(X)
        model = clone(self)
        if X.ndim == 2 and self.n_features is None:
            model.n_features = X.shape[1]
        model.check_X_Y(X, Y)
        return model

    def check_X(self, X):
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or (self.n_features is not None and X.shape[1] != self.n_features):
            n = self.n_features if self.n_features is not None else "n_features"
            raise ValueError(f"X must have shape (n_samples, {n}), got {X.shape}")
        if not np.isfinite(X).all():
            raise ValueError("X contains NaN or infinite values")
        return X

    def check_X_Y(self, X, Y):
        X = self.check_X(X)
        Y = self._check_Y(Y, len(X), "Y")
        return X, Y

    def _check_Y(self, Y, n, name):
        Y = np.asarray(Y)
        if Y.shape != (n,):
            raise ValueError(f"{name} must have shape (n_samples,) = ({n},), got {Y.shape}")
        if n and not np.issubdtype(Y.dtype, np.integer):
            raise ValueError(f"{name} must hold integer class labels, got dtype {Y.dtype}")
        if n and (Y.min() < 0 or Y.max() >= self.n_classes):
            raise ValueError(f"{name} must lie in [0, {self.n_classes}), got range "
                             f"[{Y.min()}, {Y.max()}]")
        return Y.astype(np.intp)

    def _scores(self, X, w):
        w = self._check_w(w)
        return X @ w.reshape(self.n_classes, self.n_features).T

    def batch_joint_feature(self, X, Y):
        """``psi`` of each sample, ndarray of shape (n_samples, n_classes * n_features)."""
        X = np.asarray(X, dtype=float)
        Y = np.asarray(Y)
        out = np.zeros((len(X), self.n_classes, X.shape[1]))
        out[np.arange(len(X)), Y] = X
        return out.reshape(len(X), -1)

    def batch_inference(self, X, w):
        """Highest-scoring class of each sample, int ndarray of shape (n_samples,)."""
        return np.argmax(self._scores(np.asarray(X, dtype=float), w), axis=1)

    def batch_loss_augmented_inference(self, X, Y, w):
        """``argmax_c [c != y] + w_c . x`` per sample, shape (n_samples,)."""
        scores = self._scores(np.asarray(X, dtype=float), w) + 1.0
        scores[np.arange(len(scores)), np.asarray(Y)] -= 1.0
        return np.argmax(scores, axis=1)

    def batch_loss(self, X, Y, Y_hat):
        """0/1 loss per sample, shape (n_samples,)."""
        return (np.asarray(Y) != np.asarray(Y_hat)).astype(float)
