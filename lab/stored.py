"""Reading back what dvrk-twin stored (JSON records, arrays, datasets): a file that cannot be read
as what it should be is refused in one line that names it, says what is wrong and how to make it
again (`StoredFileError`), never with a traceback or a library's many-line message."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path

from twin.errors import one_line


class StoredFileError(ValueError):
    """A stored file that is corrupt, truncated or not the kind of file it should be."""


@contextlib.contextmanager
def reading(path: Path, remedy: str) -> Iterator[None]:
    """Refuse, as a `StoredFileError` naming `path` and `remedy` (how to make it again), any
    error the block raises while it reads `path`."""
    try:
        yield
    except (StoredFileError, FileNotFoundError):  # a missing file is not a damaged one
        raise
    except Exception as error:  # noqa: BLE001  (numpy, pyarrow, zip and json raise many kinds)
        raise StoredFileError(
            f"{path} cannot be read ({one_line(error)}): corrupt or truncated; {remedy}"
        ) from None


def read_json(path: Path, remedy: str, keys: tuple[str, ...] = ()) -> dict:
    """The JSON object stored at `path`, refused (`StoredFileError`) when it is not readable JSON
    or lacks one of `keys`."""
    with reading(path, remedy):
        record = json.loads(Path(path).read_text())
    if not isinstance(record, dict):
        raise StoredFileError(f"{path} holds no JSON object; {remedy}")
    missing = [key for key in keys if key not in record]
    if missing:
        raise StoredFileError(
            f"{path} has no {', '.join(missing)}: not the file it should be; {remedy}"
        )
    return record


def write_json(path: Path, record: dict) -> None:
    """Store `record` at `path` whole: written beside it, then put in its place, so that an
    interruption leaves the old file or none, never half of one."""
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(record, indent=2, default=str))
    partial.replace(path)
