"""Dump the OpenAPI schema the frontend's types are generated from.

`python -m lfd_study.api.openapi frontend/src/api/openapi.json`
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from fastapi import FastAPI


def schema_document(app: FastAPI) -> dict[str, Any]:
    return app.openapi()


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
