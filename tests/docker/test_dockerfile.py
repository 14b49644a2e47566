"""docker/Dockerfile is checked without a daemon (none can pull images here): what it
copies exists and reaches the build context, and it installs the versions the tests ran
with (constraints.txt) and pyproject's torch."""

from __future__ import annotations

import fnmatch
import re
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOCKERFILE = REPO / "docker" / "Dockerfile"


def _instructions() -> list[tuple[str, str]]:
    """(instruction, arguments) in order, continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def _ignored(path: str, patterns: list[str]) -> bool:
    parts = Path(path).parts
    prefixes = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    return any(
        fnmatch.fnmatch(prefix, p.removeprefix("**/")) or fnmatch.fnmatch(prefix, p)
        for p in patterns
        for prefix in prefixes
    )


def test_every_copied_path_exists_and_is_in_the_build_context() -> None:
    patterns = [
        line.strip().rstrip("/")
        for line in (REPO / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert ".venv" in patterns  # the context stays small
    assert ".git" in patterns
    copied = []  # sources are the build context's paths (the repository root), not WORKDIR's
    for word, rest in _instructions():
        if word == "COPY" and not rest.startswith("--from"):
            *sources, _ = rest.split()
            copied += sources
    assert copied, "the Dockerfile copies nothing?"
    for source in copied:
        source = source.rstrip("/").removesuffix("/.") or "."
        assert (REPO / source).exists(), f"COPY {source}: no such path in the repository"
        assert not _ignored(source, patterns), f"COPY {source}: excluded by .dockerignore"


def test_the_image_installs_the_tested_versions() -> None:
    steps = _instructions()
    installs = [i for i, (w, r) in enumerate(steps) if w == "RUN" and "pip install" in r]
    project = [i for i in installs if re.search(r"pip install .*(\s|^)\.$", steps[i][1])]
    assert len(project) == 1, "one `pip install .` of the project"
    (at,) = project
    assert "-c constraints.txt" in steps[at][1]
    copied_before = " ".join(r for w, r in steps[:at] if w == "COPY")
    assert "constraints.txt" in copied_before.split()
    pins = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    (torch_pin,) = [p for p in pins if p.startswith("torch")]
    torch_installs = [r for i, (w, r) in enumerate(steps) if i in installs and "torch" in r]
    assert torch_installs
    assert all(torch_pin in r for r in torch_installs), torch_pin
    constrained = (REPO / "constraints.txt").read_text().splitlines()
    assert not any(line.startswith("torch==") for line in constrained), "torch: pyproject only"
