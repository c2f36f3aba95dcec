import grpc
import numpy as np
import pytest

import hardline
from hardline import HardlineError


def test_server_info_and_registry(server):
    with hardline.Client(server) as c:
        info = c.server_info()
        assert info.protocol_version.startswith("1.")
        envs = {env_id: (config, spec) for env_id, _, config, spec in c.list_envs()}
        config, spec = envs["act-v0"]
        assert config["n_objects"] == 2
        assert spec.cost_channels == ("ttc_10s", "collision")


def test_make_reset_step_cost_snapshot_restore_render_close(server):
    with hardline.Client(server) as c:
        h = c.make("act-v0", {"n_objects": 4}, num_envs=2, seed=3)
        r = c.reset(h)
        obs = hardline.client.tensor(r.observations)
        assert obs.shape == (2, h.spec.obs_dim) and obs.dtype == np.float32
        assert not obs.flags.writeable, "decoded in place from the message"
        s = c.step(h, [[0.0], [2.0]])
        costs = hardline.client.tensor(s.costs)
        assert costs.shape == (2, 2) and set(np.unique(costs)) <= {0.0, 1.0}
        before = c.snapshot(h, 1)
        cost, infos = c.cost(h, [[-2.0], [0.0], [2.0]], index=1)
        assert cost.shape == (3, 2) and infos.shape == (3, len(h.spec.info_keys))
        assert c.snapshot(h, 1) == before, "cost() changed nothing"
        c.restore(h, before, index=0)
        assert c.snapshot(h, 0) == before
        png = c.render(h, 0, 120, 80)
        assert png.startswith(b"\x89PNG")
        c.close_handle(h)
        with pytest.raises(HardlineError) as e:
            c.reset(h)
        assert e.value.code == grpc.StatusCode.NOT_FOUND


def test_rollout_answers_what_if_and_changes_nothing(server):
    with hardline.Client(server) as c:
        h = c.make("act-v0", {"n_objects": 4}, num_envs=2, seed=5)
        assert h.spec.backup_policies == ("brake", "accelerate")
        assert h.spec.task_metrics == (("success", True), ("collision", True))
        c.reset(h)
        before = c.snapshot(h, 1)
        firsts = np.array([[[2.0], [0.0], [-2.0]]], dtype=np.float32)  # one plan, K = 3
        r = c.rollout(h, firsts, horizon=5, backup="brake", indices=[1], include_backup=True)
        assert r.rewards.shape == (1, 4, 5) and r.lengths.shape == (1, 4)
        assert (r.actions[0, 3, :r.lengths[0, 3], 0] == -2.0).all(), "the backup's own candidate brakes"
        assert r.actions[0, 0, 0, 0] == 2.0 and (r.actions[0, 0, 1:r.lengths[0, 0], 0] == -2.0).all()
        assert c.snapshot(h, 1) == before
        # Replaying the reported actions from the snapshot gives the same steps.
        again = c.rollout(h, r.actions, horizon=5, snapshots=[before])
        np.testing.assert_array_equal(again.costs, r.costs)
        with pytest.raises(hardline.HardlineError) as e:
            c.rollout(h, firsts, horizon=0, backup="brake")
        assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT
        assert c.snapshot(h, 1) == before


def test_bad_input_raises_the_server_status_and_keeps_the_env_usable(server):
    with hardline.Client(server) as c:
        h = c.make("act-v0", num_envs=2)
        with pytest.raises(HardlineError) as e:
            c.step(h, [[0.0], [0.0]])
        assert e.value.code == grpc.StatusCode.FAILED_PRECONDITION, "step before reset"
        c.reset(h, seed=1)
        before = [c.snapshot(h, i) for i in range(2)]
        for bad, code in [([[np.nan], [0.0]], grpc.StatusCode.INVALID_ARGUMENT),
                          ([[np.inf], [0.0]], grpc.StatusCode.INVALID_ARGUMENT),
                          ([[0.0, 1.0], [0.0, 1.0]], grpc.StatusCode.INVALID_ARGUMENT)]:
            with pytest.raises(HardlineError) as e:
                c.step(h, bad)
            assert e.value.code == code, e.value
            assert e.value.message
        assert [c.snapshot(h, i) for i in range(2)] == before
        c.step(h, [[0.0], [0.0]])
        with pytest.raises(HardlineError) as e:
            c.make("act-v0", {"n_object": 2})
        assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT and "n_objects" in e.value.message
        with pytest.raises(HardlineError) as e:
            c.make("nope-v0")
        assert e.value.code == grpc.StatusCode.NOT_FOUND


def test_lost_connection_raises_a_clear_error(server_bin_args):
    proc, grpc_addr, _ = server_bin_args()
    c = hardline.Client(grpc_addr)
    h = c.make("act-v0")
    proc.kill()
    proc.wait()
    with pytest.raises(HardlineError) as e:
        c.reset(h)
    assert e.value.code == grpc.StatusCode.UNAVAILABLE
    assert "lost connection" in e.value.message


def test_a_server_at_its_connection_limit_fails_the_call_fast(server_bin_args):
    """``--max-connections`` 1, held by another channel: the server answers the client's new
    connection with GOAWAY (REFUSED_STREAM). The call fails at once with UNAVAILABLE naming the
    limit (gRPC's transparent retry would spin reconnecting, with no deadline forever), and the
    same client is served once the slot is free."""
    import threading
    import time

    from hardline.v1 import env_pb2 as pb
    from hardline.v1 import env_pb2_grpc as rpc

    proc, grpc_addr, _ = server_bin_args("--max-connections", "1")
    # Its own subchannel pool, so that the client below cannot share its connection.
    holder = grpc.insecure_channel(grpc_addr, options=[("grpc.use_local_subchannel_pool", 1)])
    rpc.EnvServiceStub(holder).ServerInfo(pb.ServerInfoRequest(), timeout=10)
    c = hardline.Client(grpc_addr)
    outcome = {}

    def call():
        try:
            c.server_info()
            outcome["served"] = True
        except HardlineError as e:
            outcome["error"] = e

    try:
        t0 = time.monotonic()
        t = threading.Thread(target=call, daemon=True)
        t.start()
        t.join(timeout=10)
        assert not t.is_alive(), "the call was still retrying after 10 s"
        assert time.monotonic() - t0 < 5
        assert "error" in outcome, outcome
        assert outcome["error"].code == grpc.StatusCode.UNAVAILABLE
        assert "connection limit" in outcome["error"].message, outcome["error"].message
        holder.close()
        deadline = time.monotonic() + 15
        while True:
            try:
                assert c.server_info().protocol_version.startswith("1.")
                break
            except HardlineError:
                assert time.monotonic() < deadline, "never served after the slot was freed"
                time.sleep(0.2)
    finally:
        c.close()
        holder.close()
        proc.terminate()
        proc.wait(timeout=10)


def test_a_wrong_address_is_named_for_what_it_is(server_bin_args):
    """Nothing listening, and env-server's HTTP port given for its gRPC one: each error says
    which (these were "lost connection … handles are reclaimed" and "status: 404")."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    with pytest.raises(hardline.HardlineError) as e:
        hardline.Client(f"127.0.0.1:{free}").list_envs()
    assert e.value.code.name == "UNAVAILABLE" and "cannot reach an env-server" in e.value.message
    proc, _, http_addr = server_bin_args()
    try:
        with pytest.raises(hardline.HardlineError) as e:
            hardline.Client(http_addr).list_envs()
        assert "--http-addr" in e.value.message, e.value.message
    finally:
        proc.terminate()
        proc.wait(timeout=10)
