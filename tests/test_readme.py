"""The README's Python examples run as written: its ``python`` code blocks, in order, as one
plain script (no ``if __name__ == "__main__":`` guard, as users paste them), in a fresh
folder.  Each block is announced on stderr, so a failure names the block that broke."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def readme_blocks() -> list[str]:
    return BLOCK.findall(README.read_text(encoding="utf-8"))


def test_the_readme_has_python_examples() -> None:
    blocks = readme_blocks()
    assert len(blocks) >= 5
    assert any("max_workers=2" in b for b in blocks)  # the example that used to die without a guard


@pytest.mark.slow
def test_readme_python_blocks_run_as_one_plain_script(tmp_path: Path) -> None:
    parts = [
        f"import sys as _sys\nprint('README block {k}', file=_sys.stderr, flush=True)\n{block}"
        for k, block in enumerate(readme_blocks(), 1)
    ]
    script = tmp_path / "readme_examples.py"
    script.write_text("\n".join(parts), encoding="utf-8")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    announced = [line for line in r.stderr.splitlines() if line.startswith("README block")]
    assert len(announced) == len(parts), r.stderr[-3000:]
    assert "Traceback" not in r.stderr
