"""Entry point of a host process: `python -m sim.pipeline.hostproc SPEC.json`."""

from __future__ import annotations

import logging
import resource
import sys
import time
from pathlib import Path

import msgspec

from comms.transport import HostFailure
from comms.zenoh_transport import open_session
from sim.pipeline.hosts import HostSpec, perf_path, serve


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    if len(argv) != 1:
        print("usage: python -m sim.pipeline.hostproc SPEC.json", file=sys.stderr)
        return 2
    spec_path = Path(argv[0])
    spec = msgspec.json.decode(spec_path.read_bytes(), type=HostSpec)
    session = open_session(connect=spec.connect)
    try:
        perf = serve(spec, session)
    except HostFailure as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    perf = msgspec.structs.replace(perf, cpu_s=time.process_time(), peak_rss_mb=peak_mb)
    perf_path(spec_path).write_bytes(msgspec.json.encode(perf))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
