"""The project's documents speak to its users: a short README with the two commands first, and no
session or issue numbers anywhere in the project's files (history belongs in commit messages)."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_readme_is_the_front_door():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) < 400
    first_screen = "\n".join(lines[:30])
    assert "make demo" in first_screen and "make test" in first_screen
    for page in re.findall(r"\]\((docs/[^)#]+)", "\n".join(lines)):
        assert (ROOT / page).exists(), page


def test_no_session_or_issue_numbers_in_the_project():
    try:
        files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                               text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the project's files cannot be listed")
    pattern = re.compile(r"\b(session|issue) [0-9]+", re.I)
    found = []
    for name in files:
        path = ROOT / name
        if path.suffix in (".png", ".jpg", ".ply", ".stl", ".obj", ".glb", ".tif", ".zip") or not path.is_file():
            continue
        try:
            text = path.read_text()
        except (UnicodeDecodeError, OSError):
            continue
        found += [f"{name}:{k + 1}: {line.strip()[:100]}" for k, line in enumerate(text.splitlines())
                  if pattern.search(line)]
    assert not found, "\n".join(found)
