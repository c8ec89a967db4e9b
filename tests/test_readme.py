"""The README's API tour runs as written and prints what its comments say."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _tour() -> str:
    text = README.read_text()
    section = text.split("### Python API", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def _expected_output(code: str) -> list[str]:
    """The comment after each print(...) call, or on the line right after it when the call has none."""
    lines = code.splitlines()
    expected = []
    for k, line in enumerate(lines):
        if not line.startswith("print("):
            continue
        comment = re.search(r"\)\s+#\s*(.+)$", line)
        if comment is None:
            comment = re.match(r"#\s*(.+)$", lines[k + 1])
        assert comment is not None, f"README tour: {line!r} has no expected output"
        expected.append(comment.group(1).strip())
    return expected


def test_the_api_tour_prints_what_the_readme_says(tmp_path, monkeypatch):
    """Each print in the tour prints its comment; the run it evolves replays its fitness exactly."""
    code = _tour()
    expected = _expected_output(code)
    assert len(expected) == 4
    monkeypatch.chdir(tmp_path)  # the tour writes runs/worm
    out = io.StringIO()
    namespace: dict = {}
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(README), "exec"), namespace)
    assert out.getvalue().splitlines() == expected
    import crawlies

    again = crawlies.replay(tmp_path / "runs" / "worm")
    assert again.matches and again.fitness == namespace["result"].fitness
