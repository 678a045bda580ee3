"""The deployment's Zenoh certificates (cagetrack.certs): chain, names, file modes, refusals."""

from __future__ import annotations

import ipaddress
import stat
import subprocess
import sys

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from cryptography.x509.verification import PolicyBuilder, Store

from cagetrack.certs import CERTS_ENV, CertsError, certs_from_env, make_deployment, role_dir, zenoh_tls_settings

ROLES = ("router", "vehicle", "gcs", "sim")


def load(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


@pytest.fixture(scope="module")
def deployment(tmp_path_factory):
    """One deployment with the docker router's name as an extra host."""
    d = tmp_path_factory.mktemp("certs") / "deploy"
    make_deployment(d, ROLES, hosts=["zenoh-router", "10.1.2.3"])
    return d


def test_each_role_certificate_chains_to_the_ca_as_webpki_checks_it(deployment):
    """Each role's certificate verifies against the CA with X.509 path validation (server and client use)."""
    ca = load(deployment / "ca" / "ca.pem")
    store = Store([ca])
    for role in ROLES:
        leaf = load(deployment / role / "cert.pem")
        server = PolicyBuilder().store(store).build_server_verifier(x509.DNSName("zenoh-router"))
        assert server.verify(leaf, [])[-1] == ca
        loopback = x509.IPAddress(ipaddress.ip_address("127.0.0.1"))
        PolicyBuilder().store(store).build_server_verifier(loopback).verify(leaf, [])
        client = PolicyBuilder().store(store).build_client_verifier()
        assert client.verify(leaf, []).chain[-1] == ca
        assert load(deployment / role / "ca.pem") == ca


def test_another_deployments_certificate_does_not_verify(deployment, tmp_path):
    """A certificate from another CA, even for the same role, fails path validation against this CA."""
    make_deployment(tmp_path / "other", ["gcs"])
    store = Store([load(deployment / "ca" / "ca.pem")])
    with pytest.raises(x509.verification.VerificationError):
        PolicyBuilder().store(store).build_client_verifier().verify(load(tmp_path / "other" / "gcs" / "cert.pem"), [])


def test_common_name_is_the_role_and_san_lists_hosts(deployment):
    """CN = role (the ACL subject); SAN = role, localhost, loopback addresses and the extra hosts; EKU both."""
    for role in ROLES:
        leaf = load(deployment / role / "cert.pem")
        assert [a.value for a in leaf.subject.get_attributes_for_oid(NameOID.COMMON_NAME)] == [role]
        san = leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert set(san.get_values_for_type(x509.DNSName)) == {role, "localhost", "zenoh-router"}
        assert set(map(str, san.get_values_for_type(x509.IPAddress))) == {"127.0.0.1", "::1", "10.1.2.3"}
        eku = leaf.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
        assert not leaf.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        assert isinstance(leaf.public_key(), ec.EllipticCurvePublicKey)
        assert leaf.public_key().curve.name == "secp256r1"


def test_files_are_private(deployment):
    """Every file is mode 0600 and every folder 0700 (keys never readable by others)."""
    paths = sorted(deployment.rglob("*"))
    assert len([p for p in paths if p.is_file()]) == 2 + 3 * len(ROLES)
    for p in [deployment, *paths]:
        mode = stat.S_IMODE(p.stat().st_mode)
        assert mode == (0o700 if p.is_dir() else 0o600), (p, oct(mode))


def test_existing_files_are_not_overwritten_without_force(tmp_path):
    """A second run refuses and leaves every byte as it was; --force makes a new CA."""
    d = tmp_path / "d"
    make_deployment(d, ["gcs"])
    before = {p: p.read_bytes() for p in d.rglob("*.pem")}
    with pytest.raises(CertsError, match="--force"):
        make_deployment(d, ["gcs", "sim"])
    assert {p: p.read_bytes() for p in d.rglob("*.pem")} == before
    assert not (d / "sim").exists()
    make_deployment(d, ["gcs"], force=True)
    assert (d / "ca" / "ca.pem").read_bytes() != before[d / "ca" / "ca.pem"]
    assert stat.S_IMODE((d / "gcs" / "key.pem").stat().st_mode) == 0o600


@pytest.mark.parametrize("names", [["ca"], ["Gcs"], ["gcs", "gcs"], ["../x"], []])
def test_bad_role_names_are_refused(tmp_path, names):
    """Names that are not one lower-case label, the CA's folder name, duplicates and none are refused."""
    with pytest.raises(CertsError):
        make_deployment(tmp_path / "d", names)
    assert not (tmp_path / "d").exists()


def test_role_dir_takes_a_role_folder_or_a_deployment(deployment, tmp_path, monkeypatch):
    """A process finds its files in a role folder (a container's mount) or in DIR/ROLE; else a clear error."""
    assert role_dir(deployment, "sim") == deployment / "sim"
    assert role_dir(deployment / "sim", "vehicle") == deployment / "sim"  # a mounted folder is whatever it holds
    with pytest.raises(CertsError, match="injector"):
        role_dir(deployment, "injector")
    tls = zenoh_tls_settings(deployment / "gcs")
    assert tls["enable_mtls"] is True and tls["connect_certificate"].endswith("gcs/cert.pem")
    monkeypatch.delenv(CERTS_ENV, raising=False)
    assert certs_from_env("gcs") is None
    monkeypatch.setenv(CERTS_ENV, str(deployment))
    assert certs_from_env("vehicle") == zenoh_tls_settings(deployment / "vehicle")


def test_cli_makes_a_deployment_and_refuses_a_second(tmp_path):
    """`cagetrack certs DIR --names ... --host ...` writes the files; run again it exits 2 naming --force."""
    cmd = [sys.executable, "-m", "cagetrack.app", "certs", str(tmp_path / "d"), "--names", "router,gcs",
           "--host", "zenoh-router"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    san = load(tmp_path / "d" / "router" / "cert.pem").extensions.get_extension_for_class(x509.SubjectAlternativeName)
    assert "zenoh-router" in san.value.get_values_for_type(x509.DNSName)
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--force" in res.stderr
