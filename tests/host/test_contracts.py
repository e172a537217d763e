"""Architecture rules: every hook documented, plugins independent, host knows no plugin."""

from __future__ import annotations

import inspect
import re
import subprocess
import sys
import tomllib
from pathlib import Path

from ribpath import hookspecs

ROOT = Path(__file__).resolve().parents[2]


def test_every_hookspec_has_a_section_in_the_plugin_guide():
    guide = (ROOT / "docs" / "plugin-guide.md").read_text(encoding="utf-8")
    headings = set(re.findall(r"^### `(\w+)`", guide, flags=re.M))
    specs = {
        n for n, f in inspect.getmembers(hookspecs, inspect.isfunction) if n.startswith("ribpath_")
    }
    assert specs, "no hookspecs found"
    assert specs <= headings, f"undocumented hooks: {sorted(specs - headings)}"


def test_every_plugin_is_in_the_import_contracts_and_they_hold():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    plugins = {p.name for p in (ROOT / "plugins").iterdir() if (p / "__init__.py").is_file()}
    contracts = config["tool"]["importlinter"]["contracts"]
    independent = next(c for c in contracts if c["type"] == "independence")
    forbidden = next(c for c in contracts if c["type"] == "forbidden")
    assert plugins == set(independent["modules"]) == set(forbidden["forbidden_modules"])
    entry_points = set(config["project"]["entry-points"]["ribpath"].values())
    assert plugins == entry_points, "every plugin package is registered as an entry point"
    lint = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run(
        [str(lint)], cwd=ROOT, capture_output=True, text=True, encoding="utf-8", timeout=300
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_no_host_module_names_a_method_id():
    """The host knows stages and ports, never which plugin implements them."""
    from ribpath.registry import Registry

    ids = set(Registry().methods)
    for module in (ROOT / "platform" / "ribpath").rglob("*.py"):
        text = module.read_text(encoding="utf-8")
        named = {i for i in ids if f'"{i}"' in text or f"'{i}'" in text}
        assert not named, f"{module.relative_to(ROOT)} names {sorted(named)}"
