"""Python drives env-server over gRPC: proof that another language can use the protocol.

Run by scripts/python-smoke, which installs grpcio into a local venv and generates the stubs from
proto/ first. Usage: smoke_test.py ENV_SERVER_BINARY STUB_DIR
"""

import array
import subprocess
import sys


def floats(tensor):
    values = array.array("f")
    values.frombytes(tensor.data)
    if sys.byteorder != "little":
        values.byteswap()
    return list(values)


def tensor(pb, rows):
    flat = array.array("f", [v for row in rows for v in row])
    if sys.byteorder != "little":
        flat.byteswap()
    return pb.Tensor(shape=[len(rows), len(rows[0])], data=flat.tobytes())


def main():
    server_bin, stub_dir = sys.argv[1], sys.argv[2]
    sys.path.insert(0, stub_dir)
    import grpc
    from hardline.v1 import env_pb2 as pb
    from hardline.v1 import env_pb2_grpc as rpc

    server = subprocess.Popen(
        [server_bin, "--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        line = server.stdout.readline()
        grpc_addr = next(w.split("=", 1)[1] for w in line.split() if w.startswith("grpc="))
        channel = grpc.insecure_channel(grpc_addr)
        stub = rpc.EnvServiceStub(channel)

        info = stub.ServerInfo(pb.ServerInfoRequest(), timeout=10)
        assert info.protocol_version.startswith("1."), info

        made = stub.Make(pb.MakeRequest(env_id="act-v0", config_json='{"n_objects": 4}', num_envs=2, seed=3))
        spec = made.spec
        assert list(spec.cost_channels) == ["ttc_10s", "collision"], spec.cost_channels
        reset = stub.Reset(pb.ResetRequest(handle=made.handle))
        assert list(reset.observations.shape) == [2, spec.obs_dim]
        assert len(floats(reset.observations)) == 2 * spec.obs_dim

        ttc_cost = 0.0
        for t in range(60):
            step = stub.Step(pb.StepRequest(handle=made.handle, actions=tensor(pb, [[0.0], [2.0]])))
            costs = floats(step.costs)
            assert len(costs) == 2 * len(spec.cost_channels)
            assert all(c in (0.0, 1.0) for c in costs), costs
            ttc_cost += costs[0] + costs[2]

        # Cost scores candidates without moving the instance.
        before = stub.Snapshot(pb.SnapshotRequest(handle=made.handle, index=0)).snapshot
        scored = stub.Cost(pb.CostRequest(handle=made.handle, index=0, candidate_actions=tensor(pb, [[-2.0], [0.0], [2.0]])))
        assert list(scored.costs.shape) == [3, 2]
        after = stub.Snapshot(pb.SnapshotRequest(handle=made.handle, index=0)).snapshot
        assert before == after

        try:
            stub.Step(pb.StepRequest(handle=made.handle, actions=tensor(pb, [[float("nan")], [0.0]])))
            raise AssertionError("NaN accepted")
        except grpc.RpcError as e:
            assert e.code() == grpc.StatusCode.INVALID_ARGUMENT, e

        stub.Close(pb.CloseRequest(handle=made.handle))
        try:
            stub.Reset(pb.ResetRequest(handle=made.handle))
            raise AssertionError("closed handle still answers")
        except grpc.RpcError as e:
            assert e.code() == grpc.StatusCode.NOT_FOUND, e
        print(f"python smoke test: ok ({ttc_cost:.0f} TTC-violating steps seen over 60 steps of 2 instances)")
    finally:
        server.terminate()
        server.wait(timeout=10)


if __name__ == "__main__":
    main()
