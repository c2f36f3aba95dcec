//! Issue 17's failover: env-servers lost mid-run — killed, drained (SIGTERM) or cut off by the
//! network — and the instances they held re-made on the servers that remain. Servers are real
//! `env-server` processes: in network namespaces this test makes (`ip netns`, a veth pair
//! each) when it runs as root with `ip` available, else on loopback addresses; each test says
//! which ran.

use std::cell::RefCell;
use std::net::IpAddr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::rc::Rc;
use std::time::{Duration, Instant};

use hardline_algos::config::OnPolicyConfig;
use hardline_algos::train::Trainer;
use hardline_algos::{Config, Constraint};
use hardline_client::discovery::SystemResolver;
use hardline_client::{BlockingClient, ConnectOptions, FailoverOptions, FailoverVecEnv};
use hardline_envs::{Batch, EnvError, QueryVecEnv, Registry, VecEnv};
use hardline_server::ServerProcess;
use hardline_tests::live_instances;
use serde_json::json;

const SERVER: &str = env!("CARGO_BIN_EXE_hardline-test-server");

/// Servers on 127.0.0.k (k = 1, 2, …), each on its own free port.
fn loopback_servers(n: usize) -> Vec<ServerProcess> {
    (0..n)
        .map(|k| {
            ServerProcess::start_on(Path::new(SERVER), [127, 0, 0, 1 + k as u8].into(), 0, &[])
                .expect("start env-server")
        })
        .collect()
}

fn failover_env(
    targets: &[String],
    env_id: &str,
    num_envs: usize,
    options: FailoverOptions,
    timeout: Option<Duration>,
) -> FailoverVecEnv {
    FailoverVecEnv::make(
        targets,
        &ConnectOptions {
            timeout,
            ..ConnectOptions::default()
        },
        Box::new(SystemResolver),
        env_id,
        &json!({}),
        num_envs,
        options,
    )
    .expect("make the spread")
}

/// A deterministic action of instance `i` at step `t` (hazard-point's 2-d box).
fn actions(n: usize, t: usize) -> Vec<f32> {
    (0..2 * n)
        .map(|k| (((t * 7 + k * 3) % 11) as f32 - 5.0) / 5.0)
        .collect()
}

#[test]
fn a_killed_server_loses_its_episodes_and_the_others_go_on() {
    let mut servers = loopback_servers(3)
        .into_iter()
        .map(Some)
        .collect::<Vec<_>>();
    let targets: Vec<String> = servers.iter().flatten().map(|s| s.grpc_url()).collect();
    let mut env = failover_env(
        &targets,
        "hazard-point-v0",
        6,
        FailoverOptions::default(),
        Some(Duration::from_secs(5)),
    );
    let mut local = Registry::builtin()
        .make_vec("hazard-point-v0", &json!({}), 6)
        .unwrap();
    let spec = env.spec().clone();
    let (mut b, mut l) = (Batch::new(&spec, 6), Batch::new(&spec, 6));
    env.reset(Some(3), &mut b).unwrap();
    local.reset(Some(3), &mut l).unwrap();
    for t in 0..20 {
        env.step(&actions(6, t), &mut b).unwrap();
        local.step(&actions(6, t), &mut l).unwrap();
    }
    assert_eq!(b, l, "before the loss the spread is the in-process VecEnv");

    // Server 1 (instances 2 and 3) is killed: the next step reports exactly those lost.
    let before = b.clone();
    drop(servers[1].take());
    env.step(&actions(6, 20), &mut b).unwrap();
    local.step(&actions(6, 20), &mut l).unwrap();
    assert_eq!(b.lost, [false, false, true, true, false, false]);
    for i in [0, 1, 4, 5] {
        assert_eq!(b.obs_row(i), l.obs_row(i), "instance {i} is untouched");
        assert_eq!(b.rewards[i], l.rewards[i]);
    }
    for i in [2, 3] {
        // The lost step is a truncation at the state it would have started from.
        assert!(b.has_final[i] && b.truncated[i] && !b.terminated[i]);
        assert_eq!(b.final_obs_row(i), before.obs_row(i));
        assert_eq!((b.rewards[i], b.costs_row(i)[0]), (0.0, 0.0));
        assert!(b.obs_row(i).iter().all(|v| v.is_finite()));
    }
    let events = env.take_events();
    assert_eq!(events.len(), 1, "{events:?}");
    assert_eq!(
        (events[0].instances.clone(), events[0].lost_episodes),
        (2..4, 2)
    );
    assert!(events[0].server.contains(&targets[1]), "{}", events[0]);
    // The two went one to each server left, the less loaded first.
    let placement = env.placement();
    assert_eq!(placement.len(), 4, "{placement:?}");
    let on = |k: usize| {
        let ep = targets[k].clone();
        placement
            .iter()
            .filter(|(e, _)| *e == ep)
            .map(|(_, n)| n)
            .sum::<usize>()
    };
    assert_eq!((on(0), on(1), on(2)), (3, 0, 3));
    let live: Vec<u64> = [0, 2]
        .iter()
        .map(|&k| live_instances(servers[k].as_ref().unwrap().http))
        .collect();
    assert_eq!(live, [3, 3]);
    // And the run goes on: no more losses, the untouched instances still in step with process.
    for t in 21..60 {
        env.step(&actions(6, t), &mut b).unwrap();
        local.step(&actions(6, t), &mut l).unwrap();
        assert!(b.lost.iter().all(|&x| !x));
        for i in [0, 1, 4, 5] {
            assert_eq!(b.obs_row(i), l.obs_row(i), "step {t} instance {i}");
        }
    }
    assert_eq!(env.failovers(), 1);

    // With every server gone the step fails, saying so, instead of hanging.
    drop(servers[0].take());
    drop(servers[2].take());
    let e = env
        .step(&actions(6, 60), &mut b)
        .expect_err("no server is left");
    assert!(e.to_string().contains("no server is left"), "{e}");
}

#[test]
fn restore_mode_replays_lost_instances_to_the_trajectory_of_an_uninterrupted_run() {
    for (env_id, restore_every) in [("hazard-point-v0", 7), ("act-v0", 1), ("act-v0", 50)] {
        let mut servers = loopback_servers(2)
            .into_iter()
            .map(Some)
            .collect::<Vec<_>>();
        let targets: Vec<String> = servers.iter().flatten().map(|s| s.grpc_url()).collect();
        let options = FailoverOptions {
            restore_every: Some(restore_every),
            ..FailoverOptions::default()
        };
        let mut env = failover_env(&targets, env_id, 5, options, Some(Duration::from_secs(5)));
        let mut local = Registry::builtin().make_vec(env_id, &json!({}), 5).unwrap();
        let spec = env.spec().clone();
        let a = spec.action_dim();
        let act = |t: usize| -> Vec<f32> {
            (0..5 * a)
                .map(|k| (((t * 5 + k * 3) % 9) as f32 - 4.0) / 4.0)
                .collect()
        };
        let (mut b, mut l) = (Batch::new(&spec, 5), Batch::new(&spec, 5));
        env.reset(Some(9), &mut b).unwrap();
        local.reset(Some(9), &mut l).unwrap();
        let mut episodes_ended = 0;
        for t in 0..300 {
            if t == 123 {
                // The second server (instances 3 and 4) dies between two checkpoints.
                drop(servers[1].take());
            }
            env.step(&act(t), &mut b).unwrap();
            local.step(&act(t), &mut l).unwrap();
            assert_eq!(b, l, "{env_id} every {restore_every}: step {t}");
            episodes_ended += l.has_final.iter().filter(|&&f| f).count();
        }
        let events = env.take_events();
        assert_eq!(events.len(), 1, "{events:?}");
        assert!(events[0].restored && events[0].lost_episodes == 0);
        assert_eq!(events[0].instances, 3..5);
        assert!(
            episodes_ended > 0,
            "the run crossed episode ends (autoreset)"
        );
        // Everything now lives on the first server.
        assert_eq!(
            live_instances(servers[0].as_ref().unwrap().http),
            5,
            "{env_id}"
        );
    }
}

#[test]
fn a_draining_server_refuses_new_handles_finishes_its_calls_and_exits_in_its_grace() {
    let mut server = ServerProcess::start(Path::new(SERVER), &["--shutdown-grace-ms", "3000"])
        .expect("start env-server");
    let mut client = BlockingClient::connect(&server.grpc_url()).unwrap();
    let handle = client
        .make("hazard-point-v0", &json!({}), 2, Some(1))
        .unwrap();
    client.reset(&handle.id, Some(1)).unwrap();
    let started = Instant::now();
    let status = server
        .terminate(Duration::from_secs(10))
        .unwrap()
        .expect("exits within its grace period");
    assert!(status.success(), "{status:?}");
    assert!(started.elapsed() < Duration::from_secs(5));
    // Gone: the client's next call is UNAVAILABLE (what failover acts on), and says why.
    let e = client.step(&handle.id, &[0.0; 4], 2).unwrap_err();
    assert_eq!(e.code, tonic::Code::Unavailable, "{e}");
}

// ---- Namespaces -------------------------------------------------------------------------

/// Network namespaces made for one test, removed on drop: namespace k holds an env-server
/// reachable from here at 10.231.k.2 over a veth pair (10.231.k.1 on this side).
struct Namespaces {
    names: Vec<String>,
    hosts: Vec<String>,
    wrappers: Vec<PathBuf>,
}

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .status()
        .is_ok_and(|s| s.success())
}

impl Namespaces {
    /// `None` where namespaces cannot be made (not root, no `ip`, no netns support).
    fn make(n: usize) -> Option<Self> {
        let tag = std::process::id() % 10_000;
        let mut made = Self {
            names: vec![],
            hosts: vec![],
            wrappers: vec![],
        };
        for k in 0..n {
            let (ns, host, inner) = (
                format!("hl{tag}n{k}"),
                format!("hl{tag}h{k}"),
                format!("hl{tag}i{k}"),
            );
            if !ip(&["netns", "add", &ns]) {
                return None;
            }
            made.names.push(ns.clone());
            made.hosts.push(host.clone());
            let ok = ip(&["link", "add", &host, "type", "veth", "peer", "name", &inner])
                && ip(&["link", "set", &inner, "netns", &ns])
                && ip(&["addr", "add", &format!("10.231.{k}.1/24"), "dev", &host])
                && ip(&["link", "set", &host, "up"])
                && ip(&[
                    "netns",
                    "exec",
                    &ns,
                    "ip",
                    "addr",
                    "add",
                    &format!("10.231.{k}.2/24"),
                    "dev",
                    &inner,
                ])
                && ip(&["netns", "exec", &ns, "ip", "link", "set", &inner, "up"])
                && ip(&["netns", "exec", &ns, "ip", "link", "set", "lo", "up"]);
            if !ok {
                return None;
            }
            // ServerProcess runs a binary with its address flags: this one enters the
            // namespace first (`ip netns exec` execs, so the pid is the server's).
            let wrapper = std::env::temp_dir().join(format!("{ns}-env-server"));
            std::fs::write(
                &wrapper,
                format!("#!/bin/sh\nexec ip netns exec {ns} {SERVER} \"$@\"\n"),
            )
            .ok()?;
            Command::new("chmod")
                .args(["+x", wrapper.to_str()?])
                .status()
                .ok()?;
            made.wrappers.push(wrapper);
        }
        Some(made)
    }

    fn start(&self, k: usize, extra: &[&str]) -> ServerProcess {
        let addr: IpAddr = format!("10.231.{k}.2").parse().unwrap();
        ServerProcess::start_on(&self.wrappers[k], addr, 50051, extra)
            .expect("start env-server in its namespace")
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        for (ns, host) in self.names.iter().zip(&self.hosts) {
            let _ = Command::new("ip")
                .args(["link", "del", host])
                .stderr(std::process::Stdio::null())
                .status();
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
        for w in &self.wrappers {
            let _ = std::fs::remove_file(w);
        }
    }
}

/// PPO-Lag on hazard-point-v0: 8 instances, 64 steps each per epoch, every running episode
/// closed at the epoch's end so each epoch's steps are all accounted for.
fn training_config() -> Config {
    Config {
        env: "hazard-point-v0".into(),
        algo: "ppo-lag".into(),
        constraints: vec![Constraint::on_channel(0, 5.0)],
        steps: 8 * 512,
        num_envs: 8,
        seed: 5,
        on_policy: OnPolicyConfig {
            steps_per_epoch: 512,
            update_iters: 1,
            minibatch: 256,
            hidden: vec![16],
            count_unfinished: true,
            ..OnPolicyConfig::default()
        },
        ..Config::default()
    }
}

/// A VecEnv that runs `chaos` after the steps it names: a kill, a drain or a cut lands in
/// the middle of an epoch, at the same step every run.
struct Chaos {
    inner: FailoverVecEnv,
    steps: usize,
    chaos: Vec<(usize, Box<dyn FnMut()>)>,
}

impl VecEnv for Chaos {
    fn spec(&self) -> &hardline_envs::EnvSpec {
        self.inner.spec()
    }
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn reset(&mut self, seed: Option<u64>, out: &mut Batch) -> Result<(), EnvError> {
        self.inner.reset(seed, out)
    }
    fn step(&mut self, actions: &[f32], out: &mut Batch) -> Result<(), EnvError> {
        self.inner.step(actions, out)?;
        self.steps += 1;
        for (at, act) in &mut self.chaos {
            if *at == self.steps {
                act();
            }
        }
        Ok(())
    }
}

impl QueryVecEnv for Chaos {
    fn snapshots(&mut self) -> Result<Vec<Vec<u8>>, EnvError> {
        self.inner.snapshots()
    }
    fn compute_reward(&mut self, a: &[f32], d: &[f32], out: &mut [f32]) -> Result<(), EnvError> {
        self.inner.compute_reward(a, d, out)
    }
    fn cost_at_many(
        &mut self,
        snapshots: &[Vec<u8>],
        actions: &[f32],
        costs: &mut [f32],
        infos: &mut [f32],
    ) -> Result<(), EnvError> {
        self.inner.cost_at_many(snapshots, actions, costs, infos)
    }
    fn rollout_each(
        &mut self,
        plans: &[hardline_envs::RolloutPlan<'_>],
        outs: &mut [hardline_envs::RolloutOutcome],
    ) -> Result<(), EnvError> {
        self.inner.rollout_each(plans, outs)
    }
    fn rollout_at(
        &mut self,
        snapshot: &[u8],
        plan: &hardline_envs::RolloutPlan<'_>,
        out: &mut hardline_envs::RolloutOutcome,
    ) -> Result<(), EnvError> {
        self.inner.rollout_at(snapshot, plan, out)
    }
}

/// Training across four servers: in epoch 1 one is killed, in epoch 3 one is drained
/// (SIGTERM), and — in namespaces — in epoch 5 one is cut off by the network, found by the
/// call deadline. The run finishes every epoch; every step is in exactly one finished, cut
/// (epoch end) or lost episode; and the lost episodes are the instances the lost servers held.
#[test]
fn training_survives_a_killed_a_drained_and_a_cut_off_server_with_exact_accounting() {
    let namespaces = Namespaces::make(4);
    let (servers, cuttable) = match &namespaces {
        Some(ns) => {
            eprintln!("servers in 4 network namespaces (veth pairs)");
            (
                (0..4)
                    .map(|k| Some(ns.start(k, &["--shutdown-grace-ms", "2000"])))
                    .collect::<Vec<_>>(),
                true,
            )
        }
        None => {
            eprintln!("namespaces unavailable (needs root and `ip`): servers on loopback");
            (loopback_servers(4).into_iter().map(Some).collect(), false)
        }
    };
    let targets: Vec<String> = servers.iter().flatten().map(|s| s.grpc_url()).collect();
    let servers = Rc::new(RefCell::new(servers));
    let mut env = failover_env(
        &targets,
        "hazard-point-v0",
        8,
        FailoverOptions::default(),
        Some(Duration::from_millis(1500)),
    );
    let events = Rc::new(RefCell::new(vec![]));
    let seen = events.clone();
    env.on_failover(Box::new(move |e| seen.borrow_mut().push(e.clone())));
    // 64 steps per epoch; each blow lands 20 steps into its epoch.
    let kill = servers.clone();
    let drain = servers.clone();
    let mut chaos: Vec<(usize, Box<dyn FnMut()>)> = vec![
        (64 + 20, Box::new(move || drop(kill.borrow_mut()[1].take()))),
        (
            3 * 64 + 20,
            Box::new(move || {
                let status = drain.borrow_mut()[2]
                    .as_mut()
                    .unwrap()
                    .terminate(Duration::from_secs(10))
                    .unwrap()
                    .expect("a drained server exits within its grace");
                assert!(status.success());
            }),
        ),
    ];
    if let Some(ns) = &namespaces {
        let cut = ns.hosts[3].clone();
        chaos.push((
            5 * 64 + 20,
            Box::new(move || assert!(ip(&["link", "set", &cut, "down"]))),
        ));
    }
    let env = Chaos {
        inner: env,
        steps: 0,
        chaos,
    };
    let cfg = training_config();
    let epochs = cfg.epochs();
    let mut trainer = Trainer::new(cfg, Box::new(env)).unwrap();
    let (mut lost, mut lost_steps) = (0, 0u64);
    for epoch in 0..epochs {
        let m = trainer.epoch().unwrap();
        // Finished and cut episodes' lengths (means × counts) plus the lost ones' steps.
        let counted = m.ep_len * m.episodes as f64 + m.lost_steps as f64;
        assert!(
            (counted - 512.0).abs() < 1e-6,
            "epoch {epoch}: {counted} steps accounted of 512 ({m:?})"
        );
        assert_eq!(m.env_steps, 512 * (epoch as u64 + 1));
        lost += m.lost_episodes;
        lost_steps += m.lost_steps;
    }
    // 2 instances per server; server 1's 2 went to servers 0 and 2 (one each), server 2's 3
    // to 3 and then 0 and 3, and — cut off — server 3's 4 to server 0.
    let expected = if cuttable { 2 + 3 + 4 } else { 2 + 3 };
    assert_eq!(lost, expected, "lost episodes");
    // Each was lost 21 steps into its epoch's (cut) episodes: the lost step and 20 before.
    assert_eq!(lost_steps, 21 * lost as u64);
    let events = events.borrow();
    assert_eq!(
        events.iter().map(|e| e.lost_episodes).sum::<usize>(),
        expected
    );
    for e in events.iter() {
        eprintln!("{e}");
    }
}

/// Evaluation over servers one of which is killed mid-round: the round is played again from
/// its reset (episodes are seeded from (seed, index)), so the report is the in-process one.
#[test]
fn evaluation_replays_the_round_that_lost_a_server_and_reports_what_process_does() {
    use hardline_algos::eval::{run, Policy};
    let servers = Rc::new(RefCell::new(
        loopback_servers(3)
            .into_iter()
            .map(Some)
            .collect::<Vec<_>>(),
    ));
    let targets: Vec<String> = servers
        .borrow()
        .iter()
        .flatten()
        .map(|s| s.grpc_url())
        .collect();
    let env = failover_env(
        &targets,
        "act-v0",
        6,
        FailoverOptions::default(),
        Some(Duration::from_secs(5)),
    );
    let kill = servers.clone();
    let mut remote = Chaos {
        inner: env,
        steps: 0,
        chaos: vec![(30, Box::new(move || drop(kill.borrow_mut()[2].take())))],
    };
    let mut local = Registry::builtin()
        .make_vec("act-v0", &json!({}), 6)
        .unwrap();
    let a = run(&Policy::Brake, &mut remote, 14, 77).unwrap();
    let b = run(&Policy::Brake, &mut local, 14, 77).unwrap();
    assert!(remote.steps > 30, "the kill landed inside the evaluation");
    assert_eq!(a.replayed_rounds, 1);
    assert_eq!(b.replayed_rounds, 0);
    assert_eq!(a.episodes.returns, b.episodes.returns);
    assert_eq!(a.episodes.lengths, b.episodes.lengths);
    assert_eq!(a.episodes.costs, b.episodes.costs);
    assert_eq!(a.episodes.successes, b.episodes.successes);
    assert_eq!((a.steps, &a.violating_steps), (b.steps, &b.violating_steps));
    assert_eq!(a.min_ttc, b.min_ttc);
}

/// A target that does not answer when the run starts (a pod terminating while its name still
/// lists it) is left out, and the instances spread over the servers that do.
#[test]
fn a_server_down_at_the_start_is_left_out_of_the_spread() {
    let servers = loopback_servers(2);
    let dead = {
        let probe = ServerProcess::start_on(Path::new(SERVER), [127, 0, 0, 9].into(), 0, &[])
            .expect("start env-server");
        probe.grpc_url()
    };
    let targets = vec![servers[0].grpc_url(), dead.clone(), servers[1].grpc_url()];
    let env = failover_env(
        &targets,
        "hazard-point-v0",
        5,
        FailoverOptions::default(),
        Some(Duration::from_secs(5)),
    );
    assert_eq!(env.unreachable_at_start().len(), 1);
    assert!(env.unreachable_at_start()[0].contains(&dead));
    assert_eq!(
        (
            live_instances(servers[0].http),
            live_instances(servers[1].http)
        ),
        (3, 2)
    );
    let e = FailoverVecEnv::make(
        std::slice::from_ref(&dead),
        &ConnectOptions::default(),
        Box::new(SystemResolver),
        "hazard-point-v0",
        &json!({}),
        2,
        FailoverOptions::default(),
    )
    .err()
    .expect("no server answers");
    assert_eq!(e.code, tonic::Code::Unavailable);
    assert!(
        e.message.contains("no server") && e.message.contains(&dead),
        "{e}"
    );
}

/// `--drain-delay-ms`: after SIGTERM the server keeps serving the handles that exist, reports
/// NOT_SERVING (overall and for the env service) and refuses new handles with UNAVAILABLE,
/// then exits 0 once the delay and its grace are over.
#[test]
fn a_drain_delay_reports_not_serving_refuses_make_and_keeps_serving_handles() {
    const HEALTH: &str = env!("CARGO_BIN_EXE_hardline-test-health");
    let health = |url: &str| {
        let out = Command::new(HEALTH)
            .arg(url)
            .output()
            .expect("run env-health");
        (
            out.status.code().expect("an exit code"),
            String::from_utf8_lossy(&out.stdout).into_owned(),
        )
    };
    let mut server = ServerProcess::start(
        Path::new(SERVER),
        &["--drain-delay-ms", "3000", "--shutdown-grace-ms", "500"],
    )
    .expect("start env-server");
    let url = server.grpc_url();
    assert_eq!(health(&url).0, 0, "serving before the signal");
    let mut client = BlockingClient::connect(&url).unwrap();
    let handle = client
        .make("hazard-point-v0", &json!({}), 2, Some(1))
        .unwrap();
    client.reset(&handle.id, Some(1)).unwrap();
    let signalled = Instant::now();
    assert!(Command::new("kill")
        .args(["-TERM", &server.pid().to_string()])
        .status()
        .unwrap()
        .success());
    // The signal is handled asynchronously: ask until the answer changes (well inside the delay).
    let (code, said) = loop {
        let (code, said) = health(&url);
        if code != 0 || signalled.elapsed() > Duration::from_millis(2000) {
            break (code, said);
        }
    };
    assert!(
        code == 1 && said.contains("NOT_SERVING"),
        "while draining: {said}"
    );
    let e = BlockingClient::connect(&url)
        .unwrap()
        .make("hazard-point-v0", &json!({}), 1, None)
        .unwrap_err();
    assert_eq!(e.code, tonic::Code::Unavailable, "{e}");
    assert!(e.message.contains("draining"), "{e}");
    for _ in 0..5 {
        client.step(&handle.id, &[0.0; 4], 2).unwrap();
    }
    assert!(
        signalled.elapsed() < Duration::from_millis(2500),
        "all of it inside the delay"
    );
    let status = server
        .terminate(Duration::from_secs(10))
        .unwrap()
        .expect("exits after the delay and the grace");
    assert!(status.success(), "{status:?}");
    assert!(signalled.elapsed() >= Duration::from_millis(3000));
}
