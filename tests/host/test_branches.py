"""Pairing P_us with the aligned template's branches (``ribpath.branches``): one side of the
patient cloud several millimetres off the alignment still goes to the right cartilages."""

from __future__ import annotations

import numpy as np
import pytest

from ribpath.branches import PairingParams, observed_branches
from ribpath.scene import label_names
from tests.reg.conftest import phantom_pair

SIDES = {1: "left", 2: "right", 3: "sternum"}


@pytest.fixture(scope="module")
def pair() -> dict:
    return phantom_pair(sides_only=False)


def _pairing(pair: dict, shift_mm: float, refine_mm: float) -> tuple[int, int, int]:
    """(cartilage points, points paired, points paired with the wrong branch) when the
    patient's right side sits ``shift_mm`` further towards its next cartilage."""
    f, m = pair["fixed"], pair["moving"]
    names = label_names(f)
    true = np.array([names[v] for v in np.asarray(f.point_data["label"])])
    aligned = pair["initial"].apply(np.asarray(m.points))
    labels = np.asarray(m.point_data["label"])
    template = {n: aligned[labels == v] for v, n in label_names(m).items() if n != "sternum"}
    step = template["R3"].mean(0) - template["R2"].mean(0)
    points = np.asarray(f.points).copy()
    right = np.array([n.startswith("R") for n in true])
    points[right] += shift_mm * step / np.linalg.norm(step)
    sides = np.array([{"L": 1, "R": 2}.get(n[0], 3) for n in true])
    got = observed_branches(template, points, sides, SIDES, PairingParams(refine_mm=refine_mm))
    wrong = sum(int((true[idx] != n).sum()) for n, idx in got.items())
    return int((true != "sternum").sum()), sum(len(i) for i in got.values()), wrong


def test_a_side_off_the_alignment_is_still_paired_with_its_own_cartilages(pair) -> None:
    total, paired, wrong = _pairing(pair, 8.0, 6.0)
    assert paired >= 0.95 * total and wrong <= 0.005 * paired, (total, paired, wrong)
    # without the per-side ICP (pairs within 0.01 mm: no motion) the same shift loses points
    _, unrefined, _ = _pairing(pair, 8.0, 0.01)
    assert unrefined < paired - 300, (unrefined, paired)


def _named(pair: dict) -> tuple:
    """The patient cloud, its label names, each point's true cartilage, and the aligned
    template by branch."""
    f, m = pair["fixed"], pair["moving"]
    names = label_names(f)
    true = np.array([names[v] for v in np.asarray(f.point_data["label"])])
    labels = np.asarray(m.point_data["label"])
    aligned = pair["initial"].apply(np.asarray(m.points))
    template = {n: aligned[labels == v] for v, n in label_names(m).items() if n != "sternum"}
    return f, names, true, template


def test_a_point_that_names_its_cartilage_goes_to_it_before_a_nearer_one(pair) -> None:
    """A side shifted a whole cartilage level: nearness pairs it with the wrong branches, but
    points whose sweep named their level are paired with their own."""
    f, names, true, template = _named(pair)
    points = np.asarray(f.points).copy()
    right = np.array([n.startswith("R") for n in true])
    points[right] += template["R3"].mean(0) - template["R4"].mean(0)  # right side a level up
    got = observed_branches(
        template, points, np.asarray(f.point_data["label"]), names, PairingParams(refine_mm=0.01)
    )
    wrong = sum(int((true[idx] != n).sum()) for n, idx in got.items())
    assert wrong == 0 and sum(len(i) for i in got.values()) > 0


def test_a_side_a_level_off_goes_where_its_points_name_beside_cartilages_1_and_6(pair) -> None:
    """The template shows cartilages 1 and 6 as well, which a sweep sees in part or not at
    all: a side a whole level off then pairs as well with the template by nearness as the right
    fit does, so the points' own names must choose the fit (a start a level away)."""
    f, names, true, template = _named(pair)
    for side in "LR":
        down = template[f"{side}5"].mean(0) - template[f"{side}4"].mean(0)
        template[f"{side}6"] = template[f"{side}5"] + down
        template[f"{side}1"] = template[f"{side}2"] - down
    points = np.asarray(f.points).copy()
    left = np.array([n.startswith("L") for n in true])
    points[left] += template["L5"].mean(0) - template["L4"].mean(0)  # left side a level down
    got = observed_branches(
        template, points, np.asarray(f.point_data["label"]), names, PairingParams()
    )
    paired = sum(len(i) for i in got.values())
    wrong = sum(int((true[idx] != n).sum()) for n, idx in got.items())
    assert paired >= 0.95 * (true != "sternum").sum() and wrong <= 0.005 * paired, (paired, wrong)
