"""Fixtures: one CA and farm certificates per test session (openssl), a rogue CA."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from shared.security import create_ca, create_certificates, identity, issue_certificate


@dataclass(frozen=True)
class Certs:
    dir: Path
    ca: Path
    rogue_dir: Path

    def pem(self, ident: str) -> Path:
        return self.dir / f"{ident}.pem"

    def key(self, ident: str) -> Path:
        return self.dir / f"{ident}.key"


@pytest.fixture(scope="session")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Certs:
    d = tmp_path_factory.mktemp("pki")
    create_certificates(
        d, coordinator_hosts=["localhost", "127.0.0.1"], workers=["w1", "w2"], operators=["alice"]
    )
    # a server certificate that names another host (for server-name verification)
    ca_cert, ca_key = d / "ca.pem", d / "ca.key"
    issue_certificate(d, ca_cert, ca_key, "coordinator.elsewhere", ["coordinator.example.invalid"])
    # a rogue CA issuing a certificate with a legitimate-looking CN
    r = tmp_path_factory.mktemp("rogue")
    rca, rkey = create_ca(r, name="rogue CA")
    issue_certificate(r, rca, rkey, identity("worker", "w1"))
    issue_certificate(r, rca, rkey, identity("coordinator"), ["localhost", "127.0.0.1"])
    return Certs(d, ca_cert, r)
