"""Cartilage levels of P_us from the intercostal spaces a sweep's lateral lines followed."""

from __future__ import annotations

import numpy as np
import pytest

from ribpath import DataError
from ribpath.scene import Sweep
from ribpath_compound.levels import levels

WIDTH_MM = 40.0  # the synthetic probe's aperture
HEAD = np.array([0.0, 0.0, 1.0])


def lateral_sweep(lines: dict[str, float], flipped: str = "") -> Sweep:
    """Sagittal frames every millimetre along x at each line's height z (LPS: z up, beam +y);
    the probe turned round (aperture caudal) on line ``flipped``."""
    poses, spaces = [], []
    for space, z in lines.items():
        aperture = -HEAD if space == flipped else HEAD
        for x in np.arange(-60.0, 61.0):
            m = np.eye(4)
            m[:3, 0], m[:3, 1] = aperture, [0.0, 1.0, 0.0]
            m[:3, 2] = np.cross(m[:3, 0], m[:3, 1])
            m[:3, 3] = np.array([x, 0.0, z]) - aperture * WIDTH_MM / 2
            poses.append(m)
            spaces.append(space)
    n = len(poses)
    frames = np.zeros((n, 8, int(WIDTH_MM)), np.uint8)
    stamps = np.arange(n) / 30.0
    return Sweep(frames, np.array(poses), stamps, (1.0, 1.0), {}, {"IntercostalSpace": spaces})


def test_a_point_between_two_lines_is_the_cartilage_between_them():
    sweep = lateral_sweep({"2-3": 30.0, "3-4": 0.0, "4-5": -30.0}, flipped="3-4")
    z = [45.0, 15.0, -15.0, -45.0, 75.0, -75.0, 15.0]
    x = [0.0, 10.0, -20.0, 40.0, 0.0, 0.0, 100.0]  # the last lies beyond every line's end
    points = np.column_stack([x, np.full(len(z), 15.0), z])
    got = levels(points, sweep, sweep.image_to_reference, HEAD)
    # cartilages 1 and 6 lie one and a half spacings beyond the outer lines: left unnamed
    assert got.tolist() == [2, 3, 4, 5, 0, 0, 0]


def test_one_named_line_names_the_cartilages_either_side_of_it():
    sweep = lateral_sweep({"3-4": 0.0})
    points = np.array([[0.0, 15.0, 12.0], [0.0, 15.0, -12.0], [0.0, 15.0, 40.0]])
    assert levels(points, sweep, sweep.image_to_reference, HEAD).tolist() == [3, 4, 0]


def test_a_recording_without_named_spaces_names_no_level():
    sweep = lateral_sweep({"2-3": 30.0})
    sweep.frame_fields = {}
    points = np.array([[0.0, 15.0, 40.0]])
    assert levels(points, sweep, sweep.image_to_reference, HEAD).tolist() == [0]


def test_a_space_that_is_no_pair_of_adjacent_ribs_is_refused_naming_the_frame():
    sweep = lateral_sweep({"2-4": 30.0})
    with pytest.raises(DataError, match=r"frame 0: IntercostalSpace = '2-4'"):
        levels(np.zeros((1, 3)), sweep, sweep.image_to_reference, HEAD)
