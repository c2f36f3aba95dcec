"""The checked-in gRPC modules are exactly what grpcio-tools makes from proto/."""

import filecmp
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[3]
PACKAGE = ROOT / "client" / "python"


def test_generated_modules_match_the_proto(tmp_path):
    pytest.importorskip("grpc_tools", reason="grpcio-tools is a test-only dependency")
    subprocess.run(
        [sys.executable, "-m", "grpc_tools.protoc", f"-I{ROOT / 'proto'}", f"--python_out={tmp_path}",
         f"--pyi_out={tmp_path}", f"--grpc_python_out={tmp_path}", str(ROOT / "proto" / "hardline" / "v1" / "env.proto")],
        check=True,
    )
    for name in ["env_pb2.py", "env_pb2.pyi", "env_pb2_grpc.py"]:
        fresh, kept = tmp_path / "hardline" / "v1" / name, PACKAGE / "hardline" / "v1" / name
        assert filecmp.cmp(fresh, kept, shallow=False), (
            f"{kept} is stale: regenerate with python -m grpc_tools.protoc -Iproto --python_out=client/python "
            f"--pyi_out=client/python --grpc_python_out=client/python proto/hardline/v1/env.proto"
        )
