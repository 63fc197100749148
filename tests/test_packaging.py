"""Packaging: the wheel holds every module and the zoo configs, and an installed copy finds them.

The wheel is built without build isolation and without an index (no network), from a copy of
the working tree: setuptools builds in the source tree and never empties ``build/lib``, so the
files of an earlier build (``sb3_d3ql/zoo_configs/*.yml`` among them) would slip into the wheel
and hide a broken mapping in ``pyproject.toml``; the copy also keeps ``build/`` and the
``*.egg-info`` out of the shared checkout. The copy's version gets the local label
:data:`TEST_LABEL`, so that a version printed from anywhere but the package metadata shows.
"""

from __future__ import annotations

import email
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import sb3_d3ql
from sb3_d3ql import cli, zoo

ROOT = Path(__file__).resolve().parent.parent
CONFIG_FILES = ("d3ql.yml", "dqn.yml", "qlearning.yml", "qrdqn.yml")
#: The top-level folders of the importable code (``[tool.setuptools] packages``).
CODE_DIRS = ("sb3_d3ql", "envs")
#: What a build never reads: the repository, outputs and caches (as in ``.gitignore``).
NOT_SOURCES = shutil.ignore_patterns(
    ".git",
    "build",
    "dist",
    "*.egg-info",
    "__pycache__",
    ".venv",
    ".venv-ci",
    "logs",
    "runs",
    "tmp",
    ".pytest_cache",
    ".ruff_cache",
    "*.db",
    "*.log",
)
#: Local version label of the wheel built from the copy (``0.1.0`` -> ``0.1.0+packagingtest``).
TEST_LABEL = "packagingtest"
PIP = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]


def _pip(*args: str) -> None:
    done = subprocess.run([*PIP, *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"pip {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, Path]:
    """``(source copy, wheel)``: the wheel built from a fresh copy of the working tree."""
    tmp = tmp_path_factory.mktemp("packaging")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=NOT_SOURCES, symlinks=True)
    pyproject = src / "pyproject.toml"
    text, n = re.subn(
        r'^version = "([^"]+)"$',
        rf'version = "\1+{TEST_LABEL}"',
        pyproject.read_text(),
        count=1,
        flags=re.M,
    )
    assert n == 1, "no version line in pyproject.toml"
    pyproject.unlink()  # the copy may be a hard link; write a file of its own
    pyproject.write_text(text)
    dist = tmp / "dist"
    _pip(
        "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q", "-w", str(dist), str(src)
    )
    (wheel,) = dist.glob("sb3_d3ql-*.whl")
    return src, wheel


def test_wheel_holds_every_module_and_the_zoo_configs(built):
    src, wheel = built
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        for name in CONFIG_FILES:
            member = f"sb3_d3ql/zoo_configs/{name}"
            assert member in names, f"{member} is not in {wheel.name}"
            assert archive.read(member) == (src / "zoo_configs" / name).read_bytes()
    assert "sb3_d3ql/py.typed" in names
    # Every module of the tree, so a subpackage missing from [tool.setuptools] packages fails
    modules = {
        path.relative_to(src).as_posix()
        for top in CODE_DIRS
        for path in (src / top).rglob("*.py")
        if "__pycache__" not in path.parts
    }
    assert modules, "no modules found in the source copy"
    assert not modules - names, (
        f"not in the wheel (add to [tool.setuptools] packages): {sorted(modules - names)}"
    )


def test_installed_wheel_finds_its_zoo_configs(built, tmp_path):
    """A non-editable install, imported from outside the source tree, reads its own configs."""
    _, wheel = built
    target = tmp_path / "site"
    _pip("install", "--no-deps", "--no-index", "-q", "--target", str(target), str(wheel))
    probe = (
        "import json, sb3_d3ql\n"
        "from sb3_d3ql import zoo\n"
        "path = zoo.default_config('d3ql', 'UAVDataCollection-v0')\n"
        "print(json.dumps({'package': sb3_d3ql.__file__, 'config_dir': str(zoo.config_dir()),"
        " 'default': None if path is None else str(path)}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in (zoo.CONFIG_DIR_ENV, "PYTHONPATH")}
    env["PYTHONPATH"] = str(target)
    run = tmp_path / "run"  # cwd outside the source tree: nothing found through ''
    run.mkdir()
    done = subprocess.run(
        [sys.executable, "-c", probe], cwd=run, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    found = json.loads(done.stdout.strip().splitlines()[-1])
    target = target.resolve()
    assert Path(found["package"]).resolve().is_relative_to(target), found
    configs = Path(found["config_dir"]).resolve()
    assert configs == target / "sb3_d3ql" / "zoo_configs", found
    assert sorted(p.name for p in configs.glob("*.yml")) == sorted(CONFIG_FILES)
    assert found["default"] is not None, found
    default = Path(found["default"])
    assert default.is_file() and default.resolve() == configs / "d3ql.yml", found


def test_checkout_reads_the_repository_zoo_configs(monkeypatch):
    """Imported from this checkout (editable install or the repository on sys.path)."""
    if Path(sb3_d3ql.__file__).resolve().parent.parent != ROOT:
        pytest.skip("sb3_d3ql is not imported from this checkout")
    monkeypatch.delenv(zoo.CONFIG_DIR_ENV, raising=False)
    assert zoo.config_dir().resolve() == ROOT / "zoo_configs"


def test_config_dir_override(monkeypatch, tmp_path):
    monkeypatch.setenv(zoo.CONFIG_DIR_ENV, str(tmp_path))
    assert zoo.config_dir() == tmp_path
    assert zoo.default_config("d3ql", "UAVDataCollection-v0") is None  # no d3ql.yml there


def _project() -> dict:
    """``pyproject.toml``'s ``[project]`` table (``tomllib``: Python 3.11+)."""
    tomllib = pytest.importorskip("tomllib")
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["project"]


def _wheel_metadata(wheel: Path) -> email.message.Message:
    with zipfile.ZipFile(wheel) as archive:
        (name,) = [n for n in archive.namelist() if n.endswith(".dist-info/METADATA")]
        return email.message_from_bytes(archive.read(name))


def test_wheel_metadata_names_authors_classifiers_and_keywords(built):
    """What ``pip show`` and an index page read: author, classifiers, keywords."""
    _, wheel = built
    project = _project()
    meta = _wheel_metadata(wheel)
    assert meta["Version"] == f"{project['version']}+{TEST_LABEL}"
    authors = [a["name"] for a in project.get("authors", [])]
    assert authors, "pyproject.toml names no authors"
    assert meta["Author"] == ", ".join(authors)
    classifiers = project.get("classifiers", [])
    assert sorted(meta.get_all("Classifier") or []) == sorted(classifiers)
    keywords = project.get("keywords", [])
    assert keywords, "pyproject.toml has no keywords"
    assert meta["Keywords"] is not None
    assert meta["Keywords"].split(",") == keywords
    # The classifiers agree with the rest of the metadata
    assert f"License :: OSI Approved :: {project['license']['text']} License" in classifiers
    assert "Topic :: Scientific/Engineering :: Artificial Intelligence" in classifiers
    minimum = tuple(
        int(p) for p in re.fullmatch(r">=(\d+)\.(\d+)", project["requires-python"]).groups()
    )
    versions = [
        tuple(int(p) for p in c.rsplit(" :: ", 1)[1].split("."))
        for c in classifiers
        if re.fullmatch(r"Programming Language :: Python :: 3\.\d+", c)
    ]
    assert versions, "no Python version classifier"
    assert min(versions) == minimum, f"requires-python {minimum} but classifiers {versions}"
    assert sys.version_info[:2] in versions, f"the tested Python {sys.version_info[:2]}"


def test_installed_wheel_prints_its_metadata_version(built, tmp_path):
    """``sb3-d3ql --version`` and ``sb3_d3ql.__version__`` of an installed wheel are the version
    of its metadata (the copy's labelled one, which no source file holds)."""
    _, wheel = built
    target = tmp_path / "site"
    _pip("install", "--no-deps", "--no-index", "-q", "--target", str(target), str(wheel))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(target)
    run = tmp_path / "run"
    run.mkdir()
    probe = "import sb3_d3ql, sys; from sb3_d3ql.cli import main; main(['--version'])\n"
    probe += "print(sb3_d3ql.__version__, sb3_d3ql.__file__)"
    done = subprocess.run(
        [sys.executable, "-c", probe], cwd=run, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    expected = f"{_project()['version']}+{TEST_LABEL}"
    printed, module = done.stdout.strip().splitlines()[-2:]
    assert printed == f"sb3-d3ql {expected}"
    version, package = module.split(" ", 1)
    assert Path(package).resolve().is_relative_to(target.resolve())
    assert version == expected


def test_version_option(capsys):
    installed = importlib.metadata.version("sb3-d3ql")
    for flag in ("--version", "-V"):
        assert cli.main([flag]) == 0
        assert capsys.readouterr().out == f"sb3-d3ql {installed}\n"
    assert sb3_d3ql.__version__ == installed
    assert cli.main(["--help"]) == 0
    assert "--version" in capsys.readouterr().out
