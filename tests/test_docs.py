"""The API reference (docs/api): it builds without a single warning (``-W``, as the README's
command), every module of the package has its page, and a few key objects are documented there.

The Sphinx project is copied into ``tmp_path`` and built there (autosummary writes its generated
pages next to the sources, so building in place would write into the work tree), in a subprocess
(a fresh interpreter importing this checkout's ``mnbv_opt``, as ``python -m sphinx`` does).
About 15-20 s on two cores.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
API = ROOT / "docs" / "api"

# (page, object id) pairs: the HTML anchor autodoc gives each object
KEY_OBJECTS = [
    ("mnbv_opt.realize.flow", "mnbv_opt.realize.flow.realize_flow"),
    ("mnbv_opt.realize.nlp", "mnbv_opt.realize.nlp.realize_nlp"),
    ("mnbv_opt.realize.spec", "mnbv_opt.realize.spec.RealizationSpec"),
    ("mnbv_opt.realize.options", "mnbv_opt.realize.options.FlowOptions"),
    ("mnbv_opt.planners.base", "mnbv_opt.planners.base.Planner"),
    ("mnbv_opt.planners.mnbv", "mnbv_opt.planners.mnbv.MNBVPlanner"),
    ("mnbv_opt.planners.direct", "mnbv_opt.planners.direct.DirectPlanner"),
    ("mnbv_opt.planners.horizon", "mnbv_opt.planners.horizon.HorizonPlanner"),
    ("mnbv_opt.model.relative", "mnbv_opt.model.relative.next_best_view"),
    ("mnbv_opt.sim.montecarlo", "mnbv_opt.sim.montecarlo.run_study"),
    ("mnbv_opt.cli.app", "mnbv_opt.cli.app.build_parser"),
]


def _modules() -> list[str]:
    """Every module of the package tree, by its files (the entry points ``__main__`` excluded)."""
    names = []
    for path in sorted((ROOT / "mnbv_opt").rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__main__":
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names.append(".".join(parts))
    return names


def test_api_reference_builds_without_warnings(tmp_path):
    try:
        import sphinx  # noqa: F401
    except ImportError:
        pytest.skip("sphinx is not installed (pip install -e '.[dev]'): the API reference is not built")
    src = tmp_path / "api"
    shutil.copytree(API, src, ignore=shutil.ignore_patterns("_autosummary", "_build"))
    out = tmp_path / "html"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-j", "1", "-b", "html",
         "-d", str(tmp_path / "doctrees"), str(src), str(out)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, f"sphinx failed (exit {proc.returncode}):\n{proc.stderr[-6000:]}{proc.stdout[-2000:]}"
    assert not proc.stderr.strip(), f"sphinx printed warnings:\n{proc.stderr[-6000:]}"

    pages = out / "_autosummary"
    missing = [m for m in _modules() if f'id="module-{m}"' not in _read(pages / f"{m}.html")]
    assert not missing, f"modules without their page in the API reference: {missing}"
    for page, obj in KEY_OBJECTS:
        assert f'id="{obj}"' in _read(pages / f"{page}.html"), f"{obj} is not documented on {page}.html"
    index = _read(out / "index.html")
    assert "_autosummary/mnbv_opt.html" in index


def _read(path: Path) -> str:
    return path.read_text(encoding="utf-8") if path.is_file() else ""
