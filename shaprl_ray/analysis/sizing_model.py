"""How a study's answer depends on its size: the models that :mod:`~shaprl_ray.analysis.sizing` fits.

**The importance model** (:class:`ImportanceModel`). A study with ``n`` configurations per algorithm
x context cell and ``s`` seeds per configuration estimates a scope's hyperparameter importances
(mean |SHAP| of each of its k hyperparameters) as a k-vector ``I(n, s)``; the model is::

    I(n, s) ~ Normal(m(n, s), Sigma(n, s)),        Sigma(n, s) = (C + E / s) / n,
    m(n, s) = sqrt(mu^2 + (phi * (sd(n, s) / sd(N, S))^p)^2)        (per hyperparameter)

with ``sd`` the square root of the diagonal of ``Sigma``, N and S the configurations per cell and
seeds per configuration of the dataset it is fitted on, and

- ``C``, the **configuration component**, and ``E``, the **seed component** (k x k, positive
  semi-definite): the covariance that one configuration adds to the importances through its
  hyperparameters, and through its seeds' noise. A study averages n configurations of s seeds
  each, so its covariance is ``C / n + E / (n s)``.
- ``phi``, the **floor**: what the surrogate gives a hyperparameter without any effect, at the
  dataset's size: its mean importance after permuting it across configurations and refitting
  (the analysis's null refits, :func:`~shaprl_ray.analysis.refits.null_task`). It adds to the
  true importance in quadrature (an independent noise part of every SHAP value), and falls with
  the noise SD of a study as its power ``p`` (one per scope).
- ``mu``: the importances an unlimited study would find, ``sqrt(I^2 - phi^2)`` at the dataset's
  size, then shrunk (:func:`shrink`: empirical Bayes under an exchangeable normal prior across the
  scope's hyperparameters, its variance by moments), so that differences the dataset cannot tell
  from its own noise are not taken for a ranking: a pure-noise dataset's truth is a tie, which no
  study ranks. Its ranking is the truth against which a study of any size is scored.

**Estimation from subsamples.** A subsample A of (n, s) of the dataset shares configurations and
seeds with it, so, to first order::

    Cov[I(A) | dataset] = C (1/n - 1/N) + E (1/(n s) - 1/(N S))
    E[I(A) | dataset] - I(dataset) = m(n, s) - m(N, S)

The first is a linear regression, entry by entry, of the subsamples' covariance matrices at each
size on the two coefficients (weighted by their degrees of freedom over their size squared; C
and E then projected onto the positive semi-definite matrices); the second fits ``p`` (a grid over
[0, 2]) to the subsamples' mean offsets, weighted by their precision.

**Assumptions.** The importances are linear in configuration means (a first-order
approximation, as the analysis's jackknife is) and Gaussian; ``C``, ``E`` and ``p`` do not depend on
the size (the surrogate neither gains nor loses flexibility with more rows); the configurations
are drawn from the same space and the contexts are fixed; seeds and configurations are
exchangeable. Past the dataset's own size the model is extrapolated: it assumes the covariance
keeps falling as ``1/n`` and the floor as ``sd^p``.

**Intervals** (:func:`bootstrap`): the subsamples at each size are resampled with replacement
and the model refitted, and the dataset's own importances and floors are redrawn from their
sampling distributions (the dataset is one draw too): 95% percentile intervals over those draws.
They carry the parameters' uncertainty, the truth's included; the Monte Carlo error of each draw
is small beside it (common random numbers across sizes).

**The informative model** (:class:`Probit`): the probability that a study of (n, s) is
informative, ``Phi(b0 + b1 log n + b2 log s)``, fitted to the subsamples' verdicts by its
posterior mode under weakly informative normal priors (sd 2 on the intercept, 1.5 per SD of each
predictor: finite where every verdict is the same), intervals from the Laplace approximation.
It assumes the probability is probit-linear in the logarithm of the size and does not fall with
it (a slope the data would put below 0 is held at 0, and so are its draws).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import special, stats

Size = tuple[int, int]
"""(configurations per cell, seeds per configuration)."""
#: The floor's powers :func:`fit` chooses from.
POWERS = np.linspace(0.0, 2.0, 41)


def _psd(matrix: np.ndarray) -> np.ndarray:
    """The nearest positive semi-definite matrix (negative eigenvalues set to 0)."""
    sym = (matrix + matrix.T) / 2
    values, vectors = np.linalg.eigh(sym)
    return (vectors * np.clip(values, 0.0, None)) @ vectors.T


@dataclass(frozen=True)
class ImportanceModel:
    """A scope's fitted importance model (the module docstring)."""

    mu: np.ndarray
    """(k,) the importances an unlimited study finds."""
    floor: np.ndarray
    """(k,) ``phi``: a hyperparameter's importance without effect, at the dataset's size."""
    power: float
    """``p``: the floor falls as the noise SD to this power."""
    C: np.ndarray
    """(k, k) configuration component."""
    E: np.ndarray
    """(k, k) seed component."""
    reference: np.ndarray
    """(k,) the dataset's own importances."""
    configs: int
    """N: configurations per cell of the dataset the model was fitted on."""
    seeds: int
    """S: seeds per configuration of that dataset."""

    def sigma(self, n: float, s: float) -> np.ndarray:
        """Covariance of the importances of a study of (n, s)."""
        return (self.C + self.E / s) / n

    def sd(self, n: int, s: int) -> np.ndarray:
        return self.sds([(n, s)])[0]

    def sds(self, sizes: Sequence[Size]) -> np.ndarray:
        """(sizes, k) noise SD of each importance in a study of each size."""
        n, s = np.asarray(sizes, float).T
        c, e = np.clip(np.diag(self.C), 0.0, None), np.clip(np.diag(self.E), 0.0, None)
        return np.sqrt((c[None] + e[None] / s[:, None]) / n[:, None])

    def mean(self, n: int, s: int) -> np.ndarray:
        """Expected importances of a study of (n, s): the truth and the floor, in quadrature."""
        return self.means([(n, s)])[0]

    def means(self, sizes: Sequence[Size]) -> np.ndarray:
        """(sizes, k) :meth:`mean` of each size."""
        at = self.sd(self.configs, self.seeds)
        ratio = np.divide(self.sds(sizes), at, out=np.ones((len(sizes), len(at))), where=at > 0)
        return np.sqrt(self.mu**2 + (self.floor * ratio**self.power) ** 2)


def _coefficients(size: Size, configs: int, seeds: int) -> tuple[float, float]:
    n, s = size
    return 1 / n - 1 / configs, 1 / (n * s) - 1 / (configs * seeds)


def shrink(estimates: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Empirical-Bayes posterior means of importances measured as ``estimates`` with noise variances
    ``noise``, under an exchangeable normal prior across the hyperparameters whose variance is
    estimated by moments: differences the data cannot tell from its own noise shrink to none."""
    if len(estimates) < 2:
        return estimates
    centre = estimates.mean()
    prior = max(float(estimates.var(ddof=1) - noise.mean()), 0.0)
    weight = np.divide(prior, prior + noise, out=np.zeros_like(noise), where=prior + noise > 0)
    return centre + weight * (estimates - centre)


def truth(reference: np.ndarray, floor: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """``mu``: the importances beyond the floor (in quadrature), shrunk by the dataset's ``noise`` variances."""
    return shrink(np.sqrt(np.clip(reference**2 - floor**2, 0.0, None)), noise)


def fit(
    reference: np.ndarray, floor: np.ndarray, samples: dict[Size, np.ndarray], configs: int, seeds: int
) -> ImportanceModel:
    """Fit the importance model to subsamples of a dataset of ``configs`` x ``seeds`` per cell.

    :param reference: (k,) the dataset's importances.
    :param floor: (k,) their permutation nulls' means at the dataset's size.
    :param samples: per size (n, s), the (replicates, k) importances of its subsamples; sizes
        with fewer than two replicates, or equal to the dataset's, carry no spread and are unused.
    """
    k = len(reference)
    used = [g for g, x in samples.items() if len(x) > 1 and any(_coefficients(g, configs, seeds))]
    if len(used) < 2:
        raise ValueError("the importance model needs subsamples at two sizes or more")
    A = np.array([_coefficients(g, configs, seeds) for g in used])
    covs = np.stack([np.cov(samples[g], rowvar=False, ddof=1).reshape(k, k) for g in used])
    df = np.array([len(samples[g]) - 1 for g in used], float)
    weights = df / np.maximum(np.einsum("gii->g", covs), 1e-12) ** 2  # first pass: the observed size
    for _ in range(2):  # then the fitted one, which a noisy sample cannot make tiny
        W = A * weights[:, None]
        beta = np.linalg.lstsq(A.T @ W, W.T @ covs.reshape(len(used), -1), rcond=None)[0]
        C, E = _psd(beta[0].reshape(k, k)), _psd(beta[1].reshape(k, k))
        weights = df / np.maximum(A @ [np.trace(C), np.trace(E)], 1e-12) ** 2
    reference = np.asarray(reference, float)
    noise = np.clip(np.diag((C + E / seeds) / configs), 0.0, None)
    model = ImportanceModel(truth(reference, floor, noise), floor, 1.0, C, E, reference, configs, seeds)
    offsets = np.stack([samples[g].mean(axis=0) - reference for g in used])
    precision = np.stack(
        [
            len(samples[g]) / np.maximum(a * np.diag(C) + b * np.diag(E), 1e-12)
            for g, (a, b) in zip(used, A, strict=True)
        ]
    )

    # every power at once: (powers, sizes, k) predicted offsets against the observed ones
    at = model.sd(configs, seeds)
    ratio = np.divide(model.sds(used), at, out=np.ones((len(used), k)), where=at > 0)
    floors = model.floor * ratio[None] ** POWERS[:, None, None]
    predicted = np.sqrt(model.mu**2 + floors**2) - np.sqrt(model.mu**2 + model.floor**2)
    misfit = (precision * (offsets - predicted) ** 2).sum(axis=(1, 2))
    return replace(model, power=float(POWERS[np.argmin(misfit)]))


@dataclass(frozen=True)
class Draw:
    """One bootstrap draw of the importance model (:func:`bootstrap`)."""

    model: ImportanceModel
    """Refitted on resampled subsamples, its truth from the redrawn dataset importances and floors."""
    fixed: ImportanceModel
    """The same fit about the observed dataset (for agreement with the dataset itself)."""


def bootstrap(
    reference: np.ndarray,
    floor: np.ndarray,
    floor_se: np.ndarray,
    samples: dict[Size, np.ndarray],
    configs: int,
    seeds: int,
    draws: int,
    seed: int,
) -> list[Draw]:
    """``draws`` refits on subsamples resampled within each size, and a redrawn dataset (module docstring).

    :param floor_se: (k,) standard errors of ``floor`` (its null refits' SD over the root of their number).
    """
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        resampled = {g: x[rng.integers(0, len(x), len(x))] for g, x in samples.items()}
        fixed = fit(reference, floor, resampled, configs, seeds)
        noise = fixed.sigma(configs, seeds)
        redrawn = rng.multivariate_normal(reference, noise, method="eigh")
        floors = np.clip(floor + floor_se * rng.standard_normal(len(floor)), 0.0, None)
        mu = truth(redrawn, floors, np.diag(noise))
        out.append(Draw(model=replace(fixed, mu=mu, floor=floors, reference=redrawn), fixed=fixed))
    return out


def _pairs(k: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(k, 1)


def kendall(estimates: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Kendall's tau of each row of ``estimates`` (..., k) against the ranking ``truth`` (k,).

    Over all k(k-1)/2 pairs (tau-a: a pair tied on either side counts 0; continuous importances
    tie only where a truth is shrunk to a tie). One hyperparameter: 1.
    """
    i, j = _pairs(estimates.shape[-1])
    if not len(i):
        return np.ones(estimates.shape[:-1])
    signs = np.sign(truth[i] - truth[j]).astype(np.float32)
    return np.sign(estimates[..., i] - estimates[..., j]).astype(np.float32) @ signs / len(i)


def top_match(estimates: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Whether each row of ``estimates`` has the same largest entry as ``truth``."""
    return np.argmax(estimates, axis=-1) == np.argmax(truth, axis=-1)


def _factor(matrix: np.ndarray) -> np.ndarray:
    values, vectors = np.linalg.eigh((matrix + matrix.T) / 2)
    return vectors * np.sqrt(np.clip(values, 0.0, None))


def normals(rng: np.random.Generator, studies: int, k: int) -> np.ndarray:
    """(studies, 2, k) standard normal draws: a study's configuration part and its seed part."""
    return rng.standard_normal((studies, 2, k))


def _parts(model: ImportanceModel, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Draws of the configuration part (covariance ``C``) and the seed part (``E``) from ``z``
    (:func:`normals`): scaled by each size's coefficients, the same ``z`` gives the same studies at
    every size, so curves over sizes are smooth (common random numbers)."""
    return z[:, 0] @ _factor(model.C).T, z[:, 1] @ _factor(model.E).T


def study_agreement(model: ImportanceModel, sizes: Sequence[Size], z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Expected tau and top-1 agreement of studies of each size with the truth ``model.mu``.

    :param z: :func:`normals` (the same for every size and model).
    :return: (tau, top1), one entry per size.
    """
    configuration, seed = _parts(model, z)
    n, s = np.asarray(sizes, float).T
    studies = (
        model.means(sizes)[:, None]
        + configuration[None] / np.sqrt(n)[:, None, None]
        + seed[None] / np.sqrt(n * s)[:, None, None]
    )
    return kendall(studies, model.mu).mean(axis=1), top_match(studies, model.mu).mean(axis=1)


def subsample_agreement(
    model: ImportanceModel, reference: np.ndarray, sizes: Sequence[Size], z: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Expected tau and top-1 agreement of subsamples of each size of a dataset of the model's
    (configs, seeds) whose importances are ``reference``, with that dataset's ranking."""
    configuration, seed = _parts(model, z)
    a, b = np.array([_coefficients(g, model.configs, model.seeds) for g in sizes]).T
    offsets = model.means(sizes) - model.mean(model.configs, model.seeds)
    studies = (
        reference
        + offsets[:, None]
        + np.sqrt(a)[:, None, None] * configuration[None]
        + np.sqrt(b)[:, None, None] * seed[None]
    )
    return kendall(studies, reference).mean(axis=1), top_match(studies, reference).mean(axis=1)


def _subsample_of(
    model: ImportanceModel, reference: np.ndarray, size: Size, dataset: Size, z: np.ndarray
) -> tuple[float, float]:
    """:func:`subsample_agreement` for a dataset of another size than the model's own."""
    a, b = _coefficients(size, *dataset)
    configuration, seed = _parts(model, z)
    studies = reference + model.mean(*size) - model.mean(*dataset) + np.sqrt(a) * configuration + np.sqrt(b) * seed
    return float(kendall(studies, reference).mean()), float(top_match(studies, reference).mean())


def predicted_subsample_agreement(
    draws: Sequence[Draw], size: Size, dataset: Size, studies: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """What subsamples of ``size`` from a dataset of ``dataset`` (N, S) will measure: per draw of the
    model, a dataset is drawn (its importances from the model at its size) and the expected
    agreement of its subsamples with it; the spread over draws is the prediction's.

    :return: (tau, top1), one entry per draw.
    """
    rng = np.random.default_rng(seed)
    N, S = dataset
    tau, top = np.empty(len(draws)), np.empty(len(draws))
    for b, draw in enumerate(draws):
        m = draw.model
        reference = rng.multivariate_normal(m.mean(N, S), m.sigma(N, S), method="eigh")
        tau[b], top[b] = _subsample_of(m, reference, size, dataset, normals(rng, studies, len(m.mu)))
    return tau, top


@dataclass
class Probit:
    """``P(informative) = Phi(b0 + b1 log n + b2 log s)`` (module docstring); fitted by :func:`fit_probit`."""

    coef: np.ndarray
    """Posterior mode on the standardised predictors: intercept, log n, log s."""
    cov: np.ndarray
    """Its Laplace covariance."""
    centre: np.ndarray
    scale: np.ndarray
    """The predictors' mean and SD (1 where a predictor does not vary: its term is then left out)."""
    outcomes: int = 0
    positives: int = 0
    varies: np.ndarray = field(default_factory=lambda: np.ones(2, bool))

    def _design(self, sizes: Sequence[Size]) -> np.ndarray:
        x = (np.log(np.asarray(sizes, float)) - self.centre) / self.scale
        return np.column_stack([np.ones(len(sizes)), x * self.varies])

    def draws(self, sizes: Sequence[Size], draws: int = 2000, seed: int = 0) -> np.ndarray:
        """(draws, sizes) the probability at each size under draws of the coefficients (Laplace)."""
        beta = np.random.default_rng(seed).multivariate_normal(self.coef, self.cov, size=draws, method="eigh")
        beta[:, 1:] = np.clip(beta[:, 1:], 0.0, None)  # as the fit: no slope below 0
        return special.ndtr(beta @ self._design(sizes).T)

    def predict(self, sizes: Sequence[Size], draws: int = 2000, seed: int = 0) -> np.ndarray:
        """(sizes, 3): the probability's mode estimate and its 95% interval at each size."""
        p = self.draws(sizes, draws, seed)
        mode = special.ndtr(self._design(sizes) @ self.coef)
        return np.column_stack([mode, *np.percentile(p, [2.5, 97.5], axis=0)])


def fit_probit(sizes: Sequence[Size], outcomes: Sequence[bool]) -> Probit:
    """The informative model's posterior mode and Laplace covariance (Newton's method), its slopes
    held at 0 or above: a larger study is no less likely to be informative."""
    x = np.log(np.asarray(sizes, float))
    y = np.asarray(outcomes, float)
    centre, sd = x.mean(axis=0), x.std(axis=0)
    varies = sd > 0
    model = Probit(np.zeros(3), np.eye(3), centre, np.where(varies, sd, 1.0), len(y), int(y.sum()), varies)
    X = model._design([tuple(row) for row in np.asarray(sizes)])
    prior = np.array([1 / 2.0**2, 1 / 1.5**2, 1 / 1.5**2])
    free = np.ones(3, bool)
    while True:
        beta, hessian = _mode(X[:, free], y, prior[free])
        if np.all(beta[1:] >= 0) or not free[1:].any():
            break
        free[1 + np.flatnonzero(free[1:])[np.argmin(beta[1:])]] = False  # the most negative slope held at 0
    model.coef = np.zeros(3)
    model.coef[free] = beta
    model.cov = np.zeros((3, 3))
    model.cov[np.ix_(free, free)] = np.linalg.inv(hessian)
    return model


def _mode(X: np.ndarray, y: np.ndarray, prior: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posterior mode of a probit with independent normal priors of precision ``prior``, and the
    negative Hessian there."""
    beta = np.zeros(X.shape[1])
    for _ in range(50):
        eta = X @ beta
        # d log L / d eta: phi/Phi where y = 1, -phi/(1 - Phi) where y = 0 (in logs: stable in the tails)
        log_pdf = stats.norm.logpdf(eta)
        lam = np.where(y == 1, np.exp(log_pdf - special.log_ndtr(eta)), -np.exp(log_pdf - special.log_ndtr(-eta)))
        gradient = X.T @ lam - prior * beta
        hessian = X.T @ (X * (lam * (lam + eta))[:, None]) + np.diag(prior)
        step = np.linalg.solve(hessian, gradient)
        beta = beta + step
        if np.abs(step).max() < 1e-8:
            break
    return beta, hessian
