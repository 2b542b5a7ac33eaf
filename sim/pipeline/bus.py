"""A run's own bus (docs/wire.md "Security"): its endpoints, its hosts' keys, TLS and
Zenoh's access control, and what it leaves behind (nothing).

- `procs`: the driver listens on a unix socket in a directory made fresh for the run,
  that only the run's user may enter (0700), removed after the run: another user's
  process cannot connect.
- Every host gets a key of its own (comms.bus_auth): random for the hosts the run
  starts (handed over in memory or down a pipe, sim.pipeline.hosts); for the external
  hosts the key of `bus.key_file`, or a fresh one written beside the run's log while it
  lasts. A process of the same user that joins cannot speak for a host, nor for the
  driver: what it sends without a valid proof is refused and counted.
- `tls/` endpoints in `listen`: Zenoh's TLS (mutual with `bus.mtls`), and with `bus.acl`
  its access control (comms.zenoh_transport.run_acl).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from comms import bus_auth
from comms.zenoh_transport import BusTls, RunSocket, Session, open_session, run_acl
from sim.config import ConfigError, RunConfig

EXTERNAL_KEY_FILE = "external-hosts.key"  # in the run's directory, while the run lasts


class RunBus:
    def __init__(self, cfg: RunConfig, run_id: str, out_dir: Path,
                 notify: Callable[[str], None]) -> None:
        """Makes the hosts' keys (and the external hosts' key file, if it is the run's);
        `open()` makes the socket's directory and the session, `close()` removes what
        the run made."""
        self.cfg = cfg
        self.run_id = run_id
        self.socket: RunSocket | None = None
        self.own: tuple[str, ...] = ()  # the run's private endpoint, for its host processes
        self._made_key_file: Path | None = None
        self.keys = {name: bus_auth.new_key() for name in cfg.host_names()
                     if name not in cfg.external_hosts}
        if cfg.external_hosts:
            key, where = self._external_key(out_dir)
            self.keys.update({name: key for name in cfg.external_hosts})
            notify(f"the key of external host(s) {', '.join(cfg.external_hosts)} is in "
                   f"{where} (examples/external_itc.py --key-file; docs/wire.md)")

    def _external_key(self, out_dir: Path) -> tuple[bytes, Path]:
        path = Path(self.cfg.bus.key_file) if self.cfg.bus.key_file else None
        if path is not None and path.exists():
            try:
                return bus_auth.read_key_file(path), path
            except ValueError as exc:
                raise ConfigError(f"bus.key_file: {exc}") from None
        key = bus_auth.new_key()
        if path is None:  # the run's own, for this run only
            path = out_dir / EXTERNAL_KEY_FILE
            path.unlink(missing_ok=True)  # an older run's
            self._made_key_file = path
        try:
            bus_auth.write_key_file(path, key)
        except OSError as exc:
            raise ConfigError(f"bus.key_file: cannot write {path}: {exc.strerror}") from None
        return key, path

    def open(self) -> Session:
        cfg = self.cfg
        if cfg.layout == "procs":
            self.socket = RunSocket(self.run_id)
            self.own = (self.socket.endpoint,)
        tls = (BusTls(cfg.bus.tls_ca, cfg.bus.tls_cert, cfg.bus.tls_key, cfg.bus.mtls)
               if cfg.bus.tls else None)
        acl = (run_acl(self.run_id, {name: name for name in cfg.external_hosts})
               if cfg.bus.acl else None)
        return open_session(listen=(*self.own, *cfg.listen), tls=tls, acl=acl)

    def close(self) -> None:
        if self.socket is not None:
            self.socket.remove()
        if self._made_key_file is not None:
            self._made_key_file.unlink(missing_ok=True)

