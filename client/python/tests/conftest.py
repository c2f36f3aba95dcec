"""Starts the real env-server binary on free loopback ports for the tests."""

import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[3]


def start_server(*args):
    binary = os.environ.get("HARDLINE_ENV_SERVER", str(ROOT / "target" / "debug" / "env-server"))
    # Loopback on free ports unless the caller names the addresses.
    defaults = [] if "--grpc-addr" in args else ["--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"]
    proc = subprocess.Popen(
        [binary, *defaults, *args],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "RUST_LOG": "warn"},
    )
    line = proc.stdout.readline()
    addrs = dict(w.split("=", 1) for w in line.split() if "=" in w)
    return proc, addrs["grpc"], addrs["http"]


@pytest.fixture(scope="session")
def server():
    proc, grpc_addr, _ = start_server()
    yield grpc_addr
    proc.terminate()
    proc.wait(timeout=10)


@pytest.fixture(scope="session")
def server_bin_args():
    return start_server
