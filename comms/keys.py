"""Zenoh key expressions. Everything of a run lives under `vtl/<run_id>/`."""

from __future__ import annotations

import re

_RUN_ID = re.compile(r"^[A-Za-z0-9_.\-]+$")


class RunKeys:
    """The keys of one run; see docs/wire.md for what travels on each."""

    def __init__(self, run_id: str) -> None:
        if not _RUN_ID.match(run_id):
            raise ValueError(f"run id {run_id!r} may contain only letters, digits, '_', '.', '-'")
        self.run_id = run_id
        self.prefix = f"vtl/{run_id}"

    def clock(self, host: str) -> str:
        return f"{self.prefix}/clock/{host}"

    def done(self, host: str) -> str:
        return f"{self.prefix}/done/{host}"

    @property
    def done_any(self) -> str:
        return f"{self.prefix}/done/*"

    def ready(self, host: str) -> str:
        return f"{self.prefix}/ready/{host}"

    @property
    def ready_any(self) -> str:
        return f"{self.prefix}/ready/*"

    @property
    def setup(self) -> str:
        """Where the driver answers queries for the run's public set-up (docs/wire.md)."""
        return f"{self.prefix}/setup"

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"

    def host_of(self, key: str) -> str:
        """The last chunk of a key: the host name for done/ and ready/ keys."""
        return key.rsplit("/", 1)[-1]
