"""Entry point of a host process: `python -m sim.pipeline.hostproc SPEC.json`."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import msgspec

from comms.transport import HostFailure
from comms.zenoh_transport import open_session
from sim.pipeline.hosts import HostSpec, serve


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    if len(argv) != 1:
        print("usage: python -m sim.pipeline.hostproc SPEC.json", file=sys.stderr)
        return 2
    spec = msgspec.json.decode(Path(argv[0]).read_bytes(), type=HostSpec)
    session = open_session(connect=spec.connect)
    try:
        serve(spec, session)
    except HostFailure as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
