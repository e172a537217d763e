"""Frame classes along a tracked sweep: chains break where the probe jumps, a lone doubtful
frame takes its neighbours' class, a real change of structure is kept."""

from __future__ import annotations

import numpy as np

from ribpath_usseg.sequence import chains, posteriors, smooth_sweep

PRIOR = np.array([0.1, 0.4, 0.25, 0.1, 0.15])


def _line(n: int, start: float = 0.0, step: float = 0.5) -> np.ndarray:
    return np.column_stack([start + step * np.arange(n), np.zeros(n), np.zeros(n)])


def _confident(classes: list[int], p: float = 0.9) -> np.ndarray:
    out = np.full((len(classes), len(PRIOR)), (1 - p) / (len(PRIOR) - 1))
    out[np.arange(len(classes)), classes] = p
    return out


def test_chains_break_where_the_probe_jumps_between_lines() -> None:
    origins = np.concatenate([_line(40), _line(30, start=200.0), _line(5, start=400.0)])
    origins[60] = np.nan  # a frame without a pose stands alone
    runs = chains(origins)
    assert [(s.start, s.stop) for s in runs] == [(0, 40), (40, 60), (60, 61), (61, 70), (70, 75)]
    assert chains(np.zeros((0, 3))) == []


def test_a_lone_doubtful_frame_takes_its_neighbours_class() -> None:
    classes = [1] * 20 + [0] + [1] * 20  # one frame called background inside cartilage
    lik = _confident(classes, 0.9)
    lik[20] = [0.5, 0.3, 0.1, 0.05, 0.05]  # and only weakly so
    post = posteriors(lik, PRIOR, np.full(40, 0.5), memory_mm=2.0)
    assert (post.argmax(1) == 1).all()
    np.testing.assert_allclose(post.sum(1), 1.0)


def test_a_real_change_of_structure_is_kept() -> None:
    classes = [1] * 30 + [2] * 30  # cartilage, then rib, each seen clearly
    post = posteriors(_confident(classes), PRIOR, np.full(59, 0.5), memory_mm=2.0)
    assert post.argmax(1).tolist() == classes


def test_frames_of_another_chain_do_not_vote() -> None:
    """The same doubtful frame at the start of a new line keeps its own class."""
    probs = np.concatenate([_confident([1] * 20), [[0.8, 0.1, 0.05, 0.03, 0.02]]]) * PRIOR
    probs /= probs.sum(1, keepdims=True)
    near = smooth_sweep(probs, PRIOR, _line(21), memory_mm=2.0)
    far = smooth_sweep(probs, PRIOR, np.concatenate([_line(20), _line(1, 300.0)]), 2.0)
    assert near[20].argmax() == 1 and far[20].argmax() == 0
    np.testing.assert_allclose(far[20], probs[20], atol=1e-6)  # alone: its own posterior
