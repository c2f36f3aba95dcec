//! The ComputeReward call end to end (issue 12, HER over the network): the real env-server on
//! loopback answers goal pairs over gRPC, a Session and HTTP with the rewards the env computes
//! in process, bit for bit, and refuses non-goal envs, bad sizes and unknown handles with the
//! documented codes while changing nothing.

use hardline_client::RemoteVecEnv;
use hardline_envs::{GoalLayout, QueryVecEnv, Registry};
use hardline_tests::Server;
use serde_json::{json, Value};
use tonic::Code;

fn start(args: &[&str]) -> Server {
    Server::start_binary(
        std::path::Path::new(env!("CARGO_BIN_EXE_hardline-test-server")),
        args,
    )
}

/// The goal envs and configs the equality tests cover.
fn goal_envs() -> [(&'static str, Value); 3] {
    [
        ("bitflip-v0", json!({"n_bits": 6})),
        ("bitflip-v0", json!({})),
        ("parking-v0", json!({})),
    ]
}

/// A deterministic stream of varied numbers (splitmix64).
struct Draw(u64);

impl Draw {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// `n` random goal pairs of `goal_dim` values for `id`: bits for bitflip, values in [−1, 1)
/// for parking. A third of the desired goals equal their achieved goal (the reward at the
/// goal), a third differ from it in one value, the rest are drawn afresh.
fn goals(id: &str, goal_dim: usize, n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut draw = Draw(seed);
    let bits = id.starts_with("bitflip");
    let value = |d: &mut Draw| {
        if bits {
            f32::from(d.unit() < 0.5)
        } else {
            2.0 * d.unit() - 1.0
        }
    };
    let (mut achieved, mut desired) = (vec![], vec![]);
    for _ in 0..n {
        let row: Vec<f32> = (0..goal_dim).map(|_| value(&mut draw)).collect();
        let goal = match draw.next() % 3 {
            0 => row.clone(),
            1 => {
                let mut g = row.clone();
                let k = (draw.next() % goal_dim as u64) as usize;
                g[k] = if bits { 1.0 - g[k] } else { g[k] + 0.25 };
                g
            }
            _ => (0..goal_dim).map(|_| value(&mut draw)).collect(),
        };
        achieved.extend_from_slice(&row);
        desired.extend(goal);
    }
    (achieved, desired)
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// The env's own answer in process, and its goal size.
fn in_process(id: &str, config: &Value, achieved: &[f32], desired: &[f32]) -> (Vec<f32>, usize) {
    let env = Registry::builtin().make(id, config).unwrap();
    let g = GoalLayout::of(&env.spec().observation_space)
        .unwrap()
        .goal_dim();
    let mut want = vec![0.0; achieved.len() / g];
    env.compute_reward(achieved, desired, &mut want).unwrap();
    (want, g)
}

fn goal_dim(id: &str, config: &Value) -> usize {
    let env = Registry::builtin().make(id, config).unwrap();
    GoalLayout::of(&env.spec().observation_space)
        .unwrap()
        .goal_dim()
}

#[test]
fn compute_reward_over_grpc_and_a_session_equals_the_env_in_process() {
    use hardline_proto::{tensor, v1 as pb};
    use pb::session_request::Call;
    use pb::session_response::Result as Reply;
    let server = start(&[]);
    let mut c = server.client();
    let info = c.server_info().unwrap();
    assert!(info.capabilities.iter().any(|c| c == "compute_reward"));
    assert_eq!(info.protocol_version, "1.4");
    for (k, (id, config)) in goal_envs().into_iter().enumerate() {
        let g = goal_dim(id, &config);
        let (achieved, desired) = goals(id, g, 500, 7 + k as u64);
        let (want, _) = in_process(id, &config, &achieved, &desired);
        assert!(
            want.contains(&0.0) && want.iter().any(|&r| r != 0.0),
            "{id}: the goals reach and miss"
        );
        let h = c.make(id, &config, 2, Some(3)).unwrap();
        // Before any reset, and after: the reward depends on the config only.
        let got = c.compute_reward(&h.id, &achieved, &desired).unwrap();
        assert_eq!(bits(&got), bits(&want), "{id} {config}: unary");
        c.reset(&h.id, None).unwrap();
        let got = c.compute_reward(&h.id, &achieved, &desired).unwrap();
        assert_eq!(bits(&got), bits(&want), "{id} {config}: after a reset");
        assert!(c.compute_reward(&h.id, &[], &[]).unwrap().is_empty());

        // On a Session, as [N, goal_dim] tensors.
        let (client, runtime) = c.parts();
        let reply = runtime.block_on(async {
            let mut session = client.session().await.unwrap();
            let n = want.len();
            let id = session
                .send(Call::ComputeReward(pb::ComputeRewardRequest {
                    handle: h.id.clone(),
                    achieved: Some(tensor::encode(&[n, g], &achieved)),
                    desired: Some(tensor::encode(&[n, g], &desired)),
                }))
                .await
                .unwrap();
            let (got_id, reply) = session.recv().await.unwrap();
            assert_eq!(got_id, id);
            reply.unwrap()
        });
        let Reply::ComputeReward(r) = reply else {
            panic!("{id}: a ComputeReward reply, got {reply:?}");
        };
        let rewards = r.rewards.unwrap();
        assert_eq!(rewards.shape, [want.len() as u32]);
        assert_eq!(
            bits(&tensor::decode(&rewards).unwrap()),
            bits(&want),
            "{id}: session"
        );
        c.close(&h.id).unwrap();
    }
}

/// `RemoteVecEnv::compute_reward` (what HER calls) equals `LocalVecEnv`'s on batches larger
/// than one request may carry: split under the default limit and under a small one.
#[test]
fn remote_vec_env_compute_reward_splits_large_batches_and_equals_in_process() {
    for args in [&[][..], &["--max-message-bytes", "200000"][..]] {
        let server = start(args);
        for (k, (id, config)) in goal_envs().into_iter().enumerate() {
            let mut local = Registry::builtin().make_vec(id, &config, 2).unwrap();
            let mut remote = RemoteVecEnv::make(&server.grpc_url(), id, &config, 2).unwrap();
            let g = goal_dim(id, &config);
            // 2.4 MB of goals at 6 values, 4.8 MB at 12: several calls either way.
            let n = 50_000;
            let (achieved, desired) = goals(id, g, n, 100 + k as u64);
            let (mut want, mut got) = (vec![0.0; n], vec![f32::NAN; n]);
            local
                .compute_reward(&achieved, &desired, &mut want)
                .unwrap();
            remote
                .compute_reward(&achieved, &desired, &mut got)
                .unwrap();
            assert_eq!(bits(&got), bits(&want), "{id} {config} {args:?}");
            // The probe a learner makes before training answers as in process.
            remote.compute_reward(&[], &[], &mut []).unwrap();
            // A batch that is not whole goals is refused as in process.
            let mut one = [0.0];
            assert!(local
                .compute_reward(&achieved[..g + 1], &desired[..g + 1], &mut one)
                .is_err());
            assert!(remote
                .compute_reward(&achieved[..g + 1], &desired[..g + 1], &mut one)
                .is_err());
        }
    }
}

#[test]
fn compute_reward_over_http_equals_the_env_in_process() {
    let server = start(&[]);
    let mut http = server.http();
    for (k, (id, config)) in goal_envs().into_iter().enumerate() {
        let made = http
            .json(
                "POST",
                "/v1/envs",
                Some(&json!({"env_id": id, "config": config, "num_envs": 1})),
            )
            .unwrap()
            .json();
        let h = made["handle"].as_str().unwrap().to_string();
        let g = goal_dim(id, &config);
        let (achieved, desired) = goals(id, g, 64, 40 + k as u64);
        let (want, _) = in_process(id, &config, &achieved, &desired);
        let rows = |v: &[f32]| -> Vec<Vec<f32>> { v.chunks(g).map(<[f32]>::to_vec).collect() };
        let path = format!("/v1/envs/{h}/compute_reward");
        for body in [
            json!({"achieved": rows(&achieved), "desired": rows(&desired)}),
            // Flat arrays too.
            json!({"achieved": achieved, "desired": desired}),
        ] {
            let r = http.json("POST", &path, Some(&body)).unwrap();
            assert_eq!(r.status, 200, "{id}: {:?}", r.json());
            let got: Vec<f32> = r.json()["rewards"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(bits(&got), bits(&want), "{id} {config}: over HTTP");
        }
        // Mismatched sizes: 400 with the protocol's code.
        let bad = http
            .json(
                "POST",
                &path,
                Some(&json!({"achieved": rows(&achieved), "desired": rows(&desired[..g])})),
            )
            .unwrap();
        assert_eq!(bad.status, 400, "{:?}", bad.json());
        assert_eq!(bad.json()["code"], "INVALID_ARGUMENT");
        let ragged = http
            .json(
                "POST",
                &path,
                Some(&json!({"achieved": [[0.0], [0.0, 1.0]], "desired": [[0.0], [0.0, 1.0]]})),
            )
            .unwrap();
        assert_eq!(ragged.status, 400, "{:?}", ragged.json());
    }
    // A non-goal env: 400, and the instance is where it was.
    let made = http
        .json(
            "POST",
            "/v1/envs",
            Some(&json!({"env_id": "cartpole-v1", "num_envs": 1, "seed": 2})),
        )
        .unwrap()
        .json();
    let h = made["handle"].as_str().unwrap().to_string();
    http.json("POST", &format!("/v1/envs/{h}/reset"), None)
        .unwrap();
    let snapshot = |http: &mut hardline_client::http::HttpClient| {
        http.json("POST", &format!("/v1/envs/{h}/snapshot"), None)
            .unwrap()
            .json()
    };
    let before = snapshot(&mut http);
    let r = http
        .json(
            "POST",
            &format!("/v1/envs/{h}/compute_reward"),
            Some(&json!({"achieved": [[0.0]], "desired": [[0.0]]})),
        )
        .unwrap();
    assert_eq!(r.status, 400, "{:?}", r.json());
    assert_eq!(r.json()["code"], "INVALID_ARGUMENT");
    assert!(
        r.json()["message"]
            .as_str()
            .unwrap()
            .contains("not a goal env"),
        "{:?}",
        r.json()
    );
    assert_eq!(snapshot(&mut http), before, "the refusal changed nothing");
    // An unknown handle: 404.
    let r = http
        .json(
            "POST",
            "/v1/envs/0123456789abcdef0123456789abcdef/compute_reward",
            Some(&json!({"achieved": [[0.0]], "desired": [[0.0]]})),
        )
        .unwrap();
    assert_eq!(r.status, 404, "{:?}", r.json());
}

#[test]
fn bad_compute_rewards_are_refused_with_their_codes_and_change_nothing() {
    let server = start(&["--max-message-bytes", "200000"]);
    let mut c = server.client();

    // A non-goal env refuses, with or without goals, and its instances stay as they were.
    let h = c.make("cartpole-v1", &json!({}), 2, None).unwrap();
    c.reset(&h.id, Some(5)).unwrap();
    let before = (c.snapshot(&h.id, 0).unwrap(), c.snapshot(&h.id, 1).unwrap());
    for (achieved, desired) in [(&[0.0f32; 4][..], &[0.0f32; 4][..]), (&[][..], &[][..])] {
        let e = c.compute_reward(&h.id, achieved, desired).unwrap_err();
        assert_eq!(e.code, Code::InvalidArgument, "{e:?}");
        assert!(e.message.contains("not a goal env"), "{e:?}");
    }
    let mut remote = RemoteVecEnv::make(&server.grpc_url(), "cartpole-v1", &json!({}), 1).unwrap();
    assert!(
        remote.compute_reward(&[], &[], &mut []).is_err(),
        "the learner's probe is refused as in process"
    );
    assert_eq!(
        (c.snapshot(&h.id, 0).unwrap(), c.snapshot(&h.id, 1).unwrap()),
        before,
        "refusals changed nothing"
    );
    c.step(&h.id, &[0.0, 1.0], 2).unwrap();

    // A goal env refuses goals that are not N whole pairs of finite values.
    let g = hardline_envs::GoalLayout::of(
        &c.make("bitflip-v0", &json!({"n_bits": 6}), 1, None)
            .unwrap()
            .spec
            .observation_space,
    )
    .unwrap()
    .goal_dim();
    assert_eq!(g, 6);
    let b = c
        .make("bitflip-v0", &json!({"n_bits": 6}), 2, None)
        .unwrap();
    c.reset(&b.id, Some(1)).unwrap();
    let before = (c.snapshot(&b.id, 0).unwrap(), c.snapshot(&b.id, 1).unwrap());
    let zeros = vec![0.0f32; 12];
    let mut nan = zeros.clone();
    nan[7] = f32::NAN;
    let mut inf = zeros.clone();
    inf[0] = f32::INFINITY;
    for (what, achieved, desired) in [
        ("two achieved, one desired", &zeros[..], &zeros[..6]),
        ("not whole goals", &zeros[..7], &zeros[..7]),
        ("less than one goal", &zeros[..5], &zeros[..5]),
        ("NaN", &zeros[..], &nan[..]),
        ("infinity", &inf[..], &zeros[..]),
    ] {
        let e = c.compute_reward(&b.id, achieved, desired).unwrap_err();
        assert_eq!(e.code, Code::InvalidArgument, "{what}: {e:?}");
    }
    // A request over the message limit: RESOURCE_EXHAUSTED (RemoteVecEnv splits it instead).
    let n = 30_000;
    let big = vec![1.0f32; n * g];
    let e = c.compute_reward(&b.id, &big, &big).unwrap_err();
    assert_eq!(e.code, Code::ResourceExhausted, "{e:?}");
    assert_eq!(
        (c.snapshot(&b.id, 0).unwrap(), c.snapshot(&b.id, 1).unwrap()),
        before,
        "refusals changed nothing"
    );
    // The handle still answers.
    assert_eq!(
        c.compute_reward(&b.id, &zeros, &zeros).unwrap(),
        vec![0.0, 0.0]
    );

    // Unknown handles: NOT_FOUND, well-formed or not, and a closed one.
    for handle in ["0123456789abcdef0123456789abcdef", "nope"] {
        let e = c.compute_reward(handle, &zeros, &zeros).unwrap_err();
        assert_eq!(e.code, Code::NotFound, "{handle}: {e:?}");
    }
    c.close(&b.id).unwrap();
    let e = c.compute_reward(&b.id, &zeros, &zeros).unwrap_err();
    assert_eq!(e.code, Code::NotFound, "{e:?}");
}

#[test]
fn compute_reward_answers_only_the_handles_tenant() {
    use hardline_client::BlockingClient;
    let dir = std::env::temp_dir().join(format!("hardline-goal-auth-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("tokens");
    std::fs::write(&file, "alpha-secret alice\nbeta-secret bob\n").unwrap();
    let server = start(&["--auth-tokens", file.to_str().unwrap()]);
    let url = server.grpc_url();
    let mut alice = BlockingClient::connect_with_token(&url, Some("alpha-secret")).unwrap();
    let mut bob = BlockingClient::connect_with_token(&url, Some("beta-secret")).unwrap();
    let h = alice
        .make("bitflip-v0", &json!({"n_bits": 2}), 1, None)
        .unwrap();
    let (achieved, desired) = ([0.0, 1.0, 1.0, 1.0], [0.0, 1.0, 0.0, 0.0]);
    assert_eq!(
        alice.compute_reward(&h.id, &achieved, &desired).unwrap(),
        vec![0.0, -1.0]
    );
    let e = bob.compute_reward(&h.id, &achieved, &desired).unwrap_err();
    assert_eq!(e.code, Code::PermissionDenied, "{e:?}");
    let e = server
        .client()
        .compute_reward(&h.id, &achieved, &desired)
        .unwrap_err();
    assert_eq!(e.code, Code::Unauthenticated, "{e:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
