"""``canopy certs init|issue``: a separate CA, one leaf per role, what rustls needs in each."""

from __future__ import annotations

import ipaddress
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from canopy.certs import CertsError, common_name_of, init_certs, issue_client
from canopy.cli import main
from protocol.security import default_certs_dir

STACK = ["sim", "onboard.cf1", "ground", "recorder", "supervisor"]


def _load(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _names(cert: x509.Certificate, oid: x509.ObjectIdentifier) -> list[str]:
    return [str(a.value) for a in cert.subject.get_attributes_for_oid(oid)]


def test_that_init_makes_a_separate_ca_and_one_leaf_per_role_with_the_sans(
        tmp_path: Path) -> None:
    written = init_certs(tmp_path / "certs")

    certs = tmp_path / "certs"
    ca = _load(certs / "ca.pem")
    assert {p.name for p in written} == {"ca.pem", "ca.key", *(f"{cn}.pem" for cn in STACK)}
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for cn in STACK:
        leaf = _load(certs / f"{cn}.pem")
        assert _names(leaf, NameOID.COMMON_NAME) == [cn]
        assert leaf.issuer == ca.subject != leaf.subject
        leaf.verify_directly_issued_by(ca)  # raises if the CA did not sign it
        assert not leaf.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        san = leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert san.get_values_for_type(x509.DNSName) == ["localhost"]
        assert san.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("127.0.0.1")]
        usage = leaf.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert set(usage) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
        assert leaf.signature_hash_algorithm is not None
        assert leaf.signature_hash_algorithm.name == "sha256"
        assert stat.S_IMODE((certs / f"{cn}.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((certs / "ca.key").stat().st_mode) == 0o600


def test_that_init_keeps_the_ca_and_adds_only_missing_vehicles(tmp_path: Path) -> None:
    init_certs(tmp_path)
    ca_before = (tmp_path / "ca.pem").read_bytes()

    again = init_certs(tmp_path)
    more = init_certs(tmp_path, ["cf1", "cf2"])

    assert again == []
    assert [p.name for p in more] == ["onboard.cf2.pem"]
    assert (tmp_path / "ca.pem").read_bytes() == ca_before
    _load(tmp_path / "onboard.cf2.pem").verify_directly_issued_by(_load(tmp_path / "ca.pem"))


def test_that_init_with_force_replaces_the_ca_and_resigns_every_leaf(tmp_path: Path) -> None:
    init_certs(tmp_path)
    ca_before = (tmp_path / "ca.pem").read_bytes()

    written = init_certs(tmp_path, force=True)

    assert (tmp_path / "ca.pem").read_bytes() != ca_before
    assert len(written) == 2 + len(STACK)
    _load(tmp_path / "sim.pem").verify_directly_issued_by(_load(tmp_path / "ca.pem"))


@pytest.mark.parametrize("role", ["observer", "operator"])
def test_that_issue_writes_a_client_certificate_with_its_role_as_common_name(
        tmp_path: Path, role: str) -> None:
    init_certs(tmp_path / "certs")

    written = issue_client("alice", role, tmp_path / "certs", tmp_path / "out")

    out = tmp_path / "out"
    assert written == [out / "alice.pem", out / "alice.key", out / "ca.pem"]
    leaf = _load(out / "alice.pem")
    assert common_name_of(out / "alice.pem") == role
    assert _names(leaf, NameOID.ORGANIZATIONAL_UNIT_NAME) == ["alice"]
    assert (out / "ca.pem").read_bytes() == (tmp_path / "certs" / "ca.pem").read_bytes()
    leaf.verify_directly_issued_by(_load(out / "ca.pem"))
    assert stat.S_IMODE((out / "alice.key").stat().st_mode) == 0o600


def test_that_issue_refuses_a_bad_role_a_missing_ca_and_names_that_overwrite(
        tmp_path: Path) -> None:
    init_certs(tmp_path / "certs")

    with pytest.raises(ValueError, match="role"):
        issue_client("alice", "admin", tmp_path / "certs", tmp_path / "out")
    with pytest.raises(CertsError, match="no CA"):
        issue_client("alice", "observer", tmp_path / "nothing", tmp_path / "out")
    with pytest.raises(ValueError, match="CA's file name"):
        issue_client("ca", "observer", tmp_path / "certs", tmp_path / "out")
    with pytest.raises(ValueError, match="exists"):
        issue_client("sim", "observer", tmp_path / "certs", tmp_path / "certs")
    with pytest.raises(ValueError, match="certificate name"):
        issue_client("../alice", "observer", tmp_path / "certs", tmp_path / "out")
    assert common_name_of(tmp_path / "certs" / "sim.pem") == "sim"


def test_that_the_cli_inits_and_issues(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    certs, out = tmp_path / "certs", tmp_path / "out"

    code_init = main(["certs", "init", str(certs), "--vehicle-ids", "cf1,cf2"])
    code_issue = main(["certs", "issue", "bob", "--role", "operator", "--certs", str(certs),
                       "--out", str(out)])
    code_missing = main(["certs", "issue", "bob", "--role", "operator", "--certs",
                         str(tmp_path / "none"), "--out", str(out)])

    printed = capsys.readouterr()
    assert (code_init, code_issue, code_missing) == (0, 0, 1)
    assert common_name_of(certs / "onboard.cf2.pem") == "onboard.cf2"
    assert common_name_of(out / "bob.pem") == "operator"
    assert f"wrote {out / 'bob.pem'}" in printed.out
    assert "no CA" in printed.err


def test_that_the_default_folder_follows_xdg_state_home(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    assert default_certs_dir() == tmp_path / "canopy" / "certs"
    monkeypatch.delenv("XDG_STATE_HOME")
    assert default_certs_dir() == Path.home() / ".local" / "state" / "canopy" / "certs"


def test_that_init_adds_the_hubs_other_names_and_reissues_leaves_that_lack_them(
        tmp_path: Path) -> None:
    init_certs(tmp_path)

    written = init_certs(tmp_path, hosts=["10.0.0.5", "drone.example"])
    again = init_certs(tmp_path, hosts=["10.0.0.5"])

    assert {p.name for p in written} == {f"{cn}.pem" for cn in STACK}
    assert again == []
    san = _load(tmp_path / "sim.pem").extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["localhost", "drone.example"]
    assert san.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("127.0.0.1"),
                                                       ipaddress.ip_address("10.0.0.5")]
