"""Alignment and registration on phantom cohorts, per pair and per waypoint, with the safety
flags set against the truth: the tool behind the held-out protocol (docs/benchmarks.md).

    python benchmarks/bench_alignment.py --seeds 3,4 --cache cohorts \
        [--methods alignment-only,registration.dense-graph] [--set alignment.shift_mm=15] \
        [--segmentation usseg.cusnet] [--pipeline FILE] [--partial 0.45] [--json out.json] \
        [--patient-set bmode=false] [--threads 1]

A ``--set registration.PARAM=VALUE`` applies to every registration method listed, so list the
methods that have that parameter.

Templates and patients are prepared as ``ribpath benchmark`` prepares them (``--segmentation``:
the true masks unless told) and kept under ``--cache``, one folder ``seed-S`` per cohort laid out
as a benchmark's ``prepared/`` (a cohort is prepared once, then every variant reads it).
``--partial F`` keeps only the patient points on the sternal share F of each cartilage (and the
sternum), as a sweep that saw only the medial part of each space: the fraction along a cartilage
is the phantom's own (the ``fraction`` array of its true surface). ``--pipeline FILE`` runs
every step with that pipeline's parameters (e.g. the segmentation's); keep one ``--cache`` per
pipeline, since prepared patients are not told apart by it. ``--patient-set`` sets a
``phantom.patient`` parameter as ``ribpath benchmark``'s does: ``bmode=false`` prepares a
true-mask cohort without simulating B-mode frames (the same masks and poses; B-mode is 33.8
of a sweep's 55.2 s per 1,000 frames in benchmarks/bench_sweep.py's table).
"""

from __future__ import annotations

import argparse
import json
import os
from collections import Counter
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits

from ribpath.geometry import kabsch
from ribpath.pipeline import (
    PipelineConfig,
    Runner,
    apply_overrides,
    jsonable,
    load_pipeline,
    parse_sets,
)
from ribpath.registry import Registry
from ribpath.scene import Node, Scene, label_names
from ribpath_cohort.benchmark import (
    ALIGNMENT_ONLY,
    PAIR_STAGES,
    Cohort,
    prepare_patient,
    prepare_template,
)
from ribpath_path.transfer import UNSAFE
from ribpath_path.window import probe_frame

SEGMENTATION = "usseg.ground-truth"


def prepared(
    cache: FsPath,
    seed: int,
    templates: int,
    patients: int,
    segmentation: str = SEGMENTATION,
    pipeline: str | None = None,
    patient_values: dict | None = None,
) -> tuple[dict, dict]:
    """Template and patient scenes of cohort ``seed``, prepared once into ``cache``;
    ``patient_values`` sets ``phantom.patient`` parameters (``bmode=false``, for true masks)."""
    c = Cohort.of(
        seed,
        templates,
        patients,
        methods=(),
        segmentations=(segmentation,),
        pipeline=pipeline,
        patient_values=patient_values or {},
    )
    out_t, out_p = {}, {}
    for kind, seeds, make, out in (
        ("template", c.templates, lambda s: prepare_template(c, s), out_t),
        ("patient", c.patients, lambda s: prepare_patient(c, s, segmentation), out_p),
    ):
        for s in seeds:
            folder = cache / (
                f"{kind}-{s}" if kind == "template" else f"patient-{s}-{segmentation}"
            )
            if not (folder / "scene.json").is_file():
                Scene(list(make(s)["nodes"])).save(folder, replace=True)
            out[s] = Scene.load(folder)
    return out_t, out_p


def crop_partial(scene: Scene, share: float) -> None:
    """Keep the patient points on the sternal ``share`` of each cartilage, and the sternum."""
    truth = scene.get("gt_cartilage_surface").data
    names = {int(k): v for k, v in (s.split(":", 1) for s in truth.field_data["label_names"])}
    sternum = [v for v, n in names.items() if n == "sternum"]
    keep_truth = np.isin(truth.point_data["label"], sternum) | (
        np.asarray(truth.point_data["fraction"]) <= share
    )
    node = scene.get("us_points")
    cloud = node.data.copy()
    nearest = cKDTree(np.asarray(truth.points)).query(np.asarray(cloud.points))[1]
    cloud = cloud.extract_points(keep_truth[nearest], adjacent_cells=False).cast_to_poly_points()
    scene.add(Node(node.id, node.kind, cloud, node.frame, dict(node.meta)))


def _keys(surface: Any, mask: np.ndarray, mirror: bool = False) -> np.ndarray:
    """A true surface's points as (fraction, angle) coordinates that match across surfaces."""
    frac = np.asarray(surface.point_data["fraction"])[mask]
    angle = np.asarray(surface.point_data["angle"])[mask] * (-1 if mirror else 1)
    return np.column_stack([100 * frac, 10 * np.cos(angle), 10 * np.sin(angle)])


def true_pairs(
    a: Any, b: Any, left_right: bool = False, side: str = ""
) -> tuple[np.ndarray, np.ndarray]:
    """Matching points of two phantom true surfaces (same cartilage, fraction and angle), of
    every cartilage or of one ``side`` ("L", "R"); with ``left_right``, of one surface's left
    cartilages and their mirror partners on the right."""
    na, nb = label_names(a), label_names(b)
    side = "L" if left_right else side
    src, dst = [], []
    for value, name in na.items():
        if not name[1:].isdigit() or (side and name[0] != side):
            continue
        partner = "R" + name[1:] if left_right else name
        match = [v for v, n in nb.items() if n == partner]
        if not match:
            continue
        ma, mb = a.point_data["label"] == value, b.point_data["label"] == match[0]
        idx = cKDTree(_keys(b, mb, left_right)).query(_keys(a, ma))[1]
        src.append(np.asarray(a.points)[ma])
        dst.append(np.asarray(b.points)[mb][idx])
    return np.concatenate(src), np.concatenate(dst)


def _similarity(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The 4 x 4 similarity (rotation, one scale, translation) minimising the squared distance
    source -> target (rows pair): open3d's Umeyama estimate."""
    import open3d as o3d

    def cloud(pts: np.ndarray) -> o3d.geometry.PointCloud:
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, float)))

    rows = np.arange(len(source), dtype=np.int32)
    pairs = o3d.utility.Vector2iVector(np.c_[rows, rows])
    fit = o3d.pipelines.registration.TransformationEstimationPointToPoint(with_scaling=True)
    return np.asarray(fit.compute_transformation(cloud(source), cloud(target), pairs))


def _affine(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The 4 x 4 affine map minimising the squared distance source -> target (rows pair)."""
    m = np.eye(4)
    m[:3] = np.linalg.lstsq(np.c_[source, np.ones(len(source))], target, rcond=None)[0].T
    return m


def truth_checks(template: Scene, patient: Scene, alignment: dict) -> dict[str, float]:
    """What the truth says of a pair: the waypoint error of the best rigid fit (least squares
    on the matching points of the true surfaces), of the best rigid fit of each side alone
    (each side's waypoints by its own cartilages' fit: what an alignment per costal arch could
    reach), likewise of each side's best similarity (one scale more) and best affine map, and
    how far (degrees) each of the alignment's symmetry planes is from the plane the
    surface's left and right partners define."""
    ta = template.get("template_gt_cartilage_surface").data
    pa = patient.get("gt_cartilage_surface").data
    wt = {w.id: w.position for w in template.get("template_gt_waypoints").data.waypoints}
    wp = {w.id: w.position for w in patient.get("gt_waypoints").data.waypoints}
    out = {}
    for key, sides, fit in (
        ("best_rigid_mm", ("",), kabsch),
        ("best_rigid_per_side_mm", ("L", "R"), kabsch),
        ("best_similarity_per_side_mm", ("L", "R"), _similarity),
        ("best_affine_per_side_mm", ("L", "R"), _affine),
    ):
        err = []
        for side in sides:
            m = fit(*true_pairs(ta, pa, side=side))
            err += [
                np.linalg.norm(m[:3, :3] @ wt[k] + m[:3, 3] - wp[k])
                for k in wt
                if k in wp and k.startswith(side)
            ]
        out[key] = float(np.mean(err))
    for key, surface in (("template_plane", ta), ("patient_plane", pa)):
        if key in alignment:
            left, right = true_pairs(surface, surface, left_right=True)
            normal = np.linalg.svd(left - right, full_matrices=False)[2][0]
            cos = abs(float(np.dot(normal, alignment[key][:3])))
            out[f"{key}_deg"] = float(np.degrees(np.arccos(min(1.0, cos))))
    return out


def centre_lines(surface: Any) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each cartilage's centre line on a phantom true surface (the mean point of each ring of
    one ``fraction``, from the sternal end outwards) and its arc length (mm) at each point."""
    pts, label = np.asarray(surface.points), np.asarray(surface.point_data["label"])
    fraction = np.asarray(surface.point_data["fraction"])
    out = {}
    for value, name in label_names(surface).items():
        if not name[1:].isdigit():
            continue
        sel = label == value
        line = np.array([pts[sel][fraction[sel] == f].mean(0) for f in np.unique(fraction[sel])])
        out[name] = line, np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))]
    return out


def length_change(template: Scene, patient: Scene) -> dict[str, tuple[float, np.ndarray]]:
    """For each true waypoint: how far (mm, + lateral) the change in length of the two
    cartilages bounding its space moves it along them from where a registration that kept the
    template's lengths would put it (each cartilage stretched evenly from its sternal end), and
    the patient's lateral direction along those cartilages there."""
    lines_t = centre_lines(template.get("template_gt_cartilage_surface").data)
    lines_p = centre_lines(patient.get("gt_cartilage_surface").data)
    true = patient.get("gt_waypoints").data.by_id()
    out = {}
    for w in template.get("template_gt_waypoints").data.waypoints:
        names = [w.side + k for k in w.space.split("-")]
        names = [n for n in names if n in lines_t and n in lines_p]
        if not names or w.id not in true:
            continue
        shift, lateral = [], np.zeros(3)
        for n in names:
            (line_t, arc_t), (line_p, arc_p) = lines_t[n], lines_p[n]
            i = int(np.argmin(np.linalg.norm(line_t - w.position, axis=1)))
            shift.append((arc_p[-1] / arc_t[-1] - 1) * arc_t[i])
            j = int(np.argmin(np.linalg.norm(line_p - true[w.id].position, axis=1)))
            step = line_p[min(j + 1, len(line_p) - 1)] - line_p[max(j - 1, 0)]
            lateral += step / np.linalg.norm(step)
        out[w.id] = float(np.mean(shift)), lateral / np.linalg.norm(lateral)
    return out


def run_pair(
    registry: Registry,
    template: Scene,
    patient: Scene,
    methods: list[str],
    sets: list[str],
    pipeline: str | None = None,
) -> dict[str, Any]:
    """The alignment, then every method from it, transferred and scored."""
    scene = Scene([*template, *patient])
    default = load_pipeline(pipeline)
    config = apply_overrides(default, sets)
    align = [s for s in config.steps if s.stage == "alignment"]
    record = Runner(registry, PipelineConfig(name="pair", steps=align)).run(scene)[0]
    out: dict[str, Any] = {"alignment": jsonable(record.diagnostics)}
    out["truth"] = truth_checks(template, patient, out["alignment"])
    change = length_change(template, patient)
    for method in methods:
        run = Scene(list(scene))
        swap = {} if method == ALIGNMENT_ONLY else {"registration": method}
        steps = apply_overrides(default, sets, swap).steps  # sets after the swap
        chain = [s for s in steps if s.stage in PAIR_STAGES[1:]]
        if method == ALIGNMENT_ONLY:
            chain = chain[1:]
            aligned = run.get("alignment")
            moved = run.get("cartilage_points").data.copy()
            moved.points = aligned.data.apply(np.asarray(moved.points))
            run.add(Node("transform", "transform", aligned.data, "none", {}))
            run.add(Node("registered_points", "points", moved, "patient"))
        Runner(registry, PipelineConfig(name="pair", steps=chain)).run(run)
        table = run.get("evaluation").data
        path = {w.id: w for w in run.get("patient_waypoints").data.waypoints}
        true = patient.get("gt_waypoints").data.by_id()
        rows = []
        for r in table["waypoints"]:
            w = path[r["id"]]
            pose = {
                "position": w.position.tolist(),
                "direction": None if w.direction is None else w.direction.tolist(),
                "aperture": w.attrs.get("aperture"),
            }
            if w.direction is not None and "aperture" in w.attrs:  # along, across, depth
                frame = probe_frame(w.direction, np.asarray(w.attrs["aperture"]))
                pose["error_probe_mm"] = (frame @ (w.position - true[w.id].position)).tolist()
            if w.id in change:  # along the cartilages, + lateral; the length change's share
                shift, lateral = change[w.id]
                pose["length_change_mm"] = shift
                pose["error_lateral_mm"] = float(lateral @ (w.position - true[w.id].position))
            rows.append({**r, **pose, "flags": w.attrs.get("flags", []), "attrs": _plain(w.attrs)})
        out[method] = {"mean_mm": table["path_error_mm"]["mean"], "waypoints": rows}
    return out


def _plain(attrs: dict) -> dict:
    """The attributes JSON keeps: numbers, strings and lists of numbers (``shift_mm``)."""

    def plain(v: Any) -> bool:
        if isinstance(v, list):
            return all(isinstance(x, (int, float)) for x in v)
        return isinstance(v, (int, float, str, bool, type(None)))

    return {k: v for k, v in attrs.items() if plain(v)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="3,4", help="cohort seeds, comma-separated")
    ap.add_argument("--templates", type=int, default=5)
    ap.add_argument("--patients", type=int, default=2)
    ap.add_argument("--cache", default="cohorts", help="folder of prepared scenes")
    ap.add_argument("--methods", default=ALIGNMENT_ONLY)
    ap.add_argument("--set", action="append", default=[], metavar="STEP.PARAM=VALUE")
    ap.add_argument("--segmentation", default=SEGMENTATION, help="us_segmentation method")
    ap.add_argument(
        "--patient-set", action="append", default=[], metavar="PARAM=VALUE", help="phantom.patient"
    )
    ap.add_argument("--pipeline", help="pipeline TOML file (default: the shipped one)")
    ap.add_argument("--partial", type=float, help="sternal share of each cartilage seen")
    ap.add_argument("--json", help="write every pair's result here")
    ap.add_argument(
        "--threads", type=int, default=1, help="numeric threads (ribpath benchmark's default)"
    )
    a = ap.parse_args()
    # parallel reductions (BLAS, OpenMP) round by their thread count: pinned as the benchmark
    # pins its tasks', the figures are the benchmark's own; torch, imported later by CUS-Net,
    # reads the same variables
    threadpool_limits(a.threads)
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = str(a.threads)
    registry = Registry()
    methods = a.methods.split(",")
    results = []
    for seed in (int(s) for s in a.seeds.split(",")):
        templates, patients = prepared(
            FsPath(a.cache) / f"seed-{seed}",
            seed,
            a.templates,
            a.patients,
            a.segmentation,
            a.pipeline,
            parse_sets(a.patient_set),
        )
        for t, tp in templates.items():
            for p, pp in patients.items():
                if a.partial is not None:
                    pp = Scene(list(pp))
                    crop_partial(pp, a.partial)
                r = run_pair(registry, tp, pp, methods, a.set, a.pipeline)
                results.append({"seed": seed, "template": t, "patient": p, **r})
                line = "  ".join(f"{m} {r[m]['mean_mm']:6.2f}" for m in methods)
                print(f"{seed} {t} {p}  {line}", flush=True)
    print(
        "\n| method | mean (mm) | pairs > 4 mm | max pair | in window | in window where the "
        "truth is | truly off / flagged | truly in / flagged (false alarms) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for m in methods:
        means = np.array([r[m]["mean_mm"] for r in results])
        rows = [w for r in results for w in r[m]["waypoints"]]
        off = [w for w in rows if w.get("window") in ("outside", "unknown")]
        flagged = sum(w["safe"] is False for w in off)
        good = [w for w in rows if w.get("window") == "in"]
        alarms = sum(w["safe"] is False for w in good)
        truly = [w for w in rows if w.get("truth_window") == "in"]
        where = sum(w["window"] == "in" for w in truly)
        print(
            f"| {m} | {means.mean():.2f} | {(means > 4).sum()} | {means.max():.2f} | "
            f"{len(good) / max(len(rows), 1):.1%} | {where} of {len(truly)} | "
            f"{len(off)} / {flagged} | {len(good)} / {alarms} |"
        )
    print("\nout of the window where the truth is in it, by waypoint (the five most missed):")
    for m in methods:
        truly = [w for r in results for w in r[m]["waypoints"] if w.get("truth_window") == "in"]
        total = Counter(w["id"] for w in truly)
        missed = Counter(w["id"] for w in truly if w["window"] != "in")
        shown = [f"{i} {n} of {total[i]}" for i, n in missed.most_common(5)]
        print(f"  {m}: {missed.total()} missed; " + (", ".join(shown) or "none"))
    print("\nmean |error| in the probe's frame (mm): along the space, across it, in depth")
    for m in methods:
        probe = np.abs(
            [
                w["error_probe_mm"]
                for r in results
                for w in r[m]["waypoints"]
                if "error_probe_mm" in w
            ]
        )
        if len(probe):
            print(f"  {m}: " + ", ".join(f"{v:.2f}" for v in probe.mean(axis=0)))
    print(
        "\nalong the cartilages: error (+ lateral) = slope x the shift their change in length "
        "makes + offset (slope -1: the template's lengths kept, 0: the patient's followed)"
    )
    for m in methods:
        pairs = [
            (w["length_change_mm"], w["error_lateral_mm"])
            for r in results
            for w in r[m]["waypoints"]
            if "length_change_mm" in w
        ]
        if len(pairs) > 2:
            shift, err = np.array(pairs).T
            slope, offset = np.polyfit(shift, err, 1)
            print(
                f"  {m}: slope {slope:+.2f}, offset {offset:+.2f} mm, correlation "
                f"{np.corrcoef(shift, err)[0, 1]:+.2f} (shift mean {shift.mean():+.2f}, SD "
                f"{shift.std():.2f} mm, "
                f"{len(pairs)} waypoints)"
            )
    print("\nunsafe by one flag alone (truly off / truly in the window):")
    for m in methods:
        alone: dict[str, list[int]] = {}
        for r in results:
            for w in r[m]["waypoints"]:
                reasons = UNSAFE & set(w["flags"])
                if w["safe"] is False and len(reasons) == 1:
                    counts = alone.setdefault(reasons.pop(), [0, 0])
                    counts[int(w.get("window") == "in")] += 1
        line = ", ".join(f"{f} {c[0]} / {c[1]}" for f, c in sorted(alone.items()))
        print(f"  {m}: {line or 'none'}")
    truth = [r["truth"] for r in results]
    best = {k: np.mean([t[k] for t in truth]) for k in truth[0] if k.startswith("best_")}
    print(
        f"\nbest rigid fit to the true surfaces: {best['best_rigid_mm']:.2f} mm at the "
        f"waypoints, each side alone {best['best_rigid_per_side_mm']:.2f}; each side's best "
        f"similarity {best['best_similarity_per_side_mm']:.2f}, affine map "
        f"{best['best_affine_per_side_mm']:.2f}"
    )
    for key in ("template_plane_deg", "patient_plane_deg"):
        values = [t[key] for t in truth if key in t]
        if values:
            print(f"{key[:-4]} off the true one: max {max(values):.2f} deg")
    if a.json:
        FsPath(a.json).write_text(json.dumps(results, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
