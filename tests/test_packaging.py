"""Packaging: declared dependencies match the imports, CI's constraints match pyproject,
no import circles, ``python -m gazeshare``, a licence, self-contained docs, and one line for
a missing package or system library."""

from __future__ import annotations

import ast
import importlib.metadata as md
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
PACKAGE_DIRS = PYPROJECT["tool"]["setuptools"]["package-dir"]  # gazeshare.x -> folder


BOUND_ONLY = {"ml-dtypes"}
"""Declared only to bound the version of a dependency's own dependency (pyproject.toml says
why); never imported by gazeshare itself."""


def _sources(folders):
    for folder in folders:
        yield from sorted((ROOT / folder).rglob("*.py"))


def _third_party_imports(folders) -> dict[str, set[str]]:
    """Top-level module names imported anywhere in ``folders`` (function-level imports and
    ``require("name", ...)`` calls included) -> the files importing them."""
    found: dict[str, set[str]] = {}
    for path in _sources(folders):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            elif (isinstance(node, ast.Call) and getattr(node.func, "id", None) == "require"
                  and node.args and isinstance(node.args[0], ast.Constant)):
                names = [node.args[0].value]
            for name in names:
                top = name.split(".", 1)[0]
                if top not in sys.stdlib_module_names and top != "gazeshare":
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def _distribution(module: str) -> str:
    dists = md.packages_distributions().get(module)
    assert dists, f"no installed distribution provides the module {module!r}"
    return canonicalize_name(dists[0])


def _declared(key=None) -> set[str]:
    reqs = PYPROJECT["project"]["dependencies"] if key is None else \
        PYPROJECT["project"]["optional-dependencies"][key]
    return {canonicalize_name(Requirement(r).name) for r in reqs}


def test_core_dependencies_are_exactly_what_the_package_imports():
    imported = {_distribution(m): files
                for m, files in _third_party_imports(set(PACKAGE_DIRS.values())).items()}
    declared = _declared()
    undeclared = {d: sorted(f)[:3] for d, f in imported.items() if d not in declared}
    assert not undeclared, f"imported but not declared in [project] dependencies: {undeclared}"
    unused = declared - set(imported) - BOUND_ONLY
    assert not unused, f"declared but never imported: {sorted(unused)}"


def test_test_imports_are_declared():
    local = {p.stem for folder in ("tests", "benchmarks") for p in (ROOT / folder).glob("*.py")}
    imported = {_distribution(m) for m in _third_party_imports(["tests", "benchmarks"])
                if m not in local}
    declared = _declared() | _declared("test")
    # packaging comes with pytest; it is what this very test reads requirements with
    assert imported - declared <= {"packaging"}, sorted(imported - declared)


def test_upper_bounds_where_apis_broke_before():
    bounded = {canonicalize_name(Requirement(r).name): Requirement(r).specifier
               for r in PYPROJECT["project"]["dependencies"]}
    for name in ("jax", "numpy", "pandas"):
        assert any(s.operator == "<" for s in bounded[name]), f"{name} has no upper bound"


def test_constraints_pin_every_dependency_within_pyproject():
    pins = {}
    for line in (ROOT / "constraints.txt").read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            m = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([^\s;]+)", line)
            assert m, f"constraints.txt: {line!r} is not NAME==VERSION"
            pins[canonicalize_name(m.group(1))] = m.group(2)
    for key in (None, "test"):
        reqs = PYPROJECT["project"]["dependencies"] if key is None else \
            PYPROJECT["project"]["optional-dependencies"][key]
        for text in reqs:
            req = Requirement(text)
            name = canonicalize_name(req.name)
            assert name in pins, f"constraints.txt does not pin {name}"
            assert req.specifier.contains(pins[name], prereleases=True), \
                f"constraints.txt pins {name}=={pins[name]}, outside pyproject's {req.specifier}"


def _pins() -> dict:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[canonicalize_name(name)] = version
    return pins


def test_constraints_pin_everything_installed_for_the_tests():
    """A lock, not a wish list: every distribution gazeshare[test] pulls in (transitively,
    for this platform) is pinned; .ci/run checks the installed versions equal the pins."""
    pins = _pins()
    todo, seen = [("gazeshare", ("test",))], set()
    while todo:
        name, extras = todo.pop()
        key = canonicalize_name(name)
        if (key, extras) in seen:
            continue
        seen.add((key, extras))
        dist = md.distribution(name)
        if key != "gazeshare":
            assert key in pins, f"constraints.txt does not pin {key} (needed for the tests)"
        for text in dist.requires or ():
            req = Requirement(text)
            envs = [{"extra": e} for e in extras] or [{"extra": ""}]
            if req.marker is None or any(req.marker.evaluate(env) for env in envs):
                todo.append((req.name, tuple(sorted(req.extras))))
    unpinned = sorted({k for k, _ in seen} - set(pins) - {"gazeshare"})
    assert not unpinned, unpinned


def _module_name(path: Path) -> str:
    for pkg, folder in PACKAGE_DIRS.items():
        base = ROOT / folder
        if base in path.parents:
            parts = [pkg, *path.relative_to(base).with_suffix("").parts]
            return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
    raise AssertionError(path)


def test_no_import_circles_between_modules():
    graph = {}
    for path in _sources(set(PACKAGE_DIRS.values())):
        name = _module_name(path)
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                if node.module:
                    deps.add(".".join(base + [node.module]))
                else:
                    deps.update(".".join(base + [a.name]) for a in node.names)
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("gazeshare"):
                deps.add(node.module)
        graph[name] = deps
    # a private module importing its own package's __init__ is a re-export, not a circle
    circles = sorted((a, b) for a in graph for b in graph[a]
                     if a < b and a in graph.get(b, ()) and not a.startswith(b + ".")
                     and not b.startswith(a + "."))
    assert not circles, f"modules importing each other: {circles}"


def test_python_dash_m_gazeshare_and_licence():
    out = subprocess.run([sys.executable, "-m", "gazeshare", "--version"], capture_output=True,
                         text=True, check=True).stdout
    assert out.strip() == f"gazeshare {md.version('gazeshare')}"
    licence = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert licence.startswith("MIT License") and PYPROJECT["project"]["license"]["text"] == "MIT"


def test_user_facing_text_never_cites_the_internal_contract():
    texts = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    texts += list(_sources(set(PACKAGE_DIRS.values())))
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in texts
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if re.search(r"\bSPEC\b", line)]
    assert not hits, hits
    from gazeshare.cli.main import VERBS, build_parser

    for verb in VERBS:
        help_text = build_parser([verb])._subparsers._group_actions[0].choices[verb].format_help()
        assert "SPEC" not in help_text, verb


def test_missing_package_is_one_line_naming_what_to_install(monkeypatch):
    from gazeshare._optional import MissingDependency, require

    for name in [m for m in sys.modules if m.startswith("pythonosc.")]:
        monkeypatch.delitem(sys.modules, name)  # loaded by an earlier test
    monkeypatch.setitem(sys.modules, "pythonosc", None)  # import fails as if not installed
    with pytest.raises(MissingDependency) as exc:
        require("pythonosc.udp_client", "--vmc")
    assert str(exc.value) == ("--vmc needs the Python package python-osc, which is not "
                              "installed: pip install python-osc")


def test_missing_system_library_is_one_line_naming_what_to_install(tmp_path, monkeypatch):
    # a stand-in that fails the way sounddevice does without PortAudio
    (tmp_path / "sounddevice.py").write_text("raise OSError('PortAudio library not found')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "sounddevice", raising=False)
    from gazeshare._optional import MissingDependency, require

    with pytest.raises(MissingDependency) as exc:
        require("sounddevice", "mic")
    line = str(exc.value)
    assert "\n" not in line and "PortAudio" in line and "apt-get install libportaudio2" in line


def test_cli_prints_one_line_for_a_missing_package(tmp_path):
    # a fresh interpreter where python-osc cannot be imported
    code = ("import sys; sys.modules['pythonosc'] = None; from gazeshare.cli.main import main; "
            "sys.exit(main(['run', '--vmc', '--seconds', '0.05']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=tmp_path)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        "gazeshare run: error: --vmc (the VMC/OSC stream) needs the Python package python-osc, "
        "which is not installed: pip install python-osc"]
