"""The README's promises: every Python snippet runs as written, in order, in a folder where
`armo-fit demo` has run (the README tells a new user to run it first)."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from armo.cli import main

    folder = tmp_path_factory.mktemp("readme")
    assert main(["demo", "--output", str(folder / "armo-demo-output"), "--frames", "20", "--threads", "2"]) == 0
    return folder


@pytest.mark.skipif(not README.is_file(), reason="the README is not beside the tests (an installed test copy)")
def test_every_python_snippet_of_the_readme_runs_as_written(demo_folder: Path) -> None:
    blocks = python_blocks(README.read_text())
    assert len(blocks) >= 4
    namespace: dict = {}
    cwd = os.getcwd()
    os.chdir(demo_folder)
    try:
        for number, block in enumerate(blocks, start=1):
            try:
                exec(compile(block, f"README.md python block {number}", "exec"), namespace)
            except Exception as error:  # noqa: BLE001 - name the block that failed
                raise AssertionError(f"README python block {number} fails:\n{block}\n{type(error).__name__}: {error}") from error
    finally:
        os.chdir(cwd)


def test_the_command_line_describes_itself_and_has_a_version(capsys: pytest.CaptureFixture) -> None:
    from armo import __version__
    from armo.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "fit mouse meshes to multi-camera keypoints and depth" in out and "demo" in out and "Exit status" in out
    with pytest.raises(SystemExit):
        main(["--version"])
    assert __version__ in capsys.readouterr().out
