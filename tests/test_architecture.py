"""The import rules of docs/architecture.md, checked on the source (issue 16).

Every ``.py`` under ``estimator/`` and ``backend/`` is parsed with :mod:`ast` (nothing is imported), and
every ``import`` / ``from … import`` in it is collected — at module level and inside functions, classes and
``if TYPE_CHECKING:`` blocks alike.  ``from backend.api.routers import audit`` counts as an import of the
module ``backend.api.routers.audit``; ``from backend.db.models import User`` as one of ``backend.db.models``.

The rules hold today.  The routers that import other routers' helpers are the known exception (issue 16):
they are listed in ``ROUTER_TO_ROUTER_KNOWN``; a new such import fails, and so does an entry that no longer
exists, so the list only shrinks.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("estimator", "backend")
ROUTERS = "backend.api.routers"

# issue 16: to be removed — routers importing another router's helpers (get_patient_or_404,
# get_session_or_404, served_analysis_or_409) instead of a shared module.  file → imported router modules.
ROUTER_TO_ROUTER_KNOWN: dict[str, set[str]] = {
    "backend/api/routers/cycles.py": {"backend.api.routers.patients", "backend.api.routers.sessions"},
    "backend/api/routers/live.py": {"backend.api.routers.patients"},
    "backend/api/routers/photos.py": {"backend.api.routers.sessions"},
    "backend/api/routers/report.py": {"backend.api.routers.sessions"},
}

# the estimator's third-party dependencies (besides the standard library)
ESTIMATOR_THIRD_PARTY = {"numpy", "scipy", "numba"}


@dataclass(frozen=True)
class Import:
    file: str          # repository-relative path of the importing file
    module: str        # the importing module
    target: str        # the imported module (a project module when it is one, else the dotted name)
    line: int


def _module_name(path: Path, root: Path = REPO) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@cache
def _files(root: Path = REPO) -> dict[str, Path]:
    return {_module_name(p, root): p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))}


def _resolve(name: str, modules: set[str]) -> str:
    """The longest prefix of ``name`` that is a project module (``name`` itself if none is)."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        candidate = ".".join(parts[:i])
        if candidate in modules:
            return candidate
    return name


def collect_imports(files: dict[str, Path], root: Path = REPO) -> list[Import]:
    """Every import in ``files`` (module name → path under ``root``)."""
    modules = set(files)
    out = []
    for module, path in files.items():
        rel = path.relative_to(root).as_posix()
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), rel)):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:                           # relative: from . import x, from ..db import y
                    base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                    base_name = ".".join(base + ([node.module] if node.module else []))
                else:
                    base_name = node.module or ""
                # ``from pkg import mod`` imports the module pkg.mod; ``from mod import name`` imports mod
                names = [f"{base_name}.{a.name}" if f"{base_name}.{a.name}" in modules else base_name
                         for a in node.names]
            else:
                continue
            for name in names:
                out.append(Import(rel, module, _resolve(name, modules), node.lineno))
    return out


@cache
def _imports() -> tuple[Import, ...]:
    return tuple(collect_imports(_files()))


def _inside(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def _project(imp: Import) -> bool:
    return _inside(imp.target, *PACKAGES, "bench", "tests", "frontend")


def _violations(importer: tuple[str, ...], forbidden: tuple[str, ...] = (), allowed: tuple[str, ...] | None = None,
                exempt: tuple[str, ...] = ()) -> list[str]:
    """Project imports by modules in ``importer`` (packages; but not the modules in ``exempt``) of a
    ``forbidden`` package, or of anything outside ``allowed`` (when given; the importer's own packages are
    always allowed)."""
    bad = []
    for imp in _imports():
        if not _inside(imp.module, *importer) or imp.module in exempt or not _project(imp):
            continue
        if _inside(imp.target, *forbidden) or (allowed is not None
                                               and not _inside(imp.target, *importer, *allowed)):
            bad.append(f"{imp.file}:{imp.line} imports {imp.target}")
    return sorted(set(bad))


# ---- the collector finds what is there -------------------------------------------------------------------

def test_the_collector_sees_module_level_and_function_level_imports():
    found = {(i.module, i.target) for i in _imports()}
    assert len(_files()) > 80 and len(found) > 300, (len(_files()), len(found))
    assert ("backend.api.app", "backend.api.routers.audit") in found           # from pkg import module
    assert ("backend.api.routers.sessions", "backend.db.models") in found      # from module import name
    assert ("backend.report.cli", "backend.cli") in found                     # inside a function
    assert ("estimator.analysis", "numpy") in found                           # third party, kept as named


def test_relative_imports_are_resolved(tmp_path):
    pkg = tmp_path / "backend" / "sub"
    pkg.mkdir(parents=True)
    (tmp_path / "backend" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("from . import leaf\n")
    (pkg / "leaf.py").write_text("def f():\n    from ..other import thing\n")
    (tmp_path / "backend" / "other.py").write_text("thing = 1\n")
    files = _files.__wrapped__(tmp_path)
    assert set(files) == {"backend", "backend.sub", "backend.sub.leaf", "backend.other"}
    found = {(i.module, i.target) for i in collect_imports(files, tmp_path)}
    assert ("backend.sub", "backend.sub.leaf") in found and ("backend.sub.leaf", "backend.other") in found


# ---- the rules ---------------------------------------------------------------------------------------------

RULES = {
    # the science knows nothing of files, databases or the web
    "estimator imports nothing from backend, bench or tests":
        lambda: _violations(("estimator",), forbidden=("backend", "bench", "tests", "frontend")),
    # the database layer is the bottom of the backend
    "backend.db imports only backend.db":
        lambda: _violations(("backend.db",), allowed=()),
    "backend.settings and backend.memory import nothing of the project":
        lambda: _violations(("backend.settings",), allowed=()) + _violations(("backend.memory",), allowed=()),
    # readers and writers serve the CLI and the service alike (devices: the .mtb format is Xbus)
    "backend.formats imports only backend.formats, backend.devices and estimator":
        lambda: _violations(("backend.formats",), allowed=("backend.devices", "estimator")),
    "backend.devices imports only backend.devices, backend.formats and estimator":
        lambda: _violations(("backend.devices",), allowed=("backend.formats", "estimator")),
    "backend.photo imports only backend.photo, backend.formats and estimator":
        lambda: _violations(("backend.photo",), allowed=("backend.formats", "estimator")),
    "backend.services never imports backend.api, jobs, report, the CLI or the service commands":
        lambda: _violations(("backend.services",), forbidden=("backend.api", "backend.jobs", "backend.report",
                                                               "backend.cli", "backend.cli_errors",
                                                               "backend.service_commands")),
    "backend.report never imports backend.api, jobs or the service commands":
        lambda: _violations(("backend.report",), forbidden=("backend.api", "backend.jobs",
                                                             "backend.service_commands")),
    "backend.jobs imports only backend.db, backend.services and backend.settings":
        lambda: _violations(("backend.jobs",), allowed=("backend.db", "backend.services", "backend.settings")),
    "only backend.api itself and backend.service_commands import backend.api":
        lambda: _violations(("backend", "estimator"), forbidden=("backend.api",),
                            exempt=tuple(m for m in _files() if _inside(m, "backend.api"))
                            + ("backend.service_commands",)),
    # (routers importing routers: test_routers_import_no_other_router_beyond_the_known_ones)
    "backend.api outside the routers imports no router, except app.py (which includes them)":
        lambda: _violations(("backend.api",), forbidden=(ROUTERS,),
                            exempt=tuple(m for m in _files() if _inside(m, ROUTERS)) + ("backend.api.app",)),
}


@pytest.mark.parametrize("rule", sorted(RULES))
def test_import_rule(rule):
    bad = RULES[rule]()
    assert not bad, f"{rule} — broken by:\n" + "\n".join(bad) + "\n(docs/architecture.md gives the rules)"


def test_estimator_uses_only_numpy_scipy_numba_and_the_standard_library():
    bad = sorted({f"{i.file}:{i.line} imports {i.target}" for i in _imports()
                  if _inside(i.module, "estimator") and not _project(i)
                  and i.target.split(".")[0] not in sys.stdlib_module_names | ESTIMATOR_THIRD_PARTY})
    assert not bad, "estimator imports a third-party package besides numpy, scipy, numba:\n" + "\n".join(bad)


def test_routers_import_no_other_router_beyond_the_known_ones():
    found: dict[str, set[str]] = {}
    for imp in _imports():
        if (imp.module.startswith(ROUTERS + ".") and imp.target.startswith(ROUTERS + ".")
                and imp.target != imp.module):
            found.setdefault(imp.file, set()).add(imp.target)
    new = {f: sorted(t - ROUTER_TO_ROUTER_KNOWN.get(f, set())) for f, t in found.items()}
    new = {f: t for f, t in new.items() if t}
    gone = {f: sorted(t - found.get(f, set())) for f, t in ROUTER_TO_ROUTER_KNOWN.items()}
    gone = {f: t for f, t in gone.items() if t}
    assert not new, (f"routers must not import other routers (issue 16): new imports {new}; move the shared "
                     f"helper to a module of its own (e.g. backend/api/lookups.py) instead")
    assert not gone, (f"no longer imported, remove from ROUTER_TO_ROUTER_KNOWN in {__file__} (and from "
                      f"docs/architecture.md): {gone}")
