"""Plugin contract: validation at load, selection by exact id, isolation of failing methods."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import pyvista as pv

from ribpath import Method, Params, hookimpl
from ribpath.errors import MethodError, PluginError
from ribpath.registry import Registry, plugin_filter
from tests.plugins.fake_plugins import BASIC, BROKEN, plugin


def test_builtin_methods_come_from_entry_points():
    reg = Registry(only=set(), exclude=set())
    m = reg.method("registration.icp", stage="registration")
    assert m.plugin == "ribpath_reg_icp" and m.version


def test_opt_out_limits_which_plugins_load(monkeypatch):
    monkeypatch.setenv("RIBPATH_PLUGINS", "-ribpath_reg_icp")
    assert "registration.icp" not in Registry().methods
    monkeypatch.setenv("RIBPATH_PLUGINS", "ribpath_reg_icp")
    assert "registration.icp" in Registry().methods
    assert plugin_filter("a, b,-c") == ({"a", "b"}, {"c"})


def test_a_run_path_is_imported_only_when_the_method_runs():
    lazy = Method("registration.lazy", "registration", Params, "tests.plugins.not_there:run")
    reg = Registry(entry_points=False, plugins={"lazy": plugin(lazy)})  # nothing imported yet
    assert "registration.lazy" in reg.methods
    cloud = pv.PolyData(np.eye(3))
    with pytest.raises(MethodError, match="plugin 'lazy'.*ModuleNotFoundError"):
        reg.run_method(
            reg.methods["registration.lazy"], {"moving": cloud, "fixed": cloud}, Params(), "r"
        )
    assert Method("a.b", "registration", Params, "ribpath.geometry:kabsch").load() is not None


def test_duplicate_ids_name_both_plugins():
    with pytest.raises(PluginError, match="'one' and 'two'"):
        Registry(
            entry_points=False,
            plugins={
                "one": BASIC,
                "two": plugin(
                    Method("ct.test-threshold", "ct_extraction", Params, lambda i, p: {})
                ),
            },
        )


@pytest.mark.parametrize(
    ("method", "message"),
    [
        (Method("", "registration", Params, print), "method id ''"),
        (Method("registration.x", "nonsense", Params, print), "unknown stage 'nonsense'"),
        (Method("registration.x", "registration", dict, print), "must subclass ribpath.Params"),
        (Method("registration.x", "registration", Params, None), "run must be a function"),
        (Method("registration.x", "registration", Params, "no colon"), "run must be a function"),
        ("not a method", "not a Method"),
    ],
)
def test_invalid_methods_are_refused_naming_the_plugin(method, message):
    with pytest.raises(PluginError, match="plugin 'bad'") as err:
        Registry(entry_points=False, plugins={"bad": plugin(method)})
    assert message in str(err.value)


def test_a_hook_that_raises_is_reported_with_its_plugin():
    @hookimpl
    def ribpath_methods():
        raise ImportError("no torch")

    with pytest.raises(PluginError, match="plugin 'sick'.*no torch"):
        Registry(
            entry_points=False, plugins={"sick": SimpleNamespace(ribpath_methods=ribpath_methods)}
        )


def test_selection_is_by_exact_id():
    reg = Registry(entry_points=False, plugins={"basic": BASIC})
    with pytest.raises(PluginError, match="no method 'ct.test'"):
        reg.method("ct.test")
    with pytest.raises(PluginError, match="implements stage 'ct_extraction'"):
        reg.method("ct.test-threshold", stage="registration")


@pytest.mark.parametrize(
    ("method_id", "cause"),
    [
        ("registration.raises", "RuntimeError: boom"),
        ("registration.exits", "called sys.exit(3)"),
        ("registration.wrong-type", "returned list"),
        ("registration.nan", "output 'moved' is invalid: point set holds NaN"),
    ],
)
def test_failing_methods_are_isolated_and_named(method_id, cause):
    reg = Registry(entry_points=False, plugins={"broken": BROKEN})
    cloud = pv.PolyData(np.random.default_rng(0).normal(size=(10, 3)))
    with pytest.raises(MethodError) as err:
        reg.run_method(reg.method(method_id), {"moving": cloud, "fixed": cloud}, Params(), "reg")
    e = err.value
    assert (e.plugin, e.method, e.step) == ("broken", method_id, "reg")
    assert cause in str(e)


def test_params_are_checked_with_bounds_and_unknown_names():
    from ribpath.errors import ParamsError

    reg = Registry(entry_points=False, plugins={"basic": BASIC})
    m = reg.method("ct.test-threshold")
    assert reg.make_params(m, {"threshold_hu": 200}, "ct").threshold_hu == 200
    with pytest.raises(ParamsError, match="ct.threshold_hu"):
        reg.make_params(m, {"threshold_hu": 99999}, "ct")
    with pytest.raises(ParamsError, match="ct.thresold"):
        reg.make_params(m, {"thresold": 1}, "ct")


def test_keyboard_interrupt_stops_the_host_and_names_the_method():
    def interrupted(inputs, p):
        raise KeyboardInterrupt

    reg = Registry(
        entry_points=False,
        plugins={"slow": plugin(Method("registration.slow", "registration", Params, interrupted))},
    )
    with pytest.raises(KeyboardInterrupt, match="'registration.slow' \\(plugin 'slow'\\)"):
        reg.run_method(reg.method("registration.slow"), {}, Params(), "reg")
