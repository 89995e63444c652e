"""Every example marked in docs/ runs as written, so the guides cannot drift from the code.

Convention (also in docs/contributing.md): a fenced ``bash`` or ``python`` block whose
previous line is the HTML comment ``<!-- example -->``, at the start of the line, is an example
(an indented one is text, e.g. in a code block that shows the convention). Markdown renderers hide
the comment; this test finds every such block in ``docs/**/*.md``, so marking a block in any
guide adds it here with no change to this file. The blocks of one guide run in the order they
appear, in one shared scratch folder, so a later block may use what an earlier one wrote:

* ``bash`` blocks run with ``bash -euo pipefail`` from the repository root, with the
  interpreter running the tests first on ``PATH`` (``python`` is this environment's);
* ``python`` blocks run as ``python -`` from the repository root;
* ``/tmp/`` in a block is redirected to the guide's scratch folder (a user's ``/tmp/x`` is
  the test's ``<scratch>/x``), so parallel test runs cannot collide;
* progress bars are off (``TQDM_DISABLE=1``) and matplotlib draws off-screen.

A block passes when it exits with status 0. Mark only blocks that are cheap at the sizes they
are written with (the whole file should take well under a minute on 2 cores): keep the sizes
small in the block itself (``data.n_train=120``, ``--n 50``) and leave expensive blocks
unmarked. A ``<!-- example -->`` line not followed by a ``bash``/``python`` fence is an error.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
MARKER = "<!-- example -->"
FENCE = re.compile(r"^```(\w+)$")
LANGS = ("bash", "python")
TIMEOUT_S = 180


def examples(path: Path) -> list[tuple[int, str, str]]:
    """``(line number, language, code)`` of each marked block of the Markdown file ``path``."""
    lines = path.read_text().splitlines()
    found = []
    for i, line in enumerate(lines):
        if line.rstrip() != MARKER:  # at the start of the line: an indented one is text showing the convention
            continue
        fence = FENCE.match(lines[i + 1].rstrip()) if i + 1 < len(lines) else None
        if fence is None or fence.group(1) not in LANGS:
            raise ValueError(f"{_where(path)}:{i + 1}: {MARKER} must be followed by a ```bash or ```python fence")
        end = next((j for j in range(i + 2, len(lines)) if lines[j].rstrip() == "```"), None)
        if end is None:
            raise ValueError(f"{_where(path)}:{i + 2}: the example's fence is never closed")
        found.append((i + 2, fence.group(1), "\n".join(lines[i + 2:end]) + "\n"))
    return found


def _where(path: Path) -> str:
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def guides() -> list[Path]:
    return sorted(p for p in DOCS.rglob("*.md") if any(line.rstrip() == MARKER for line in p.read_text().splitlines()))


def test_marker_is_used() -> None:
    """The convention is alive: at least a few guides carry examples (a renamed marker fails here)."""
    assert len(guides()) >= 3, [str(p) for p in guides()]


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH", "")]))
    env.update(TQDM_DISABLE="1", MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
    return env


@pytest.mark.parametrize("guide", guides(), ids=lambda p: str(p.relative_to(REPO)))
def test_examples_run(guide: Path, tmp_path: Path) -> None:
    env = _environment()
    for line, lang, code in examples(guide):
        code = code.replace("/tmp/", f"{tmp_path}/")
        cmd = ["bash", "-euo", "pipefail", "-c", code] if lang == "bash" else [sys.executable, "-"]
        res = subprocess.run(cmd, input=None if lang == "bash" else code, cwd=REPO, env=env, text=True,
                             capture_output=True, timeout=TIMEOUT_S)
        assert res.returncode == 0, (
            f"{guide.relative_to(REPO)}:{line}: the {lang} example exited {res.returncode}\n--- example\n{code}"
            f"--- stdout (end)\n{res.stdout[-3000:]}\n--- stderr (end)\n{res.stderr[-3000:]}")


def test_examples_parser(tmp_path: Path) -> None:
    doc = tmp_path / "guide.md"
    doc.write_text("text\n<!-- example -->\n```bash\necho one\n```\n\n```bash\necho unmarked\n```\n"
                   "<!-- example -->\n```python\nprint(2)\n```\n")
    assert examples(doc) == [(3, "bash", "echo one\n"), (11, "python", "print(2)\n")]
    doc.write_text("    <!-- example -->\n    ```bash\n    echo shown, not run\n    ```\n")
    assert examples(doc) == []
    doc.write_text("<!-- example -->\n```json\n{}\n```\n")
    with pytest.raises(ValueError, match="must be followed by"):
        examples(doc)
    doc.write_text("<!-- example -->\n```bash\necho never closed\n")
    with pytest.raises(ValueError, match="never closed"):
        examples(doc)
