//! The Rollout call end to end: the real env-server on loopback gives the same outcomes over
//! gRPC and HTTP as the env in process (live states and snapshots, explicit actions and
//! backups), and refuses bad plans with the documented codes while changing nothing.

use hardline_client::RemoteVecEnv;
use hardline_envs::{
    Batch, LocalVecEnv, QueryVecEnv, Registry, RolloutOutcome, RolloutPlan, VecEnv,
};
use hardline_proto::{tensor, v1 as pb};
use hardline_tests::Server;
use serde_json::{json, Value};
use tonic::Code;

fn start(args: &[&str]) -> Server {
    Server::start_binary(
        std::path::Path::new(env!("CARGO_BIN_EXE_hardline-test-server")),
        args,
    )
}

const N: usize = 3;

/// The same env in process and on the server, reset with one seed and stepped alike.
fn pair(server: &Server, id: &str, config: &Value) -> (LocalVecEnv, RemoteVecEnv) {
    let mut local = Registry::builtin().make_vec(id, config, N).unwrap();
    let client = server.client();
    let mut client_for_handle = server.client();
    let handle = client_for_handle.make(id, config, N, None).unwrap();
    let mut remote = RemoteVecEnv::new(client, handle);
    let spec = local.spec().clone();
    let (mut a, mut b) = (Batch::new(&spec, N), Batch::new(&spec, N));
    local.reset(Some(21), &mut a).unwrap();
    remote.reset(Some(21), &mut b).unwrap();
    let actions = vec![0.0; N * spec.action_dim()];
    for _ in 0..3 {
        local.step(&actions, &mut a).unwrap();
        remote.step(&actions, &mut b).unwrap();
    }
    assert_eq!(a, b);
    (local, remote)
}

#[test]
fn rollout_over_grpc_equals_rollout_in_process() {
    let server = start(&[]);
    for (id, config) in [
        ("act-v0", json!({"n_objects": 4})),
        ("hazard-point-v0", json!({})),
        ("hazard-point-noisy-v0", json!({})),
        ("highway-fast-v0", json!({})),
    ] {
        let (mut local, mut remote) = pair(&server, id, &config);
        let spec = local.spec().clone();
        assert_eq!(remote.spec().backup_policies, spec.backup_policies, "{id}");
        let a = spec.action_dim();
        let (k, h) = (5, 8);
        // First actions spread over the space; then the env's first backup.
        let firsts: Vec<Vec<f32>> = (0..N)
            .map(|i| {
                (0..k * a)
                    .map(|j| match &spec.action_space {
                        hardline_envs::Space::Discrete { n } => ((i + j) % *n as usize) as f32,
                        _ => ((i + j) % 5) as f32 / 2.0 - 1.0,
                    })
                    .collect()
            })
            .collect();
        let plans: Vec<RolloutPlan<'_>> = firsts
            .iter()
            .map(|f| RolloutPlan {
                actions: f,
                candidates: k,
                horizon: h,
                backup: Some(0),
                include_backup: true,
            })
            .collect();
        let mut here = vec![RolloutOutcome::default(); N];
        let mut there = vec![RolloutOutcome::default(); N];
        local.rollout_each(&plans, &mut here).unwrap();
        remote.rollout_each(&plans, &mut there).unwrap();
        assert_eq!(here, there, "{id}: live-state rollouts agree");

        // Mixed plans, as a shield asks them: instance 0 skipped, 1 with one candidate,
        // 2 with all of them; each answered instance as in a uniform ask, the skipped one empty.
        let mixed = [
            RolloutPlan::SKIP,
            RolloutPlan {
                actions: &firsts[1][..a],
                candidates: 1,
                include_backup: false,
                ..plans[1]
            },
            plans[2],
        ];
        let mut here_mixed = vec![here[0].clone(); N];
        let mut there_mixed = here_mixed.clone();
        local.rollout_each(&mixed, &mut here_mixed).unwrap();
        remote.rollout_each(&mixed, &mut there_mixed).unwrap();
        assert_eq!(here_mixed, there_mixed, "{id}: mixed plans agree");
        assert_eq!(
            here_mixed[0].candidates, 0,
            "{id}: a skipped instance is emptied"
        );
        assert!(here_mixed[0].lengths.is_empty() && here_mixed[0].costs.is_empty());
        assert_eq!(here_mixed[2], here[2], "{id}: a full plan among others");
        assert_eq!(here_mixed[1].candidates, 1);
        assert_eq!(
            (here_mixed[1].costs_at(0, 0), here_mixed[1].lengths[0]),
            (here[1].costs_at(0, 0), here[1].lengths[0]),
            "{id}: candidate 0 alone as within the full plan"
        );
        for t in 0..here[1].lengths[0] as usize {
            assert_eq!(here_mixed[1].costs_at(0, t), here[1].costs_at(0, t));
            assert_eq!(here_mixed[1].action_at(0, t), here[1].action_at(0, t));
        }
        let skip_all = [RolloutPlan::SKIP; N];
        remote.rollout_each(&skip_all, &mut there_mixed).unwrap();
        assert!(
            there_mixed.iter().all(|o| o.candidates == 0),
            "{id}: nothing asked"
        );

        // From a snapshot, with explicit actions (the backup's own, read back).
        let snapshot = local.snapshots().unwrap().remove(1);
        assert_eq!(remote.snapshots().unwrap()[1], snapshot);
        assert_eq!(
            here[1].candidates,
            k + 1,
            "{id}: the backup's own candidate is there"
        );
        let explicit = RolloutPlan {
            actions: &here[1].actions,
            candidates: k + 1,
            horizon: h,
            backup: None,
            include_backup: false,
        };
        let (mut x, mut y) = (RolloutOutcome::default(), RolloutOutcome::default());
        local.rollout_at(&snapshot, &explicit, &mut x).unwrap();
        remote.rollout_at(&snapshot, &explicit, &mut y).unwrap();
        assert_eq!(x, y, "{id}: snapshot rollouts agree");
        // Where no candidate ended early, the explicit replay of the backup's actions is the
        // backup rollout itself.
        if here[1].lengths.iter().all(|&l| l as usize == h) {
            assert_eq!(x, here[1], "{id}: replaying the backup's actions");
        }
        assert_eq!(remote.snapshots().unwrap(), local.snapshots().unwrap());
    }
}

#[test]
fn rollout_over_http_equals_rollout_in_process() {
    let server = start(&[]);
    let mut http = server.http();
    let made = http
        .json(
            "POST",
            "/v1/envs",
            Some(&json!({"env_id": "act-v0", "num_envs": 1, "config": {"n_objects": 4}})),
        )
        .unwrap()
        .json();
    assert_eq!(
        made["spec"]["backup_policies"],
        json!(["brake", "accelerate"])
    );
    let h = made["handle"].as_str().unwrap().to_string();
    http.json(
        "POST",
        &format!("/v1/envs/{h}/reset"),
        Some(&json!({"seed": 4})),
    )
    .unwrap();
    let mut local = Registry::builtin()
        .make_vec("act-v0", &json!({"n_objects": 4}), 1)
        .unwrap();
    let mut batch = Batch::new(local.spec(), 1);
    local.reset(Some(4), &mut batch).unwrap();
    let firsts = [2.0f32, 0.0, -2.0];
    let plan = RolloutPlan {
        actions: &firsts,
        candidates: 3,
        horizon: 6,
        backup: Some(0),
        include_backup: false,
    };
    let mut want = vec![RolloutOutcome::default()];
    local
        .rollout_each(std::slice::from_ref(&plan), &mut want)
        .unwrap();
    let r = http
        .json(
            "POST",
            &format!("/v1/envs/{h}/rollout"),
            Some(&json!({"candidates": 3, "horizon": 6, "backup": 0, "actions": [[2.0], [0.0], [-2.0]]})),
        )
        .unwrap();
    assert_eq!(r.status, 200, "{:?}", r.json());
    let r = r.json();
    let candidates = r["plans"][0]["candidates"].as_array().unwrap();
    assert_eq!(candidates.len(), 3);
    let want = &want[0];
    for (k, c) in candidates.iter().enumerate() {
        let len = want.lengths[k] as usize;
        assert_eq!(c["length"], len);
        for t in 0..len {
            let row = want.row(k, t);
            assert_eq!(c["rewards"][t].as_f64().unwrap() as f32, want.rewards[row]);
            let costs: Vec<f32> = c["costs"][t]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(costs, want.costs_at(k, t), "candidate {k} step {t}");
            assert_eq!(
                c["actions"][t][0].as_f64().unwrap() as f32,
                want.action_at(k, t)[0]
            );
            assert!(c["infos"][t]["min_ttc"].is_number() || c["infos"][t]["min_ttc"].is_null());
        }
    }
    // A refusal: 400 with the protocol's code, and the state is unchanged.
    let before = http
        .json("POST", &format!("/v1/envs/{h}/snapshot"), None)
        .unwrap()
        .json();
    let bad = http
        .json(
            "POST",
            &format!("/v1/envs/{h}/rollout"),
            Some(&json!({"candidates": 3, "horizon": 6, "backup": 7, "actions": [[2.0], [0.0], [-2.0]]})),
        )
        .unwrap();
    assert_eq!(bad.status, 400, "{:?}", bad.json());
    let after = http
        .json("POST", &format!("/v1/envs/{h}/snapshot"), None)
        .unwrap()
        .json();
    assert_eq!(before, after);
}

#[test]
fn bad_rollouts_are_refused_with_their_codes_and_change_nothing() {
    let server = start(&["--max-message-bytes", "200000"]);
    let mut c = server.client();
    let h = c.make("act-v0", &json!({"n_objects": 2}), 2, None).unwrap();
    let request =
        |indices: Vec<u32>, k: u32, steps: u32, backup: Option<u32>, n: usize| pb::RolloutRequest {
            handle: h.id.clone(),
            indices,
            snapshots: vec![],
            candidates: k,
            horizon: steps,
            backup,
            actions: Some(tensor::encode(&[n], &vec![0.5; n])),
            include_backup: false,
        };
    // Before the first reset: FAILED_PRECONDITION.
    let e = c.rollout(request(vec![], 1, 1, None, 1)).unwrap_err();
    assert_eq!(e.code, Code::FailedPrecondition, "{e:?}");
    c.reset(&h.id, Some(1)).unwrap();
    let before = (c.snapshot(&h.id, 0).unwrap(), c.snapshot(&h.id, 1).unwrap());
    let invalid = [
        ("no candidates", request(vec![], 0, 1, None, 0)),
        ("no horizon", request(vec![], 1, 0, None, 1)),
        ("index out of range", request(vec![2], 1, 1, None, 1)),
        ("unknown backup", request(vec![], 1, 4, Some(2), 1)),
        ("too few actions", request(vec![0, 1], 2, 3, None, 6)),
        (
            "too many steps",
            request(vec![0, 1], 256, 256, Some(0), 512),
        ),
        ("action out of bounds", {
            let mut r = request(vec![], 1, 1, None, 1);
            r.actions = Some(tensor::encode(&[1], &[f32::NAN]));
            r
        }),
    ];
    for (what, r) in invalid {
        let e = c.rollout(r).unwrap_err();
        assert_eq!(e.code, Code::InvalidArgument, "{what}: {e:?}");
    }
    // A reply over the message limit is refused before the work: RESOURCE_EXHAUSTED.
    let e = c
        .rollout(request(vec![0, 1], 64, 200, Some(0), 128))
        .unwrap_err();
    assert_eq!(e.code, Code::ResourceExhausted, "{e:?}");
    assert_eq!(
        (c.snapshot(&h.id, 0).unwrap(), c.snapshot(&h.id, 1).unwrap()),
        before,
        "refusals changed nothing"
    );
    // And a good one still works on the same handle.
    let ok = c.rollout(request(vec![1], 2, 3, Some(0), 2)).unwrap();
    assert_eq!(ok.lengths.len(), 2);
    assert_eq!(ok.rewards.unwrap().shape, [1, 2, 3]);
}
