"""The ``ribpath`` command line: the host's commands; plugins add more through ``ribpath_cli``."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import traceback
from pathlib import Path as FsPath
from typing import Any, NoReturn

from rich.console import Console

from ribpath import __version__, toolkit_log
from ribpath.errors import RibpathError
from ribpath.hookspecs import Commands, Handler
from ribpath.outputs import claim, refuse_inside, write_json
from ribpath.registry import ENV_PLUGINS, Registry, params_schema, plugin_filter

console = Console(stderr=True, highlight=False, soft_wrap=True)
FORCE_HELP = "replace a scene this command did not write (files it does not list are kept)"


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (the usage stays available through --help)."""

    def error(self, message: str) -> NoReturn:
        console.print(f"error: {self.prog}: {message} (see {self.prog} --help)", markup=False)
        raise SystemExit(2)


# ------------------------------------------------------------------ commands


def cmd_plugins(args: argparse.Namespace, registry: Registry) -> int:
    rows = [
        {
            "id": m.id,
            "stage": m.stage,
            "plugin": m.plugin,
            "version": m.version,
            "summary": m.summary,
            "params": params_schema(m.params) if args.json else None,
        }
        for m in registry.methods.values()
    ]
    if args.json:
        plugins = [p.__dict__ for p in registry.plugins.values()]
        print(json.dumps({"plugins": plugins, "methods": rows}, indent=1, default=str))
        return 0
    from rich.table import Table

    table = Table("id", "stage", "plugin", "version", "summary")
    for r in rows:
        table.add_row(r["id"], r["stage"], r["plugin"], r["version"], r["summary"])
    Console().print(table)
    return 0


def cmd_run(args: argparse.Namespace, registry: Registry) -> int:
    from ribpath.inputs import import_scene, load_patient, load_template
    from ribpath.pipeline import Runner, apply_overrides, load_pipeline, run_summary
    from ribpath.render.report import write_report
    from ribpath.scene import Scene

    swaps = {
        k: v
        for k, v in (
            ("registration", args.registration),
            ("us_segmentation", args.segmentation),
            ("ct_extraction", args.ct),
        )
        if v
    }
    scene = Scene()
    template = load_template(args.template, args.template_labels, args.series)
    import_scene(scene, template, prefix_ground_truth="template_")
    if args.patient:
        import_scene(scene, load_patient(args.patient, args.config, args.reference))
    config = apply_overrides(load_pipeline(args.pipeline), args.set, swaps)
    runner = Runner(registry, config, until=args.until)
    out = FsPath(args.output)
    inputs = [args.template, args.patient, args.template_labels, args.config]
    with claim(out, inputs), console.status("running") as status:
        runner.on_step = lambda step, method: status.update(f"step {step}: {method}")
        runner.run(scene, out / "scene", replace=args.force)
        report = write_report(
            scene, registry, out / "report.html", title="ribpath run", replace=args.force
        )
    summary = run_summary(scene)
    if args.json:
        write_json(args.json, summary)
    console.print(f"scene: {out / 'scene'}  report: {report}")
    err = summary.get("path_error_mm")
    if err:
        console.print(f"path error: {err['mean']:.2f} ± {err['sd']:.2f} mm (max {err['max']:.2f})")
    return 0


def cmd_register(args: argparse.Namespace, registry: Registry) -> int:
    from ribpath.inputs import read_initial, read_points
    from ribpath.pipeline import jsonable, parse_sets
    from ribpath.scene import Node, Provenance, Scene

    refuse_inside(args.output, [args.moving, args.fixed, args.initial])
    method = registry.method(args.method, stage="registration")
    params = registry.make_params(method, parse_sets(args.set), "register")
    moving, fixed = read_points(args.moving), read_points(args.fixed)
    inputs = {"moving": moving, "fixed": fixed}
    if args.initial:
        inputs["initial"] = read_initial(args.initial)
    with console.status(f"registering with {method.id}"):
        out, seconds = registry.run_method(method, inputs, params, "register")
    prov = Provenance.of(method, params, seconds, ["moving", "fixed"])
    meta = {"from": "template", "to": "patient"}
    scene = Scene(
        [
            Node("moving", "points", moving, "template", {"source": str(args.moving)}),
            Node("fixed", "points", fixed, "patient", {"source": str(args.fixed)}),
            Node("transform", "transform", out["transform"], "none", meta, prov),
            Node("registered_points", "points", out["moved"], "patient", {}, prov),
        ]
    )
    scene.meta["register"] = jsonable(out.get("diagnostics", {}))
    with claim(args.output, [args.moving, args.fixed, args.initial]):
        scene.save(args.output, replace=args.force)
    diag = out.get("diagnostics", {})
    summary = {
        "method": method.id,
        "seconds": round(seconds, 4),
        "iterations": diag.get("iterations"),
        "points_moving": moving.n_points,
        "points_fixed": fixed.n_points,
        "diagnostics": jsonable(diag),
    }
    if args.json:
        write_json(args.json, summary)
    console.print(f"{method.id}: {seconds:.2f} s, wrote {args.output}")
    return 0


def cmd_report(args: argparse.Namespace, registry: Registry) -> int:
    from ribpath.render.report import write_report
    from ribpath.scene import Scene

    refuse_inside(args.output, [args.scene])
    scene = Scene.load(args.scene)
    with console.status("rendering"):
        path = write_report(
            scene, registry, args.output, f"ribpath report: {args.scene}", args.force
        )
    console.print(f"wrote {path}")
    return 0


def cmd_validate(args: argparse.Namespace, registry: Registry) -> int:
    from ribpath.scene import Scene

    scene = Scene.load(args.scene)
    run = scene.meta.get("run") or {}
    done, planned = run.get("done", []), run.get("planned", [])
    if planned and len(done) < len(planned):
        last = f"after step '{done[-1]}'" if done else "before its first step"
        print(
            f"{args.scene}: valid but incomplete: its run stopped {last} "
            f"({len(done)} of {len(planned)} steps)"
        )
        return 1
    print(f"{args.scene}: valid scene, {len(scene)} nodes ({', '.join(scene.ids)})")
    return 0


def build_parser(registry: Registry) -> argparse.ArgumentParser:
    parser = _Parser(
        prog="ribpath",
        description="Map an intercostal US scanning path from a CT template "
        "onto a patient by registering costal-cartilage point clouds.",
    )
    parser.add_argument("--version", action="version", version=f"ribpath {__version__}")
    parser.add_argument(
        "--plugins",
        help=f"limit plugins: a,b loads only a and b; --plugins=-c leaves c out (as {ENV_PLUGINS})",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups: dict[str, Any] = {}
    for name, help_ in (
        ("phantom", "make synthetic template/patient scenes"),
        ("train", "train a method's model"),
    ):
        g = sub.add_parser(name, help=help_, description=help_)
        groups[name] = g.add_subparsers(dest=f"{name}_command", metavar="WHAT")
        g.set_defaults(handler=_group_help(g, name))
    commands = Commands(sub, groups)

    p = commands.add("plugins", "list installed plugins and methods", cmd_plugins)
    p.set_defaults(reads_data=False)  # so the toolkits need not load
    p.add_argument("--json", action="store_true", help="machine-readable output")

    p = commands.add("run", "run the chain on a template and a patient", cmd_run)
    p.add_argument("--template", required=True, help="scene folder, CT file or DICOM folder")
    p.add_argument(
        "--patient", help="scene folder or PLUS recording (.igs.mha/.seq.mha, .mhd, .seq.nrrd)"
    )
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--pipeline", help="pipeline TOML (default: the shipped one)")
    p.add_argument("--registration", help="registration method id")
    p.add_argument("--segmentation", help="us_segmentation method id")
    p.add_argument("--ct", help="ct_extraction method id (e.g. ct.labelmap)")
    p.add_argument(
        "--template-labels",
        metavar="LABELMAP",
        help="label map of the template CT: TotalSegmentator's multi-label NIfTI or its folder "
        "of masks, or a Slicer .seg.nrrd (used by ct.labelmap)",
    )
    p.add_argument("--series", metavar="UID", help="DICOM series of the template to read")
    p.add_argument(
        "--config", metavar="XML", help="PLUS configuration of the patient recording (calibration)"
    )
    p.add_argument(
        "--reference", default="Reference", help="reference frame of the recording (PLUS's)"
    )
    p.add_argument("--until", help="stop after this stage")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--set", action="append", default=[], metavar="STEP.PARAM=VALUE")
    p.add_argument("--json", metavar="FILE", help="write a summary JSON")

    p = commands.add(
        "register", "register two point sets with any registration method", cmd_register
    )
    p.add_argument("moving", help="moving points (.vtp/.ply/.txt/.npy)")
    p.add_argument("fixed", help="fixed points (.vtp/.ply/.txt/.npy)")
    p.add_argument("--method", required=True, help="registration method id")
    p.add_argument("-o", "--output", required=True, help="output scene folder")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument(
        "--initial",
        metavar="TRANSFORM",
        help="known starting pose: an ITK/Slicer linear transform file (resampling direction, "
        "fixed -> moving, as ITK and Slicer write it)",
    )
    p.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE")
    p.add_argument("--json", metavar="FILE", help="write a summary JSON")

    p = commands.add("report", "render a scene into one HTML file", cmd_report)
    p.add_argument("scene")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--force", action="store_true", help="replace a file that is not a report")

    p = commands.add(
        "validate", "check a scene folder (manifest, paths, hashes, contents)", cmd_validate
    )
    p.add_argument("scene")

    for impl in registry.pm.hook.ribpath_cli.get_hookimpls():
        try:
            impl.function(commands=commands)
        except RibpathError:
            raise
        except Exception as exc:
            raise RibpathError(
                f"plugin '{impl.plugin_name}' failed adding commands: {type(exc).__name__}: {exc}"
            ) from None
    return parser


def _group_help(parser: argparse.ArgumentParser, name: str) -> Handler:
    def handler(args: argparse.Namespace, registry: Registry) -> int:
        parser.print_help(sys.stderr)
        if not parser._subparsers or not getattr(args, f"{name}_command", None):
            console.print(f"ribpath {name}: choose a sub-command (installed plugins add them)")
        return 2

    return handler


def _plugins_flag(argv: list[str]) -> str | None:
    for i, a in enumerate(argv):
        if a == "--plugins" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--plugins="):
            return a.split("=", 1)[1]
    return None


def _terminate(signum: int, frame: Any) -> NoReturn:
    raise KeyboardInterrupt("(terminated)")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        flag = _plugins_flag(argv)
        if flag is not None:
            only, exclude = plugin_filter(flag)
            registry = Registry(only=only, exclude=exclude)
        else:
            registry = Registry()
        parser = build_parser(registry)
        args = parser.parse_args(argv)
        if not getattr(args, "handler", None):
            parser.print_help()
            return 2
        if getattr(args, "reads_data", True):
            toolkit_log.install()
        # like Ctrl-C from here on: saves clean up, locks release. Not while the plugins import:
        # an exception raised inside a C extension's import can crash the interpreter, and
        # nothing is written before the command runs, so the default action (exit) is right
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, _terminate)
        return int(args.handler(args, registry) or 0)
    except RibpathError as exc:
        console.print(f"error: {exc}", markup=False, style="red", soft_wrap=True)
        return 1
    except KeyboardInterrupt as exc:
        console.print(f"interrupted {exc}".strip(), markup=False)
        return 130
    except Exception as exc:  # one line, not a traceback, unless asked for
        if os.environ.get("RIBPATH_DEBUG"):
            traceback.print_exc()
        where = traceback.extract_tb(exc.__traceback__)[-1]
        console.print(
            f"error: internal error {type(exc).__name__}: {exc} (at {FsPath(where.filename).name}:"
            f"{where.lineno}; set RIBPATH_DEBUG=1 for the traceback)",
            markup=False,
            soft_wrap=True,
        )
        return 1


def run() -> NoReturn:
    """The ``ribpath`` command: ``main``, then exit with its code.

    After an interrupt (130) the process ends at once: the run has unwound and cleaned up by
    then. An interrupt that passed through Python code a C extension runs itself (PyRun_*)
    leaves CPython's "unhandled interrupt" flag set however it was handled, and a normal exit
    would then end the process by its own SIGINT (-2) instead of 130; nor are idle worker
    threads of a thread pool waited for."""
    code = main()
    if code == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    run()
