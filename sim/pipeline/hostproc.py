"""Entry point of a host process: `python -m sim.pipeline.hostproc SPEC.json`, its key
(comms.bus_auth, hex) as the first line of its standard input (sim.pipeline.hosts)."""

from __future__ import annotations

import logging
import resource
import sys
import time
from pathlib import Path

import msgspec

from comms import bus_auth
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
    try:
        key = bus_auth.parse_key(sys.stdin.readline(), "the key on standard input")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.stdin.close()
    session = open_session(connect=spec.connect)
    try:
        perf = serve(spec, session, key)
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
