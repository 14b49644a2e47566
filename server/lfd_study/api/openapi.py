"""Dump the OpenAPI schema the frontend's types are generated from.

`python -m lfd_study.api.openapi frontend/src/api/openapi.json`, then
`cd frontend && npm run gen:api`.
"""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from pydantic.json_schema import models_json_schema

from lfd_study.api.ws.protocol import MESSAGE_MODELS


def schema_document(app: FastAPI) -> dict[str, Any]:
    """The app's OpenAPI document with the WebSocket protocol's message schemas added to its
    components: one file generates the TypeScript types of both protocols."""
    document = copy.deepcopy(app.openapi())
    schemas = document.setdefault("components", {}).setdefault("schemas", {})
    _, defs = models_json_schema(
        [(model, "serialization") for model in MESSAGE_MODELS],
        ref_template="#/components/schemas/{model}",
    )
    for name, schema in defs["$defs"].items():
        if schemas.setdefault(name, schema) != schema:
            raise ValueError(f"the WebSocket schema {name} differs from the HTTP API's")
    return document


def render(app: FastAPI) -> str:
    return json.dumps(schema_document(app), indent=1, sort_keys=True) + "\n"


def main() -> None:
    from lfd_study.api.app import create_app
    from lfd_study.api.settings import ApiSettings

    text = render(create_app(ApiSettings()))
    if len(sys.argv) > 1:
        Path(sys.argv[1]).write_text(text)
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main()
