"""The one output-path policy of every command that writes a result to a path the user names.

- The output is never an input, inside one, or a folder holding one (even with ``--force``):
  ``bag replan IN -o IN`` would otherwise replace the recording it is reading.
- A path that exists (other than an empty folder) is refused unless ``force`` is given.
- With ``force`` a file is replaced; a folder only when everything in it matches what the
  command itself writes (``replaceable`` name patterns, e.g. a bag's ``metadata.yaml`` and
  ``*.mcap``), so a mistyped ``-o`` never deletes unrelated files.

Used by the bag writer (``bag_recorder``, ``bag replan``) and the JSON results of ``bench`` and
``bench-ros``. A refusal is an :class:`OutputPathError` naming the path; the commands report it
on stderr and exit with status 2.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable
from fnmatch import fnmatch
from pathlib import Path
from typing import Literal

EXIT_REFUSED = 2


class OutputPathError(ValueError):
    """The output path may not be written; ``path`` names it."""

    def __init__(self, path: Path, message: str) -> None:
        super().__init__(f"output '{path}' {message}")
        self.path = path


def _overlaps(a: Path, b: Path) -> bool:
    return a == b or a in b.parents or b in a.parents


def claim_output(
    path: str | Path,
    *,
    kind: Literal["file", "directory"],
    force: bool = False,
    inputs: Iterable[str | Path] = (),
    replaceable: Iterable[str] = (),
) -> Path:
    """Make ``path`` ready to be written as a new ``kind`` under the policy above.

    Returns ``path``; raises OutputPathError. With ``force``, what is there is removed here.
    """
    path = Path(path)
    target = path.resolve()
    for source in inputs:
        if _overlaps(target, Path(source).resolve()):
            raise OutputPathError(path, f"is, holds or lies inside the input '{source}'; "
                                        "choose another output")
    if not path.exists() and not path.is_symlink():
        return path
    is_dir = path.is_dir() and not path.is_symlink()
    if kind == "directory" and is_dir and not any(path.iterdir()):
        return path  # an empty folder: nothing to lose
    if (kind == "file") == is_dir:
        raise OutputPathError(path, f"exists and is not a {kind}")
    if not force:
        raise OutputPathError(path, "already exists; pass --force to replace it")
    if is_dir:
        patterns = list(replaceable)
        foreign = sorted(p.name for p in path.iterdir()
                         if not any(fnmatch(p.name, pattern) for pattern in patterns))
        if foreign:
            raise OutputPathError(path, f"holds '{foreign[0]}', which this command does not "
                                        "write: not replacing it, even with --force")
        shutil.rmtree(path)
    else:
        path.unlink()
    return path
