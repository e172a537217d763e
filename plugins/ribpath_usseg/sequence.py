"""Frame classes along a tracked sweep: a hidden Markov chain over the probe's path.

The classifier judges each frame alone, but along a sweep the class changes only where the
probe moves onto another structure: a frame called background between cartilage frames half a
millimetre away is most likely cartilage. The classifier was trained with class-balanced
cross-entropy, so its softmax before the prior correction is a scaled likelihood
p(frame | class) (the hybrid HMM of speech recognition, Bourlard & Morgan 1994). The chain keeps
its class over a step of d mm of probe travel with probability exp(-d / memory_mm) and
otherwise draws it afresh from the class prior; forward-backward gives each frame's posterior.
Neighbouring frames see nearly the same tissue, so their errors are not independent: the
memory is set far shorter than the sweep's true class runs (tens of mm), or a run of wrong
frames would outvote a true boundary. A step over ``GAP`` times the sweep's median step (at
least 1 mm: the probe lifted between the robot's lines, a gap in the recording) starts a new
chain.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np

GAP = 10.0  # a step this many times the median one starts a new chain


def chains(origins: np.ndarray) -> list[slice]:
    """Runs of consecutive frames whose image origins (N, 3) lie at most ``GAP`` median steps
    (and at least 1 mm) apart."""
    if len(origins) < 2:
        return [slice(0, len(origins))] if len(origins) else []
    steps = np.linalg.norm(np.diff(origins, axis=0), axis=1)
    finite = steps[np.isfinite(steps)]
    max_step_mm = max(GAP * float(np.median(finite)), 1.0) if len(finite) else 1.0
    cuts = np.flatnonzero(~(steps <= max_step_mm)) + 1  # NaN poses cut too
    edges = [0, *cuts.tolist(), len(origins)]
    return [slice(a, b) for a, b in pairwise(edges)]


def posteriors(
    likelihood: np.ndarray, prior: np.ndarray, steps_mm: np.ndarray, memory_mm: float
) -> np.ndarray:
    """Forward-backward posteriors (N, C) of one chain.

    ``likelihood`` (N, C) is proportional to p(frame | class), ``prior`` (C,) the class mix,
    ``steps_mm`` (N - 1,) the probe's travel between consecutive frames."""
    n, c = likelihood.shape
    prior = prior / prior.sum()
    stay = np.exp(-np.asarray(steps_mm, float) / memory_mm)
    lik = likelihood / likelihood.sum(1, keepdims=True)
    alpha = np.empty((n, c))
    a = prior * lik[0]
    alpha[0] = a / a.sum()
    for t in range(1, n):  # alpha_t = (alpha_{t-1} T_t) * L_t, T = s I + (1 - s) 1 prior^T
        a = (stay[t - 1] * alpha[t - 1] + (1 - stay[t - 1]) * prior) * lik[t]
        alpha[t] = a / a.sum()
    beta = np.ones(c)
    post = np.empty((n, c))
    post[-1] = alpha[-1]
    for t in range(n - 2, -1, -1):  # beta_t = T_{t+1} (L_{t+1} * beta_{t+1})
        lb = lik[t + 1] * beta
        beta = stay[t] * lb + (1 - stay[t]) * (prior @ lb)
        beta = beta / beta.sum()
        p = alpha[t] * beta
        post[t] = p / p.sum()
    return post


def smooth_sweep(
    probabilities: np.ndarray,
    prior: np.ndarray,
    origins: np.ndarray,
    memory_mm: float,
) -> np.ndarray:
    """Posteriors (N, C) of every frame of a sweep from the classifier's prior-corrected
    ``probabilities`` (N, C), the class ``prior`` they include and each frame's image
    ``origins`` (N, 3) in mm. Forward-backward is written out: for one five-state chain per
    run of frames it is a few lines, and no dependency the project has provides it."""
    prior = prior / prior.sum()
    likelihood = probabilities / prior  # undo the prior correction: a scaled likelihood
    out = np.empty_like(probabilities, dtype=float)
    for s in chains(origins):
        steps = np.linalg.norm(np.diff(origins[s], axis=0), axis=1)
        out[s] = posteriors(likelihood[s], prior, steps, memory_mm)
    return out
