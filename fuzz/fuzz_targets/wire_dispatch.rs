//! The decoding and dispatch of every request: an input is a protobuf `SessionRequest` (whose
//! `call` oneof holds every request type), optionally aimed at one of the live handles (one per
//! env id, two instances each), run through the same `Hub::dispatch` that gRPC, HTTP and
//! Session calls take. A call that is refused must leave the handle's instances as they were
//! (their snapshots compared); a handle the input closed is made again, one it made is closed,
//! so memory stays bounded.
#![no_main]

use std::sync::{Mutex, OnceLock};
use std::time::Duration;

use hardline_proto::v1 as pb;
use hardline_server::auth::Caller;
use hardline_server::{Hub, Limits};
use libfuzzer_sys::fuzz_target;
use pb::session_request::Call;
use pb::session_response::Result as Reply;
use prost::Message;

#[path = "common.rs"]
mod common;

struct World {
    rt: tokio::runtime::Runtime,
    hub: Hub,
    /// The live handle of each env id, in registry order.
    handles: Mutex<Vec<String>>,
}

const CALLER: Caller = Caller { tenant: None };
const DEADLINE: Option<Duration> = Some(Duration::from_secs(10));

fn make(w: &World, env_id: &str) -> String {
    let call = Call::Make(pb::MakeRequest {
        env_id: env_id.into(),
        config_json: String::new(),
        num_envs: 2,
        seed: Some(7),
    });
    let Ok(Reply::Make(m)) = w.rt.block_on(w.hub.dispatch(&CALLER, call, DEADLINE)) else {
        panic!("Make {env_id} with its defaults refused");
    };
    let reset = Call::Reset(pb::ResetRequest {
        handle: m.handle.clone(),
        seed: Some(7),
    });
    w.rt.block_on(w.hub.dispatch(&CALLER, reset, DEADLINE))
        .expect("first reset");
    m.handle
}

fn world() -> &'static World {
    static WORLD: OnceLock<World> = OnceLock::new();
    WORLD.get_or_init(|| {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("runtime");
        let limits = Limits {
            max_instances: 4096,
            max_instances_per_handle: 64,
            max_message_bytes: 4 << 20,
            ..Limits::default()
        };
        let w = World {
            rt,
            hub: Hub::new(limits, false).expect("hub"),
            handles: Mutex::new(vec![]),
        };
        let ids: Vec<&str> = common::registry().entries().iter().map(|e| e.id).collect();
        let handles = ids.iter().map(|id| make(&w, id)).collect();
        *w.handles.lock().unwrap() = handles;
        w
    })
}

fn aim(call: &mut Call, handle: &str) {
    let h = match call {
        Call::Reset(r) => &mut r.handle,
        Call::Step(r) => &mut r.handle,
        Call::Cost(r) => &mut r.handle,
        Call::Rollout(r) => &mut r.handle,
        Call::ComputeReward(r) => &mut r.handle,
        Call::Snapshot(r) => &mut r.handle,
        Call::Restore(r) => &mut r.handle,
        Call::Render(r) => &mut r.handle,
        Call::Close(r) => &mut r.handle,
        Call::ServerInfo(_) | Call::ListEnvs(_) | Call::Make(_) => return,
    };
    *h = handle.to_string();
}

/// Both instances' snapshots, or None where the hub refuses to take them.
fn snapshots(w: &World, handle: &str) -> Vec<Option<Vec<u8>>> {
    (0..2)
        .map(|index| {
            let call = Call::Snapshot(pb::SnapshotRequest {
                handle: handle.into(),
                index,
            });
            match w.rt.block_on(w.hub.dispatch(&CALLER, call, DEADLINE)) {
                Ok(Reply::Snapshot(s)) => Some(s.snapshot.to_vec()),
                _ => None,
            }
        })
        .collect()
}

fuzz_target!(|data: &[u8]| {
    let [pick, flags, rest @ ..] = data else {
        return;
    };
    let Ok(request) = pb::SessionRequest::decode(rest) else {
        return;
    };
    let Some(mut call) = request.call else {
        return;
    };
    let w = world();
    let slot = *pick as usize % common::registry().entries().len();
    let live = w.handles.lock().unwrap()[slot].clone();
    if flags & 1 != 0 {
        aim(&mut call, &live);
    }
    // Renders at most 64×64 (0 means 600: also shrunk): a large PNG takes seconds to encode in
    // the instrumented build and the fuzzer would spend its time compressing. Render sizes up
    // to the 4096 limit are the seeded fuzz's and tests/tests/hardening.rs's.
    if let Call::Render(r) = &mut call {
        let shrink = |v: u32| if v == 0 { 64 } else { v.min(64) };
        (r.width, r.height) = (shrink(r.width), shrink(r.height));
    }
    let closes_live = matches!(&call, Call::Close(r) if r.handle == live);
    let before = snapshots(w, &live);
    match w.rt.block_on(w.hub.dispatch(&CALLER, call, DEADLINE)) {
        Err(_) => assert!(
            snapshots(w, &live) == before,
            "a refused call changed the instances of {live}"
        ),
        Ok(Reply::Make(m)) => {
            let close = Call::Close(pb::CloseRequest { handle: m.handle });
            w.rt.block_on(w.hub.dispatch(&CALLER, close, DEADLINE))
                .expect("closing a handle the input made");
        }
        Ok(_) if closes_live => {
            let id = common::registry().entries()[slot].id;
            w.handles.lock().unwrap()[slot] = make(w, id);
        }
        Ok(_) => {}
    }
});
