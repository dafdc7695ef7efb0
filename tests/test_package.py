"""The install (issue 12): one import package of ours in site-packages, holding every part of the tree."""

from __future__ import annotations

import importlib
import importlib.metadata
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _editable() -> bool:
    direct = importlib.metadata.distribution("swarm").read_text("direct_url.json")
    return bool(direct) and json.loads(direct).get("dir_info", {}).get("editable", False)


def test_every_subpackage_of_the_tree_is_installed():
    """Each folder with an ``__init__.py`` under swarm/ (and the mapped shells) is in the installed package, and
    is what ``swarm.<name>`` imports."""
    if _editable():
        pytest.skip("an editable install maps the tree; the check is for a real install (CI's)")
    names = [p.parent.name for p in (REPO / "swarm").glob("*/__init__.py")] + ["agents", "world", "coordinator"]
    installed = {f.as_posix() for f in importlib.metadata.distribution("swarm").files or []}
    for name in names:
        assert f"swarm/{name}/__init__.py" in installed, name
        where = Path(importlib.import_module(f"swarm.{name}").__file__ or "")
        assert where.parent.parent == Path(importlib.import_module("swarm").__file__ or "").parent, where


def test_site_packages_holds_one_package_of_ours():
    if _editable():
        pytest.skip("an editable install maps the tree; the check is for a real install (CI's)")
    files = importlib.metadata.distribution("swarm").files or []
    tops = {f.parts[0] for f in files if f.parts[0] not in ("..",)}  # ../../bin/swarm: the entry point
    assert tops == {"swarm", f"swarm-{importlib.metadata.version('swarm')}.dist-info"}, tops


def test_everything_a_command_imports_is_a_dependency_of_the_plain_install():
    """Issue 32: `swarm replay` failed on the README's install (`No module named 'mcap'`: it was only in the test
    extra). Every module the package imports, at the top or inside a function, is the standard library's, ours,
    or a distribution the plain install requires."""
    import ast
    import re
    import sys

    required = set()
    for requirement in importlib.metadata.requires("swarm") or []:
        if "extra ==" not in requirement:
            required.add(re.split(r"[\s<>=!~;\[]", requirement, maxsplit=1)[0].lower().replace("_", "-"))
    providers = importlib.metadata.packages_distributions()
    missing = {}
    for folder in ("swarm", "agents", "world", "coordinator"):
        for path in (REPO / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text("utf-8"))):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top in sys.stdlib_module_names or top in ("swarm", "agents", "world", "coordinator"):
                        continue
                    dists = {d.lower().replace("_", "-") for d in providers.get(top, [top])}
                    if not dists & required:
                        missing.setdefault(top, set()).add(path.relative_to(REPO).as_posix())
    assert not missing, f"imported but not required by the plain install: {missing}"
