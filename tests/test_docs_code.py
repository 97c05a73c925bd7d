"""The Python in README.md and docs/*.md runs as printed: each file's code blocks in order, in one namespace (a
later block uses what an earlier one defined)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def blocks(path: Path) -> list[str]:
    return BLOCK.findall(path.read_text())


@pytest.mark.slow
@pytest.mark.parametrize("path", [path for path in FILES if blocks(path)], ids=lambda path: path.name)
def test_the_code_blocks_of_the_docs_run(path):
    namespace = {"__name__": f"docs_{path.stem}"}
    for number, code in enumerate(blocks(path), 1):
        exec(compile(code, f"{path.name} block {number}", "exec"), namespace)

