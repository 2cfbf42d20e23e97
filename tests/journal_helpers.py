"""Builders for tests that write journals by hand: a signing key, the trust store that holds its
public half, a start record that reads (spec text and signing included) and a position's
channel record whose statistics are the ones the journal recomputes from its codes."""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from typing import Any

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from harness.station.config import ProductSpec, load_product_spec
from harness.station.journal import channel_stats
from harness.station.keys import PublicKey, Signer, TrustStore
from harness.station.preflight import SIM_SPEC

STATION_ID = "line3"


def new_signer(*, simulated: bool = False) -> Signer:
    """A station key of the test's own (never written to disk)."""
    return Signer(Ed25519PrivateKey.generate(), simulated=simulated)


def trust_of(signer: Signer, station_id: str = STATION_ID) -> TrustStore:
    """A trust store holding ``signer``'s public key for ``station_id``."""
    raw = signer.private.public_key().public_bytes(serialization.Encoding.Raw,
                                                   serialization.PublicFormat.Raw)
    key = PublicKey(key_id=signer.key_id, station_id=station_id, simulated=signer.simulated,
                    raw=raw, source="test key")
    return TrustStore({key.key_id: key})


@cache
def sim_spec() -> ProductSpec:
    return load_product_spec(SIM_SPEC)


def start_fields(signer: Signer, unit: str = "SN0001", *, lot: str = "L1", attempt: int = 1,
                 station_id: str = STATION_ID) -> dict[str, Any]:
    """A start record (without ``type``) with every field the journal requires; its spec is the
    simulated product spec, text and hashes agreeing."""
    spec = sim_spec()
    return {"unit": unit, "lot": lot, "attempt": attempt,
            "station": {"id": station_id, "g_mps2": 9.8152, "simulated": signer.simulated},
            "signing": {"key_id": signer.key_id, "simulated": signer.simulated},
            "software": {"version": "0.1.0", "git_revision": ""},
            "hashes": {"station_config": "a" * 64, "product_spec": spec.sha256},
            "plan": {"kind": "sweep", "angles_deg": [0.0, 45.0, 90.0], "runs": 2},
            "axes": {"X": {"address": 72}, "Y": {"address": 73}},
            "spec": {"text": spec.text, "sha256": spec.sha256, "source": spec.source},
            "utc_ms": 1_700_000_000_000}


def channel(codes: Sequence[int | float], **extra: Any) -> dict[str, Any]:
    """One channel of a position record: the codes with the mean, std and n the journal
    checks them against."""
    mean, std = channel_stats(codes)  # type: ignore[arg-type]  # floats: for hostile journals
    return {"codes": list(codes), "mean": mean, "std": std, "n": len(codes), **extra}
