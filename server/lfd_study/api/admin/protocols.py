"""The protocols the dashboard can start a study from: the shipped files, or an upload.

Only the shipped files' names can be picked (no user-chosen paths); an invalid protocol is
answered with every problem, by file, field and message.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import ValidationError

from lfd_study.api.admin.schemas import ProtocolFileOut, ProtocolProblem
from lfd_study.api.settings import REPO_ROOT
from lfd_study.study.errors import AppError, InvalidInput, NotFound
from lfd_study.study.protocol import Protocol, ProtocolError, parse_protocol

PROTOCOL_DIR = REPO_ROOT / "study_protocols"


class ProtocolInvalid(AppError):  # noqa: N818 - the store's HTTP vocabulary
    """A protocol file did not validate; `problems` name file, field and problem."""

    status_code = 422
    code = "protocol_invalid"

    def __init__(self, message: str, problems: list[ProtocolProblem]) -> None:
        super().__init__(message)
        self.problems = problems


def protocol_files(directory: Path = PROTOCOL_DIR) -> list[ProtocolFileOut]:
    """The shipped protocols; only these names can be picked (no user-chosen paths)."""
    out: list[ProtocolFileOut] = []
    for path in sorted(directory.glob("*.yaml")):
        try:
            protocol = parse_protocol(path.read_text(encoding="utf-8"), path.name)
            out.append(ProtocolFileOut(name=path.name, title=protocol.title, valid=True))
        except (ProtocolError, OSError):
            out.append(ProtocolFileOut(name=path.name, title=None, valid=False))
    return out


def _problems(exc: ProtocolError, source: str) -> list[ProtocolProblem]:
    cause = exc.__cause__
    if isinstance(cause, ValidationError):
        problems = []
        for err in cause.errors():
            loc = ""
            for part in err["loc"]:
                loc += f"[{part}]" if isinstance(part, int) else (f".{part}" if loc else str(part))
            problems.append(ProtocolProblem(file=source, field=loc or None, problem=err["msg"]))
        return problems
    message = str(exc)
    prefix = f"{source}: "
    return [
        ProtocolProblem(
            file=source,
            field=None,
            problem=message[len(prefix) :] if message.startswith(prefix) else message,
        )
    ]


def load_protocol_choice(
    library_file: str | None,
    upload_name: str | None,
    upload_text: str | None,
    directory: Path = PROTOCOL_DIR,
) -> tuple[Protocol, str]:
    if (library_file is None) == (upload_text is None):
        raise InvalidInput("give either library_file or upload_text")
    if library_file is not None:
        by_name = {p.name: p for p in directory.glob("*.yaml")}
        path = by_name.get(library_file)
        if path is None:
            raise NotFound(f"no protocol {library_file!r} in study_protocols/")
        text, source = path.read_text(encoding="utf-8"), path.name
    else:
        assert upload_text is not None
        text = upload_text
        source = Path(upload_name or "upload.yaml").name or "upload.yaml"
    try:
        return parse_protocol(text, source), text
    except ProtocolError as exc:
        problems = _problems(exc, source)
        raise ProtocolInvalid(f"{source}: invalid protocol", problems) from exc
