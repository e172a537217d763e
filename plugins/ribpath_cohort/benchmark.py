"""``ribpath benchmark``: every registration method over a cohort of template/patient pairs.

The cohort comes from the installed ``source`` methods (the phantom): template ``k`` has seed
``100 * S + k`` and patient ``k`` seed ``100 * S + 50 + k`` for ``--seed S``. Each template is
prepared once (CT extraction, path planning); each patient's sweep is simulated once, then
segmented and compounded once per segmentation method; each pair is aligned once. Then every
method's registration, transfer and evaluation runs on each pair with the default pipeline's
methods. Pairs run in this process (``local``) or on dask.distributed (a ``LocalCluster``,
or ``--scheduler ADDRESS``); every random choice is seeded, so both give the same numbers
(only the measured ``seconds*`` keys differ).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from ribpath.errors import PipelineError, RibpathError
from ribpath.inputs import import_scene
from ribpath.outputs import claim, write_json
from ribpath.pipeline import (
    PipelineConfig,
    Runner,
    StepRecord,
    apply_overrides,
    jsonable,
    load_pipeline,
    run_source,
)
from ribpath.registry import Registry
from ribpath.scene import Node, Scene

TEMPLATE_SOURCE, PATIENT_SOURCE = "phantom.template", "phantom.patient"
TEMPLATE_STAGES = ("ct_extraction", "path_planning")
PATIENT_STAGES = ("us_segmentation", "compounding")
PAIR_STAGES = ("alignment", "registration", "path_transfer", "evaluation")
# what a pair needs from its template and its patient (the rest, e.g. the sweep, stays behind)
TEMPLATE_KEEP = (
    "cartilage_points",
    "template_waypoints",
    "template_gt_cartilage_surface",
    "template_gt_waypoints",
)
PATIENT_KEEP = ("us_points", "gt_waypoints", "gt_cartilage_surface")
ALIGNMENT_ONLY = "alignment-only"  # a baseline row: the coarse alignment, no registration


@dataclass(frozen=True)
class Cohort:
    """What to run: seeds, methods, and the registry's plugin filter (for worker processes)."""

    templates: tuple[int, ...]
    patients: tuple[int, ...]
    methods: tuple[str, ...]
    segmentations: tuple[str, ...]
    template_values: dict[str, Any] = field(default_factory=dict)
    patient_values: dict[str, Any] = field(default_factory=dict)
    only: frozenset[str] = frozenset()
    exclude: frozenset[str] = frozenset()
    pipeline: str | None = None

    @classmethod
    def of(cls, seed: int, templates: int, patients: int, **kw: Any) -> Cohort:
        if templates < 1 or patients < 1:
            raise PipelineError("--templates and --patients must be at least 1")
        return cls(
            tuple(100 * seed + k for k in range(1, templates + 1)),
            tuple(100 * seed + 50 + k for k in range(1, patients + 1)),
            **kw,
        )


_REGISTRIES: dict[tuple, Registry] = {}


def _registry(c: Cohort) -> Registry:
    """One registry per process and plugin filter (workers build their own)."""
    key = (c.only, c.exclude)
    if key not in _REGISTRIES:
        _REGISTRIES[key] = Registry(only=set(c.only), exclude=set(c.exclude))
    return _REGISTRIES[key]


def _steps(c: Cohort, stages: Iterable[str], swaps: dict[str, str]) -> PipelineConfig:
    """The pipeline's steps of ``stages``, with ``{stage: method id}`` swapped in."""
    config = apply_overrides(load_pipeline(c.pipeline), (), swaps)
    steps = [s for s in config.steps if s.stage in stages]
    missing = set(stages) - {s.stage for s in steps}
    if missing:
        raise PipelineError(f"the pipeline has no step for {', '.join(sorted(missing))}")
    return PipelineConfig(name=config.name, steps=steps)


def _run(c: Cohort, scene: Scene, stages: Iterable[str], swaps: dict[str, str]) -> list[dict]:
    records: list[StepRecord] = Runner(_registry(c), _steps(c, stages, swaps)).run(scene)
    return [jsonable(r.__dict__) for r in records]


def _source(c: Cohort, method_id: str, values: dict[str, Any]) -> Scene:
    return run_source(_registry(c), method_id, values)


def prepare_template(c: Cohort, seed: int) -> dict[str, Any]:
    """Template ``seed``: CT extraction and planning; the nodes a pair needs."""
    scene = Scene()
    import_scene(
        scene, _source(c, TEMPLATE_SOURCE, {**c.template_values, "seed": seed}), "template_"
    )
    steps = _run(c, scene, TEMPLATE_STAGES, {})
    nodes = [scene.get(n) for n in TEMPLATE_KEEP if n in scene]
    return {"name": f"template-{seed}", "nodes": nodes, "steps": steps}


def simulate_patient(c: Cohort, seed: int) -> Scene:
    """Patient ``seed`` from the source: its tracked sweep and its truth."""
    return _source(c, PATIENT_SOURCE, {**c.patient_values, "seed": seed})


def prepare_patient(
    c: Cohort, seed: int, segmentation: str, simulated: Scene | None = None
) -> dict[str, Any]:
    """Patient ``seed`` segmented by ``segmentation`` and compounded; the nodes a pair needs.
    ``simulated`` (``simulate_patient``'s scene) lets every segmentation share one sweep: it
    is not changed, the steps' nodes go into a scene of their own."""
    source = simulated if simulated is not None else simulate_patient(c, seed)
    scene = Scene(list(source), source.meta)
    steps = _run(c, scene, PATIENT_STAGES, {"us_segmentation": segmentation})
    nodes = [scene.get(n) for n in PATIENT_KEEP if n in scene]
    return {"name": f"patient-{seed}-{segmentation}", "nodes": nodes, "steps": steps}


def align_pair(c: Cohort, template: dict, patient: dict) -> dict[str, Any]:
    """The coarse alignment of one pair, which every method's row of that pair starts from
    (computed once, not once per method); its error, if it fails."""
    scene = Scene([*template["nodes"], *patient["nodes"]])
    try:
        steps = _run(c, scene, PAIR_STAGES[:1], {})
    except RibpathError as exc:
        return {"error": str(exc)}
    return {"node": scene.get("alignment"), "step": steps[0]}


def run_pair(
    c: Cohort,
    template: dict,
    patient: dict,
    aligned: dict,
    method: str,
    names: tuple[int, int, str],
) -> dict[str, Any]:
    """One template/patient pair, coarsely aligned (``aligned``, from ``align_pair``),
    registered by ``method`` (``ALIGNMENT_ONLY``: the alignment stands in for the
    registration) and scored against the truth. A method that fails on the pair gives a row
    with its error, not a lost cohort."""
    t_seed, p_seed, segmentation = names
    row = {"template": t_seed, "patient": p_seed, "segmentation": segmentation, "method": method}
    if "error" in aligned:
        return {**row, "error": aligned["error"], "per_waypoint_mm": []}
    try:
        return {**row, **_score_pair(c, template, patient, aligned, method)}
    except RibpathError as exc:
        return {**row, "error": str(exc), "per_waypoint_mm": []}


def transfer_with(
    c: Cohort, scene: Scene, transform: Any, meta: dict | None = None
) -> dict[str, dict]:
    """Transfer and evaluate with ``transform`` standing in for a registration (a baseline, or
    a reference map): the template cloud it moves and the transform go into ``scene``."""
    moved = scene.get("cartilage_points").data.copy()
    moved.points = transform.apply(np.asarray(moved.points))
    scene.add(Node("transform", "transform", transform, "none", meta or {}))
    scene.add(Node("registered_points", "points", moved, "patient"))
    return {s["stage"]: s for s in _run(c, scene, PAIR_STAGES[2:], {})}


def _score_pair(
    c: Cohort, template: dict, patient: dict, aligned: dict, method: str
) -> dict[str, Any]:
    node = aligned["node"]
    scene = Scene([*template["nodes"], *patient["nodes"], node])
    if method == ALIGNMENT_ONLY:
        steps = transfer_with(c, scene, node.data, dict(node.meta))
        steps["registration"] = {**aligned["step"], "stage": "registration"}
    else:
        steps = {s["stage"]: s for s in _run(c, scene, PAIR_STAGES[1:], {"registration": method})}
    table = scene.get("evaluation").data
    err = table.get("path_error_mm") or {}
    return {
        "mean_mm": err.get("mean"),
        "sd_mm": err.get("sd"),
        "max_mm": err.get("max"),
        "per_waypoint_mm": err.get("per_waypoint", []),
        "in_window_rate": table.get("in_window_rate"),
        "truth_in_window_rate": table.get("truth_in_window_rate"),
        "in_window_where_truth_is_rate": table.get("in_window_where_truth_is_rate"),
        "outside_window": table.get("outside_window"),
        "outside_flagged": table.get("outside_flagged"),
        "unknown_window": table.get("unknown_window"),
        "unknown_flagged": table.get("unknown_flagged"),
        "false_alarms": table.get("false_alarms"),
        "surface_error_mm": (table.get("surface_error_mm") or {}).get("mean"),
        "unsafe": steps["path_transfer"]["metrics"].get("unsafe"),
        "seconds": steps["registration"]["seconds"],
    }


Submit = Callable[..., Any]


def tasks(c: Cohort) -> int:
    """How many tasks a cohort runs (for progress)."""
    pairs = len(c.templates) * len(c.patients) * len(c.segmentations)
    patients = len(c.patients) * (1 + len(c.segmentations))  # one sweep, then each segmentation
    return len(c.templates) + patients + pairs * (1 + len(c.methods))


def _execute(c: Cohort, submit: Submit, gather: Callable[[list], list]) -> dict[str, Any]:
    """Prepare every template and patient (each patient's sweep simulated once for all the
    segmentations), then every pair; ``submit`` returns futures (or values) that later
    ``submit`` calls may take as arguments."""
    templates = {t: submit(prepare_template, c, t) for t in c.templates}
    patients = {}
    for p in c.patients:  # one sweep held at a time: released once its segmentations have it
        sweep = submit(simulate_patient, c, p)
        for s in c.segmentations:
            patients[(p, s)] = submit(prepare_patient, c, p, s, sweep)
    futures = []
    for s in c.segmentations:
        for t in c.templates:
            for p in c.patients:
                pair = (templates[t], patients[(p, s)])
                aligned = submit(align_pair, c, *pair)
                for m in c.methods:
                    futures.append(submit(run_pair, c, *pair, aligned, m, (t, p, s)))
    pairs = gather(futures)
    prepared = gather(list(templates.values()) + list(patients.values()))
    return {"pairs": pairs, "prepared": prepared}


def _thread_env(threads: int) -> dict[str, str]:
    """Numeric libraries' thread counts: results of parallel reductions depend on them, so
    both executors pin them to the same number."""
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    return {n: str(threads) for n in names}


def run_local(
    c: Cohort, threads: int = 1, tick: Callable[[], None] = lambda: None
) -> dict[str, Any]:
    """In one worker process of this machine, one task at a time; ``tick`` after each."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    saved = dict(os.environ)
    os.environ.update(_thread_env(threads))
    try:
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:

            def submit(f: Callable, *a: Any) -> Any:
                result = pool.submit(f, *a).result()
                tick()
                return result

            return _execute(c, submit, list)
    finally:
        os.environ.clear()
        os.environ.update(saved)


def run_dask(
    c: Cohort,
    scheduler: str | None = None,
    workers: int = 2,
    threads: int = 1,
    tick: Callable[[], None] = lambda: None,
) -> dict[str, Any]:
    """On dask.distributed: a ``LocalCluster`` of ``workers`` single-task processes, or the
    cluster at ``scheduler`` (its workers need ribpath and the same plugins installed, and
    the same thread settings for identical numbers)."""
    from dask.distributed import Client, LocalCluster

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            env=_thread_env(threads),
        )
    client = Client(scheduler or cluster)
    try:

        def submit(f: Callable, *a: Any) -> Any:
            future = client.submit(f, *a, pure=False)
            future.add_done_callback(lambda _: tick())
            return future

        return _execute(c, submit, client.gather)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# the evaluation's per-pair window shares: transferred, the truth's own, and transferred where
# the truth is in the window
WINDOW_RATES = ("in_window_rate", "truth_in_window_rate", "in_window_where_truth_is_rate")


def _mean_of(rows: list[dict], key: str) -> float | None:
    """The mean of a per-pair rate over the pairs that have it (None: none has)."""
    values = [r[key] for r in rows if r.get(key) is not None]
    return float(np.mean(values)) if values else None


def summarise(c: Cohort, raw: dict[str, Any]) -> dict[str, Any]:
    """The benchmark JSON: per method its error statistics over all pairs and waypoints, the
    Table III matrix (template x patient, mean (SD)), and every pair."""
    pairs = raw["pairs"]
    methods: dict[str, Any] = {}
    for s in c.segmentations:
        for m in c.methods:
            every = [r for r in pairs if r["method"] == m and r["segmentation"] == s]
            rows = [r for r in every if "error" not in r]
            key = m if len(c.segmentations) == 1 else f"{m} ({s})"
            if not rows:
                methods[key] = {"method": m, "segmentation": s, "failed": every, "pairs": []}
                continue
            errs = np.concatenate([r["per_waypoint_mm"] for r in rows])
            methods[key] = {
                "method": m,
                "segmentation": s,
                "mean_mm": float(errs.mean()),
                "sd_mm": float(errs.std()),
                "max_mm": float(errs.max()),
                "median_mm": float(np.median(errs)),
                **{k: _mean_of(rows, k) for k in WINDOW_RATES},
                "outside_window": sum(r["outside_window"] or 0 for r in rows),
                "outside_flagged": sum(r["outside_flagged"] or 0 for r in rows),
                "unknown_window": sum(r.get("unknown_window") or 0 for r in rows),
                "unknown_flagged": sum(r.get("unknown_flagged") or 0 for r in rows),
                "seconds_mean": float(np.mean([r["seconds"] for r in rows])),
                "table": _matrix(rows),
                "pairs": rows,
                "failed": [r for r in every if "error" in r],
            }
    ranking = sorted(
        (k for k in methods if methods[k]["pairs"]), key=lambda k: methods[k]["mean_mm"]
    )
    stage_metrics: dict[str, dict[str, list]] = {}
    seconds: dict[str, list] = {}
    for prep in raw["prepared"]:
        for step in prep["steps"]:
            seconds.setdefault(step["stage"], []).append(step["seconds"])
            for k, v in step["metrics"].items():
                if isinstance(v, int | float):
                    stage_metrics.setdefault(step["stage"], {}).setdefault(k, []).append(v)
    return jsonable(
        {
            "templates": list(c.templates),
            "patients": list(c.patients),
            "segmentations": list(c.segmentations),
            "ranking": ranking,
            "methods": methods,
            "stages": {
                st: {k: float(np.mean(v)) for k, v in ms.items()}
                for st, ms in stage_metrics.items()
            },
            "seconds_prepare": {st: float(np.mean(v)) for st, v in seconds.items()},
        }
    )


def _matrix(rows: list[dict]) -> dict[str, dict[str, str]]:
    """Table III: per template, per patient, "mean (SD)" of the waypoint error (mm)."""
    table: dict[str, dict[str, str]] = {}
    for r in rows:
        cell = f"{r['mean_mm']:.1f} ({r['sd_mm']:.1f})"
        table.setdefault(f"template {r['template']}", {})[f"patient {r['patient']}"] = cell
    return table


def pairs_csv(summary: dict[str, Any]) -> str:
    """One row per pair and method."""
    cols = [
        "method",
        "segmentation",
        "template",
        "patient",
        "mean_mm",
        "sd_mm",
        "max_mm",
        "in_window_rate",
        "truth_in_window_rate",
        "in_window_where_truth_is_rate",
        "outside_window",
        "outside_flagged",
        "unknown_window",
        "unknown_flagged",
        "unsafe",
        "seconds",
    ]
    buf = io.StringIO()
    w = csv.DictWriter(buf, cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for entry in summary["methods"].values():
        w.writerows(entry["pairs"])
    return buf.getvalue()


def check_cohort(registry: Registry, c: Cohort) -> None:
    """Refuse before any work: every method named must be installed for its stage."""
    for mid, stage in (
        [(TEMPLATE_SOURCE, "source"), (PATIENT_SOURCE, "source")]
        + [(m, "registration") for m in c.methods if m != ALIGNMENT_ONLY]
        + [(s, "us_segmentation") for s in c.segmentations]
    ):
        registry.method(mid, stage=stage)
    _steps(c, TEMPLATE_STAGES + PATIENT_STAGES + PAIR_STAGES, {})


def save_prepared(raw: dict[str, Any], out: FsPath, replace: bool = False) -> None:
    """Each prepared template and patient as a scene under ``out/prepared`` (P_ct, P_us,
    their ground truth), for a look in 3D Slicer or a rerun of single pairs."""
    for prep in raw["prepared"]:
        scene = Scene(list(prep["nodes"]))
        scene.meta["steps"] = prep["steps"]
        scene.save(out / "prepared" / prep["name"], replace=replace)


def write_outputs(summary: dict[str, Any], out: FsPath, replace: bool = False) -> dict[str, FsPath]:
    """benchmark.json, pairs.csv, boxplot.png (Fig. 7) and report.html under ``out``."""

    from ribpath.render.report import write_atomic, write_sections

    from .report import box_plot, sections

    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "json": write_atomic(out / "benchmark.json", json.dumps(summary, indent=1) + "\n", replace),
        "csv": write_atomic(out / "pairs.csv", pairs_csv(summary), replace),
    }
    paths["box_plot"] = out / "boxplot.png"
    tmp = out / ".boxplot.png.part"
    tmp.write_bytes(box_plot(summary))
    tmp.replace(paths["box_plot"])
    paths["report"] = write_sections(sections(summary), out / "report.html", "ribpath benchmark")
    return paths


def command(args: argparse.Namespace, registry: Registry) -> int:
    """``ribpath benchmark``."""
    from rich.console import Console

    from ribpath.pipeline import parse_sets

    console = Console(stderr=True)

    methods = (
        args.methods.split(",")
        if args.methods
        else [ALIGNMENT_ONLY]
        + [m.id for m in registry.methods.values() if m.stage == "registration"]
    )
    if not methods:
        raise RibpathError("benchmark: no registration method is installed")
    patient_values = parse_sets(args.patient_set)
    if args.frames is not None:
        patient_values["frames"] = args.frames
    cohort = Cohort.of(
        args.seed,
        args.templates,
        args.patients,
        methods=tuple(methods),
        segmentations=tuple((args.segmentation or "usseg.cusnet").split(",")),
        template_values=parse_sets(args.template_set),
        patient_values=patient_values,
        only=frozenset(registry.only),
        exclude=frozenset(registry.exclude),
        pipeline=args.pipeline,
    )
    check_cohort(registry, cohort)
    from rich.progress import Progress

    with Progress(console=console, transient=True) as progress:
        bar = progress.add_task(f"benchmark ({args.executor})", total=tasks(cohort))

        def tick() -> None:
            progress.advance(bar)

        if args.executor == "dask":
            raw = run_dask(cohort, args.scheduler, args.workers, args.threads, tick)
        else:
            raw = run_local(cohort, args.threads, tick)
    summary = summarise(cohort, raw)
    out = FsPath(args.output)
    with claim(out):
        paths = write_outputs(summary, out, args.force)
        save_prepared(raw, out, args.force)
    if args.json:
        write_json(args.json, summary)
    for k in summary["ranking"]:
        m = summary["methods"][k]
        window = "" if m["in_window_rate"] is None else f", in window {m['in_window_rate']:.1%}"
        if m.get("truth_in_window_rate") is not None:
            window += f" (the true waypoints {m['truth_in_window_rate']:.1%})"
        console.print(
            f"{k}: {m['mean_mm']:.2f} ± {m['sd_mm']:.2f} mm (max {m['max_mm']:.2f}){window}, "
            f"{m['seconds_mean']:.2f} s"
        )
    for k, m in summary["methods"].items():
        if m["failed"]:
            console.print(
                f"{k}: failed on {len(m['failed'])} pairs, e.g. {m['failed'][0]['error']}",
                markup=False,
            )
    console.print(f"report: {paths['report']}")
    return 0
