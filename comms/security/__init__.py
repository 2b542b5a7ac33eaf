"""Frames signed as IEEE 1609.2 signs them (docs/security.md).

- `envelope`: what travels: a frame's security envelope (application id, signer
  certificate, signature), the certificates and their permissions, and what a host
  reports of its verdicts (no cryptography here: comms.frames and comms.wire use it);
- `policy`: the `security` configuration, the application ids (PSIDs) per frame type,
  the permissions (SSPs) each kind of station holds, the verdicts;
- `crypto`: ECDSA P-256 (`signed`), or a keyed hash standing in for it (`modelled`);
- `authority`: the run's simulated certificate authority and the credentials it issues,
  deterministic from the run's seed;
- `layer`: a host's security: it signs what its agents send and screens what they are
  handed, so that an agent only ever gets accepted frames.
"""
