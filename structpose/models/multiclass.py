"""Multi-class classification as a structured model (Crammer & Singer)."""


import numpy as np
from sklearn.base import clone
from sklearn.utils.validation import check_array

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
    Datasets: ``X`` array-like of shape (n_samples, n_features), validated by
    scikit-learn's ``check_array`` (so its messages are scikit-learn's: NaN,
    complex, 1-D and empty inputs; sparse matrices are refused with a
    TypeError); ``Y`` of shape (n_samples,) with labels in ``[0, n_classes)``,
    not all of which need to occur. Integer-valued float, bool or object
    labels are converted to int, as scikit-learn's classifiers do.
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

    @property
    def n_input_features(self):
        """Columns of ``X`` (``n_features``; None until bound)."""
        return self.n_features

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.two_d_array = True
        tags.input_tags.sparse = False
        tags.target_tags.single_output = True
        tags.target_tags.multi_output = False
        return tags

    def initialize(self, X, Y):
        """Copy of the model with ``n_features`` taken from ``X`` (validated)."""
        self._check_params()
        model = clone(self)
        X = model.check_X(X)
        if model.n_features is None:
            model.n_features = X.shape[1]
        model.check_X_Y(X, Y)
        return model

    def check_X(self, X):
        """``X`` as a finite float ndarray of shape (n_samples, n_features).

        Raises
        ------
        TypeError
            Sparse input (convert it with ``.toarray()``) or non-numeric entries.
        ValueError
            Not 2-D, no samples or no features, NaN/inf, complex, or a number of
            columns other than ``n_features``.
        """
        X = check_array(X, accept_sparse=False, dtype=np.float64, ensure_2d=True,
                        ensure_all_finite=True, input_name="X")
        if self.n_features is not None and X.shape[1] != self.n_features:
            # scikit-learn's wording, which its estimator checks look for
            raise ValueError(f"X has {X.shape[1]} features, but {type(self).__name__} is "
                             f"expecting {self.n_features} features as input")
        return X

    def check_X_Y(self, X, Y):
        X = self.check_X(X)
        Y = self._check_Y(Y, len(X), "Y")
        return X, Y

    def _check_Y(self, Y, n, name):
        if Y is None:
            raise ValueError(f"{name} is missing: {type(self).__name__} requires y to be "
                             "passed, but the target y is None")
        Y = np.asarray(Y)
        if Y.shape != (n,):
            raise ValueError(f"{name} must have shape (n_samples,) = ({n},), got {Y.shape}")
        if n and Y.dtype.kind not in "iu":
            Y = self._integer_labels(Y, name)
        if n and (Y.min() < 0 or Y.max() >= self.n_classes):
            raise ValueError(f"{name} must lie in [0, {self.n_classes}), got range "
                             f"[{Y.min()}, {Y.max()}]")
        return Y.astype(np.intp)

    @staticmethod
    def _integer_labels(Y, name):
        """Bool, integer-valued float or object labels as ints; anything else raises."""
        problem = f"dtype {Y.dtype}"
        if Y.dtype.kind in "bfO":
            try:
                values = Y.astype(np.float64)
            except (TypeError, ValueError):
                values = None
            if values is not None:
                if np.isfinite(values).all() and (values == np.round(values)).all():
                    return values.astype(np.intp)
                problem = "non-integer or non-finite values"
        raise ValueError(f"{name} must hold integer class labels, got {problem}")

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
