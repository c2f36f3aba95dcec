"""The client over TLS against env-server with ``--tls-cert`` (and ``--tls-client-ca``).

The certificates are made at test time with the ``openssl`` command line tool (a CA, a server
certificate for 127.0.0.1 and localhost, a client certificate), so the package gains no test
dependency; without ``openssl`` on the PATH these tests are skipped.
"""

import shutil
import subprocess

import grpc
import numpy as np
import pytest

import hardline
from hardline import HardlineError

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")


def _openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def _issue(dir, name, ca, extensions):
    """A P-256 key and a certificate for it signed by ``ca``, with ``extensions``."""
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-subj", f"/CN={name}",
             "-keyout", f"{name}.key", "-out", f"{name}.csr", cwd=dir)
    (dir / f"{name}.ext").write_text(extensions)
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial",
             "-days", "1", "-extfile", f"{name}.ext", "-out", f"{name}.pem", cwd=dir)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    dir = tmp_path_factory.mktemp("pki")
    for ca in ("ca", "other-ca"):
        _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                 "-subj", f"/CN=hardline test {ca}", "-days", "1", "-keyout", f"{ca}.key", "-out", f"{ca}.pem",
                 "-addext", "basicConstraints=critical,CA:TRUE",
                 "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=dir)
    _issue(dir, "server", "ca", "subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth\n")
    _issue(dir, "client", "ca", "extendedKeyUsage=clientAuth\n")
    _issue(dir, "stranger", "other-ca", "extendedKeyUsage=clientAuth\n")
    return dir


@pytest.fixture
def tls_server(server_bin_args, pki):
    started = []

    def start(*extra):
        proc, grpc_addr, _ = server_bin_args("--tls-cert", str(pki / "server.pem"),
                                             "--tls-key", str(pki / "server.key"), *extra)
        started.append(proc)
        return grpc_addr

    yield start
    for proc in started:
        proc.terminate()
        proc.wait(timeout=10)


def _trajectory(client):
    h = client.make("act-v0", num_envs=2, seed=5)
    out = [hardline.client.tensor(client.reset(h, seed=5).observations).copy()]
    for t in range(10):
        s = client.step(h, [[t % 3 - 1.0], [1.0 - t % 3]])
        out.append(hardline.client.tensor(s.observations).copy())
    client.close_handle(h)
    return np.stack(out)


def test_tls_gives_the_plaintext_trajectory_and_needs_the_servers_ca(server, tls_server, pki):
    addr = tls_server()
    with hardline.Client(server) as plain:
        expected = _trajectory(plain)
    # The CA as a path, and as PEM bytes on a bare host:port.
    with hardline.Client(f"https://{addr}", ca_cert=pki / "ca.pem") as c:
        np.testing.assert_array_equal(_trajectory(c), expected)
    with hardline.Client(addr, ca_cert=(pki / "ca.pem").read_bytes()) as c:
        assert c.server_info().protocol_version.startswith("1.")

    # Refused: another CA, gRPC's default roots ...
    for client in (hardline.Client(f"https://{addr}", ca_cert=pki / "other-ca.pem"),
                   hardline.Client(f"https://{addr}")):
        with client, pytest.raises(HardlineError) as e:
            client.server_info()
        assert e.value.code == grpc.StatusCode.UNAVAILABLE, e.value
    # ... and a plaintext client, told why (a final status, not a refusal gRPC would retry).
    with hardline.Client(addr) as client, pytest.raises(HardlineError) as e:
        client.server_info()
    assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT and "TLS only" in e.value.message, e.value
    with pytest.raises(ValueError, match="https://"):
        hardline.Client(f"http://{addr}", ca_cert=pki / "ca.pem")


def test_mutual_tls_needs_a_client_certificate_from_the_servers_ca(tls_server, pki):
    addr = tls_server("--tls-client-ca", str(pki / "ca.pem"))
    url = f"https://{addr}"
    for client in (hardline.Client(url, ca_cert=pki / "ca.pem"),
                   hardline.Client(url, ca_cert=pki / "ca.pem",
                                   client_cert=pki / "stranger.pem", client_key=pki / "stranger.key")):
        with client, pytest.raises(HardlineError) as e:
            client.server_info()
        assert e.value.code == grpc.StatusCode.UNAVAILABLE, e.value
    with hardline.Client(url, ca_cert=pki / "ca.pem", client_cert=pki / "client.pem",
                         client_key=pki / "client.key") as c:
        h = c.make("act-v0", seed=1)
        c.reset(h)
        c.step(h, [[0.0]])
    with pytest.raises(ValueError, match="both or neither"):
        hardline.Client(url, ca_cert=pki / "ca.pem", client_cert=pki / "client.pem")
