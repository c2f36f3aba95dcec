"""dns:/// targets: every server behind a name, against real env-servers on loopback."""

import pytest

import hardline
from hardline.discovery import parse_dns


def test_dns_targets_parse_and_malformed_ones_name_the_problem():
    assert parse_dns("dns:///env-server.ns.svc:50051") == ("env-server.ns.svc", 50051)
    assert parse_dns("dns:h:7") == ("h", 7)
    assert parse_dns("dns:///[::1]:9") == ("::1", 9)
    assert parse_dns("127.0.0.1:1") is None
    for target, why in [("dns:///h", "no port"), ("dns:///:1", "no host"),
                        ("dns:///h:x", "not a port"), ("dns:///h:0", "not a port"),
                        ("dns://8.8.8.8/h:1", "authority"), ("dns:///::1:1", "not a host"),
                        ("dns:///[::1:1", "closing")]:
        with pytest.raises(ValueError, match=why):
            parse_dns(target)


def test_a_name_expands_to_every_address_sorted():
    pods = {"env-server.test": ["10.0.0.7", "10.0.0.5", "10.0.0.7", "::1"]}
    got = hardline.resolve(["dns:///env-server.test:50051", "http://h:1"],
                           resolver=lambda host, port: pods[host])
    assert got == ["10.0.0.5:50051", "10.0.0.7:50051", "[::1]:50051", "http://h:1"]
    with pytest.raises(ConnectionError, match="no address"):
        hardline.resolve("dns:///empty.test:1", resolver=lambda host, port: [])


def test_every_server_behind_a_name_serves_its_share(server_bin_args):
    # Two real servers on one port of 127.0.0.1 and 127.0.0.2, standing for two pods.
    first, grpc_a, _ = server_bin_args()
    port = int(grpc_a.rsplit(":", 1)[1])
    second, _, _ = server_bin_args("--grpc-addr", f"127.0.0.2:{port}", "--http-addr", "127.0.0.2:0")
    try:
        servers = hardline.resolve(f"dns:///env-server.test:{port}",
                                   resolver=lambda host, p: ["127.0.0.2", "127.0.0.1"])
        assert servers == [f"127.0.0.1:{port}", f"127.0.0.2:{port}"]
        for s in servers:
            with hardline.Client(s) as c:
                h = c.make("cartpole-v1", num_envs=2, seed=3)
                assert c.reset(h) is not None
        # The system resolver: localhost is at least 127.0.0.1, and the name itself connects.
        assert f"127.0.0.1:{port}" in hardline.resolve(f"dns:///localhost:{port}")
        with hardline.Client(f"dns:///localhost:{port}") as c:
            assert c.server_info().protocol_version
    finally:
        for p in (first, second):
            p.terminate()
            p.wait(timeout=10)
