"""Which code made a run (sim.provenance): the commit of the source tree, dirty or not."""

from __future__ import annotations

import subprocess
from pathlib import Path

from sim.provenance import SOURCE_DIR, UNKNOWN, source_commit


def git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c",
                           "user.email=t@example.org", *args], check=True,
                          capture_output=True, text=True).stdout.strip()


def test_a_checkout_is_named_by_its_commit_and_dirty_when_a_tracked_file_changed(
        tmp_path: Path) -> None:
    git(tmp_path, "init", "-q")
    (tmp_path / "code.py").write_text("x = 1\n")
    git(tmp_path, "add", "code.py")
    git(tmp_path, "commit", "-q", "-m", "one")
    head = git(tmp_path, "rev-parse", "HEAD")
    assert source_commit.__wrapped__(tmp_path) == head
    (tmp_path / "runs").mkdir()  # run outputs (untracked) do not make it dirty
    (tmp_path / "runs" / "summary.json").write_text("{}")
    assert source_commit.__wrapped__(tmp_path) == head
    (tmp_path / "code.py").write_text("x = 2\n")
    assert source_commit.__wrapped__(tmp_path) == head + "+dirty"


def test_code_outside_a_checkout_of_its_own_is_unknown(tmp_path: Path) -> None:
    assert source_commit.__wrapped__(tmp_path) == UNKNOWN  # not a checkout
    git(tmp_path, "init", "-q")
    (tmp_path / "a").write_text("a")
    git(tmp_path, "add", "a")
    git(tmp_path, "commit", "-q", "-m", "one")
    inner = tmp_path / "site-packages"
    inner.mkdir()
    assert source_commit.__wrapped__(inner) == UNKNOWN  # inside another's repository


def test_this_source_tree_is_named() -> None:
    commit = source_commit(SOURCE_DIR)
    assert commit == UNKNOWN or len(commit.removesuffix("+dirty")) == 40
