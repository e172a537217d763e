"""Plugin discovery (entry points in group ``ribpath``), validation, selection and isolation."""

from __future__ import annotations

import math
import os
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from importlib import metadata
from typing import Any

import numpy as np
import pluggy
from pydantic import BaseModel, ValidationError

from ribpath import hookspecs
from ribpath.errors import DataError, MethodError, ParamsError, PluginError
from ribpath.stages import STAGES, Method, Params

ENV_PLUGINS = "RIBPATH_PLUGINS"
RUN_PATH = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_][\w.]*")
METHOD_ID = re.compile(r"[a-z][a-z0-9_]*(\.[a-z0-9][a-z0-9_-]*)+")


@dataclass(frozen=True)
class PluginInfo:
    name: str
    distribution: str
    version: str


def plugin_filter(spec: str | None) -> tuple[set[str], set[str]]:
    """Parse ``RIBPATH_PLUGINS``: ``a,b`` loads only a and b; ``-c`` leaves c out."""
    items = [s.strip() for s in (spec or "").split(",") if s.strip()]
    return {s for s in items if not s.startswith("-")}, {s[1:] for s in items if s.startswith("-")}


def params_schema(params: type[BaseModel]) -> list[dict[str, Any]]:
    """Name, type, default, bounds and description (with units) of every parameter."""
    rows = []
    for name, f in params.model_fields.items():
        bounds = {
            k: getattr(m, k)
            for m in f.metadata
            for k in ("ge", "gt", "le", "lt")
            if getattr(m, k, None) is not None
        }
        rows.append(
            {
                "name": name,
                "type": getattr(f.annotation, "__name__", str(f.annotation)),
                "default": f.default,
                "bounds": bounds,
                "description": f.description or "",
            }
        )
    return rows


class Registry:
    """The loaded plugins and their methods.

    ``only``/``exclude`` limit which entry points load (default: from ``RIBPATH_PLUGINS``);
    ``plugins`` registers in-process plugin objects too (used by tests and embedding programs).
    """

    def __init__(
        self,
        only: set[str] | None = None,
        exclude: set[str] | None = None,
        plugins: Mapping[str, object] | None = None,
        entry_points: bool = True,
    ) -> None:
        if only is None and exclude is None:
            only, exclude = plugin_filter(os.environ.get(ENV_PLUGINS))
        self.only, self.exclude = set(only or ()), set(exclude or ())
        self.pm = pluggy.PluginManager(hookspecs.PROJECT)
        self.pm.add_hookspecs(hookspecs)
        self.plugins: dict[str, PluginInfo] = {}
        if entry_points:
            self._load_entry_points(only or set(), exclude or set())
        for name, obj in (plugins or {}).items():
            self._register(name, obj, PluginInfo(name, name, "0"))
        self.methods: dict[str, Method] = self._collect_methods()

    def _load_entry_points(self, only: set[str], exclude: set[str]) -> None:
        seen: dict[str, str] = {}
        for ep in metadata.entry_points(group=hookspecs.PROJECT):
            if ep.name in exclude or (only and ep.name not in only):
                continue
            dist = ep.dist.name if ep.dist else "?"
            if ep.name in seen and seen[ep.name] != dist:
                raise PluginError(
                    f"plugin name '{ep.name}' is registered by two distributions: "
                    f"'{seen[ep.name]}' and '{dist}'"
                )
            seen[ep.name] = dist
            if ep.name in self.plugins:
                continue
            try:
                obj = ep.load()
            except Exception as exc:  # an import error of one plugin, reported with its name
                raise PluginError(
                    f"plugin '{ep.name}' ({dist}) failed to load: {type(exc).__name__}: {exc} "
                    f"(leave it out with {ENV_PLUGINS}=-{ep.name})"
                ) from None
            version = ep.dist.version if ep.dist else "0"
            self._register(ep.name, obj, PluginInfo(ep.name, dist, version))

    def _register(self, name: str, obj: object, info: PluginInfo) -> None:
        try:
            self.pm.register(obj, name=name)
        except (ValueError, pluggy.PluginValidationError) as exc:
            raise PluginError(f"plugin '{name}' is invalid: {exc}") from None
        self.plugins[name] = info

    def _collect_methods(self) -> dict[str, Method]:
        methods: dict[str, Method] = {}
        for impl in self.pm.hook.ribpath_methods.get_hookimpls():
            name = impl.plugin_name
            info = self.plugins[name]
            try:
                contributed = impl.function()
            except Exception as exc:
                raise PluginError(
                    f"plugin '{name}': ribpath_methods() raised {type(exc).__name__}: {exc}"
                ) from None
            for m in contributed or []:
                m = self._validated(name, m)
                m = replace(m, plugin=name, version=info.version)
                if m.id in methods:
                    raise PluginError(
                        f"method id '{m.id}' is provided by two plugins: "
                        f"'{methods[m.id].plugin}' and '{name}'"
                    )
                methods[m.id] = m
        return dict(sorted(methods.items()))

    @staticmethod
    def _validated(plugin: str, m: object) -> Method:
        if not isinstance(m, Method):
            raise PluginError(f"plugin '{plugin}': ribpath_methods() returned {m!r}, not a Method")
        if not m.id or not METHOD_ID.fullmatch(m.id):
            raise PluginError(f"plugin '{plugin}': method id {m.id!r} must look like 'stage.name'")
        if m.stage not in STAGES:
            raise PluginError(
                f"plugin '{plugin}': method '{m.id}' names unknown stage {m.stage!r} "
                f"(stages: {', '.join(STAGES)})"
            )
        if not (isinstance(m.params, type) and issubclass(m.params, Params)):
            raise PluginError(
                f"plugin '{plugin}': method '{m.id}' params must subclass ribpath.Params"
            )
        if not (callable(m.run) or (isinstance(m.run, str) and RUN_PATH.fullmatch(m.run))):
            raise PluginError(
                f"plugin '{plugin}': method '{m.id}' run must be a function or an import path "
                f"'package.module:function', got {m.run!r}"
            )
        return m

    # ------------------------------------------------------------ selection
    def method(self, method_id: str, stage: str | None = None) -> Method:
        """The method with exactly this id (and of this stage, when given)."""
        m = self.methods.get(method_id)
        if m is None:
            ids = [i for i, x in self.methods.items() if stage is None or x.stage == stage]
            hint = f"installed{' for ' + stage if stage else ''}: {', '.join(ids) or 'none'}"
            raise PluginError(f"no method '{method_id}' is installed ({hint})")
        if stage is not None and m.stage != stage:
            raise PluginError(f"method '{method_id}' implements stage '{m.stage}', not '{stage}'")
        return m

    @staticmethod
    def make_params(method: Method, values: Mapping[str, Any], where: str) -> Params:
        """Validate ``values`` against the method's params model; one line on error."""
        try:
            return method.params(**dict(values))
        except ValidationError as exc:
            err = exc.errors()[0]
            name = ".".join(str(p) for p in err["loc"])
            raise ParamsError(f"{where}.{name}: {err['msg']} (method '{method.id}')") from None

    # ------------------------------------------------------------ isolation
    def run_method(
        self, method: Method, inputs: Mapping[str, Any], params: Params, step: str
    ) -> tuple[dict[str, Any], float]:
        """Run a method, isolating the host from it; returns (outputs, seconds).

        Anything the method raises (``SystemExit`` included), a non-dict result, a missing or
        unknown output, or invalid data (NaN points, wrong types) becomes a ``MethodError``
        naming plugin, method, step and cause. ``KeyboardInterrupt`` still stops the host.
        """

        def fail(cause: str) -> MethodError:
            return MethodError(plugin=method.plugin, method=method.id, step=step, cause=cause)

        from ribpath.scene.storage import validate  # the toolkits load when a method runs

        start = time.perf_counter()
        try:
            out = method.load()(inputs, params)
        except KeyboardInterrupt:
            raise KeyboardInterrupt(
                f"step '{step}': method '{method.id}' (plugin '{method.plugin}')"
            ) from None
        except SystemExit as exc:
            raise fail(f"called sys.exit({exc.code!r})") from None
        except Exception as exc:
            raise fail(f"{type(exc).__name__}: {exc}") from exc
        seconds = time.perf_counter() - start
        if not isinstance(out, dict):
            raise fail(f"returned {type(out).__name__}, expected a dict of outputs")
        stage = STAGES[method.stage]
        allowed = set(stage.outputs) | {"metrics", "diagnostics", "meta"}
        if stage.name == "source":
            allowed.add("nodes")
        unknown = set(out) - allowed
        if unknown:
            raise fail(f"returned unknown outputs {sorted(unknown)} (allowed: {sorted(allowed)})")
        for port_name, port in stage.outputs.items():
            if port_name not in out:
                if not port.optional:
                    raise fail(f"did not return required output '{port_name}'")
                continue
            try:
                validate(port.kind, out[port_name], out.get("meta", {}).get(port_name, {}))
            except DataError as exc:
                raise fail(f"output '{port_name}' is invalid: {exc}") from None
        for key in ("metrics", "diagnostics"):
            if key in out:
                _check_numbers(out[key], key, fail)
        return out, seconds


def _check_numbers(values: Any, key: str, fail: Any) -> None:
    if not isinstance(values, dict):
        raise fail(f"'{key}' must be a dict")
    for k, v in values.items():
        if isinstance(v, float | np.floating) and not math.isfinite(float(v)):
            raise fail(f"{key} '{k}' is {v}")
