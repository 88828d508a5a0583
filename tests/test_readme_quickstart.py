"""The README's "Quick start" code runs as written."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def _quick_start_blocks() -> list[str]:
    text = README.read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_quick_start_runs(capsys) -> None:
    blocks = _quick_start_blocks()
    assert blocks, "README.md has no python block under 'Quick start'"
    for code in blocks:
        exec(compile(code, f"{README}:quick-start", "exec"), {"__name__": "__readme__"})
    assert "egocentric" in capsys.readouterr().out
