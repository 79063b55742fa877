"""Each stage imports only what DESIGN.md §1 lets it: the table's "must not" column, as imports.

Every ``import`` of every module is read from the source (module-level and inside
functions alike), so a lazy import inside a function cannot hide a dependency.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

import endoservo

PACKAGE = Path(endoservo.__file__).resolve().parent

#: Per subpackage: import prefixes it must not use. ``endoservo.*`` prefixes name stages.
FORBIDDEN: dict[str, tuple[str, ...]] = {
    # joint angle <-> wire lengths <-> motors: no time, no friction, no pixels
    "kinematics": ("endoservo.plant", "endoservo.scene", "endoservo.control",
                   "endoservo.experiments", "torch", "mujoco", "cv2"),
    "plant": ("torch", "mujoco", "cv2", "endoservo.scene", "endoservo.vision",
              "endoservo.embedding", "endoservo.retrieval", "endoservo.estimation",
              "endoservo.control", "endoservo.experiments", "endoservo.plots",
              "endoservo.report"),
    "scene": ("torch", "endoservo.vision", "endoservo.embedding", "endoservo.estimation",
              "endoservo.control", "endoservo.experiments", "endoservo.plots"),
    "vision": ("torch", "endoservo.embedding", "endoservo.estimation", "endoservo.control",
               "endoservo.experiments", "endoservo.plots"),
    "embedding": ("matplotlib", "mujoco", "endoservo.plant", "endoservo.scene",
                  "endoservo.control", "endoservo.experiments", "endoservo.plots"),
    "retrieval": ("torch", "endoservo.plant", "endoservo.scene", "endoservo.control",
                  "endoservo.experiments", "endoservo.plots"),
    "estimation": ("endoservo.plant", "endoservo.control", "endoservo.experiments",
                   "endoservo.plots"),
    # the compensator does not know where θ̂ comes from, nor how the plant is simulated
    "control": ("torch", "mujoco", "cv2", "endoservo.scene", "endoservo.vision",
                "endoservo.embedding", "endoservo.retrieval", "endoservo.estimation",
                "endoservo.dataset", "endoservo.experiments", "endoservo.plots",
                "endoservo.report", "endoservo.plant.tsm", "endoservo.plant.physics"),
    # results before plots: compute modules never draw
    "experiments": ("matplotlib", "endoservo.plots", "endoservo.report"),
    "dataset": ("endoservo.embedding", "endoservo.estimation", "endoservo.control",
                "endoservo.experiments", "endoservo.plots"),
    "plots": ("endoservo.report",),
}  # fmt: skip
#: Every stage: the command line, and the jobs that compose the stages with plots, sit on top.
for _stage in FORBIDDEN:
    FORBIDDEN[_stage] += ("endoservo.cli", "endoservo.jobs")


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """Absolute names of every module ``path`` imports, relative imports resolved."""
    here = _module_name(path).split(".")
    if path.name != "__init__.py":
        here = here[:-1]  # a module's relative imports start at its package
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names.add(module)
            # ``from endoservo import plots`` imports the subpackage itself
            names.update(f"{module}.{a.name}" for a in node.names)
    return names


def _matches(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def violations(stage: str) -> list[str]:
    """``"<module> imports <name>"`` for each forbidden import of ``stage`` (a name whose
    parent module is already reported is not reported again)."""
    out = []
    for path in sorted((PACKAGE / stage).rglob("*.py")):
        names = imports_of(path)
        for name in sorted(names):
            if not any(_matches(name, p) for p in FORBIDDEN[stage]):
                continue
            parent = name.rpartition(".")[0]
            if parent in names and any(_matches(parent, p) for p in FORBIDDEN[stage]):
                continue
            out.append(f"{path.relative_to(PACKAGE)} imports {name}")
    return out


@pytest.mark.parametrize("stage", sorted(FORBIDDEN))
def test_stage_imports_only_what_the_design_allows(stage):
    assert (PACKAGE / stage).is_dir()
    assert violations(stage) == []


def test_only_the_command_line_imports_the_command_line():
    users = [
        str(path.relative_to(PACKAGE))
        for path in sorted(PACKAGE.rglob("*.py"))
        if path.relative_to(PACKAGE).parts[0] not in ("cli", "__main__.py")
        and any(_matches(n, "endoservo.cli") for n in imports_of(path))
    ]
    assert users == []


def test_starting_the_command_line_loads_no_torch():
    """``endoservo --help``, ``render`` and the ``plant`` commands never need torch (3 s to
    import here): the commands that do import it when they run."""
    code = "import sys, endoservo.cli; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_figures_load_no_optimiser():
    """The plot modules name the open-loop fits' types in annotations only: drawing a
    figure does not import scipy.optimize (the plant fits' solver)."""
    code = ("import sys, endoservo.plots.loops, endoservo.plots.fig8, endoservo.plots.pose; "
            "print('scipy.optimize' in sys.modules)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_import_reader_sees_lazy_relative_and_from_imports(tmp_path, monkeypatch):
    """The reader itself can fail: each kind of import in a fake stage module is found."""
    stage = tmp_path / "endoservo" / "control"
    stage.mkdir(parents=True)
    module = stage / "fake.py"
    module.write_text(
        "import numpy as np\n"
        "from ..experiments.closed_loop import run_closed_loop\n"
        "from endoservo import plots\n"
        "def f():\n"
        "    from endoservo.plant import tsm\n",
        encoding="utf-8",
    )
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", tmp_path / "endoservo")
    names = imports_of(module)
    assert {"numpy", "endoservo.experiments.closed_loop", "endoservo.plots",
            "endoservo.plant.tsm"} <= names  # fmt: skip
    assert violations("control") == [
        "control/fake.py imports endoservo.experiments.closed_loop",
        "control/fake.py imports endoservo.plant.tsm",
        "control/fake.py imports endoservo.plots",
    ]


#: What :func:`loaded_violations` runs in a fresh interpreter: import every module of one
#: stage (argv[1]), then print every module then loaded, one name per line.
_LOAD_STAGE = """
import importlib, pkgutil, sys
stage = importlib.import_module("endoservo." + sys.argv[1])
for info in pkgutil.walk_packages(stage.__path__, stage.__name__ + "."):
    importlib.import_module(info.name)
print("\\n".join(sorted(sys.modules)))
"""


#: The endoservo modules no stage may load by any chain (the top of the stack).
TOP_LAYERS = ("endoservo.cli", "endoservo.jobs")


def loaded_violations(stage: str, env: dict[str, str] | None = None) -> list[str]:
    """The forbidden libraries (torch, mujoco, cv2, matplotlib: every non-endoservo name of
    ``FORBIDDEN[stage]``) and top layers that importing every module of ``stage`` loads,
    directly or through any chain of module-level imports (``importlib`` included), in a
    fresh interpreter.

    Other stages are the source check's part: a chain through stages each allowed to
    import the next is allowed (``estimation`` reads ``dataset``, whose encoder labels
    use ``plant.config``). Lazy imports inside functions are :func:`violations`'s part.
    ``env``: the interpreter's environment (default: this one's).
    """
    out = subprocess.run(
        [sys.executable, "-c", _LOAD_STAGE, stage], capture_output=True, text=True,
        check=True, env=env,
    )  # fmt: skip
    libraries = [p for p in FORBIDDEN[stage] if not p.startswith("endoservo.")]
    return sorted(
        name for name in out.stdout.split()
        if name in libraries or any(_matches(name, p) for p in TOP_LAYERS)
    )  # fmt: skip


@pytest.mark.parametrize("stage", sorted(FORBIDDEN))
def test_stage_loads_nothing_forbidden_through_other_modules(stage):
    """The source check sees one module's own imports; this one follows every chain."""
    assert loaded_violations(stage) == []


def test_the_load_check_follows_chains(tmp_path):
    """The load check itself can fail: a stage module importing, through a module outside
    every stage, one that imports torch is caught (run on a copy of the package)."""
    import shutil

    copy = tmp_path / "endoservo"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "middleman.py").write_text("import torch\n", encoding="utf-8")
    (copy / "plant" / "leak.py").write_text("import endoservo.middleman\n", encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    assert loaded_violations("plant", env) == ["torch"]
    (copy / "middleman.py").write_text("import endoservo.jobs\n", encoding="utf-8")
    assert "endoservo.jobs" in loaded_violations("plant", env)
