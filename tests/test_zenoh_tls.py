"""Zenoh over TLS on loopback, configured only through ``--zenoh-config`` files (docs/security.md).

A throwaway CA, a server certificate for localhost/127.0.0.1 and client certificates are made
with the ``cryptography`` package when it is installed, else with the ``openssl`` command;
with neither the tests are skipped. The config keys are those of eclipse-zenoh 1.x
(``transport/link/tls``: ``root_ca_certificate``, ``listen_private_key``,
``listen_certificate``, ``enable_mtls``, ``connect_private_key``, ``connect_certificate``;
``access_control``), checked against the installed build.
"""

import datetime
import ipaddress
import json
import shutil
import socket
import subprocess
import time

import numpy as np
import pytest

from runtime.laserscan import encode_laserscan
from runtime.radar_input import RadarSubscriber, StatusPublisher, open_session

pytestmark = pytest.mark.faults

RADAR_KEY, STATUS_KEY = "usv/radar/scan", "usv/runtime/status"


# ---------------------------------------------------------------- throwaway certificates
def _certs_with_cryptography(d, clients):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.timezone.utc)

    def name(cn):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def write_key(key, path):
        path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))

    def usage(**on):
        flags = dict(digital_signature=False, content_commitment=False, key_encipherment=False,
                     data_encipherment=False, key_agreement=False, key_cert_sign=False, crl_sign=False,
                     encipher_only=False, decipher_only=False)
        flags.update(on)
        return x509.KeyUsage(**flags)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name("usv-test-ca")).issuer_name(name("usv-test-ca"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now - datetime.timedelta(hours=1)).not_valid_after(now + datetime.timedelta(days=1))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .add_extension(usage(key_cert_sign=True, crl_sign=True), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    (d / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))

    def leaf(stem, cn, sans, eku):
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(name(cn)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(hours=1)).not_valid_after(now + datetime.timedelta(days=1))
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(usage(digital_signature=True, key_encipherment=True), critical=True)
                .add_extension(x509.ExtendedKeyUsage([eku]), critical=False)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        (d / f"{stem}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        write_key(key, d / f"{stem}.key")

    leaf("server", "localhost", [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))],
         ExtendedKeyUsageOID.SERVER_AUTH)
    for cn in clients:
        leaf(cn, cn, [x509.DNSName(cn)], ExtendedKeyUsageOID.CLIENT_AUTH)


def _certs_with_openssl(d, clients):
    def run(*args):
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=30)

    ec_key = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run("req", "-x509", *ec_key, "-keyout", "ca.key", "-out", "ca.pem", "-days", "1", "-subj", "/CN=usv-test-ca",
        "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign")

    def leaf(stem, cn, san, eku):
        (d / f"{stem}.ext").write_text("basicConstraints=critical,CA:FALSE\n"
                                       "keyUsage=critical,digitalSignature,keyEncipherment\n"
                                       f"extendedKeyUsage={eku}\nsubjectAltName={san}\n")
        run("req", *ec_key, "-keyout", f"{stem}.key", "-out", f"{stem}.csr", "-subj", f"/CN={cn}")
        run("x509", "-req", "-in", f"{stem}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", f"{stem}.pem", "-days", "1", "-extfile", f"{stem}.ext")

    leaf("server", "localhost", "DNS:localhost,IP:127.0.0.1", "serverAuth")
    for cn in clients:
        leaf(cn, cn, f"DNS:{cn}", "clientAuth")


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    clients = ("radar", "gcs")
    try:
        import cryptography  # noqa: F401
        _certs_with_cryptography(d, clients)
        return d
    except ImportError:
        pass
    if shutil.which("openssl") is None:
        pytest.skip("no way to make test certificates: neither the 'cryptography' package nor the 'openssl' "
                    "command is available")
    _certs_with_openssl(d, clients)
    return d


# ---------------------------------------------------------------- helpers
def free_tcp_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def config_file(path, tls=None, listen=(), access_control=None):
    """A Zenoh JSON5 config as an operator would write it (plain JSON is valid JSON5)."""
    cfg = {"mode": "peer", "listen": {"endpoints": list(listen)}, "scouting": {"multicast": {"enabled": False}},
           "transport": {"link": {"protocols": ["tls"], "tls": tls or {}}}}
    if access_control is not None:
        cfg["access_control"] = access_control
    path.write_text(json.dumps(cfg, indent=2))
    return path


def scan(stamp_s):
    return encode_laserscan(np.full(16, 20.0), -np.pi, 2 * np.pi / 16, 0.5, 50.0, stamp_s=stamp_s)


def publish_until(put, done, timeout_s=10.0, period_s=0.05):
    """``put(i)`` every period until ``done()`` (or the timeout); returns how many were put."""
    end = time.monotonic() + timeout_s
    i = 0
    while time.monotonic() < end and not done():
        put(i)
        i += 1
        time.sleep(period_s)
    return i


# ---------------------------------------------------------------- tests
def test_laserscan_over_tls_reaches_only_a_client_that_trusts_the_ca(certs, tmp_path):
    port = free_tcp_port()
    server_cfg = config_file(tmp_path / "radar.json5", listen=[f"tls/127.0.0.1:{port}"],
                             tls={"listen_private_key": str(certs / "server.key"),
                                  "listen_certificate": str(certs / "server.pem")})
    client_cfg = config_file(tmp_path / "runtime.json5", tls={"root_ca_certificate": str(certs / "ca.pem")})
    stranger_cfg = config_file(tmp_path / "stranger.json5")        # TLS, but without our CA
    sessions = [open_session(config_file=server_cfg)]
    try:
        sessions.append(open_session([f"tls/127.0.0.1:{port}"], config_file=client_cfg))
        sessions.append(open_session([f"tls/localhost:{port}"], config_file=stranger_cfg))
        radar, stranger = RadarSubscriber(sessions[1], RADAR_KEY), RadarSubscriber(sessions[2], RADAR_KEY)
        pub = sessions[0].declare_publisher(RADAR_KEY)
        sent = publish_until(lambda i: pub.put(scan(float(i))), lambda: radar.received >= 5)
        got = radar.latest()
        assert got is not None and radar.malformed == 0, f"no scan over TLS after {sent} puts"
        assert got[0].ranges_m.shape == (16,) and np.allclose(got[0].ranges_m, 20.0)
        publish_until(lambda i: pub.put(scan(1000.0 + i)), lambda: False, timeout_s=1.0)
        assert stranger.received == 0 and stranger.latest() is None
        assert list(sessions[2].info.peers_zid()) == []                  # the handshake itself failed
        assert len(list(sessions[1].info.peers_zid())) == 1
    finally:
        for s in reversed(sessions):
            s.close()


def test_mutual_tls_and_access_control_keep_radar_and_status_apart(certs, tmp_path):
    """The boat's runtime listens with mTLS and an access-control list (the example of
    docs/security.md): the radar host (certificate CN "radar") may only put scans, the shore
    GCS (CN "gcs") may only subscribe to the status; a peer without a client certificate is
    refused at the handshake, and the GCS cannot inject radar scans."""
    port = free_tcp_port()
    acl = {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "radar-scans-in", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
             "key_exprs": [RADAR_KEY]},
            {"id": "radar-subscription-out", "messages": ["declare_subscriber"], "flows": ["egress"],
             "permission": "allow", "key_exprs": [RADAR_KEY]},
            {"id": "status-out", "messages": ["put"], "flows": ["egress"], "permission": "allow",
             "key_exprs": [STATUS_KEY]},
            {"id": "status-subscription-in", "messages": ["declare_subscriber"], "flows": ["ingress"],
             "permission": "allow", "key_exprs": [STATUS_KEY]},
        ],
        "subjects": [{"id": "radar-host", "cert_common_names": ["radar"]},
                     {"id": "shore-gcs", "cert_common_names": ["gcs"]}],
        "policies": [{"id": "radar", "rules": ["radar-scans-in", "radar-subscription-out"], "subjects": ["radar-host"]},
                     {"id": "gcs", "rules": ["status-out", "status-subscription-in"], "subjects": ["shore-gcs"]}],
    }
    runtime_cfg = config_file(tmp_path / "runtime.json5", listen=[f"tls/127.0.0.1:{port}"], access_control=acl,
                              tls={"root_ca_certificate": str(certs / "ca.pem"), "enable_mtls": True,
                                   "listen_private_key": str(certs / "server.key"),
                                   "listen_certificate": str(certs / "server.pem")})

    def peer_cfg(cn):
        tls = {"root_ca_certificate": str(certs / "ca.pem")}
        if cn:
            tls.update(enable_mtls=True, connect_private_key=str(certs / f"{cn}.key"),
                       connect_certificate=str(certs / f"{cn}.pem"))
        return config_file(tmp_path / f"{cn or 'nocert'}.json5", tls=tls)

    sessions = [open_session(config_file=runtime_cfg)]
    try:
        radar_in = RadarSubscriber(sessions[0], RADAR_KEY)
        status = StatusPublisher(sessions[0], STATUS_KEY)
        for cn in ("radar", "gcs", None):
            sessions.append(open_session([f"tls/127.0.0.1:{port}"], config_file=peer_cfg(cn)))
        radar_s, gcs_s, nocert_s = sessions[1:]
        statuses = []
        gcs_s.declare_subscriber(STATUS_KEY, lambda sample: statuses.append(sample.payload.to_bytes()))
        radar_pub, forged_pub, nocert_pub = (s.declare_publisher(RADAR_KEY) for s in (radar_s, gcs_s, nocert_s))

        def put_all(i):
            radar_pub.put(scan(float(i)))
            forged_pub.put(scan(5000.0 + i))                           # the GCS pretending to be the radar
            nocert_pub.put(scan(9000.0 + i))
            status.publish({"t": i})

        publish_until(put_all, lambda: radar_in.received >= 10 and len(statuses) >= 5)
        publish_until(put_all, lambda: False, timeout_s=0.5)           # time for anything forged to arrive
        assert radar_in.received >= 10 and len(statuses) >= 5
        assert radar_in.latest()[0].stamp_s < 5000.0 and radar_in.out_of_order == 0   # nothing forged got in
        assert json.loads(statuses[-1])["t"] >= 0
        assert list(nocert_s.info.peers_zid()) == []
    finally:
        for s in reversed(sessions):
            s.close()
