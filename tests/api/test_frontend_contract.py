"""The frontend's generated API types and its protocol tests, checked from the Python suite.

`frontend/src/api/openapi.json` is the server's schema (participant and dashboard routes)
and `schema.d.ts` is generated from it; both are committed, so a server change that the
frontend has not caught up with fails here. Both apps take their API types from it through
one client (`frontend/src/api/http.ts`), typed by operation id. The TypeScript half of the
WebSocket protocol tests (the same golden fixtures as `test_ws_protocol.py`) runs through
`npm test`.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from lfd_study.api.app import create_app
from lfd_study.api.openapi import render
from lfd_study.api.settings import ApiSettings

FRONTEND = Path(__file__).resolve().parents[2] / "frontend"
NODE_MODULES = FRONTEND / "node_modules"
needs_node = pytest.mark.skipif(
    shutil.which("npm") is None or not NODE_MODULES.is_dir(),
    reason="frontend dependencies are not installed (make frontend)",
)


def test_committed_openapi_schema_is_current() -> None:
    committed = (FRONTEND / "src" / "api" / "openapi.json").read_text()
    assert render(create_app(ApiSettings())) == committed, (
        "regenerate: python -m lfd_study.api.openapi frontend/src/api/openapi.json "
        "&& (cd frontend && npm run gen:api)"
    )


def test_operation_ids_are_stable_and_unique() -> None:
    schema = create_app(ApiSettings()).openapi()
    ids = [op["operationId"] for path in schema["paths"].values() for op in path.values()]
    assert len(ids) == len(set(ids))
    assert {"getParticipantState", "putLabel", "getCurrentRollout", "openParticipantLink"} <= set(
        ids
    )


def test_no_hand_written_copy_of_a_schema_type() -> None:
    """An `interface` named after a schema (`StudyOut` or `Study`) is a copy that drifts."""
    schemas = set(create_app(ApiSettings()).openapi()["components"]["schemas"])
    names = schemas | {name.removesuffix("Out") for name in schemas}
    copies = [
        f"{path.relative_to(FRONTEND)}: {match.group(1)}"
        for path in sorted((FRONTEND / "src").rglob("*.ts"))
        if path.name != "schema.d.ts"
        for match in re.finditer(r"^(?:export )?interface (\w+)", path.read_text(), re.M)
        if match.group(1) in names
    ]
    assert copies == [], "use the generated types (Schemas[...] from api/http.ts)"


@needs_node
def test_generated_typescript_types_are_current(tmp_path: Path) -> None:
    out = tmp_path / "schema.d.ts"
    subprocess.run(
        ["npx", "--no-install", "openapi-typescript", "src/api/openapi.json", "-o", str(out)],
        cwd=FRONTEND,
        check=True,
        capture_output=True,
        timeout=120,
    )
    assert out.read_text() == (FRONTEND / "src" / "api" / "schema.d.ts").read_text()


@needs_node
def test_typescript_protocol_tests_pass() -> None:
    result = subprocess.run(
        ["npm", "test", "--silent"], cwd=FRONTEND, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    assert "# fail 0" in result.stdout


@needs_node
def test_typescript_typechecks() -> None:
    result = subprocess.run(
        ["npx", "--no-install", "tsc", "--noEmit"],
        cwd=FRONTEND,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout[-4000:]
