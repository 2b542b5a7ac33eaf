"""Which code made a run: the commit of the source tree `vtl` runs from.

A study mixes runs made at different times (a sweep skips the runs already done), so
each summary names the code that made it (`versions.vtl_commit` in summary.json and the
MCAP's `versions` metadata), and a sweep and a report say when runs of other code are
among theirs. A source tree with uncommitted changes to tracked files is named
`<commit>+dirty`; one that is not a git checkout (an installed wheel), `unknown`.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

UNKNOWN = "unknown"
SOURCE_DIR = Path(__file__).resolve().parent.parent  # the tree holding sim/, comms/, ...


@functools.cache
def source_commit(source_dir: Path = SOURCE_DIR) -> str:
    """The commit of the checkout holding `vtl`'s code, `+dirty` when a tracked file
    differs from it (run outputs are not tracked), else `unknown`."""
    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(source_dir), *args], capture_output=True,
                                  text=True, timeout=10, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if not commit or git("rev-parse", "--show-toplevel") is None:
        return UNKNOWN
    top = Path(git("rev-parse", "--show-toplevel") or "")
    if top.resolve() != source_dir.resolve():
        return UNKNOWN  # the code lives inside some other repository (a venv in it)
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return commit + ("+dirty" if dirty else "")
