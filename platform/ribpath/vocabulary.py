"""Words every plugin shares: the B-mode frame classes and the mask values of bone in a frame.

A segmentation method writes, and a compounding method reads, ``us_masks`` and ``us_classes``
in these terms; the phantom simulates its ground truth in them. Defined once here so no plugin
spells out another plugin's conventions.
"""

from __future__ import annotations

# the class of a whole B-mode frame (the paper's five)
FRAME_CLASSES = ("background", "cartilage", "rib", "sternum", "transition")
# the value a mask pixel holds for the bone it shows; 0 is no bone
MASK_VALUES = {"cartilage": 1, "rib": 2, "sternum": 3}
CARTILAGE_MASK = MASK_VALUES["cartilage"]
UNKNOWN_BONE_MASK = 4  # bone in a frame classed background or transition: its type unknown
