"""The notebooks: every ``notebooks/NN_name.ipynb`` is a jupytext pair with ``NN_name.py`` (percent
format) and has the same cells; and every notebook runs top to bottom with small parameters
(MNBV_NOTEBOOK_QUICK=1) without a failing cell and shows at least its expected number of figures."""

import difflib
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
PAIR_FORMATS = "ipynb,py:percent"
SYNC = "run `jupytext --sync notebooks/*.py` (see notebooks/README.md)"

# Fewest image/png outputs each executed notebook must show with MNBV_NOTEBOOK_QUICK=1 and
# MPLBACKEND=Agg, so that figures silently not rendering (a backend problem: with MPLBACKEND=Agg
# and no `%matplotlib inline`, neither plt.show() nor display(fig) gives an image) fails the test.
# Measured (jupytext 1.19, nbclient 0.11, matplotlib inline backend): every figure the notebook
# draws, and the counts do not depend on the run's numbers. Update when a notebook gains or loses one.
MIN_IMAGES = {
    "01_single_instance.ipynb": 2,       # potential slices, realizations
    "02_barrier_vs_nlp.ipynb": 3,        # distributions, flow traces, rho sweep
    "03_paper_reproduction.ipynb": 16,   # Figs. 2-8, overlay, per-target (9), flow vs NLP (2), asymmetric (5)
    "04_covariance_model.ipynb": 3,      # range std, triangulation bias, NEES
    "05_baselines.ipynb": 6,
    "06_true_objective.ipynb": 5,        # one frame's bars, study bars, error over time (2 scenarios), the small study's bars             # bars, error over time (4 scenarios), the small study's bars
}


def _cells(nb):
    """What a pair must agree on: per cell its type, source and tags (not outputs, ids or other metadata)."""
    return [(c.cell_type, c.source, list(c.metadata.get("tags", []))) for c in nb.cells]


def _describe(i, a, b, py_name, nb_name):
    def show(cell):
        return "(no cell)" if cell is None else f"{cell[0]} cell, tags {cell[2]}"

    head = f"cell {i}: {py_name} has {show(a)}, {nb_name} has {show(b)}"
    diff = difflib.unified_diff((a[1] if a else "").splitlines(), (b[1] if b else "").splitlines(),
                                py_name, nb_name, lineterm="", n=1)
    return "\n".join([head, *list(diff)[:40]])


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_pair_in_sync(path):
    jupytext = pytest.importorskip("jupytext")
    source = path.with_suffix(".py")
    assert source.exists(), f"{path.name} has no jupytext source {source.name}: pair it " \
                            f"(`jupytext --set-formats {PAIR_FORMATS} notebooks/{path.name}`)"
    text_nb = jupytext.read(source)
    nb = nbformat.read(path, as_version=4)
    for name, book in ((source.name, text_nb), (path.name, nb)):
        formats = book.metadata.get("jupytext", {}).get("formats")
        assert formats == PAIR_FORMATS, f"{name}: jupytext formats {formats!r}, expected {PAIR_FORMATS!r}"
    a, b = _cells(text_nb), _cells(nb)
    if a != b:
        i = next((k for k, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))
        detail = _describe(i, a[i] if i < len(a) else None, b[i] if i < len(b) else None, source.name, path.name)
        pytest.fail(f"{source.name} and {path.name} have drifted apart ({len(a)} vs {len(b)} cells; first "
                    f"difference below): {SYNC}.\n{detail}", pytrace=False)


def test_every_source_has_its_notebook():
    sources = {p.stem for p in NOTEBOOK_DIR.glob("[0-9][0-9]_*.py")}
    missing = sorted(s for s in sources if not (NOTEBOOK_DIR / f"{s}.ipynb").exists())
    assert not missing, f"jupytext sources without a notebook: {missing}; {SYNC}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("MNBV_NOTEBOOK_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("MNBV_NOTEBOOK_OUT", str(tmp_path))
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    errors = [o for c in code for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    assert any(c.get("outputs") for c in code)
    images = sum("image/png" in o.get("data", {}) for c in code for o in c.get("outputs", []))
    assert path.name in MIN_IMAGES, f"{path.name}: no expected image count; add it to MIN_IMAGES ({images} now)"
    assert images >= MIN_IMAGES[path.name], (
        f"{path.name} showed {images} image/png outputs, expected at least {MIN_IMAGES[path.name]}: figures are "
        "not rendered (does the cell after the parameters start with `%matplotlib inline`?)")


def test_notebooks_exist():
    names = {p.name for p in NOTEBOOKS}
    assert {"01_single_instance.ipynb", "02_barrier_vs_nlp.ipynb", "03_paper_reproduction.ipynb",
            "04_covariance_model.ipynb"} <= names
