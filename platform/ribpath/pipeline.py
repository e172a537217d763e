"""Runs a pipeline (a TOML list of steps) over a scene, saving after every step.

Each step names a stage, the exact id of a method, and params. The runner checks every step
before running any (installed, right stage, valid params), gathers the step's input nodes,
runs the method through the registry's isolation wrapper, stores the outputs with provenance
and saves the scene atomically, so a failing step leaves every earlier result on disk.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ribpath.errors import ParamsError, PipelineError, RibpathError
from ribpath.registry import Registry
from ribpath.scene import Node, Provenance, Scene, attach_label_names
from ribpath.stages import CHAIN, STAGES, Method, Params


def jsonable(value: Any) -> Any:
    """Plain-JSON copy of ``value`` (numpy scalars and arrays become numbers and lists)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


class StepConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    stage: str
    method: str
    name: str = ""
    params: dict[str, Any] = Field(default_factory=dict)

    @property
    def step(self) -> str:
        return self.name or self.stage


class PipelineConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = "pipeline"
    steps: list[StepConfig]


def load_pipeline(path: str | FsPath | None = None) -> PipelineConfig:
    """Read a pipeline TOML file (the shipped default when ``path`` is None)."""
    if path is None:
        text = resources.files("ribpath").joinpath("pipelines/default.toml").read_text()
        where = "default pipeline"
    else:
        where = str(path)
        try:
            text = FsPath(path).read_text()
        except OSError as exc:
            raise PipelineError(f"{where}: cannot read pipeline file ({exc.strerror})") from None
    try:
        config = PipelineConfig.model_validate(tomllib.loads(text))
    except tomllib.TOMLDecodeError as exc:
        raise PipelineError(f"{where}: malformed TOML ({exc})") from None
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        raise PipelineError(f"{where}: invalid pipeline at {loc}: {err['msg']}") from None
    names = [s.step for s in config.steps]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise PipelineError(f"{where}: step names must be unique, repeated: {sorted(dup)}")
    for s in config.steps:
        if s.stage not in STAGES:
            raise PipelineError(f"{where}: step '{s.step}' names unknown stage '{s.stage}'")
    return config


def parse_value(text: str) -> Any:
    """A ``--set`` value as TOML (numbers, booleans, arrays, quoted strings) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_sets(items: list[str]) -> dict[str, Any]:
    """``--set PARAM=VALUE`` items of one method as ``{param: value}``."""
    values = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise RibpathError(f"--set {item!r}: expected PARAM=VALUE")
        values[key.strip()] = parse_value(value.strip())
    return values


def apply_overrides(
    config: PipelineConfig, sets: Iterable[str] = (), methods: dict[str, str] | None = None
) -> PipelineConfig:
    """Apply ``STEP.PARAM=VALUE`` settings and ``{stage: method id}`` swaps; returns a copy."""
    config = config.model_copy(deep=True)
    by_step = {s.step: s for s in config.steps}
    for stage, method_id in (methods or {}).items():
        matching = [s for s in config.steps if s.stage == stage]
        if not matching:
            raise PipelineError(f"the pipeline has no '{stage}' step to give method '{method_id}'")
        for s in matching:
            if s.method != method_id:
                s.method, s.params = method_id, {}
    for item in sets:
        key, sep, value = item.partition("=")
        step, dot, param = key.strip().partition(".")
        if not sep or not dot or not param:
            raise ParamsError(f"--set {item!r}: expected STEP.PARAM=VALUE")
        if step not in by_step:
            raise ParamsError(f"--set {item!r}: no step '{step}' (steps: {', '.join(by_step)})")
        by_step[step].params[param] = parse_value(value.strip())
    return config


def _made_by(node: str) -> str:
    """' (made by stage X)' for the first stage whose outputs include ``node``, else ''."""
    makers = [st.name for st in STAGES.values() if any(p.node == node for p in st.outputs.values())]
    return f" (made by stage '{makers[0]}')" if makers else ""


@dataclass
class StepRecord:
    step: str
    stage: str
    method: str
    plugin: str
    seconds: float
    outputs: list[str]
    metrics: dict[str, Any] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)


@dataclass
class PlannedStep:
    config: StepConfig
    method: Method
    params: Params


class Runner:
    """Runs the steps of ``config`` up to and including stage ``until`` on ``scene``."""

    def __init__(
        self,
        registry: Registry,
        config: PipelineConfig,
        until: str | None = None,
        on_step: Callable[[str, str], None] | None = None,
    ) -> None:
        self.registry, self.config = registry, config
        if until is not None and until not in CHAIN:
            raise PipelineError(f"--until {until!r} is not a stage (stages: {', '.join(CHAIN)})")
        self.until = until
        self.on_step = on_step or (lambda step, method: None)
        self.plan = self._plan()

    def _selected(self) -> list[StepConfig]:
        if self.until is None:
            return list(self.config.steps)
        last = CHAIN.index(self.until)
        return [s for s in self.config.steps if s.stage == "source" or CHAIN.index(s.stage) <= last]

    def _plan(self) -> list[PlannedStep]:
        plan = []
        for s in self._selected():
            try:
                method = self.registry.method(s.method, stage=s.stage)
            except RibpathError as exc:
                raise PipelineError(f"step '{s.step}': {exc}") from None
            plan.append(PlannedStep(s, method, self.registry.make_params(method, s.params, s.step)))
        return plan

    def run(
        self, scene: Scene, out: str | FsPath | None = None, replace: bool = False
    ) -> list[StepRecord]:
        """Run the plan; save ``scene`` to ``out`` after each step (when given), with
        ``meta.run`` saying which steps are done, so an interrupted run's scene says it is
        incomplete. ``replace``: the first save may replace a scene already there."""
        self.check(scene)
        records = []
        planned_ids = [p.config.step for p in self.plan]
        for planned in self.plan:
            records.append(self._run_step(planned, scene))
            if out is not None:
                scene.meta["steps"] = [jsonable(r.__dict__) for r in records]
                scene.meta["run"] = {"planned": planned_ids, "done": [r.step for r in records]}
                scene.save(out, replace=replace)
        return records

    def check(self, scene: Scene) -> None:
        """Before any work: every node a step needs is in ``scene`` or made by an earlier step
        (a source step may make any node), and a sweep a step reads has frames."""
        present = set(scene.ids)
        open_ended = False  # after a source step, anything may exist
        for planned in self.plan:
            s, stage = planned.config, STAGES[planned.config.stage]
            for port in stage.inputs.values():
                if port.node in present or port.optional or open_ended:
                    continue
                raise PipelineError(
                    f"step '{s.step}' needs node '{port.node}'{_made_by(port.node)}, which the "
                    "scene lacks and no earlier step makes"
                )
            for port in stage.inputs.values():
                if port.kind == "sweep" and port.node in scene:
                    if getattr(scene.get(port.node).data, "n_frames", 1) == 0:
                        raise PipelineError(
                            f"step '{s.step}': the sweep '{port.node}' has no frames"
                        )
            present |= {p.node for p in stage.outputs.values()}
            open_ended |= stage.name == "source"

    def _run_step(self, planned: PlannedStep, scene: Scene) -> StepRecord:
        s, method = planned.config, planned.method
        stage = STAGES[s.stage]
        inputs, used = {}, []
        for port_name, port in stage.inputs.items():
            if port.node in scene:
                node = scene.get(port.node)
                if node.kind == "labelmap":
                    attach_label_names(node.data, node.meta.get("labels", {}))
                inputs[port_name] = node.data
                used.append(port.node)
            elif not port.optional:
                raise PipelineError(
                    f"step '{s.step}' needs node '{port.node}'{_made_by(port.node)}, which the "
                    "scene lacks"
                )
        self.on_step(s.step, method.id)
        outputs, seconds = self.registry.run_method(method, inputs, planned.params, s.step)
        provenance = Provenance.of(method, planned.params, seconds, used)
        made = []
        extra_meta = outputs.get("meta", {})
        new_nodes = list(outputs.get("nodes", [])) if stage.name == "source" else []
        for port_name, port in stage.outputs.items():
            if port_name in outputs:
                meta = dict(extra_meta.get(port_name, {}))
                if port.kind == "transform":  # every transform of the chain: template -> patient
                    meta = {"from": "template", "to": "patient", **meta}
                new_nodes.append(Node(port.node, port.kind, outputs[port_name], port.frame, meta))
        for node in new_nodes:
            node.provenance = provenance
            scene.add(node)
            made.append(node.id)
        return StepRecord(
            step=s.step,
            stage=s.stage,
            method=method.id,
            plugin=method.plugin,
            seconds=round(seconds, 4),
            outputs=made,
            metrics=jsonable(dict(outputs.get("metrics", {}))),
            diagnostics=jsonable(dict(outputs.get("diagnostics", {}))),
        )


def run_summary(scene: Scene) -> dict[str, Any]:
    """The ``--json`` summary of a run (keys documented in docs/formats.md)."""
    evaluation = scene.get("evaluation").data if "evaluation" in scene else {}
    stages = {
        s["stage"]: {
            "method": s["method"],
            "seconds": s["seconds"],
            "metrics": s["metrics"],
            "diagnostics": s.get("diagnostics") or {},
        }
        for s in scene.meta.get("steps", [])
    }
    return jsonable(
        {
            "path_error_mm": evaluation.get("path_error_mm"),
            "in_window_rate": evaluation.get("in_window_rate"),
            "stages": stages,
            "nodes": scene.ids,
        }
    )


def run_source(
    registry: Registry, method_id: str, values: dict[str, Any], where: str | None = None
) -> Scene:
    """Run a ``source`` method (e.g. a phantom) and return its nodes as a scene with provenance."""
    method = registry.method(method_id, stage="source")
    params = registry.make_params(method, values, where or method_id)
    out, seconds = registry.run_method(method, {}, params, where or method_id)
    nodes = out.get("nodes")
    if not isinstance(nodes, list) or not all(isinstance(n, Node) for n in nodes):
        raise PipelineError(f"source '{method_id}' must return {{'nodes': [Node, ...]}}")
    prov = Provenance.of(method, params, seconds)
    for node in nodes:
        node.provenance = prov
    return Scene(nodes)
