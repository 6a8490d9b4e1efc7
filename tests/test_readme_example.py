"""The README's Python example runs as written."""
import re

from conftest import REPO


def test_readme_python_example(capsys):
    text = (REPO / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README has no python example"
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "(" in out   # it printed the last pose, the grid shape and the count
