"""The Python in README.md and docs/*.md: every name a block imports exists (fast), and each file's blocks run as
printed, in order, in one namespace (slow: a later block uses what an earlier one defined, and they fly the
20,000-vehicle fleets they show)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def blocks(path: Path) -> list[str]:
    return BLOCK.findall(path.read_text())


WITH_CODE = [path for path in DOCUMENTS if blocks(path)]


def test_the_documents_hold_python_blocks():
    names = {path.relative_to(ROOT).as_posix() for path in WITH_CODE}
    assert {"README.md", "docs/commands.md", "docs/models.md"} <= names


@pytest.mark.parametrize("path", WITH_CODE, ids=lambda path: path.relative_to(ROOT).as_posix())
def test_every_name_a_block_imports_exists(path):
    for code in blocks(path):
        imports = [node for node in ast.parse(code).body if isinstance(node, ast.Import | ast.ImportFrom)]
        exec(compile(ast.Module(body=imports, type_ignores=[]), str(path), "exec"), {})


@pytest.mark.slow
@pytest.mark.parametrize("path", WITH_CODE, ids=lambda path: path.relative_to(ROOT).as_posix())
def test_a_documents_blocks_run_in_order(path):
    namespace = {"__name__": f"docs_{path.stem}"}
    for number, code in enumerate(blocks(path), 1):
        exec(compile(code, f"{path.name} block {number}", "exec"), namespace)
