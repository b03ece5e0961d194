"""The README's Python example runs as written (in a temporary working directory: it saves a study)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_the_readme_python_example_runs(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has no Python example"
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        namespace = {}
        exec(compile(code, "README.md", "exec"), namespace)
    assert (tmp_path / "results" / "small" / "summary.json").is_file()
    assert namespace["pose"].ok and namespace["direct"].fov_violations == 0
