"""Gaussian mixtures of joint angles (the density of the joint-angle loss).

One :class:`AngleGMM` per angle joint, fitted by EM (``sklearn.mixture.GaussianMixture``,
full covariances) on the features ``x = [sin theta, sin phi, cos phi]`` of
``priors.angles`` (``angle_features``).  The number of components is chosen by BIC in
``n_components_range`` (inclusive); every fit is seeded with ``random_state``.  Training
uses at most ``max_samples`` angles (a seeded random subset when given more), so memory and
time stay bounded.

Density border ``a`` (``border_a_``): the ``border_quantile`` (default 1 %) quantile of the
training samples' log-density ``log p(x)`` under the fitted mixture.  A pose whose angle
has ``log p(x) < a`` is less likely than 99 % of the training angles; the joint-angle loss
of ``refine`` penalises ``max(0, a - log p(x))``.

BIC is evaluated on a seeded subset of ``bic_samples`` (default 5000) of the training
sample (EM for 8 candidate sizes on 20k points costs ~10 s per joint; the BIC minimum is
the same on 5k), then the chosen size is refitted on the whole sample.

Fitted attributes: ``weights_ (K,)``, ``means_ (K, 3)``, ``covariances_ (K, 3, 3)``,
``n_components_``, ``bic_ (len(range),)`` BIC per tried K (on the subset), ``border_a_``,
``n_samples_``.
Scoring is implemented in numpy from these arrays, so a loaded mixture needs no sklearn.
Note: ``sin theta`` does not tell ``theta`` from ``180° - theta``; the occupancy matrix
(not the GMM) decides plausibility.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, NotFittedError
from .angles import angle_features

DEFAULT_RANGE = (1, 8)
DEFAULT_MAX_SAMPLES = 20_000
DEFAULT_BORDER_QUANTILE = 0.01


class AngleGMM:
    def __init__(
        self,
        n_components_range: tuple[int, int] = DEFAULT_RANGE,
        random_state: int = 0,
        max_samples: int = DEFAULT_MAX_SAMPLES,
        border_quantile: float = DEFAULT_BORDER_QUANTILE,
        reg_covar: float = 1e-4,
        max_iter: int = 200,
        n_init: int = 1,
        bic_samples: int = 5000,
    ):
        self.n_components_range = n_components_range
        self.random_state = random_state
        self.max_samples = max_samples
        self.border_quantile = border_quantile
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_init = n_init
        self.bic_samples = bic_samples

    def fit(self, angles: np.ndarray) -> "AngleGMM":
        """Fit on angles ``(N, 2)`` radians (NaN rows dropped); returns ``self``."""
        from sklearn.mixture import GaussianMixture
        from threadpoolctl import threadpool_limits  # a dependency of scikit-learn

        lo, hi = (int(x) for x in self.n_components_range)
        if not (1 <= lo <= hi):
            raise InputError(f"gmm: n_components_range must be 1 <= lo <= hi, got {self.n_components_range}")
        if not (0.0 <= float(self.border_quantile) < 1.0):
            raise InputError(f"gmm: border_quantile must be in [0, 1), got {self.border_quantile}")
        a = np.asarray(angles, dtype=float).reshape(-1, 2)
        a = a[np.isfinite(a).all(-1)]
        rng = np.random.default_rng(self.random_state)
        if len(a) > int(self.max_samples):
            a = a[np.sort(rng.choice(len(a), int(self.max_samples), replace=False))]
        X = angle_features(a)
        hi = min(hi, max(lo, len(X) // 10))
        if len(X) < max(lo * 4, 10):
            raise InputError(f"gmm: need at least {max(lo * 4, 10)} finite angles to fit, got {len(X)}")

        def gm(k, data):
            # one thread: on 3-D features the BLAS/OpenMP start-up costs far more than it saves
            # (measured 0.4 s vs 2.5 s per 8-component fit of 20k samples on 2 busy cores)
            with threadpool_limits(1):
                return GaussianMixture(
                    k,
                    covariance_type="full",
                    reg_covar=self.reg_covar,
                    max_iter=self.max_iter,
                    n_init=self.n_init,
                    random_state=self.random_state,
                ).fit(data)

        # BIC model selection on a seeded subset (bounded time), final fit on every sample
        Xb = (
            X
            if len(X) <= int(self.bic_samples)
            else X[np.sort(rng.choice(len(X), int(self.bic_samples), replace=False))]
        )
        best, bics = None, []
        for k in range(lo, hi + 1):
            g = gm(k, Xb)
            b = g.bic(Xb)
            bics.append(b)
            if best is None or b < best[0]:
                best = (b, g, k)
        g = best[1] if len(Xb) == len(X) else gm(best[2], X)
        self.weights_ = g.weights_.copy()
        self.means_ = g.means_.copy()
        self.covariances_ = g.covariances_.copy()
        self.n_components_ = int(g.n_components)
        self.bic_ = np.array(bics)
        self.n_samples_ = len(X)
        self._prepare()
        self.border_a_ = float(np.quantile(self._logpdf(X), float(self.border_quantile)))
        return self

    def _prepare(self):
        L = np.linalg.cholesky(self.covariances_)  # (K, 3, 3)
        self._prec_chol = np.linalg.inv(L)  # L^-1, so (x - mu) L^-T is whitened
        self._log_norm = (
            np.log(self.weights_) - 0.5 * 3 * np.log(2 * np.pi) - np.log(np.diagonal(L, axis1=1, axis2=2)).sum(-1)
        )

    def _check(self):
        if not hasattr(self, "weights_"):
            raise NotFittedError("AngleGMM is not fitted yet; call fit(angles) first")

    def _logpdf(self, X):
        d = X[..., None, :] - self.means_  # (..., K, 3)
        y = np.einsum("kij,...kj->...ki", self._prec_chol, d)
        lp = self._log_norm - 0.5 * np.sum(y * y, -1)  # (..., K)
        m = np.max(lp, axis=-1, keepdims=True)
        return (m + np.log(np.sum(np.exp(lp - m), axis=-1, keepdims=True)))[..., 0]

    def score_samples(self, angles: np.ndarray) -> np.ndarray:
        """Log-density ``(...)`` of angles ``(..., 2)`` radians (NaN where NaN)."""
        self._check()
        a = np.asarray(angles, dtype=float)
        X = angle_features(np.where(np.isfinite(a), a, 0.0))
        out = self._logpdf(X)
        return np.where(np.isfinite(a).all(-1), out, np.nan)

    def inside(self, angles: np.ndarray) -> np.ndarray:
        """``score_samples(angles) >= border_a_`` (NaN -> False)."""
        s = self.score_samples(angles)
        return np.where(np.isfinite(s), s, -np.inf) >= self.border_a_

    # ------------------------------------------------------------------ I/O
    def get_params(self) -> dict:
        return {
            "n_components_range": [int(x) for x in self.n_components_range],
            "random_state": self.random_state,
            "max_samples": int(self.max_samples),
            "border_quantile": float(self.border_quantile),
            "reg_covar": float(self.reg_covar),
            "max_iter": int(self.max_iter),
            "n_init": int(self.n_init),
            "bic_samples": int(self.bic_samples),
        }

    def to_arrays(self) -> dict:
        self._check()
        return {
            "weights": self.weights_,
            "means": self.means_,
            "covariances": self.covariances_,
            "n_components": np.int64(self.n_components_),
            "bic": self.bic_,
            "border_a": np.float64(self.border_a_),
            "border_quantile": np.float64(self.border_quantile),
            "n_samples": np.int64(self.n_samples_),
            "features": "sin_theta,sin_phi,cos_phi",
        }

    @classmethod
    def from_arrays(cls, d: dict, where: str = "gmm") -> "AngleGMM":
        try:
            g = cls(border_quantile=float(d["border_quantile"]))
            g.weights_ = np.asarray(d["weights"], float)
            g.means_ = np.asarray(d["means"], float)
            g.covariances_ = np.asarray(d["covariances"], float)
            g.border_a_ = float(d["border_a"])
        except KeyError as e:
            raise InputError(f"{where}: missing key {e} (expected weights, means, covariances, border_a)") from None
        K = len(g.weights_)
        if g.means_.shape != (K, 3) or g.covariances_.shape != (K, 3, 3):
            raise InputError(
                f"{where}: expected means (K, 3) and covariances (K, 3, 3) with K = {K}, "
                f"got {g.means_.shape} and {g.covariances_.shape}"
            )
        g.n_components_ = K
        g.bic_ = np.asarray(d.get("bic", []), float)
        g.n_samples_ = int(d.get("n_samples", 0))
        g._prepare()
        return g
