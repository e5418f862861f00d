"""The code says what it does; its history is in docs/.

No date (``2026-12-22``) and no "§" reference anywhere in ``lapjax/**/*.py`` (a measurement
history belongs in docs/results/, a long explanation in docs/MODEL.md or docs/CONTRACTS.md),
and no module docstring longer than 15 lines.  Each failure names the file and line.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILES = sorted((ROOT / "lapjax").rglob("*.py"))
DATE = re.compile(r"20\d\d-\d\d-\d\d")
MAX_DOC_LINES = 15


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_there_are_files_to_check():
    assert len(FILES) > 20


def test_no_date_or_section_sign_in_the_code():
    bad = [f"{_rel(p)}:{i}: {line.strip()}"
           for p in FILES
           for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
           if DATE.search(line) or "§" in line]
    assert not bad, ("dates and § references belong in docs/ (a measurement history in "
                     "docs/results/):\n" + "\n".join(bad))


def test_module_docstrings_are_short():
    bad = []
    for p in FILES:
        tree = ast.parse(p.read_text(encoding="utf-8"))
        doc = ast.get_docstring(tree, clean=False)
        if doc is not None and len(doc.splitlines()) > MAX_DOC_LINES:
            bad.append(f"{_rel(p)}:{tree.body[0].lineno}: module docstring of "
                       f"{len(doc.splitlines())} lines")
    assert not bad, (f"module docstrings of at most {MAX_DOC_LINES} lines; the long "
                     "explanation goes to docs/MODEL.md or docs/CONTRACTS.md:\n" + "\n".join(bad))


def test_the_checks_catch_what_they_look_for():
    assert DATE.search("0.98 until 2026-12-22") and not DATE.search("seed 2026, 12 envs")
    doc = ast.get_docstring(ast.parse('"""a\n' + "line\n" * MAX_DOC_LINES + '"""\n'),
                            clean=False)
    assert len(doc.splitlines()) > MAX_DOC_LINES
