"""Every module of the four packages imports, from the distribution that is installed.

With an editable install this only proves that every module imports. When the environment says
the install is a wheel (``MOCAP_EXPECT_INSTALLED=1`` and ``MOCAP_SOURCE_TREE=<repo>``, as
``.ci/run`` sets them), it also proves that the packages come from outside the source tree and
that the distribution ships every ``.py`` file the source tree has, so a subpackage left out of
the build fails here instead of in a user's ``ModuleNotFoundError``.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import json
import os
import pkgutil
from pathlib import Path
from types import ModuleType

import pytest

PACKAGES = ("codec", "transports", "sim", "node")
DIST = "mocap-node"


def _import_tree(package: ModuleType) -> list[str]:
    """Import every module below ``package``; returns the names of those that failed, with why.

    Not ``pkgutil.walk_packages``: it silently skips a subpackage whose import fails.
    """
    failed: list[str] = []
    for info in pkgutil.iter_modules(package.__path__, prefix=package.__name__ + "."):
        try:
            module = importlib.import_module(info.name)
        except Exception as err:
            failed.append(f"{info.name}: {type(err).__name__}: {err}")
            continue
        if info.ispkg:
            failed += _import_tree(module)
    return failed


def _expect_installed() -> Path | None:
    """The source tree when the install under test must be a wheel, else None."""
    if os.environ.get("MOCAP_EXPECT_INSTALLED") != "1":
        return None
    tree = os.environ.get("MOCAP_SOURCE_TREE")
    if not tree:
        pytest.fail("MOCAP_EXPECT_INSTALLED=1 needs MOCAP_SOURCE_TREE, the repo checked against")
    return Path(tree).resolve()


@pytest.mark.parametrize("name", PACKAGES)
def test_every_module_imports(name: str) -> None:
    package = importlib.import_module(name)
    failed = _import_tree(package)
    assert not failed, "modules that do not import:\n" + "\n".join(failed)


@pytest.mark.parametrize("name", PACKAGES)
def test_imported_from_the_installed_distribution(name: str) -> None:
    tree = _expect_installed()
    if tree is None:
        pytest.skip("install may be editable (set MOCAP_EXPECT_INSTALLED=1 to check a wheel)")
    origin = Path(importlib.import_module(name).__file__ or "").resolve()
    assert not origin.is_relative_to(tree), f"{name} imported from the source tree: {origin}"


def test_distribution_ships_every_source_module() -> None:
    tree = _expect_installed()
    if tree is None:
        pytest.skip("install may be editable (set MOCAP_EXPECT_INSTALLED=1 to check a wheel)")
    dist = importlib.metadata.distribution(DIST)
    direct_url = json.loads(dist.read_text("direct_url.json") or "{}")
    assert not direct_url.get("dir_info", {}).get("editable", False), "editable install"

    shipped = {f.as_posix() for f in dist.files or ()}
    wanted = {
        p.relative_to(tree).as_posix()
        for name in PACKAGES
        for p in (tree / name).rglob("*.py")
        if "__pycache__" not in p.parts
    }
    wanted |= {f"{name}/py.typed" for name in PACKAGES}
    assert len(wanted) > len(PACKAGES) * 2, f"no sources found under {tree}"
    missing = sorted(wanted - shipped)
    assert not missing, f"in the source tree but not in the installed {DIST}: {missing}"
    stray = sorted(f for f in shipped if f.startswith("tests/"))
    assert not stray, f"tests shipped in {DIST}: {stray}"
