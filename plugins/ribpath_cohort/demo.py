"""``ribpath demo``: make a phantom template and patient, run the chain, write the report."""

from __future__ import annotations

import argparse
from pathlib import Path as FsPath

from rich.console import Console

from ribpath.inputs import import_scene
from ribpath.outputs import claim
from ribpath.pipeline import (
    PipelineConfig,
    Runner,
    StepConfig,
    load_pipeline,
    run_source,
    run_summary,
)
from ribpath.registry import Registry
from ribpath.render.report import write_report
from ribpath.scene import Scene
from ribpath.stages import STAGES

TEMPLATE_SOURCE, PATIENT_SOURCE = "phantom.template", "phantom.patient"
# the demo's data: template seed 1, patient seed 2 (its sweep: ``frames``, the phantom's 2400)
DEMO_VALUES = {TEMPLATE_SOURCE: {"seed": 1}, PATIENT_SOURCE: {"seed": 2}}


def _source(registry: Registry, method_id: str, out: FsPath, extra: dict, replace: bool) -> Scene:
    scene = run_source(registry, method_id, {**DEMO_VALUES[method_id], **extra})
    scene.save(out, replace=replace)
    return scene


def _runnable(
    config: PipelineConfig, registry: Registry, present: set[str]
) -> tuple[list[StepConfig], list[str], list[str]]:
    """Steps whose method is installed and whose required inputs exist or come from an earlier
    runnable step; and the stages not installed, and installed but waiting for an input."""
    runnable, absent, waiting = [], [], []
    for step in config.steps:
        stage = STAGES[step.stage]
        needed = [p.node for p in stage.inputs.values() if not p.optional]
        if step.method not in registry.methods:
            absent.append(step.stage)
        elif all(n in present for n in needed):
            runnable.append(step)
            present |= {p.node for p in stage.outputs.values()}
        else:
            waiting.append(step.stage)
    return runnable, absent, waiting


def run_demo(
    registry: Registry,
    out: FsPath,
    console: Console,
    frames: int | None = None,
    replace: bool = False,
) -> int:
    """Run every stage whose method is installed, in chain order, and report. ``replace``:
    scenes of an earlier demo in ``out`` may be replaced."""
    config = load_pipeline()
    if TEMPLATE_SOURCE not in registry.methods:
        report = write_report(Scene(), registry, out / "report.html", "ribpath demo", replace)
        console.print(
            f"demo: no '{TEMPLATE_SOURCE}' method is installed (the phantom plugin makes the "
            f"default data), so no stage can run; installed methods: "
            f"{', '.join(registry.methods) or 'none'}; report: {report}"
        )
        return 0
    with console.status("making phantom template and patient"):
        template = _source(registry, TEMPLATE_SOURCE, out / "template", {}, replace)
        patient = (
            _source(
                registry,
                PATIENT_SOURCE,
                out / "patient",
                {} if frames is None else {"frames": frames},
                replace,
            )
            if (PATIENT_SOURCE in registry.methods)
            else Scene()
        )
    scene = Scene()
    import_scene(scene, template, prefix_ground_truth="template_")
    import_scene(scene, patient)
    runnable, absent, waiting = _runnable(config, registry, set(scene.ids))
    if runnable:
        runner = Runner(registry, PipelineConfig(name=config.name, steps=runnable))
        with console.status("running") as status:
            runner.on_step = lambda step, method: status.update(f"step {step}: {method}")
            runner.run(scene, out / "scene", replace=replace)
    else:
        scene.save(out / "scene", replace=replace)
    if absent:
        console.print(f"not installed yet: {', '.join(absent)}")
    if waiting:
        console.print(f"installed but waiting for an earlier stage: {', '.join(waiting)}")
    report = write_report(scene, registry, out / "report.html", "ribpath demo", replace)
    err = run_summary(scene).get("path_error_mm")
    line = f"mean path error {err['mean']:.2f} mm" if err else "no path error (chain incomplete)"
    console.print(f"demo: {line}; report: {report}")
    return 0


def command(args: argparse.Namespace, registry: Registry) -> int:
    """``ribpath demo``."""
    console = Console(stderr=True)
    with claim(args.output):
        return run_demo(registry, FsPath(args.output), console, args.frames, args.force)
