"""Regenerate the pictures in docs/ from the project itself: `python docs/figures.py`."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

from ribpath.render import views
from ribpath.scene import Scene

HERE = Path(__file__).resolve().parent
PEERS = HERE.parent.parent / "shared" / "data" / "peers"


def register_face() -> None:
    """ICP of probreg's face-x onto face-y: the 3-D view `ribpath report` embeds."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "reg"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "ribpath.cli",
                "register",
                str(PEERS / "probreg-face-x.txt"),
                str(PEERS / "probreg-face-y.txt"),
                "--method",
                "registration.icp",
                "-o",
                str(out),
            ],
            check=True,
        )
        scene = Scene.load(out)
        nodes = [scene.get("fixed"), scene.get("registered_points")]
        png = views.render_3d(nodes, title="registration.icp: face-x moved onto face-y")
        (HERE / "images" / "report-3d-view.png").write_bytes(png)


if __name__ == "__main__":
    register_face()
