"""The phantom cohort benchmark and the demo, as commands: ``ribpath benchmark`` and
``ribpath demo``.

Both are applications of the chain, not part of the host: they make phantom subjects through
the ``phantom.template`` and ``phantom.patient`` methods (by id, through the registry) and run
the shipped pipeline on them. This module declares the commands; their code loads when one
runs.
"""

from __future__ import annotations

import argparse
from typing import Any

from ribpath import hookimpl


def _demo(args: argparse.Namespace, registry: Any) -> int:
    from .demo import command

    return command(args, registry)


def _benchmark(args: argparse.Namespace, registry: Any) -> int:
    from .benchmark import command

    return command(args, registry)


@hookimpl
def ribpath_cli(commands: Any) -> None:
    p = commands.add("demo", "run the whole chain on embedded default data", _demo)
    p.add_argument("-o", "--output", default="demo-out")
    p.add_argument("--force", action="store_true", help="replace the scenes of an earlier demo")
    p.add_argument("--frames", type=int, help="sweep frames (default the phantom's 2400)")

    p = commands.add("benchmark", "score registration methods over a phantom cohort", _benchmark)
    p.add_argument("--templates", type=int, default=5, help="templates (CTs) in the cohort")
    p.add_argument("--patients", type=int, default=2, help="patients (sweeps) in the cohort")
    p.add_argument("--seed", type=int, default=0, help="cohort seed S (seeds 100S+k, 100S+50+k)")
    p.add_argument(
        "--methods",
        help="registration method ids, comma-separated, and 'alignment-only' for the coarse "
        "alignment alone (default: all of them)",
    )
    p.add_argument(
        "--segmentation", help="us_segmentation ids, comma-separated (default usseg.cusnet)"
    )
    p.add_argument("--frames", type=int, help="sweep frames per patient (default the phantom's)")
    p.add_argument("--template-set", action="append", default=[], metavar="PARAM=VALUE")
    p.add_argument("--patient-set", action="append", default=[], metavar="PARAM=VALUE")
    p.add_argument("--pipeline", help="pipeline TOML whose methods the stages use")
    p.add_argument("-o", "--output", default="benchmark-out", help="output folder")
    p.add_argument("--force", action="store_true", help="replace an earlier benchmark's files")
    p.add_argument("--json", metavar="FILE", help="write the summary JSON here too")
    p.add_argument("--executor", choices=["local", "dask"], default="local")
    p.add_argument("--scheduler", help="dask scheduler address (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes")
    p.add_argument("--threads", type=int, default=1, help="numeric threads per task")
