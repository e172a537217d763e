"""A third-party plugin: bone points from a CT by a plain HU threshold.

This module declares the method; its code loads from ``method.py`` when it runs.
"""

from __future__ import annotations

from pydantic import Field

from ribpath import Method, Params, hookimpl


class BoneParams(Params):
    threshold_hu: float = Field(250.0, ge=-1000, le=3000, description="bone threshold (HU)")


@hookimpl
def ribpath_methods():
    return [
        Method(
            "example.bone-threshold",
            "ct_extraction",
            BoneParams,
            "ribpath_example_plugin.method:bone_points",
            "bone points by HU threshold (example plugin)",
        )
    ]
