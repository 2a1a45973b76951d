"""The layers of the project: ``orbit_env`` (dynamics and environment) under ``ddp_baseline``
(the optimiser) under ``training`` (agents, scoring, jobs and the command line). No module
imports one of a higher layer, nothing edits ``sys.path``, and the built wheel holds every
module the command line registers."""

from __future__ import annotations

import ast
import pathlib
import re
import shutil
import subprocess
import sys
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYERS = {"orbit_env": 0, "ddp_baseline": 1, "training": 2}
#: Calls whose string argument names a module to import.
IMPORTING_CALLS = {"import_module", "find_spec", "__import__"}
#: A string that is a dotted module path of the project, or ``module:attribute``.
MODULE_STRING = re.compile(r"(orbit_env|ddp_baseline|training)((\.\w+)+|(\.\w+)*:\w+)")


def _sources(package: str) -> list[pathlib.Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _imported(tree: ast.AST) -> list[tuple[int, str]]:
    """``(line, module)`` of every absolute import, of every module named as a string to an
    importing call (``importlib.import_module("x.y")``, ``find_spec``, ``__import__``), and of
    every string that is a project module path (``"training.cli"``, ``"ddp_baseline:solve"``),
    which a loop may hand to an importing call."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            if name in IMPORTING_CALLS and node.args and isinstance(node.args[0], ast.Constant):
                if isinstance(node.args[0].value, str):
                    found.append((node.lineno, node.args[0].value))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if MODULE_STRING.fullmatch(node.value):
                found.append((node.lineno, node.value.split(":")[0]))
    return sorted(set(found))


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_no_module_imports_a_higher_layer(package):
    upward = []
    for path in _sources(package):
        for line, module in _imported(ast.parse(path.read_text(), str(path))):
            top = module.split(".")[0]
            if LAYERS.get(top, -1) > LAYERS[package]:
                upward.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not upward, "\n".join(upward)


def test_the_layer_check_sees_imports_and_importlib_strings():
    source = "\n".join([
        "import training.cli",
        "from ddp_baseline import solve",
        "import importlib",
        "importlib.import_module('training.evaluation.evaluate')",
        "from . import sibling",
        "for m in ('ddp_baseline.cli', 'training:main'):",
        "    importlib.import_module(m)",
        "'training.cli is named in this docstring, which imports nothing'",
    ])
    assert [m for _, m in _imported(ast.parse(source))] == [
        "training.cli", "ddp_baseline", "importlib", "training.evaluation.evaluate", "ddp_baseline.cli", "training"]


#: ``sys.path`` changed in place or replaced (a mention in a docstring is not a change).
_SYS_PATH_EDIT = re.compile(r"sys\.path\s*(\.\s*(append|insert|extend|remove|pop|clear)\s*\(|\+=|=[^=]|\[)")


def test_nothing_edits_sys_path():
    edits = []
    for path in [p for folder in (*LAYERS, "tests", "benchmarks") for p in sorted((ROOT / folder).rglob("*.py"))]:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if _SYS_PATH_EDIT.search(line) and path != pathlib.Path(__file__):
                edits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not edits, "\n".join(edits)
    assert _SYS_PATH_EDIT.search("sys.path.append(root)") and _SYS_PATH_EDIT.search("sys.path[:0] = [r]")


def _subcommands() -> dict[str, str]:
    """Subcommand -> the module of its handler."""
    from training.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    return {name: p.get_default("handler").__module__ for name, p in sub.choices.items()}


def test_every_subcommand_is_registered():
    assert set(_subcommands()) == {"simulate", "paper", "references", "train", "evaluate", "models", "ddp-suite"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> pathlib.Path:
    """The wheel built from a copy of the project's tracked files (setuptools' ``build/``
    would otherwise land in the checkout and carry stale modules into later wheels)."""
    out = tmp_path_factory.mktemp("wheel")
    source = out / "source"
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            capture_output=True, check=True).stdout.decode()  # tracked, and new files
    for name in filter(None, listed.split("\0")):
        if (ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, source / name)
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(out), str(source)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (path,) = out.glob("orbit_raising-*.whl")
    return path


def test_the_wheel_holds_every_module_the_command_line_registers(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {"training.cli", *_subcommands().values()}
    missing = [m for m in sorted(modules) if m.replace(".", "/") + ".py" not in names]
    assert not missing, missing
    entry = [n for n in names if n.endswith("entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry[0]).decode()
    assert "orbit-raising = training.cli:main" in text


def test_every_subcommand_runs_from_the_wheel(wheel, tmp_path):
    """Unpacked away from the checkout and first on the path: each subcommand's ``--help``
    works from the wheel's files alone (the checkout's ``benchmarks/`` is out of reach)."""
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    script = ("import sys, training, ddp_baseline, orbit_env\n"
              "from training.cli import main\n"
              "print(training.__file__, ddp_baseline.__file__, orbit_env.__file__)\n"
              "for command in sys.argv[1:]:\n"
              "    try:\n"
              "        main([command, '--help'])\n"
              "    except SystemExit as exc:\n"
              "        assert exc.code == 0, (command, exc.code)\n")
    proc = subprocess.run([sys.executable, "-c", script, *_subcommands()], capture_output=True, text=True,
                          timeout=600, cwd=tmp_path, env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    files = proc.stdout.splitlines()[0].split()
    assert all(f.startswith(str(site)) for f in files), files
    assert "ddp-suite" in proc.stdout and "--n" in proc.stdout
