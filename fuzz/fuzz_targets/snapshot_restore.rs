//! Snapshot decoding and restore for every env id, and render of the restored state: an input
//! picks an env id and a mutation of a valid snapshot (taken after a reset and a few steps):
//! raw bytes in its place, byte patches, f64 overwrites, or a cut. A refused restore must leave
//! the instance's snapshot unchanged; an accepted one must render, step, cost and reset.
#![no_main]

use libfuzzer_sys::fuzz_target;
use serde_json::Value;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let [pick, mode, steps, rest @ ..] = data else {
        return;
    };
    let entry = common::entry(*pick);
    let mut env = entry.make(&Value::Null).expect("default config");
    let mut b = common::Bufs::new(env.as_ref());
    env.reset(Some(*pick as u64), b.out()).expect("reset");
    let space = env.spec().action_space.clone();
    let mut seed = *steps as u64;
    for _ in 0..steps % 8 {
        let a = common::action(&space, &mut seed);
        if env.step(&a, b.out()).expect("step").done() {
            env.reset(None, b.out()).expect("reset");
        }
    }
    let good = env.snapshot();
    let bytes = match mode % 4 {
        0 => rest.to_vec(),
        1 => {
            // (offset u16, xor byte) patches.
            let mut m = good.clone();
            for p in rest.chunks_exact(3) {
                let at = u16::from_le_bytes([p[0], p[1]]) as usize % m.len().max(1);
                m[at] ^= p[2];
            }
            m
        }
        2 => {
            // (offset u16, f64) overwrites.
            let mut m = good.clone();
            for p in rest.chunks_exact(10) {
                let at = u16::from_le_bytes([p[0], p[1]]) as usize % m.len().max(1);
                let end = (at + 8).min(m.len());
                m[at..end].copy_from_slice(&p[2..2 + end - at]);
            }
            m
        }
        _ => {
            let cut = rest.first().map_or(0, |&c| c as usize * good.len() / 256);
            good[..cut].to_vec()
        }
    };
    let before = env.snapshot();
    match env.restore(&bytes) {
        Err(_) => assert!(
            env.snapshot() == before,
            "a refused restore changed the instance"
        ),
        Ok(()) => {
            let _ = env.render(32, 32);
            let a = common::action(&space, &mut seed);
            let (mut costs, mut info) = (
                vec![0.0; env.spec().num_costs()],
                vec![0.0; env.spec().num_info()],
            );
            let _ = env.cost(&a, &mut costs, &mut info);
            let _ = env.step(&a, b.out());
            env.reset(Some(1), b.out()).expect("reset after a restore");
        }
    }
});
