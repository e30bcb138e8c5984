"""The README's Python example runs as written, and its first lines are the two commands."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs(tmp_path, monkeypatch):
    text = README.read_text(encoding="utf-8")
    block = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile(block, "README.md", "exec"), namespace)
    a = namespace["a"]
    assert (float(a.eye_yaw_deg), float(a.head_yaw_deg), float(a.torso_yaw_deg)) == (0.0, 40.0, 0.0)
    assert (tmp_path / "out" / "actor.json").exists()  # under the gitignored out/
    assert namespace["result"] is not None


def test_readme_opens_with_install_and_test_commands():
    lines = README.read_text(encoding="utf-8").splitlines()
    block = lines[lines.index("```sh") + 1 : lines.index("```sh") + 3]
    assert "pip install -e ." in block[0] and "gazeshare calibrate" in block[0]
    assert "pip install -e '.[test]'" in block[1] and "pytest" in block[1]
    ci = (README.parent / ".ci" / "run").read_text()
    assert block[1] in ci


def test_readme_examples_write_under_one_ignored_folder():
    """Every output the README's commands name lies under out/, which .gitignore lists."""
    text = README.read_text(encoding="utf-8")
    ignored = (README.parent / ".gitignore").read_text().split()
    assert "out/" in ignored
    outs = re.findall(r"(?:-o|--out|--trace|--bvh|--timeline) (\S+)", text)
    outs = [o.strip("`") for o in outs if not o.startswith(("DIR", "TABLE", "OUT", "[", "..."))]
    assert outs and all(o.startswith("out/") for o in outs), outs
